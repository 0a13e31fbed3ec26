"""End to end: ``sadm encode --whole-picture auto`` keeps the surround layer on carphone (a body
moving before a fixed camera) and the camera motion on single_face (a still room, a handheld
camera), prints both figures, and the stream decodes to the frames it scored (closed loop); the
flags that do not go together are refused in one line."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

from codec.cli.main import main
from codec.metrics import psnr
from codec.video import read_video

pytestmark = pytest.mark.e2e

SINGLE_FACE = "/work/shared/data/single_face.mp4"
LINE = re.compile(r"whole picture: (?P<chosen>[a-z ]+) \((?P<why>[^)]*)\); "
                  r"(?P<first>[a-z ]+): full (?P<first_db>[0-9.]+) dB at (?P<first_kbps>[0-9.]+) kbit/s.*; "
                  r"(?P<second>[a-z ]+): full (?P<second_db>[0-9.]+) dB at (?P<second_kbps>[0-9.]+) kbit/s")


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _auto(video, model, frames, tmp_path, capsys, *extra):
    """Encode with --whole-picture auto, decode; (the choice line's fields, the decoded frames)."""
    stream, decoded = tmp_path / "auto.sadm", tmp_path / "auto.y4m"
    code, out, err = _run(["encode", video, "-m", model, "--frames", frames, "-o", str(stream), "--whole-picture",
                           "auto", *extra], capsys)
    assert code == 0, err
    match = LINE.search(out)
    assert match and out.count("whole picture:") == 1, out
    code, _, err = _run(["decode", str(stream), "-m", model, "-o", str(decoded)], capsys)
    assert code == 0, err
    return match, read_video(decoded).frames, out


def _full(original, decoded) -> float:
    return float(np.mean([psnr(a[..., 0], b[..., 0]) for a, b in zip(original, decoded, strict=True)]))


def test_carphone_keeps_the_surround_and_decodes_what_it_scored(carphone, tmp_path, capsys):
    match, decoded, out = _auto(carphone.path, carphone.model_path, "72:96", tmp_path, capsys)
    assert match["chosen"] == "surround" and match["first"] == "surround", out
    assert match["why"].startswith("lower D + lambda*R")
    # the camera motion without its refresh leaves the body where the plate has it: measured on 72:96 23.69 dB
    # at 9.44 kbit/s against 19.9 at 1.9
    assert float(match["first_db"]) > float(match["second_db"]) + 2.0, out
    assert "surround layer: 4 pictures (every 6 frames" in out and "background layer" not in out
    assert "refresh layer" not in out  # opt-in
    # closed loop: what the decoder shows is what the choice was scored on
    assert abs(_full(carphone.frames[72:96], decoded) - float(match["first_db"])) < 0.005


def test_with_the_refresh_auto_keeps_the_lower_cost_and_decodes_it(carphone, tmp_path, capsys):
    """--refresh puts the camera motion's refresh into its candidate; the choice is still the lower
    D + lambda*R, and what decodes is what was scored. (Measured on 72:96: the camera motion with its
    refresh 24.27 dB at 71.63 kbit/s, cost 6.6e6, against the surround's 23.69 at 9.44, 7.6e6: at the
    default quality lambda is a conventional codec's, which is why the refresh is opt-in.)"""
    match, decoded, out = _auto(carphone.path, carphone.model_path, "72:96", tmp_path, capsys, "--refresh")
    costs = dict(re.findall(r"(camera motion|surround): full [0-9.]+ dB at [0-9.]+ kbit/s, cost ([0-9.e+]+)", out))
    assert set(costs) == {"camera motion", "surround"}, out
    assert match["chosen"] == min(costs, key=lambda name: float(costs[name])), out
    assert ("refresh layer:" in out) == (match["chosen"] == "camera motion"), out
    assert abs(_full(carphone.frames[72:96], decoded) - float(match["first_db"])) < 0.005


def test_single_face_keeps_the_camera_motion(tmp_path, capsys):
    if not os.path.exists(SINGLE_FACE):
        pytest.skip(f"{SINGLE_FACE} not found")
    model = str(tmp_path / "single_face.npz")
    code, _, err = _run(["train", SINGLE_FACE, "-o", model, "--frames", "0:43"], capsys)
    assert code == 0, err
    match, decoded, out = _auto(SINGLE_FACE, model, "43:72", tmp_path, capsys)
    assert match["chosen"] == "camera motion" and match["second"] == "surround", out
    # camera motion is both cheaper and better here (measured 30.92 dB at 1.72 kbit/s against 28.65 at 6.85)
    assert float(match["first_db"]) > float(match["second_db"]) + 1.0, out
    assert float(match["first_kbps"]) < float(match["second_kbps"]), out
    assert "background layer: camera motion estimated" in out and "surround layer:" not in out
    assert abs(_full(read_video(SINGLE_FACE, "43:72").frames, decoded) - float(match["first_db"])) < 0.005


def test_under_a_rate_the_choice_is_within_it_and_takes_the_highest_surround_that_fits(carphone, tmp_path, capsys):
    """Under --rate auto judges by full-frame PSNR, so its surround is the highest rung of the
    ladder whose stream fits the target, not the one that leaves a quarter of it to the face as
    ``--surround --rate`` does: more surround bytes."""
    def surround_bytes(text: str) -> int:
        return int(re.search(r"surround layer: \d+ pictures \(every \d+ frames[^)]*\); (\d+) \+", text).group(1))

    match, _, out = _auto(carphone.path, carphone.model_path, "72:96", tmp_path, capsys, "--rate", "8")
    assert match["chosen"] == "surround" and "within --rate 8 kbit/s" in match["why"], out
    assert float(match["first_kbps"]) <= 8.0
    code, plain_out, err = _run(["encode", carphone.path, "-m", carphone.model_path, "--frames", "72:96", "--surround",
                                 "--rate", "8", "-o", str(tmp_path / "s.sadm")], capsys)
    assert code == 0, err
    assert surround_bytes(out) > surround_bytes(plain_out), (out, plain_out)


def test_whole_picture_surround_is_the_surround_flag(carphone, tmp_path, capsys):
    streams = []
    for flags in (["--surround"], ["--whole-picture", "surround"]):
        path = tmp_path / f"{len(streams)}.sadm"
        code, _, err = _run(["encode", carphone.path, "-m", carphone.model_path, "--frames", "72:80", "-o", str(path),
                             *flags], capsys)
        assert code == 0, err
        streams.append(path.read_bytes())
    assert streams[0] == streams[1]


@pytest.mark.parametrize("flags, says", [
    (["--whole-picture", "auto", "--surround"], "--whole-picture and --surround"),
    (["--whole-picture", "auto", "--camera-motion"], "--whole-picture and --camera-motion"),
    (["--surround-period", "3"], "--surround-period"),
    (["--camera-motion", "--surround-period", "3"], "--surround-period"),
    (["--surround", "--refresh"], "--refresh"),
    (["--whole-picture", "both"], "--whole-picture"),
])
def test_flags_that_do_not_go_together_are_refused(carphone, tmp_path, capsys, flags, says):
    try:
        code, _, err = _run(["encode", carphone.path, "-m", carphone.model_path, "--frames", "72:76", "-o",
                             str(tmp_path / "x.sadm"), *flags], capsys)
    except SystemExit as exc:  # argparse's own refusals (a choice not offered) exit from the parser
        code, err = exc.code, capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and says in err and "Traceback" not in err, err
    assert not (tmp_path / "x.sadm").exists()
