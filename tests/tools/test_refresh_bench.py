"""tools.refresh_bench: its made clips change what they say and nothing else, and its record renders."""

from __future__ import annotations

import numpy as np

from tools.refresh_bench import markdown, paste


def test_paste_cuts_the_picture_to_the_frame():
    frame = np.zeros((20, 30, 3), np.uint8)
    picture = np.full((8, 10, 3), 200, np.uint8)
    out = paste(frame, picture, 25, -3)  # past the right edge and above the top
    assert (out[:5, 25:] == 200).all() and out[5:].max() == 0 and out[:, :25].max() == 0
    assert frame.max() == 0  # a copy
    assert np.array_equal(paste(frame, picture, 40, 0), frame)  # wholly outside: unchanged


def test_markdown_renders_each_clip_and_row():
    row = {"kbps": 1.7, "refresh_kbps": 0.0, "face_psnr": 33.3, "head_psnr": 30.2, "full_psnr": 30.7}
    sent = dict(row, kbps=41.8, refresh_kbps=39.9, full_psnr=29.4, persistent=[], runs=[[6, 19]])
    record = {"figures": {"clips": {"single_face walk-by": {"clip": "single_face.mp4", "test": "43:72",
                                                            "rows": {"without q55": row, "with refresh q55": sent}}},
                          "qualities": [55], "seconds": 12.0}}
    text = markdown(record)
    assert "| single_face walk-by (43:72) | without q55 | 1.70 (0.00) | 33.30 | 30.20 | 30.70 | - |" in text
    assert "| with refresh q55 | 41.80 (39.90) |" in text and "0 (0 frames) / 1 (13 frames)" in text
