"""`codec.whole_picture`: the choice between the camera motion and the surround layer, on made-up
candidates (the cost, the rate rule, ties, the printed line) and the scores it is made on."""

from __future__ import annotations

import numpy as np
import pytest

from codec.whole_picture import CAMERA_MOTION, NONE, SURROUND, Candidate, choose, decide, score, whole_picture_lambda


def _candidate(name: str, bits_per_frame: float, sse: float, full_psnr: float, fps: float = 30.0) -> Candidate:
    return Candidate(name, {}, bits_per_frame, bits_per_frame * fps / 1000.0, sse, full_psnr)


def test_lambda_falls_as_the_quality_rises_and_matches_hevc_at_the_default():
    lams = [whole_picture_lambda(q) for q in range(0, 101, 5)]
    assert all(a >= b for a, b in zip(lams, lams[1:], strict=False)) and lams[0] > 10 * lams[-1]
    assert whole_picture_lambda(55) == pytest.approx(0.57 * 2 ** ((33 - 12) / 3))  # QP 33 at quality 55


def test_the_lower_cost_is_kept_whichever_it_is():
    lam = 100.0
    cheap_and_worse = _candidate(CAMERA_MOTION, 50.0, 1.0e6, 20.0)  # J = 1.005e6
    dear_and_better = _candidate(SURROUND, 150.0, 0.5e6, 23.0)  # J = 0.515e6
    assert choose(cheap_and_worse, dear_and_better, lam).chosen is dear_and_better
    assert choose(dear_and_better, cheap_and_worse, lam).chosen is dear_and_better
    # the same pictures at a lambda where the 100 extra bits cost more than they buy
    assert choose(cheap_and_worse, dear_and_better, 6000.0).chosen is cheap_and_worse
    better_and_cheaper = _candidate(CAMERA_MOTION, 50.0, 0.4e6, 24.0)
    for lam in (0.0, 1.0, 1e4):  # no lambda makes the dearer, worse one win
        assert choose(dear_and_better, better_and_cheaper, lam).chosen is better_and_cheaper
    tie = _candidate(SURROUND, 50.0, 0.4e6, 24.0)
    assert choose(better_and_cheaper, tie, lam).chosen is better_and_cheaper  # a tie keeps the first


def test_under_a_rate_the_better_picture_within_it_is_kept():
    low = _candidate(CAMERA_MOTION, 50.0, 1.0e6, 20.0)  # 1.5 kbit/s
    high = _candidate(SURROUND, 150.0, 0.5e6, 23.0)  # 4.5 kbit/s
    assert choose(low, high, 1.0, rate_kbps=5.0).chosen is high  # both fit: the higher PSNR
    assert choose(low, high, 1.0, rate_kbps=3.0).chosen is low  # only one fits
    assert choose(high, low, 1.0, rate_kbps=1.0).chosen is low  # neither: the lower rate
    line = choose(low, high, 1.0, rate_kbps=3.0).line()
    assert line.startswith("whole picture: camera motion (the one within --rate 3 kbit/s)")


def test_the_line_names_both_with_their_figures():
    line = choose(_candidate(CAMERA_MOTION, 50.0, 1.0e6, 19.95), _candidate(SURROUND, 150.0, 0.5e6, 22.7), 73.0).line()
    assert "\n" not in line and line.startswith("whole picture: surround (lower D + lambda*R, lambda 73 per bit)")
    assert "surround: full 22.70 dB at 4.50 kbit/s" in line and "camera motion: full 19.95 dB at 1.50 kbit/s" in line
    fallback = Candidate(NONE, {}, 40.0, 1.2, 2.0e6, 18.0, note="camera motion not estimated: too little background")
    assert "none: full 18.00 dB at 1.20 kbit/s" in choose(fallback, fallback, 1.0).line()
    assert "(camera motion not estimated: too little background)" in choose(fallback, fallback, 1.0).line()


def test_the_score_is_luma_over_the_model_frames_only():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, 8, 10, 3), dtype=np.uint8)
    decoded = frames.copy()
    decoded[0, ..., 0] = np.clip(frames[0, ..., 0].astype(int) + 4, 0, 255)  # frame 0: luma off
    decoded[1, ..., 1:] = 0  # frame 1: chroma off only (not scored)
    decoded[2] = 255 - frames[2]  # frame 2: wholly wrong, but not the model's
    sse, full = score(frames, decoded, np.array([True, True, False]))
    expected = np.sum((frames[0, ..., 0].astype(float) - decoded[0, ..., 0]) ** 2) / 2  # mean of frames 0 and 1
    assert sse == pytest.approx(expected)
    assert full > 40.0  # frame 0 at a few grey levels, frame 1 capped
    assert score(frames, decoded, np.zeros(3, bool))[0] > sse  # no model frame: every frame counts


def test_with_neither_layer_nothing_is_coded_or_scored_and_one_line_says_why():
    """No camera motion (nothing matched the plate) and no surround picture (no model frame): the
    choice is made without coding anything (no model or frames are needed) and says so."""
    choice = decide(None, np.zeros((3, 9)), None, 30, np.zeros((3, 4, 4, 3), np.uint8), np.zeros(3, bool),
                    motion={}, motion_note="the warning above", surround=[{5: {}}, {5: {}}], quality=55)
    assert choice.chosen.name == NONE and choice.chosen.layers == {} and choice.how == "none"
    line = choice.line()
    assert "\n" not in line and line.startswith("whole picture: none (neither layer applies: camera motion not "
                                                 "estimated (the warning above); surround: no frame is the model's")
