"""tools.temporal_study's table from a hand-made record (no end-to-end run of the tool)."""

from __future__ import annotations

from tools.temporal_study import markdown


def _row(stride: int, crf: int, kbps: float) -> dict:
    return {"stride": stride, "crf": crf, "kbps": kbps, "first_bytes": 75, "median_bytes": 23.0,
            "face_psnr": 28.5, "face_psnr_p5": 26.25, "codec_ms_per_frame": 3.0}


RECORD = {"figures": {"clips": {
    "carphone": {"train": "0:72", "test": "72:120", "sadm_face_psnr": 27.43, "sadm_face_psnr_p5": 25.0,
                 "rows": [_row(1, 63, 7.09), _row(2, 56, 6.09)]},
    "single_face": {"train": "0:43", "test": "43:72", "sadm_face_psnr": 34.63, "sadm_face_psnr_p5": 31.0,
                    "rows": [_row(4, 50, 4.67)]}}}}


def test_one_table_per_clip_with_its_baseline_and_a_row_per_setting():
    lines = markdown(RECORD).splitlines()
    assert lines[0].startswith("**carphone** (train 0:72, test 72:120): SADM alone face 27.43 dB")
    assert "| 1 | 63 | 7.09 | 75 / 23 | 28.50 | 26.25 |" in lines
    assert "| 2 | 56 | 6.09 | 75 / 23 | 28.50 | 26.25 |" in lines
    single = lines.index(next(line for line in lines if line.startswith("**single_face**")))
    assert lines[single + 4] == "| 4 | 50 | 4.67 | 75 / 23 | 28.50 | 26.25 |"
    assert all(line.count("|") == 7 for line in lines if line.startswith("| "))
