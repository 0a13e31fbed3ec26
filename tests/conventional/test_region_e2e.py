"""End to end on held-out carphone frames with a flat patch over the mouth: the encoder codes the
occluder's region over the model's face (not the whole frame), the decoded picture shows the
occluder (close to the source there, far from the model's render) and the stream is smaller than
whole-frame conventional coding; the model's frames away from the occluder barely change."""

from __future__ import annotations

import pytest

from codec.cli.main import main
from codec.metrics import psnr
from codec.video import read_video, write_video
from tools.occlusion_bench import mouth_boxes, occlude

pytestmark = pytest.mark.e2e

CLIP = slice(72, 102)
SPAN = range(8, 20)


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_an_occluder_over_the_mouth_is_coded_as_a_region(carphone, tmp_path, capsys):
    landmarks = carphone.tracked.landmarks[CLIP]
    frames, occluder = occlude(carphone.frames[CLIP], mouth_boxes(landmarks, SPAN, moving=False), None)
    write_video(tmp_path / "occluded.y4m", list(frames), carphone.fps)
    decoded, sizes = {}, {}
    for name, extra in (("region", []), ("whole", ["--no-regions"]), ("model", ["--no-conventional"])):
        stream = tmp_path / f"{name}.sadm"
        code, out, err = _run(["encode", str(tmp_path / "occluded.y4m"), "-m", carphone.model_path, "-o", str(stream),
                               *extra], capsys)
        assert code == 0, err
        if name == "region":
            assert "carry a region over the face" in out, out
        sizes[name] = stream.stat().st_size
        code, _, err = _run(["decode", str(stream), "-m", carphone.model_path, "-o", str(tmp_path / f"{name}.y4m")],
                            capsys)
        assert code == 0, err
        decoded[name] = read_video(tmp_path / f"{name}.y4m").frames
        assert len(decoded[name]) == len(frames)
    for t in SPAN:  # the occluder shows: close to the source, far from the face the model draws there
        mask = occluder[t]
        shown = psnr(frames[t][..., 0], decoded["region"][t][..., 0], mask)
        model_there = psnr(decoded["model"][t][..., 0], decoded["region"][t][..., 0], mask)
        assert shown > 30.0 and shown > model_there + 10.0, (t, shown, model_there)
    assert sizes["region"] < 0.7 * sizes["whole"], sizes
    # The model's frames away from the occluder barely move against the model alone's (the
    # tracker-gap frames' parameters are new, so the clip's quantiser steps and tables are refitted).
    # Not against "whole": after its run of whole frames the model draws on that run's last picture
    # (codec.conventional.plate), which a region leaves no reason to do.
    for t in [*range(SPAN.start - 3), *range(SPAN.stop + 3, len(frames))]:
        assert psnr(decoded["model"][t][..., 0], decoded["region"][t][..., 0]) > 35.0, t
    code, out, _ = _run(["info", str(tmp_path / "region.sadm")], capsys)
    assert code == 0 and "region layer bits/frame" in out
