"""Bit-exact resampling and motion estimation (codec/exact_image.py), and what they buy: a tracker
whose landmarks do not depend on the CPU's arithmetic."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from codec.exact_image import hann_window, phase_shift, warp_affine_u8


def _texture(seed: int = 0, size: int = 200, blur: float = 3.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (size, size)).astype(np.float64), (0, 0), blur)


def _u8(image: np.ndarray) -> np.ndarray:
    lo, hi = image.min(), image.max()
    return np.round((image - lo) / (hi - lo) * 255).astype(np.uint8)


def test_identity_and_whole_pixel_shifts_are_exact():
    image = _u8(_texture())
    assert np.array_equal(warp_affine_u8(image, np.array([[1.0, 0, 0], [0, 1.0, 0]]), (200, 200)), image)
    moved = warp_affine_u8(image, np.array([[1.0, 0, 7], [0, 1.0, -4]]), (150, 150))
    assert np.array_equal(moved[0:150, 7:150], image[4:154, 0:143])


def test_edges_replicate_the_border_pixels():
    image = _u8(_texture(1, 40))
    far = warp_affine_u8(image, np.array([[1.0, 0, 500], [0, 1.0, 0]]), (40, 40))  # everything left of x = 0
    assert np.array_equal(far, np.repeat(image[:, :1], 40, axis=1))


@pytest.mark.parametrize("matrix", [
    [[2.4382, 0.0, -82.19], [0.0, 2.4382, -41.96]],  # the tracker's upscaling crop on carphone
    [[0.9, 0.3, -20.1], [-0.3, 0.9, 40.7]],  # rotation and downscale
])
def test_agrees_with_opencv_to_a_grey_level_almost_everywhere(matrix):
    image = _u8(_texture(2))
    ours = warp_affine_u8(image, np.array(matrix), (256, 256)).astype(int)
    theirs = cv2.warpAffine(image, np.array(matrix), (256, 256), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE).astype(int)
    # Both round the source position to 1/32 px, at different points: a level apart on steep edges.
    assert np.abs(ours - theirs).max() <= 4
    assert np.mean(np.abs(ours - theirs) > 1) < 0.01


@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.5, 0.3), (1.5, -0.7), (-2.2, 1.1), (3.6, 2.4)])
def test_phase_shift_finds_whole_and_fractional_shifts(shift):
    # Detail at every scale, as a face has (whitening gives noise-only frequencies full weight).
    image = _texture(3, 200, blur=1.0)

    def patch(dx: float, dy: float) -> np.ndarray:  # the content moved by (dx, dy) px
        return cv2.warpAffine(image, np.array([[1.0, 0, dx - 60], [0, 1.0, dy - 60]]), (64, 64),
                              flags=cv2.INTER_CUBIC)

    dx, dy = phase_shift(patch(0.0, 0.0), patch(*shift))
    assert dx == pytest.approx(shift[0], abs=0.3) and dy == pytest.approx(shift[1], abs=0.3)


def test_the_window_is_snapped_and_read_only():
    window = hann_window(64)
    assert np.array_equal(window, np.round(window * 2.0**48) / 2.0**48)  # products of 2**-24 multiples
    assert not window.flags.writeable


@pytest.mark.e2e
def test_landmarks_do_not_depend_on_opencv_simd_paths():
    """The tracker once moved carphone's landmarks by up to 1.9 px when OpenCV's SIMD paths were
    switched off (as they differ between CPUs), which moved the demo's SADM gain by 0.25 dB."""
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video

    frames = read_video(carphone_path(), "0:40").frames
    optimised = cv2.useOptimized()
    try:
        cv2.setUseOptimized(True)
        fast = track_clip(frames, 29.97).landmarks
        cv2.setUseOptimized(False)
        plain = track_clip(frames, 29.97).landmarks
    finally:
        cv2.setUseOptimized(optimised)
    assert np.isfinite(fast).all()
    assert np.array_equal(fast, plain)
