"""End to end on carphone: ``sadm encode --surround`` puts the body and the scenery where the
frame has them (full-frame PSNR well above the model alone's), keeps the face, is counted by
``sadm info``, and refuses to be combined with ``--camera-motion``."""

from __future__ import annotations

import numpy as np
import pytest

from codec.cli.main import main
from codec.metrics import clip_scores
from codec.video import read_video

pytestmark = pytest.mark.e2e


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_surround_draws_the_whole_picture_and_keeps_the_face(carphone, tmp_path, capsys):
    scores = {}
    for name, extra in (("plain", []), ("surround", ["--surround"])):
        stream, video = tmp_path / f"{name}.sadm", tmp_path / f"{name}.y4m"
        code, out, err = _run(["encode", carphone.path, "-m", carphone.model_path, "--frames", "72:96", "-o",
                               str(stream), *extra], capsys)
        assert code == 0, err
        if name == "surround":
            assert "surround layer: 6 pictures (every 4 frames" in out
        code, _, err = _run(["decode", str(stream), "-m", carphone.model_path, "-o", str(video)], capsys)
        assert code == 0, err
        decoded = read_video(video).frames
        scores[name] = clip_scores(carphone.frames[72:96], decoded, carphone.tracked.landmarks[72:96])
    full = {name: float(np.mean(s["full_psnr"])) for name, s in scores.items()}
    face = {name: float(np.mean(s["face_psnr"])) for name, s in scores.items()}
    assert full["surround"] > full["plain"] + 3.0, full  # measured: +5.3 dB on 72:120
    assert abs(face["surround"] - face["plain"]) < 0.3, face
    code, out, _ = _run(["info", str(tmp_path / "surround.sadm")], capsys)
    assert code == 0 and "surround layer bits/frame" in out and "6 pictures of 24 frames" in out


def test_surround_and_camera_motion_do_not_combine(carphone, tmp_path, capsys):
    code, _, err = _run(["encode", carphone.path, "-m", carphone.model_path, "--frames", "72:76", "--surround",
                         "--camera-motion", "-o", str(tmp_path / "x.sadm")], capsys)
    assert code != 0 and err.count("\n") == 1 and "--surround" in err and "Traceback" not in err
    assert not (tmp_path / "x.sadm").exists()
