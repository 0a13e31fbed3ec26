"""tools.speed_bench's table from a hand-made record (no timed run of the tool)."""

from __future__ import annotations

from tools.speed_bench import BARS, PSNR_ROWS, STAGES, markdown, ratios


def _timing(fps: float, cpu_fps: float) -> dict:
    return {"fps": fps, "cpu_fps": cpu_fps, "ms": 1e3 / fps}


def _size(clip: str, scale: float, motion_applied: bool = True) -> dict:
    """One size's figures: every stage at 100 / scale frames/s wall, twice that per CPU second."""
    row = {stage: _timing(100.0 / scale, 200.0 / scale) for stage in STAGES}
    row["fit_gn"] = _timing(1000.0 / scale, 2000.0 / scale)  # ten times the search's
    psnr = {key: 30.0 + i / 10 for i, key in enumerate(PSNR_ROWS)}
    return {"clip": clip, "train": "0:72", "test": "72:120", "frames": 48, "fit_frames": 6, "train_s": 3.0,
            "motion_applied": motion_applied, "bytes": {"plain": 100, "motion": 140}, "face_psnr": psnr, **row}


SIZES = {"176x144": _size("carphone 176x144", 1.0), "640x360": _size("single_face 640x360", 4.0, False),
         "1280x720": _size("single_face 1280x720 (upscaled)", 10.0)}
RECORD = {"figures": {"bars": BARS, "sizes": SIZES, "ratios": ratios(SIZES), "seconds": 100.0}}


def test_ratios_are_per_cpu_second_against_the_first_size_and_the_bar():
    r = ratios(SIZES)
    assert r["176x144"]["decode"]["vs_base"] == 1.0
    assert abs(r["640x360"]["fit"]["vs_base"] - 0.25) < 1e-12
    assert abs(r["640x360"]["decode"]["vs_bar"] - 50.0 / 60.0) < 1e-12  # 200/4 per CPU second against 60
    assert abs(r["176x144"]["decode"]["vs_bar"] - 200.0 / 300.0) < 1e-12
    assert "vs_bar" not in r["176x144"]["fit"] and "vs_bar" not in r["1280x720"]["encode"]
    assert abs(r["640x360"]["fit_gn"]["vs_search"] - 10.0) < 1e-12  # against the search, same size
    assert abs(r["640x360"]["refine_gn"]["vs_search"] - 1.0) < 1e-12 and "vs_search" not in r["640x360"]["fit"]


def test_one_row_per_stage_and_a_cell_per_size():
    lines = markdown(RECORD).splitlines()
    assert lines[0] == "| frames/s [per CPU second] | carphone 176x144 | single_face 640x360 | " \
                       "single_face 1280x720 (upscaled) |"
    assert lines[1] == "|---|---:|---:|---:|"
    rows = lines[2:2 + len(STAGES)]
    assert [row.split("|")[1].strip() for row in rows] == list(STAGES.values())
    assert all(row.count("|") == 5 for row in rows)
    decode = rows[list(STAGES).index("decode")]
    assert "| 100.0 [200.0], **0.67x the bar** (300) |" in decode
    assert "25.0 [50.0], 0.25x 176x144, **0.83x the bar** (60)" in decode
    fit = rows[list(STAGES).index("fit")]
    assert "10.0 [20.0], 0.10x 176x144, **0.67x the bar** (30)" in fit
    assert "The camera-motion layer fell back (not applied) on: single_face 640x360." in lines
    assert "| held-out face PSNR (dB), SADM from fitted landmarks, Gauss-Newton | 30.20 | 30.20 | 30.20 |" in lines
    assert "| Gauss-Newton per CPU second against the search: fit / refinement | 10.0x / 1.0x | 10.0x / 1.0x | " \
           "10.0x / 1.0x |" in lines


def test_the_appearance_layer_row_says_what_its_stream_sent():
    sizes = {"176x144": {**_size("carphone 176x144", 1.0),
                         "appearance_updates": {"innovation": 30, "none": 13, "correction": 5}}}
    lines = markdown({"figures": {"bars": BARS, "sizes": sizes, "ratios": ratios(sizes), "seconds": 1.0}}).splitlines()
    row = next(line for line in lines if line.startswith("| " + STAGES["decode_appearance"]))
    assert "| 100.0 [200.0], **0.67x the bar** (300) |" in row
    assert ("What the appearance layer's stream sends (frames by kind): carphone 176x144 30 innovation, "
            "13 none, 5 correction.") in lines
