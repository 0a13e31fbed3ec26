"""The landmark smoother (codec/model/landmark_filters.py): a One-Euro filter per coordinate."""

from __future__ import annotations

import numpy as np

from codec.model.landmark_filters import OneEuroFilter


def test_one_euro_filter_smooths_noise_and_follows_a_ramp():
    rng = np.random.default_rng(1)
    f = OneEuroFilter(30.0, min_cutoff=1.0, beta=0.2)
    noisy = [f(np.array([5.0 + e])) for e in rng.normal(0, 0.3, 90)]
    assert np.std(np.concatenate(noisy[30:])) < 0.3 / 2
    f.reset()
    ramp = np.arange(60) * 4.0  # 120 px/s
    out = np.concatenate([f(np.array([x])) for x in ramp])
    assert np.abs(out[20:] - ramp[20:]).max() < 4.0  # under one frame of motion behind
