"""Halving and doubling for the compact model (codec/model/compact_scale.py): doubling interpolates
through its samples, so halving a doubled image gives the samples back bit for bit."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from codec.model.compact_scale import double, grow_image, halve_exact, halve_image, image_levels, shrink_image


@pytest.mark.parametrize("shape", [(6, 8), (7, 9), (1, 5)])
def test_halving_a_doubled_image_gives_it_back(shape):
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    h, w = 2 * shape[0] - shape[0] % 2, 2 * shape[1] - 1
    doubled = double(image, h, w)
    assert doubled.shape == (h, w, 3) and doubled.dtype == np.uint8
    np.testing.assert_array_equal(halve_exact(doubled), image)
    np.testing.assert_array_equal(halve_image(doubled), image)  # recognised: no filtering


def test_doubling_interpolates_between_samples():
    stack = np.array([[[0.0, 2.0], [4.0, 6.0]]], np.float32)  # (1, 2, 2)
    np.testing.assert_array_equal(double(stack, 4, 4)[0], [[0, 1, 2, 2], [2, 3, 4, 4], [4, 5, 6, 6], [4, 5, 6, 6]])
    np.testing.assert_array_equal(halve_exact(double(stack, 3, 3)), stack)


def test_a_camera_image_is_filtered_before_it_is_halved():
    stripes = np.tile(np.where(np.arange(16) % 2 == 0, 0, 200).astype(np.uint8), (8, 1))
    half = halve_image(stripes)
    np.testing.assert_array_equal(half, cv2.pyrDown(stripes))
    assert half.std() < 20  # the even pixels alone would be all 0


def test_levels_and_round_trip_of_sizes():
    assert image_levels(144, 176, 400) == 0
    assert image_levels(360, 640, 400) == 1 and image_levels(720, 1280, 400) == 2
    frame = np.random.default_rng(2).integers(0, 256, (45, 83, 3), dtype=np.uint8)
    small = shrink_image(frame, 2)
    assert small.shape == (12, 21, 3)
    grown = grow_image(small, 45, 83, 2)
    assert grown.shape == frame.shape
    np.testing.assert_array_equal(shrink_image(grown, 2), small)  # a projection
