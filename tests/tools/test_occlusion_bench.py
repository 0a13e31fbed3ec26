"""tools.occlusion_bench: its synthetic occluders land over the mouth, and its record renders."""

import numpy as np

from tools.occlusion_bench import busiest_patch, markdown, mouth_boxes, occlude


def test_the_occluder_covers_the_mouth_box_and_moves_only_when_asked(face68):
    landmarks = np.stack([face68 + (60 + t, 50) for t in range(5)])
    still = mouth_boxes(landmarks, range(1, 4), moving=False)
    moving = mouth_boxes(landmarks, range(1, 4), moving=True)
    mouth = landmarks[1, 48:68]
    x0, y0, x1, y1 = still[1]
    assert x0 <= mouth[:, 0].min() and x1 >= mouth[:, 0].max() and y0 <= mouth[:, 1].min() and y1 >= mouth[:, 1].max()
    assert still[3][0] - still[1][0] == 2  # follows the mouth
    assert moving[1] != still[1]
    frames = np.zeros((5, 120, 140, 3), np.uint8)
    patch = busiest_patch(np.dstack([np.tile(np.arange(64, dtype=np.uint8) * 4, (48, 1))] * 3), 10, 8)
    out, masks = occlude(frames, still, patch)
    assert masks[1].sum() == (x1 - x0) * (y1 - y0) and not masks[0].any()
    assert out[1][masks[1]].std() > 0 and not out[0].any()


def test_markdown_has_a_row_per_clip_and_way():
    way = {"kbps": 7.2, "layers": {"model": 90, "occluded": 30}, "face_psnr": [29.0, 30.0],
           "full_psnr": [25.0, 26.0], "occluder_psnr": [40.0, 41.0], "occluder_vs_model_psnr": [15.0, 16.0]}
    record = {"figures": {"clips": [{"clip": "flat patch", "ways": {"region": way}, "min_seed_fraction": 0.037}],
                          "held_out": [{"clip": "carphone", "quality": 55, "taken": [], "frames": 48,
                                        "max_seed_fraction": 0.0}]}}
    text = markdown(record)
    assert "| flat patch | region | 7.20 | 29.50 (min 29.00) | 25.50 (min 25.00) | 40.50 (min 40.00) | 15.50 |" in text
    assert "flat patch 0.0370" in text and "| carphone | 55 | 0 of 48 | 0.0000 |" in text
