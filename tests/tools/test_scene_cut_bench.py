"""tools.scene_cut_bench renders its record: one row per clip, with the codec-alone baselines."""

from tools.scene_cut_bench import markdown

ROW = {"clip": "carphone + bikes", "frames": 40, "reasons": {"model": 28, "no face": 12}, "kbps": 30.0,
       "format": {"codec": "libvpx-vp9", "quality": 41, "size": [176, 144]},
       "conventional": {"frames": 12, "kbps": 80.0, "full_psnr": 35.5, "model_drawn_full_psnr": 9.0},
       "alone": {"kbps": 79.0, "full_psnr": 34.9}, "same_planes": {"quality": 41, "kbps": 79.5, "full_psnr": 35.5},
       "model": {"frames": 28, "face_psnr": 30.1, "face_psnr_without_layer": 30.1}, "after_cuts": {"28": 0}}


def test_markdown_has_a_row_per_clip():
    text = markdown({"figures": {"clips": [ROW, {"clip": "plain", "frames": 5, "reasons": {"model": 5}}]}})
    assert "| carphone + bikes | 28 / 12 (no face 12) | 80.0, 35.50 | 79.0, 34.90 / 79.5, 35.50 | 30.10 / 30.10 |" \
        in text
    assert "| plain | 5 / 0 |" in text
