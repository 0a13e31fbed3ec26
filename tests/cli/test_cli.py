"""The ``sadm`` command line (codec/cli/main.py): train, synth, demo, and its one-line errors.

Successful runs call ``codec.cli.main.main`` in-process; the error cases run ``python -m codec.cli`` in a
subprocess, so that everything written to stderr (also by C libraries) and the exit code are real.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from codec.cli.main import main
from codec.model.face_model import FaceModel
from codec.video import read_video, write_video
from tests.expected_figures import at_least

FLOAT = r"-?\d+\.\d\d"
#: What `codec.progress` writes every few seconds when stderr is not a terminal (not an error line).
PROGRESS_LINE = re.compile(r"sadm: \w+: \d+/\d+ frames( \(\d+%\))?, \d+ s$")


def _run_main(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _run_subprocess(argv, cwd):
    return subprocess.run([sys.executable, "-m", "codec.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


# ------------------------------------------------------------------------------------- train


def test_train_writes_a_model_and_reports_components(carphone, tmp_path, capsys):
    out = tmp_path / "model.npz"
    code, stdout, stderr = _run_main(["train", carphone.path, "-o", str(out), "--frames", "0:40",
                                      "--texture-components", "10", "--regressor", "linear"], capsys)
    assert code == 0, stderr
    assert "trained on 40 frames" in stdout
    assert re.search(r"texture: 10 components, \d+\.\d% of variance", stdout), stdout
    assert re.search(r"shape:\s+5 components", stdout), stdout
    assert "SADM:    linear" in stdout
    assert f"{out}: " in stdout and "bytes on disk" in stdout
    assert os.listdir(tmp_path) == ["model.npz"]
    model = FaceModel.load(out)
    assert model.texture.n_components == 10 and model.shape.n_components == 5
    assert model.sadm.kind == "linear" and model.meta["frames"] == "0:40"


# ------------------------------------------------------------------------------------- synth


def _face_rows(stdout: str) -> dict[str, float]:
    return {name: float(re.search(rf"^\s+{name}\s+({FLOAT})", stdout, re.MULTILINE).group(1))
            for name in ("sadm", "mean_texture")}


def test_synth_refine_renders_from_refined_parameters_and_says_so(carphone, tmp_path, capsys):
    args = ["synth", carphone.path, "-m", carphone.model_path, "--frames", "72:80"]
    code, plain, stderr = _run_main([*args, "-o", str(tmp_path / "a.y4m")], capsys)
    assert code == 0, stderr
    code, refined, stderr = _run_main([*args, "-o", str(tmp_path / "b.y4m"), "--refine"], capsys)
    assert code == 0, stderr
    before, after = _face_rows(plain), _face_rows(refined)
    # refining starts from the fitted landmarks and searches for SADM's render (the mean texture's own)
    assert after["sadm"] > before["sadm"] + 0.15 and after["mean_texture"] >= before["mean_texture"]
    assert "encoder-refined parameters" in refined and "encoder-refined" not in plain
    assert len(read_video(tmp_path / "b.y4m").frames) == 8


def test_synth_fits_the_landmarks_to_the_model_unless_told_not_to(carphone, tmp_path, capsys):
    args = ["synth", carphone.path, "-m", carphone.model_path, "--frames", "72:80"]
    code, fitted, stderr = _run_main([*args, "-o", str(tmp_path / "a.y4m")], capsys)
    assert code == 0, stderr
    code, tracked, stderr = _run_main([*args, "-o", str(tmp_path / "b.y4m"), "--landmarks", "tracked"], capsys)
    assert code == 0, stderr
    assert "fitted to the model" in fitted and "fitted to the model" not in tracked
    with_fit, without = _face_rows(fitted), _face_rows(tracked)
    # the fit registers the texture better for SADM and the mean texture alike; SADM keeps its lead
    assert with_fit["sadm"] > without["sadm"] + 0.2 and with_fit["mean_texture"] > without["mean_texture"]
    assert with_fit["sadm"] > with_fit["mean_texture"]


def test_synth_writes_the_frames_and_reports_psnr(carphone, tmp_path, capsys):
    out = tmp_path / "rebuilt.y4m"
    side = tmp_path / "side.mp4"
    code, stdout, stderr = _run_main(["synth", carphone.path, "-m", carphone.model_path, "-o", str(out),
                                      "--frames", "72:80", "--side-by-side", str(side)], capsys)
    assert code == 0, stderr
    clip = read_video(out)
    assert clip.frames.shape == (8, 144, 176, 3)
    assert clip.fps == carphone.fps
    sbs = read_video(side)
    assert sbs.frames.shape[0] == 8 and sbs.frames.shape[2] == 3 * 176
    assert sorted(os.listdir(tmp_path)) == ["rebuilt.y4m", "side.mp4"]
    assert f"wrote 8 frames to {out}" in stdout
    assert re.search(r"face\s+head\s+full", stdout)
    scores = {}
    for name in ("sadm", "mean_texture", "true_texture", "own_texture", "static_paste"):
        match = re.search(rf"^\s+{name}\s+({FLOAT})\s+({FLOAT})\s+({FLOAT})", stdout, re.MULTILINE)
        assert match, (name, stdout)
        scores[name] = [float(v) for v in match.groups()]
    assert all(10 < v < 99 for values in scores.values() for v in values)
    assert scores["sadm"][0] > 20.0


# -------------------------------------------------------------------------------- bad inputs


@pytest.fixture
def bad_inputs(carphone, tmp_path):
    """A folder with a text file posing as a video, a face-less clip, and a model of another version."""
    (tmp_path / "notes.mp4").write_text("this is not a video\n")
    write_video(tmp_path / "grey.y4m", [np.full((144, 176, 3), (128, 128, 128), np.uint8)] * 6, 30)
    with np.load(carphone.model_path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    arrays["version"] = np.array(999)
    np.savez(tmp_path / "v999.npz", **arrays)
    return tmp_path


def _cases(carphone_model):
    return {
        "missing video": (["train", "missing.mp4", "-o", "out.npz"], "out.npz", "missing.mp4"),
        "not a video": (["train", "notes.mp4", "-o", "out.npz"], "out.npz", "notes.mp4"),
        "range out of bounds": (["train", "{carphone}", "-o", "out.npz", "--frames", "0:500"], "out.npz", "0:500"),
        "empty range": (["train", "{carphone}", "-o", "out.npz", "--frames", "5:5"], "out.npz", "5:5"),
        "other model version": (["synth", "{carphone}", "-m", "v999.npz", "-o", "out.y4m", "--frames", "72:80"],
                                "out.y4m", "version"),
        "too many texture components": (["train", "{carphone}", "-o", "out.npz", "--frames", "0:40",
                                         "--texture-components", "500"], "out.npz", "500"),
        "unknown flag": (["train", "{carphone}", "-o", "out.npz", "--bogus"], "out.npz", "--bogus"),
        "no face (train)": (["train", "grey.y4m", "-o", "out.npz"], "out.npz", "no face"),
        "no face (synth)": (["synth", "grey.y4m", "-m", carphone_model, "-o", "out.y4m"], "out.y4m", "no face"),
        "missing model": (["synth", "{carphone}", "-m", "nothing.npz", "-o", "out.y4m"], "out.y4m", "nothing.npz"),
        "bad output name": (["synth", "{carphone}", "-m", carphone_model, "-o", "out.txt"], "out.txt", "out.txt"),
    }


CASES = list(_cases("model"))


def _check_one_line_error(carphone, bad_inputs, case, *, one_line=True):
    argv, output, needle = _cases(carphone.model_path)[case]
    argv = [a.replace("{carphone}", carphone.path) for a in argv]
    before = sorted(os.listdir(bad_inputs))
    result = _run_subprocess(argv, bad_inputs)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if not PROGRESS_LINE.match(line)]
    assert lines and lines[-1].startswith("sadm: error: "), result.stderr
    assert needle in lines[-1]
    if one_line:
        assert len(lines) == 1, result.stderr
    assert not (bad_inputs / output).exists()
    assert sorted(os.listdir(bad_inputs)) == before  # no partial files either
    assert result.stdout == ""


@pytest.mark.parametrize("case", [c for c in CASES if c != "not a video"])
def test_bad_input_gives_one_line_error(carphone, bad_inputs, case):
    _check_one_line_error(carphone, bad_inputs, case)


def test_not_a_video_gives_an_error_and_no_file(carphone, bad_inputs):
    _check_one_line_error(carphone, bad_inputs, "not a video", one_line=False)


def test_not_a_video_gives_only_one_line(carphone, bad_inputs):
    _check_one_line_error(carphone, bad_inputs, "not a video")


def test_bad_flag_value_gives_sadm_error_prefix(carphone, tmp_path, capsys):
    code, stdout, stderr = _run_main(["train", carphone.path, "-o", str(tmp_path / "out.npz"),
                                      "--regressor", "forest"], capsys)
    assert code != 0 and stdout == ""
    assert os.listdir(tmp_path) == []
    assert len(stderr.splitlines()) == 1 and stderr.startswith("sadm: error: ")


def test_damaged_model_gives_one_line_error(carphone, tmp_path):
    import io
    import struct
    import zipfile

    raw = open(carphone.model_path, "rb").read()
    info = zipfile.ZipFile(io.BytesIO(raw)).getinfo("texture_basis.npy")
    name_length, extra_length = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_length + extra_length
    damaged = bytearray(raw)
    damaged[start : start + 64] = bytes(b ^ 0xFF for b in damaged[start : start + 64])
    (tmp_path / "damaged.npz").write_bytes(bytes(damaged))
    result = _run_subprocess(["synth", carphone.path, "-m", "damaged.npz", "-o", "out.y4m"], tmp_path)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert result.stderr.startswith("sadm: error: ") and len(result.stderr.splitlines()) == 1
    assert not (tmp_path / "out.y4m").exists()


# -------------------------------------------------------------------------------------- demo


@pytest.mark.e2e
def test_demo_writes_its_outputs(tmp_path, capsys):
    out = tmp_path / "demo"
    code, stdout, stderr = _run_main(["demo", "--out", str(out)], capsys)
    assert code == 0, stderr
    rebuilt = read_video(out / "rebuilt.y4m")
    assert rebuilt.frames.shape == (48, 144, 176, 3)
    side = read_video(out / "side_by_side.mp4")
    assert side.frames.shape[0] == 48 and side.frames.shape[2] == 3 * 176
    assert FaceModel.load(out / "carphone.npz").meta["frames"] == "0:72"
    names = os.listdir(out)
    assert {"carphone.npz", "rebuilt.y4m", "side_by_side.mp4", "side_by_side.png"} <= set(names)
    still = cv2.imread(str(out / "side_by_side.png"))
    assert still.shape == (3 * 144, 3 * 176, 3)
    assert not [n for n in names if n.startswith(".")]  # no temporary files left
    assert re.search(rf"^\s+sadm\s+{FLOAT}\s+{FLOAT}\s+{FLOAT}", stdout, re.MULTILINE), stdout
    gain = float(re.search(r"SADM gain over the mean texture: ([+-]\d+\.\d+) dB", stdout).group(1))
    tracked = float(re.search(r"landmarks as tracked .* gain ([+-]\d+\.\d+) dB", stdout).group(1))
    # SADM beats the mean texture, more so on the fitted landmarks (the +0.7 dB bar is tools.spread's to print)
    assert gain >= at_least("demo.sadm_gain_db") and gain > tracked
    coded = float(re.search(r"quality 55\): .* decoded face PSNR (\d+\.\d+) dB", stdout).group(1))
    refined = float(re.search(r"encoder-side refinement .* decoded face PSNR (\d+\.\d+) dB", stdout).group(1))
    assert refined > coded + 0.3 and (out / "held_out_refined.sadm").stat().st_size > 0


def test_argument_types_name_the_value_and_its_range():
    import argparse

    from codec.cli.argtypes import real_number, whole_number

    assert whole_number(1, 3)("2") == 2
    for bad in ("0", "4", "x", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            whole_number(1, 3)(bad)
    assert real_number(0.0, 1.0, include_hi=False)("0.25") == 0.25
    for bad in ("1", "-0.1", "nan", "inf", "a"):
        with pytest.raises(argparse.ArgumentTypeError):
            real_number(0.0, 1.0, include_hi=False)(bad)
    with pytest.raises(argparse.ArgumentTypeError, match=">= 0"):
        real_number(0.0)("-1")


# ------------------------------------------------------ --version, --json errors, progress, no face


@pytest.fixture(scope="module")
def tiny_files(tmp_path_factory):
    """A folder with a small synthetic model, a 20-frame stream coded with it and a bad stream."""
    from codec.encoder import EncoderSettings, encode_parameters
    from codec.parameters import neutral_vector
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    folder = tmp_path_factory.mktemp("tiny_cli")
    model = train_tiny_model()
    model.save(folder / "tiny.npz")
    values = np.tile(neutral_vector(model), (20, 1))
    data, _, _ = encode_parameters(WireModel.exact_of(model), values, EncoderSettings(), 30)
    (folder / "clip.sadm").write_bytes(data)
    (folder / "bad.sadm").write_bytes(b"this is not a stream at all")
    return folder


def test_version_is_the_package_version(tmp_path):
    from pathlib import Path

    pyproject = (Path(__file__).parents[2] / "pyproject.toml").read_text()
    version = re.search(r'^version = "([^"]+)"', pyproject, re.MULTILINE).group(1)
    result = _run_subprocess(["--version"], tmp_path)
    assert result.returncode == 0 and result.stdout.strip() == f"sadm {version}"


@pytest.mark.parametrize("argv, needle", [
    (["info", "bad.sadm", "--json"], "bad.sadm: byte 0: bad magic"),
    (["info", "missing.sadm", "--json"], "missing.sadm: no such stream file"),
    (["info", "--json"], "the following arguments are required: stream"),
])
def test_json_errors_are_json_objects_on_stdout(tiny_files, argv, needle):
    import json

    result = _run_subprocess(argv, tiny_files)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    error = json.loads(result.stdout)
    assert list(error) == ["error"] and needle in error["error"]
    assert result.stderr.startswith("sadm: error: ") and len(result.stderr.splitlines()) == 1
    plain = _run_subprocess([a for a in argv if a != "--json"], tiny_files)  # without --json: no JSON
    assert plain.returncode == 2 and plain.stdout == ""


def test_a_pipe_gets_a_progress_line_every_few_seconds(tiny_files, tmp_path):
    env = {**os.environ, "SADM_PROGRESS_SECONDS": "0.000001"}
    result = subprocess.run([sys.executable, "-m", "codec.cli", "decode", str(tiny_files / "clip.sadm"), "-m",
                             str(tiny_files / "tiny.npz"), "-o", str(tmp_path / "out.y4m")], capture_output=True,
                            text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if PROGRESS_LINE.match(line)]
    assert lines and lines[-1].startswith("sadm: decode: 20/20 frames (100%)"), result.stderr
    quiet = subprocess.run([sys.executable, "-m", "codec.cli", "decode", str(tiny_files / "clip.sadm"), "-m",
                            str(tiny_files / "tiny.npz"), "-o", str(tmp_path / "quiet.y4m")], capture_output=True,
                           text=True, timeout=120, env={**os.environ, "SADM_PROGRESS_SECONDS": "0"})
    assert quiet.returncode == 0 and not PROGRESS_LINE.search(quiet.stderr or "")


def test_progress_lines_follow_the_clock():
    import io

    from codec.progress import progress

    class Clock:
        now = 0.0

        def __call__(self):
            return self.now

    clock, out = Clock(), io.StringIO()
    for _ in progress(range(10), 10, "synth", stream=out, interval=5.0, clock=clock):
        clock.now += 2.0  # two seconds a frame: a line after frames 3, 6 and 9 (6, 12, 18 s)
    assert out.getvalue().splitlines() == ["sadm: synth: 3/10 frames (30%), 6 s",
                                           "sadm: synth: 6/10 frames (60%), 12 s",
                                           "sadm: synth: 9/10 frames (90%), 18 s"]


def test_encode_names_the_frames_with_no_face(tiny_files, tmp_path, capsys):
    from codec.video import carphone_path

    clip = read_video(carphone_path(), "72:78")  # six frames with a face
    grey = np.full_like(clip.frames[0], 128)
    frames = [clip.frames[0], grey, grey, clip.frames[1], clip.frames[2], grey, *clip.frames[3:]]
    write_video(tmp_path / "mixed.y4m", frames, 30)
    argv = ["encode", str(tmp_path / "mixed.y4m"), "-m", str(tiny_files / "tiny.npz"),
            "-o", str(tmp_path / "mixed.sadm"), "--frames", "1:"]
    code, stdout, stderr = _run_main([*argv, "--no-conventional"], capsys)
    assert code == 0, stderr
    # numbered in the source clip (--frames 1: starts at frame 1)
    assert "sadm: warning: no face found on 3 of 8 frames (1-2, 5); they repeat the last parameters" in stderr
    assert "3 without a face" in stdout
    code, stdout, stderr = _run_main(argv, capsys)  # by default they go to the conventional layer (issue 18)
    assert code == 0, stderr
    assert "sadm: warning: no face found on 3 of 8 frames (1-2, 5); they are coded by the conventional layer" in stderr
    assert "no face 3" in stdout
