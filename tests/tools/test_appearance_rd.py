"""tools.appearance_rd's table from a hand-made record (no end-to-end run of the tool)."""

from __future__ import annotations

from tools.appearance_rd import HEADER, markdown


def _layer(target: float, kbps: float, face: float) -> dict:
    return {"row": "layer", "target_kbps": target, "kbps": kbps, "face_psnr": face, "face_p5": face - 2.0,
            "full_psnr": face - 5.0, "lambda": 100.0, "corrections": 7, "innovations": 2, "innovation_bytes": 321}


def _clip(name: str) -> dict:
    sadm = {"row": "SADM alone", "target_kbps": None, "kbps": 1.25, "face_psnr": 27.5, "face_p5": 24.0,
            "full_psnr": 20.0}
    return {"clip": name, "train": "0:72", "test": "72:120", "fps": 30.0, "frames": 48, "frames_with_face": 47,
            "side_frame": 96, "rows": [sadm, _layer(2.0, 2.01, 28.0), _layer(4.0, 3.9, 29.0)]}


RECORD = {"figures": {"clips": {"carphone": _clip("carphone.mp4"), "single_face": _clip("single_face.mp4")},
                      "frame_rate": 4.0, "seconds": 12.0}}


def test_one_table_per_clip_with_a_row_per_coding_and_a_cell_per_column():
    text = markdown(RECORD)
    lines = text.splitlines()
    headers = [i for i, line in enumerate(lines) if line == HEADER[0]]
    assert len(headers) == 2  # one table per clip
    columns = HEADER[0].count("|") - 1
    for start in headers:
        assert lines[start + 1] == HEADER[1]
        rows = lines[start + 2: start + 5]
        assert [r.split("|")[1].strip() for r in rows] == ["SADM alone", "layer @ 2 kbit/s", "layer @ 4 kbit/s"]
        assert all(r.count("|") - 1 == columns for r in rows)
        assert lines[start + 5] == ""  # the table ends after its three rows
    assert "| layer @ 4 kbit/s | 3.90 | 29.00 | 27.00 | 24.00 | 7 | 2 | 321 |" in lines
    assert "| SADM alone | 1.25 | 27.50 | 24.00 | 20.00 | - | - | - |" in lines
    assert "single_face.mp4" in text and "carphone.mp4" in text
