"""Geometry and measures of 68 landmarks (codec/model/landmark_geometry.py): detector scale, jitter."""

from __future__ import annotations

import numpy as np
import pytest

from codec.model.landmark_geometry import detector_plan, jitter


def test_detector_plan_upsamples_small_and_downscales_large_frames():
    assert detector_plan(144, 176) == (1.0, 1)
    factor, upsample = detector_plan(528, 720)
    assert upsample == 0 and factor == pytest.approx(288 / 528)
    assert detector_plan(288, 352) == (1.0, 0)


def test_jitter_of_white_noise_is_its_standard_deviation():
    rng = np.random.default_rng(2)
    pts = 50.0 + rng.normal(0, 0.7, (400, 68, 2))
    assert jitter(pts) == pytest.approx(0.7, rel=0.05)
    pts[10] = np.nan
    assert jitter(pts) == pytest.approx(0.7, rel=0.05)
