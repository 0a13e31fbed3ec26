"""tools.live_conventional renders its record: the per-frame costs, and the faceless frames by coder."""

from tools.live_conventional import markdown

RECORD = {"figures": {
    "cost": [{"clip": "carphone 176x144", "size": "176x144", "frames": 48, "decide_ms": 2.97, "encode_ms": 9.67,
              "decode_ms": 0.38, "model_frames": 48, "kbps": 76.4}],
    "faceless": {"frames": 168, "faceless": 120, "codec_quality": 41, "model_drew_psnr": 8.84, "rows": {
        "file": {"conventional_frames": 120, "faceless_psnr": 35.89, "layer_kbps": 83.11},
        "live TCP": {"conventional_frames": 120, "shown": 168, "faceless_psnr": 35.89, "layer_kbps": 83.11,
                     "held": 0, "key_requests": 0, "key_frames": 1, "decide_ms": 2.5, "encode_ms": 6.1,
                     "judged": 48, "with_face": 48}}},
    "fit_budget_ms": 8.0}}


def test_markdown_has_the_costs_and_a_row_per_coder():
    text = markdown(RECORD)
    assert "| carphone 176x144 | 176x144 | 2.97 | 9.67 | 0.38 |" in text
    assert "| file | 120 | 35.89 | 83.11 | - | all (file encoder) |" in text
    assert "| live TCP | 120 | 35.89 | 83.11 | 0 / 0 / 1 | 48 of 48; 2.50, 6.10 |" in text
