"""PCA (codec/model/pca.py) and the shape model (codec/model/shape.py) on synthetic data with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codec.errors import SadmError
from codec.model.pca import CLAMP_SIGMAS, fit_pca
from codec.model.shape import (
    apply_pose,
    compose_pose,
    fit_shape_model,
    generalized_procrustes,
    invert_pose,
    similarity_fit,
)


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _random_pose(rng) -> np.ndarray:
    return np.array([rng.uniform(-0.7, 0.7), rng.uniform(-3.0, 3.0), rng.uniform(-200, 200), rng.uniform(-200, 200)])


def _low_rank_data(rng, m=40, d=30, rank=4):
    """Data of exact rank ``rank`` about a non-zero mean, with well-separated variances."""
    directions, _ = np.linalg.qr(rng.normal(size=(d, rank)))
    coefficients = rng.normal(size=(m, rank)) * np.array([10.0, 5.0, 2.0, 1.0][:rank])
    coefficients -= coefficients.mean(axis=0)
    return 7.0 + rng.normal(size=d) + coefficients @ directions.T


# ----------------------------------------------------------------------------------------- PCA


def test_pca_reconstructs_low_rank_data_exactly():
    rng = np.random.default_rng(0)
    data = _low_rank_data(rng)
    pca = fit_pca(data, components=4)
    assert pca.n_components == 4
    np.testing.assert_allclose(pca.basis.T @ pca.basis, np.eye(4), atol=1e-12)
    params = pca.project(data, clamp=False)
    np.testing.assert_allclose(pca.reconstruct(params, clamp=False), data, atol=1e-9)
    assert pca.variance_kept == pytest.approx(1.0, abs=1e-12)
    # Eigenvalues are the variances of the parameters (sample variance, M - 1).
    np.testing.assert_allclose(pca.eigenvalues, params.var(axis=0, ddof=1), rtol=1e-9)
    # Too few components cannot reconstruct it.
    short = fit_pca(data, components=3)
    assert np.abs(short.reconstruct(short.project(data, clamp=False), clamp=False) - data).max() > 0.1


def test_pca_variance_fraction_picks_the_fewest_components():
    rng = np.random.default_rng(1)
    m, d = 200, 6
    directions, _ = np.linalg.qr(rng.normal(size=(d, d)))
    # Orthogonal, exactly decorrelated coefficients with variances 100, 10, 1, 0.1, 0.01, 0.001.
    white, _ = np.linalg.qr(rng.normal(size=(m, d)))
    white -= white.mean(axis=0)
    white, _ = np.linalg.qr(white)
    variances = np.array([100.0, 10.0, 1.0, 0.1, 0.01, 0.001])
    data = (white * np.sqrt(variances * (m - 1))) @ directions.T
    total = variances.sum()
    fractions = np.cumsum(variances) / total  # 0.9000810, 0.99008, 0.99909, ...
    for fraction, expected in [(0.5, 1), (0.95, 2), (0.995, 3), (0.9995, 4)]:
        pca = fit_pca(data, variance=fraction)
        assert pca.n_components == expected, fraction
        assert pca.variance_kept >= fraction
        if expected > 1:  # and one component fewer would not do
            assert fractions[expected - 2] < fraction
        np.testing.assert_allclose(pca.eigenvalues, variances[:expected], rtol=1e-9)
        assert pca.total_variance == pytest.approx(total, rel=1e-9)


def test_pca_default_keeps_98_percent():
    rng = np.random.default_rng(2)
    data = _low_rank_data(rng) + rng.normal(0, 0.01, (40, 30))
    pca = fit_pca(data)
    assert pca.variance_kept >= 0.98
    assert fit_pca(data, components=pca.n_components - 1).variance_kept < 0.98


@pytest.mark.parametrize("components", [10, 11, 50, 0, -1])
def test_pca_too_many_components_names_the_limit(components):
    data = np.random.default_rng(3).normal(size=(10, 50))  # 10 frames: at most 9 components
    with pytest.raises(SadmError) as info:
        fit_pca(data, components=components, what="texture")
    message = str(info.value)
    assert "texture" in message
    assert "9" in message and "10" in message
    assert "\n" not in message


def test_pca_limit_is_allowed():
    data = np.random.default_rng(3).normal(size=(10, 50))
    assert fit_pca(data, components=9).n_components == 9


def test_pca_component_count_and_fraction_together_is_an_error():
    with pytest.raises(SadmError):
        fit_pca(np.random.default_rng(0).normal(size=(10, 5)), components=2, variance=0.9)


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5])
def test_pca_bad_variance_fraction(fraction):
    with pytest.raises(SadmError):
        fit_pca(np.random.default_rng(0).normal(size=(10, 5)), variance=fraction)


def test_pca_clamps_to_three_sigma():
    rng = np.random.default_rng(4)
    pca = fit_pca(_low_rank_data(rng), components=4)
    limit = CLAMP_SIGMAS * np.sqrt(pca.eigenvalues)
    assert CLAMP_SIGMAS == 3.0
    inside = 0.5 * limit * np.array([1, -1, 0.3, -0.9])
    np.testing.assert_array_equal(pca.clamp(inside), inside)
    outside = limit * np.array([[5.0, -5.0, 3.5, -100.0], [0.2, -1.01, 0.0, 0.99]])
    clamped = pca.clamp(outside)
    np.testing.assert_allclose(clamped[0], limit * np.array([1, -1, 1, -1]))
    np.testing.assert_allclose(clamped[1], limit * np.array([0.2, -1.0, 0.0, 0.99]))
    # reconstruct and project clamp by default, not when asked not to.
    far = pca.mean + pca.basis @ (10 * limit)
    np.testing.assert_allclose(pca.project(far), 3 * np.sqrt(pca.eigenvalues), rtol=1e-9)
    np.testing.assert_allclose(pca.project(far, clamp=False), 10 * limit, rtol=1e-9)
    np.testing.assert_allclose(pca.reconstruct(10 * limit), pca.mean + pca.basis @ limit, atol=1e-9)


def test_pca_is_deterministic_up_to_sign_convention():
    rng = np.random.default_rng(5)
    data = _low_rank_data(rng)
    a = fit_pca(data, components=3)
    b = fit_pca(data[::-1].copy(), components=3)  # same data, other order: same model
    np.testing.assert_allclose(a.basis, b.basis, atol=1e-9)


# ------------------------------------------------------------------------------------ poses


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_similarity_fit_recovers_a_known_similarity(seed):
    rng = np.random.default_rng(seed)
    source = rng.normal(0, 30, (68, 2)) + rng.uniform(-100, 100, 2)
    pose = _random_pose(rng)
    fitted = similarity_fit(source, apply_pose(source, pose))
    assert abs(fitted[0] - pose[0]) < 1e-9
    assert abs(_wrap(fitted[1] - pose[1])) < 1e-9
    np.testing.assert_allclose(fitted[2:], pose[2:], atol=1e-9)


def test_similarity_fit_is_least_squares_with_noise():
    rng = np.random.default_rng(6)
    source = rng.normal(0, 30, (68, 2))
    target = apply_pose(source, np.array([0.2, 0.4, 10.0, -5.0])) + rng.normal(0, 1.0, (68, 2))
    best = similarity_fit(source, target)
    cost = ((apply_pose(source, best) - target) ** 2).sum()
    for _ in range(50):  # no nearby pose does better
        other = best + rng.normal(0, [1e-3, 1e-3, 1e-2, 1e-2])
        assert ((apply_pose(source, other) - target) ** 2).sum() >= cost - 1e-9


def test_similarity_fit_degenerate_source_raises():
    with pytest.raises(ValueError):
        similarity_fit(np.ones((5, 2)), np.random.default_rng(0).normal(size=(5, 2)))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_apply_and_invert_pose_round_trip(seed):
    rng = np.random.default_rng(seed)
    points = rng.normal(0, 50, (68, 2))
    pose = _random_pose(rng)
    moved = apply_pose(points, pose)
    np.testing.assert_allclose(invert_pose(moved, pose), points, atol=1e-9)
    np.testing.assert_allclose(apply_pose(invert_pose(points, pose), pose), points, atol=1e-9)
    # The pose is what the docstring says: exp(s) R(theta) p + t.
    c, s = np.cos(pose[1]), np.sin(pose[1])
    expected = np.exp(pose[0]) * points @ np.array([[c, -s], [s, c]]).T + pose[2:]
    np.testing.assert_allclose(moved, expected, atol=1e-9)


def test_compose_pose_matches_applying_twice():
    rng = np.random.default_rng(7)
    points = rng.normal(0, 20, (10, 2))
    outer, inner = _random_pose(rng), _random_pose(rng)
    np.testing.assert_allclose(apply_pose(points, compose_pose(outer, inner)),
                               apply_pose(apply_pose(points, inner), outer), atol=1e-8)


# -------------------------------------------------------------------------------- Procrustes


def _rms_size(shape):
    centred = shape - shape.mean(axis=0)
    return np.sqrt((centred**2).sum() / len(shape))


def test_generalized_procrustes_recovers_the_base_shape(face68):
    rng = np.random.default_rng(8)
    poses = np.stack([_random_pose(rng) for _ in range(12)])
    shapes = np.stack([apply_pose(face68, p) for p in poses])
    mean = generalized_procrustes(shapes)
    assert mean.shape == (68, 2)
    np.testing.assert_allclose(mean.mean(axis=0), 0.0, atol=1e-9)
    # Zero residual: the mean is the base shape up to a similarity ...
    fit = similarity_fit(face68, mean)
    np.testing.assert_allclose(apply_pose(face68, fit), mean, atol=1e-8)
    # ... scaled to the mean size of the inputs, and rotated like the first input.
    assert _rms_size(mean) == pytest.approx(np.mean([_rms_size(s) for s in shapes]), rel=1e-9)
    assert abs(_wrap(similarity_fit(shapes[0], mean)[1])) < 1e-8
    # Every input aligns onto it exactly.
    for shape in shapes:
        np.testing.assert_allclose(apply_pose(shape, similarity_fit(shape, mean)), mean, atol=1e-8)


def test_fit_shape_model_needs_two_frames(face68):
    with pytest.raises(SadmError):
        fit_shape_model(face68[None])
    with pytest.raises(SadmError):
        fit_shape_model(face68)


def _deformation_modes(base, rng, count=2):
    """Orthonormal deformation modes (136, count) orthogonal to the similarity motions of ``base``."""
    b = base - base.mean(axis=0)
    motions = np.stack([b.ravel(), np.stack([-b[:, 1], b[:, 0]], 1).ravel(),
                        np.tile([1.0, 0.0], len(base)), np.tile([0.0, 1.0], len(base))], axis=1)
    q, _ = np.linalg.qr(motions)
    modes = rng.normal(size=(2 * len(base), count))
    modes -= q @ (q.T @ modes)
    return np.linalg.qr(modes)[0]


def test_fit_shape_model_recovers_poses_and_modes(face68):
    rng = np.random.default_rng(9)
    m = 60
    modes = _deformation_modes(face68, rng)
    amplitudes = rng.normal(size=(m, 2)) * [6.0, 3.0]
    poses = np.stack([rng.uniform(-0.3, 0.3, m), rng.uniform(-0.5, 0.5, m),
                      rng.uniform(50, 150, m), rng.uniform(50, 150, m)], axis=1)
    shapes = np.stack([apply_pose(face68 + (modes @ a).reshape(68, 2), p)
                       for a, p in zip(amplitudes, poses, strict=True)])
    model, fitted_poses, params = fit_shape_model(shapes, components=2)
    assert model.n_components == 2 and params.shape == (m, 2) and fitted_poses.shape == (m, 4)
    assert model.pca.variance_kept > 0.999999

    # The model's reference frame is the base shape moved by one similarity Q; undo it.
    q = similarity_fit(face68, model.mean)
    recovered = np.stack([compose_pose(p, q) for p in fitted_poses])
    assert np.abs(recovered[:, 0] - poses[:, 0]).max() < 1e-3
    assert np.abs(_wrap(recovered[:, 1] - poses[:, 1])).max() < 1e-4
    assert np.abs(recovered[:, 2:] - poses[:, 2:]).max() < 2e-2

    # b_s is (an affine function of) the true mode amplitudes.
    design = np.hstack([params, np.ones((m, 1))])
    coef, *_ = np.linalg.lstsq(design, amplitudes, rcond=None)
    residual = amplitudes - design @ coef
    assert np.abs(residual).max() < 1e-2 * np.abs(amplitudes).max()

    # Pose + b_s rebuild each frame's landmarks.
    rebuilt = np.stack([model.to_image(p, s) for p, s in zip(fitted_poses, params, strict=True)])
    assert np.abs(rebuilt - shapes).max() < 1e-3

    # pose_and_params on a new frame of the same family.
    new_pose = np.array([0.1, -0.2, 90.0, 110.0])
    new = apply_pose(face68 + (modes @ np.array([2.0, -1.0])).reshape(68, 2), new_pose)
    pose, shape_params = model.pose_and_params(new)
    got = compose_pose(pose, q)
    assert abs(got[0] - new_pose[0]) < 1e-3 and abs(_wrap(got[1] - new_pose[1])) < 1e-4
    np.testing.assert_allclose(got[2:], new_pose[2:], atol=2e-2)
    assert np.abs(model.to_image(pose, shape_params) - new).max() < 1e-3


def test_pose_and_params_clamps_extreme_shapes(face68):
    rng = np.random.default_rng(10)
    modes = _deformation_modes(face68, rng)
    amplitudes = rng.normal(size=(30, 2)) * [4.0, 2.0]
    shapes = np.stack([face68 + (modes @ a).reshape(68, 2) for a in amplitudes])
    model, _, _ = fit_shape_model(shapes, components=2)
    extreme = face68 + (modes @ np.array([400.0, 0.0])).reshape(68, 2)
    _, params = model.pose_and_params(extreme)
    assert np.all(np.abs(params) <= 3.0 * model.pca.sigmas * (1 + 1e-12))
    assert np.isclose(np.abs(params[0]), 3.0 * model.pca.sigmas[0])
