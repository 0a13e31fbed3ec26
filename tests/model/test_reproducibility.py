"""The same results on every machine (issue 13): bit-exact resampling and motion estimation
(codec/model/exact_image.py), a tracker whose landmarks do not depend on the CPU's arithmetic, training
whose choices do not hang on the last bits, and PCA on the smaller side."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from codec.model.exact_image import hann_window, phase_shift, warp_affine_u8
from codec.model.pca import fit_pca
from codec.model.sadm import SELECTION_TOLERANCE, first_within_tolerance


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


def _plain_warp(image: np.ndarray, matrix: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The bilinear warp `warp_affine_u8` computes, written the plain way (whole image padded, four
    gathers): what its reading of only the pixels reached and its packed gather must equal."""
    h, w = image.shape
    m = np.asarray(matrix, np.float64)
    a, b, tx, c, d, ty = m.ravel()
    det = a * d - b * c
    ia, ib, ic, id_ = d / det, -b / det, -c / det, a / det
    ox, oy = -(ia * tx + ib * ty), -(ic * tx + id_ * ty)
    xs, ys = np.arange(size[0], dtype=np.float64), np.arange(size[1], dtype=np.float64)
    fixed_x = np.clip(np.rint(((ia * xs)[None, :] + ((ib * ys) + ox)[:, None]) * 32), -32, w * 32 - 1).astype(int)
    fixed_y = np.clip(np.rint(((ic * xs)[None, :] + ((id_ * ys) + oy)[:, None]) * 32), -32, h * 32 - 1).astype(int)
    fx, fy = fixed_x & 31, fixed_y & 31
    padded = np.pad(image, 1, mode="edge").astype(np.int64)
    r, q = (fixed_y >> 5) + 1, (fixed_x >> 5) + 1
    top = padded[r, q] * (32 - fx) + padded[r, q + 1] * fx
    bottom = padded[r + 1, q] * (32 - fx) + padded[r + 1, q + 1] * fx
    return ((top * (32 - fy) + bottom * fy + 512) >> 10).astype(np.uint8)


def test_the_warp_reads_only_what_it_needs_and_equals_the_plain_formula_exactly():
    rng = np.random.default_rng(5)
    for _ in range(60):
        h, w = (int(v) for v in rng.integers(16, 300, 2))
        image = rng.integers(0, 256, (h, w), dtype=np.uint8)
        angle, scale = rng.uniform(-0.6, 0.6), rng.uniform(0.2, 3.0)
        matrix = np.array([[scale * np.cos(angle), -scale * np.sin(angle), rng.uniform(-250, 250)],
                           [scale * np.sin(angle), scale * np.cos(angle), rng.uniform(-250, 250)]])
        size = (int(rng.integers(1, 260)), int(rng.integers(1, 260)))  # inside, across the edge, outside
        np.testing.assert_array_equal(warp_affine_u8(image, matrix, size), _plain_warp(image, matrix, size))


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


def test_near_ties_go_to_the_first_candidate_listed():
    assert first_within_tolerance([1.0, 0.5, 0.7]) == 1
    assert first_within_tolerance([1.0, 1.0 - 0.5 * SELECTION_TOLERANCE]) == 0  # within the margin
    assert first_within_tolerance([1.0, 1.0 - 2.0 * SELECTION_TOLERANCE]) == 1  # clearly better
    assert first_within_tolerance([3.0, 2.0, 2.0]) == 1


@pytest.mark.parametrize("shape", [(30, 500), (200, 12)])  # fewer samples than dimensions, and more
def test_pca_through_the_gram_matrix_matches_the_svd(shape):
    rng = np.random.default_rng(7)
    data = rng.normal(size=shape) * np.linspace(4.0, 0.2, shape[1])
    pca = fit_pca(data, components=8)
    centred = data - data.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    np.testing.assert_allclose(pca.eigenvalues, singular[:8] ** 2 / (shape[0] - 1), rtol=1e-9)
    np.testing.assert_allclose(np.abs(pca.basis.T @ vt[:8].T), np.eye(8), atol=1e-8)
    np.testing.assert_allclose(pca.basis.T @ pca.basis, np.eye(8), atol=1e-10)
    assert pca.total_variance == pytest.approx((centred**2).sum() / (shape[0] - 1), rel=1e-12)


def test_pca_refuses_more_components_than_the_data_vary_in():
    from codec.errors import SadmError

    data = np.repeat(np.arange(10.0)[:, None], 6, axis=1)  # ten samples along one direction
    with pytest.raises(SadmError, match="independent directions"):
        fit_pca(data, components=3)


@pytest.mark.e2e
def test_training_makes_the_same_choices_without_opencv_simd():
    """Training's texture sampling goes through OpenCV, whose SIMD paths round differently; the
    choices it makes (components, hyper-parameters) must not depend on that, and the model only
    within a small fraction of a grey level."""
    from codec.model.face_model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video

    clip = read_video(carphone_path(), "0:40")
    landmarks = track_clip(clip.frames, float(clip.fps)).landmarks
    optimised = cv2.useOptimized()
    try:
        cv2.setUseOptimized(True)
        fast, fast_report, _ = train(clip.frames, landmarks, clip.fps, TrainConfig())
        cv2.setUseOptimized(False)
        plain, plain_report, _ = train(clip.frames, landmarks, clip.fps, TrainConfig())
    finally:
        cv2.setUseOptimized(optimised)
    assert fast_report.selection.params == plain_report.selection.params
    assert fast.texture.n_components == plain.texture.n_components
    np.testing.assert_allclose(fast.texture.pca.mean, plain.texture.pca.mean, atol=0.05)  # grey levels
    frame = fast.render(np.zeros(4) + fast.neutral_pose, np.zeros(fast.shape.n_components))
    again = plain.render(np.zeros(4) + plain.neutral_pose, np.zeros(plain.shape.n_components))
    assert np.abs(frame.astype(int) - again).max() <= 1
