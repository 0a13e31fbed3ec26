"""`sadm bench` (codec.bench): rate accounting, BD orientation, the bar, bad input, a small end-to-end run.

The end-to-end runs use a few carphone frames (train 0:40, test 40:52), 10 texture components, the
linear regressor and one process, so the whole file stays within a few seconds.
"""

from __future__ import annotations

import json
import os
from fractions import Fraction

import cv2
import numpy as np
import pytest

from codec.bench.scoring import Point, bar_check, bd_table, curves, rate_measures
from codec.cli.main import main
from tests.expected_figures import below

SMALL = ["--regressor", "linear", "--texture-components", "10", "--jobs", "1"]


def _point(method: str, kbps: float, face: float, *, floor: bool = False, label: str = "") -> Point:
    rates = rate_measures(int(round(kbps * 1000 / 8)), 30, 30)  # 30 frames at 30 fps: 1 s
    rates["kbps"], rates["kbps_steady"] = kbps, kbps
    return Point(method=method, family="conventional" if method.startswith("x") else "sadm", label=label,
                 settings={}, rates=rates, psnr={"face_psnr": face, "head_psnr": None, "full_psnr": None,
                                                  "colour_psnr": None},
                 per_frame_face=np.full(30, face), encode_ms=0.0, decode_ms=0.0, floor=floor)


def test_rate_measures_by_hand():
    # 1000 bytes over 30 frames at 30 fps (1 s) = 8 kbit/s, 266.7 bits/frame; a 75 000-byte model adds
    # 600 kbit/s over this second, and 75 000 * 8 / 600 s = 1 kbit/s over a 10-minute call.
    r = rate_measures(1000, 30, 30, model_bytes=75_000)
    assert r["kbps"] == pytest.approx(8.0)
    assert r["bits_per_frame"] == pytest.approx(8000 / 30)
    assert r["kbps_with_model_clip"] == pytest.approx(608.0)
    assert r["kbps_with_model_10min"] == pytest.approx(9.0)
    # NTSC: 48 frames at 30000/1001 fps last 1.6016 s.
    assert rate_measures(1000, 48, Fraction(30000, 1001))["kbps"] == pytest.approx(8.0 / 1.6016)


def test_bd_table_is_sadm_relative_to_the_other_curve():
    # SADM at exactly half of x265's rate for every face PSNR: BD-rate -50 %; overlapping rates: BD-PSNR > 0.
    x265 = [_point("x265", r, q, floor=(r == 4)) for r, q in ((4, 22.0), (8, 25.0), (16, 28.0), (32, 31.0))]
    sadm = [_point("sadm", r / 2, q) for r, q in ((4, 22.0), (8, 25.0), (16, 28.0), (32, 31.0))]
    far = [_point("x264", r, q) for r, q in ((100, 40.0), (200, 42.0))]
    rows = {row["method"]: row for row in bd_table(curves(sadm + x265 + far))}
    assert rows["x265"]["bd_rate"] == pytest.approx(-50.0)
    assert rows["x265"]["bd_psnr"] > 0
    assert rows["x264"]["bd_rate_overlap"] is False and rows["x264"]["bd_rate"] is None
    assert rows["x264"]["bd_psnr_overlap"] is False


def test_bar_check():
    x265 = [_point("x265", 10.0, 23.0, floor=True), _point("x265", 20.0, 27.0)]
    ok = bar_check(curves(x265 + [_point("sadm", 1.9, 24.0), _point("sadm", 2.5, 26.0)]))
    assert ok["met"] and ok["variants"][0]["sadm_best_under_limit"]["kbps"] == 1.9
    too_dear = bar_check(curves(x265 + [_point("sadm", 2.1, 26.0)]))
    assert not too_dear["met"] and too_dear["variants"][0]["sadm_best_under_limit"] is None
    too_poor = bar_check(curves(x265 + [_point("sadm", 1.0, 22.0)]))
    assert not too_poor["met"]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """One small end-to-end run: five methods (sadm, sadm-refined, the appearance layer, the
    surround layer, x264), two qualities, two appearance rates, two surround qualities."""
    out = str(tmp_path_factory.mktemp("bench") / "rd")
    code = main(["bench", "carphone", "--train", "0:40", "--test", "40:52", "--out", out, "--methods",
                 "sadm,sadm-refined,appearance,surround,x264", "--qualities", "0,50", "--rate-steps", "2",
                 "--appearance-rates", "3,24", "--surround-qualities", "10,80", *SMALL,
                 "--record", os.path.join(os.path.dirname(out), "rd.json")])
    assert code == 0
    with open(os.path.join(out, "results.json")) as handle:
        return out, json.load(handle)


