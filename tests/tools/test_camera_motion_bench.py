"""tools.camera_motion_bench's table from a hand-made record (no end-to-end run of the tool)."""

from __future__ import annotations

from tools.camera_motion_bench import HEADER, markdown


def _row(label: str, full: float, framing: float, payload: float) -> dict:
    return {"row": label, "kbps": 1.2, "face_psnr": 33.0, "face_p5": 30.0, "head_psnr": 25.0, "full_psnr": full,
            "layer_framing_bits": framing, "layer_payload_bits": payload, "decode_fps": 40.0}


def _clip(name: str) -> dict:
    return {"clip": name, "train": "0:43", "test": "43:72", "fps": 30.0, "frames": 29, "frames_with_face": 29,
            "estimated": 29, "estimate_ms_per_frame": 60.0, "side_frame": 71, "notices": [],
            "rows": [_row("without", 22.0, 0.0, 0.0), _row("camera motion", 30.5, 8.3, 7.2)]}


def test_one_table_per_clip_with_both_rows():
    text = markdown({"figures": {"clips": {"carphone": _clip("carphone.mp4"), "single_face": _clip("single_face.mp4")},
                                 "seconds": 30.0}})
    lines = text.splitlines()
    headers = [i for i, line in enumerate(lines) if line == HEADER[0]]
    assert len(headers) == 2
    columns = HEADER[0].count("|") - 1
    for start in headers:
        rows = lines[start + 2: start + 4]
        assert [r.split("|")[1].strip() for r in rows] == ["without", "camera motion"]
        assert all(r.count("|") - 1 == columns for r in rows)
    assert "| camera motion | 1.20 | 33.00 | 30.00 | 25.00 | 30.50 | 15.5 (8.3 + 7.2) | 40 |" in lines
    assert "| without | 1.20 | 33.00 | 30.00 | 25.00 | 22.00 | - | 40 |" in lines