def test_end_to_end_outputs(bench):
    out, result = bench
    for name in ("results.csv", "results.json", "rd_face.png", "rd_full.png", "per_frame.png", "table.md",
                 "side_by_side.png", "model.npz"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    for name in ("rd_face.png", "rd_full.png", "per_frame.png", "side_by_side.png"):
        assert cv2.imread(os.path.join(out, name)) is not None, name
    points = result["points"]
    by_method = {m: [p for p in points if p["method"] == m] for m in ("sadm", "x264")}
    assert [p["settings"]["quality"] for p in by_method["sadm"]] == [0, 50]
    assert len(by_method["x264"]) == 2 and by_method["x264"][0]["floor"]
    assert result["floors"][0]["method"] == "x264"
    assert result["meta"]["test_frames"] == 12 and not result["meta"]["train_eq_test"]
    for p in points:
        m = p["measures"]
        assert 0 < m["face_psnr"] < 99 and len(p["per_frame"]["face_psnr"]) == 12
        assert m["encode_ms_per_frame"] > 0 and m["decode_ms_per_frame"] > 0
    row = next(r for r in result["bd"] if r["method"] == "x264")
    assert "bd_rate_overlap" in row and "bd_psnr_overlap" in row
    with open(os.path.join(out, "results.csv")) as handle:
        assert len(handle.read().strip().splitlines()) == 1 + len(points)
    with open(os.path.join(out, "table.md")) as handle:
        table = handle.read()
    assert "| SADM | q50 |" in table and "## The bar" in table and "floor" in table


def test_the_surround_curve_draws_the_whole_picture_and_is_compared_on_it(bench):
    """The surround layer's points: one per quality, the higher (full size, a picture every 4th
    frame) costs more and draws the full frame better than the lower (half size, every 12th),
    both far above SADM alone's full frame (a margin: about 5 dB measured on carphone), the face
    kept; its BD table is on full-frame PSNR, without the face-crop runs."""
    _, result = bench
    around = {p["settings"]["quality"]: p for p in result["points"] if p["method"] == "surround"}
    sadm = next(p["measures"] for p in result["points"] if p["method"] == "sadm" and p["settings"]["quality"] == 50)
    assert sorted(around) == [10, 80]
    assert [around[q]["settings"]["period"] for q in (10, 80)] == [12, 4]
    assert around[80]["settings"]["coded_size"][0] == 2 * around[10]["settings"]["coded_size"][0]
    low, high = around[10]["measures"], around[80]["measures"]
    assert high["bytes"] > low["bytes"] and high["full_psnr"] > low["full_psnr"]
    assert low["full_psnr"] > sadm["full_psnr"] + 2.0
    assert abs(low["face_psnr"] - sadm["face_psnr"]) < 0.5
    rows = result["bd_surround"]
    assert rows and all(r["metric"] == "full_psnr" and not r["method"].endswith("-crop") for r in rows)


def test_the_scalable_curve_buys_fidelity_with_bits_and_reports_its_worst_frames(bench):
    """The appearance layer's points: one per target rate, more bytes buy a better face (a margin:
    at 24 against 3 kbit/s it measured several dB on these 12 frames), the 5th percentile is
    reported for every point and is no higher than the mean, and the layer gets its own BD table."""
    out, result = bench
    layered = sorted((p for p in result["points"] if p["method"] == "appearance"),
                     key=lambda p: p["settings"]["target_kbps"])
    assert [p["settings"]["target_kbps"] for p in layered] == [3.0, 24.0]
    low, high = (p["measures"] for p in layered)
    assert high["bytes"] > low["bytes"] and high["face_psnr"] > low["face_psnr"] + 0.5
    for p in result["points"]:
        assert p["measures"]["face_psnr_p5"] <= p["measures"]["face_psnr"] + 1e-9
    assert {row["method"] for row in result["bd_appearance"]} >= {"sadm", "x264"}
    with open(os.path.join(out, "table.md")) as handle:
        table = handle.read()
    assert "BD-rate / BD-PSNR of SADM + appearance layer against each method" in table
    assert "| SADM + appearance layer | <= 24 kbit/s |" in table


def test_the_record_holds_every_point_and_the_command_without_the_record_option(bench):
    from codec.bench import records
    from codec.bench.report import headline, markdown

    out, result = bench
    record = records.read_record(os.path.join(os.path.dirname(out), "rd.json"))
    assert record["tool"] == "rd_bench" and record["command"] == result["meta"]["command"]
    assert record["command"].startswith("sadm bench carphone --train 0:40") and "--record" not in record["command"]
    assert [p["label"] for p in record["figures"]["points"]] == [p["label"] for p in result["points"]]
    assert "per_frame" not in record["figures"]["points"][0]
    table = headline(record)
    assert table.count("\n| ") == 5 and "| SADM q0 … q50 |" in table  # a row per curve: sadm, refined, two layers, x264
    assert "BD-rate / BD-PSNR" in markdown(record)


def test_rate_accounting_equals_bytes_on_disk(bench):
    out, result = bench
    seconds = result["meta"]["test_frames"] / result["meta"]["fps"]
    model_bytes = os.path.getsize(os.path.join(out, "streams", "model.wire"))
    ours = [p for p in result["points"] if p["method"] == "sadm"]
    assert ours
    for p in ours:
        m = p["measures"]
        on_disk = sum(os.path.getsize(os.path.join(out, f)) for f in p["files"])
        assert m["bytes"] == on_disk
        assert m["kbps"] == pytest.approx(8 * on_disk / seconds / 1000, rel=1e-9)
        assert m["bits_per_frame"] == pytest.approx(8 * on_disk / result["meta"]["test_frames"], rel=1e-9)
        assert m["model_bytes"] == model_bytes
        assert m["kbps_with_model_clip"] == pytest.approx(8 * (on_disk + model_bytes) / seconds / 1000, rel=1e-9)
        assert m["kbps_with_model_10min"] == pytest.approx(m["kbps"] + 8 * model_bytes / 600 / 1000, rel=1e-9)


def test_sadm_points_are_sadm_encode(bench, tmp_path):
    # The bench's stream is byte for byte what `sadm encode` writes for the same frames and model.
    out, _ = bench
    path = str(tmp_path / "q50.sadm")
    from codec.video import carphone_path

    assert main(["encode", carphone_path(), "-m", os.path.join(out, "model.npz"), "-o", path, "--frames", "40:52",
                 "--quality", "50"]) == 0
    with open(path, "rb") as a, open(os.path.join(out, "streams", "sadm_q50.sadm"), "rb") as b:
        assert a.read() == b.read()


def test_refined_points_are_sadm_encode_refine_and_code_a_better_face(bench, tmp_path):
    out, result = bench
    path = str(tmp_path / "q50.sadm")
    from codec.video import carphone_path

    assert main(["encode", carphone_path(), "-m", os.path.join(out, "model.npz"), "-o", path, "--frames", "40:52",
                 "--quality", "50", "--refine"]) == 0
    with open(path, "rb") as a, open(os.path.join(out, "streams", "sadm-refined_q50.sadm"), "rb") as b:
        assert a.read() == b.read()
    face = {(p["method"], p["label"]): p["measures"]["face_psnr"] for p in result["points"]}
    # Refinement searches the unquantised parameters: it pays at the default quality's fine steps;
    # at quality 0 the quantiser's own error is as large as what the search gained.
    assert face[("sadm-refined", "q50")] > face[("sadm", "q50")]
    assert face[("sadm-refined", "q0")] > face[("sadm", "q0")] - below("refine.quality0_loss_db")


@pytest.mark.parametrize(("train", "test", "message"), [
    ("0:40", "52:40", "empty or out of bounds"),
    ("0:40", "45:45", "empty or out of bounds"),
    ("10:5", "40:52", "empty or out of bounds"),
    ("0:40", "30:52", "--allow-overlap"),
])
def test_bad_ranges(tmp_path, capsys, train, test, message):
    out = str(tmp_path / "rd")
    assert main(["bench", "carphone", "--train", train, "--test", test, "--out", out, *SMALL]) == 2
    assert message in capsys.readouterr().err
    assert not os.path.exists(out)


def test_existing_output_folder(bench, tmp_path, capsys):
    out, _ = bench
    assert main(["bench", "carphone", "--train", "0:40", "--test", "40:52", "--out", out, *SMALL]) == 2
    assert "--force" in capsys.readouterr().err
    other = tmp_path / "precious"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    assert main(["bench", "carphone", "--train", "0:40", "--test", "40:52", "--out", str(other), "--force",
                 *SMALL]) == 2
    assert "not a previous bench output" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "keep me"


def test_overlap_labels_and_missing_codecs(tmp_path, capsys, monkeypatch):
    import codec.bench.conventional as conventional

    # x265 "not built into PyAV"; x264 found by the probe but failing as unavailable when run.
    monkeypatch.setattr(conventional, "available_codecs", lambda: ["libx264"])

    def unavailable(*args, **kwargs):
        raise conventional.CodecUnavailable("libx264 vanished")

    monkeypatch.setattr(conventional, "lowest_reachable_rate", unavailable)
    out = str(tmp_path / "rd")
    code = main(["bench", "carphone", "--train", "0:40", "--test", "36:46", "--out", out, "--allow-overlap",
                 "--methods", "sadm,x265,x264", "--qualities", "0,50", *SMALL])
    assert code == 0
    err = capsys.readouterr().err
    assert "warning" in err and "libx265" in err and "libx264 vanished" in err
    with open(os.path.join(out, "results.json")) as handle:
        result = json.load(handle)
    assert set(result["skipped"]) == {"x265", "x264"}
    assert result["meta"]["train_eq_test"] and result["meta"]["label"] == "train = test"
    assert all(p["train_eq_test"] for p in result["points"]) and {p["method"] for p in result["points"]} == {"sadm"}
    with open(os.path.join(out, "table.md")) as handle:
        table = handle.read()
    assert table.splitlines()[0].endswith("**train = test**")
    assert table.count("train = test") >= 5  # title, note and every section heading
