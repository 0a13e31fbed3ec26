"""SADM regressors (codec/model/sadm.py) on synthetic mappings with known answers."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codec.errors import SadmError
from codec.model.sadm import (
    CHOICES,
    CV_BLOCKS,
    ENSEMBLE_MEMBERS,
    FITTERS,
    GRIDS,
    POSE_TERMS,
    ArrayMap,
    Sadm,
    contiguous_blocks,
    cv_error,
    fit_krr,
    fit_linear,
    fit_mlp,
    fit_poly2,
    fit_sadm,
    fit_svr,
    poly2_features,
)


def _inputs(rng, n, d=3):
    return rng.uniform(-1.5, 1.5, (n, d))


def _smooth_target(z):
    """A smooth non-linear mapping R^3 -> R^2."""
    return np.stack([np.sin(1.5 * z[:, 0]) + 0.5 * z[:, 1] ** 2, np.cos(z[:, 1] + z[:, 2]) - 0.5 * z[:, 0]], 1)


@pytest.fixture(scope="module")
def nonlinear():
    rng = np.random.default_rng(20)
    z = _inputs(rng, 120)
    zq = _inputs(rng, 100)
    return z, _smooth_target(z), zq, _smooth_target(zq)


def _mse(a, b):
    return float(np.mean((a - b) ** 2))


# ------------------------------------------------------------------------------- regressors


def test_linear_recovers_a_linear_map_exactly():
    rng = np.random.default_rng(21)
    weights = rng.normal(size=(4, 3))
    z = rng.normal(size=(50, 3))
    fitted = fit_linear(z, z @ weights.T)
    assert fitted.kind == "linear"
    np.testing.assert_allclose(fitted.arrays["weights"], weights, atol=1e-10)
    zq = rng.normal(size=(20, 3))
    np.testing.assert_allclose(fitted.predict(zq), zq @ weights.T, atol=1e-10)
    # Agrees with an ordinary least-squares fit without intercept.
    noisy = z @ weights.T + rng.normal(0, 0.1, (50, 4))
    lstsq = np.linalg.lstsq(z, noisy, rcond=None)[0].T
    np.testing.assert_allclose(fit_linear(z, noisy).arrays["weights"], lstsq, atol=1e-9)


def test_poly2_features():
    z = np.array([[2.0, 3.0]])
    np.testing.assert_array_equal(poly2_features(z), [[2.0, 3.0, 4.0, 6.0, 9.0]])


def test_poly2_recovers_a_quadratic_map():
    rng = np.random.default_rng(22)
    z = _inputs(rng, 150)

    def quadratic(x):
        return np.stack([1.0 + x[:, 0] - 2 * x[:, 1] * x[:, 2] + 0.5 * x[:, 2] ** 2,
                         -0.3 + x[:, 0] ** 2 + x[:, 1]], 1)

    fitted = fit_poly2(z, quadratic(z), alpha=1e-8)
    zq = _inputs(rng, 50)
    np.testing.assert_allclose(fitted.predict(zq), quadratic(zq), atol=1e-5)
    # The linear map cannot.
    assert _mse(fit_linear(z, quadratic(z)).predict(zq), quadratic(zq)) > 0.1


@pytest.mark.parametrize("kind", ["mlp", "svr", "krr", "poly2"])
def test_nonlinear_regressors_learn_a_smooth_map(kind, nonlinear):
    z, t, zq, tq = nonlinear
    fitter = {"mlp": fit_mlp, "svr": fit_svr, "krr": fit_krr, "poly2": fit_poly2}[kind]
    params = {"mlp": {"hidden": 8, "alpha": 0.5}, "svr": {"C": 10.0, "gamma": 0.3, "epsilon": 0.01},
              "krr": {"alpha": 0.01, "gamma": 0.3}, "poly2": {"alpha": 0.1}}[kind]
    fitted = fitter(z, t, **params)
    assert fitted.kind == kind
    predicted = fitted.predict(zq)
    assert predicted.shape == tq.shape
    baseline = _mse(np.zeros_like(tq), tq)
    ratio = _mse(predicted, tq) / baseline
    limit = 0.2 if kind == "poly2" else 0.05  # a quadratic only approximates sin/cos
    assert ratio < limit, ratio


def test_nonlinear_beats_linear_on_a_nonlinear_map(nonlinear):
    z, t, zq, tq = nonlinear
    linear = _mse(fit_linear(z, t).predict(zq), tq)
    assert _mse(fit_krr(z, t, alpha=0.01, gamma=0.3).predict(zq), tq) < 0.2 * linear


def test_ensemble_learns_a_smooth_map(nonlinear):
    z, t, zq, tq = nonlinear
    hyper = {"mlp": {"hidden": 8, "alpha": 0.5}, "svr": {"C": 10.0, "gamma": 0.3, "epsilon": 0.01},
             "krr": {"alpha": 0.01, "gamma": 0.3}}
    sadm, report = fit_sadm(z, t, np.ones(3), np.ones(2), "ensemble", hyper=hyper)
    assert report is None
    assert sadm.kind == "ensemble" and [m.kind for m in sadm.members] == list(ENSEMBLE_MEMBERS)
    predicted = sadm.predict(zq)
    members = np.mean([m.predict(zq) for m in sadm.members], axis=0)
    np.testing.assert_allclose(predicted, np.clip(members, -3, 3), atol=1e-12)
    assert _mse(predicted, tq) / _mse(np.zeros_like(tq), tq) < 0.05


# ------------------------------------------------------- arrays-only == scikit-learn's predictions


def test_svr_arrays_match_sklearn(nonlinear):
    from sklearn.svm import SVR

    z, t, zq, _ = nonlinear
    settings_ = {"C": 3.0, "gamma": 0.2, "epsilon": 0.05}
    fitted = fit_svr(z, t, **settings_)
    for j in range(t.shape[1]):
        reference = SVR(kernel="rbf", **settings_).fit(z, t[:, j]).predict(zq)
        np.testing.assert_allclose(fitted.predict(zq)[:, j], reference, atol=1e-8)
    # Only support vectors are stored.
    assert len(fitted.arrays["support"]) < len(z)


def test_krr_arrays_match_sklearn(nonlinear):
    from sklearn.kernel_ridge import KernelRidge

    z, t, zq, _ = nonlinear
    fitted = fit_krr(z, t, alpha=0.05, gamma=0.2)
    reference = KernelRidge(kernel="rbf", alpha=0.05, gamma=0.2).fit(z, t).predict(zq)
    np.testing.assert_allclose(fitted.predict(zq), reference, atol=1e-8)


def test_mlp_arrays_match_sklearn(nonlinear):
    from sklearn.neural_network import MLPRegressor

    z, t, zq, _ = nonlinear
    z, t = z[:60], t[:60]
    fitted = fit_mlp(z, t, hidden=8, alpha=3.0)
    scale = float(np.abs(t).std())
    net = MLPRegressor(hidden_layer_sizes=(8,), activation="tanh", solver="lbfgs", alpha=3.0, max_iter=3000,
                       random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net.fit(z, t / scale)
    np.testing.assert_allclose(fitted.predict(zq), net.predict(zq) * scale, atol=1e-8)


def test_poly2_arrays_match_sklearn_ridge(nonlinear):
    from sklearn.linear_model import Ridge

    z, t, zq, _ = nonlinear
    fitted = fit_poly2(z, t, alpha=3.0)
    reference = Ridge(alpha=3.0).fit(poly2_features(z), t).predict(poly2_features(zq))
    np.testing.assert_allclose(fitted.predict(zq), reference, atol=1e-8)


def test_single_output_targets(nonlinear):
    z, t, zq, _ = nonlinear
    for fitter in (fit_linear, fit_poly2, fit_svr, fit_krr):
        assert fitter(z, t[:, :1]).predict(zq).shape == (len(zq), 1)


def test_unknown_array_map_kind_is_a_sadm_error():
    with pytest.raises(SadmError, match="unknown regressor"):
        ArrayMap("forest", {}).predict(np.zeros((1, 3)))


# ------------------------------------------------------------------------ cross-validation


@settings(max_examples=100, deadline=None)
@given(n=st.integers(1, 500), blocks=st.integers(1, 10))
def test_contiguous_blocks_are_contiguous_and_cover_the_range(n, blocks):
    parts = contiguous_blocks(n, blocks)
    assert len(parts) == min(blocks, n)
    for part in parts:
        assert len(part) > 0
        np.testing.assert_array_equal(part, np.arange(part[0], part[0] + len(part)))
    np.testing.assert_array_equal(np.concatenate(parts), np.arange(n))
    sizes = [len(p) for p in parts]
    assert max(sizes) - min(sizes) <= 1


def test_cv_error_is_contiguous_block_cross_validation():
    """Recompute the linear CV score by hand: fit on three contiguous blocks, score the fourth."""
    rng = np.random.default_rng(23)
    z = rng.normal(size=(40, 3))
    t = z @ rng.normal(size=(2, 3)).T + rng.normal(0, 0.3, (40, 2))
    weights = np.array([2.0, 0.5])
    errors = []
    for k in range(4):
        held = np.arange(10 * k, 10 * k + 10)
        train = np.setdiff1d(np.arange(40), held)
        w = np.linalg.lstsq(z[train], t[train], rcond=None)[0]
        diff = (np.clip(z[held] @ w, -3, 3) - t[held]) * weights
        errors.append((diff**2).sum(1))
    expected = float(np.concatenate(errors).mean())
    assert cv_error(("linear",), {"linear": {}}, z, t, weights) == pytest.approx(expected, rel=1e-9)


def test_cv_error_with_a_shared_cache_gives_the_same_scores_and_reuses_fits(monkeypatch):
    """The selection's cache: an ensemble scored after its members gives the score it gives
    alone, and fits nothing again."""
    rng = np.random.default_rng(31)
    z = rng.normal(size=(30, 2))
    t = np.tanh(z @ rng.normal(size=(2, 2))) + rng.normal(0, 0.1, (30, 2))
    weights = np.ones(2)
    params = {"linear": {}, "poly2": {"alpha": 1.0}}
    alone = cv_error(("linear", "poly2"), params, z, t, weights)
    cache: dict = {}
    for kind in params:
        cv_error((kind,), params, z, t, weights, cache=cache)
    fits = []
    monkeypatch.setitem(FITTERS, "linear", lambda *a, **k: fits.append(1))
    assert cv_error(("linear", "poly2"), params, z, t, weights, cache=cache) == alone
    assert not fits


def test_auto_on_a_linear_map_does_not_choose_worse_than_linear(monkeypatch):
    # The MLP's full grid costs tens of seconds on noisy data; one setting keeps the test quick
    # without changing what is tested (every kind is still scored and the best one chosen).
    monkeypatch.setitem(GRIDS, "mlp", {"hidden": [8], "alpha": [10.0]})
    rng = np.random.default_rng(24)
    n = 48
    z = rng.normal(size=(n, 3))
    weights = rng.normal(size=(3, 3)) * 0.6
    t = z @ weights.T + rng.normal(0, 0.2, (n, 3))
    sigmas_s, sigmas_g = np.array([2.0, 1.0, 0.5]), np.array([3.0, 2.0, 1.0])
    sadm, report = fit_sadm(z * sigmas_s, t * sigmas_g, sigmas_s, sigmas_g, "auto")
    assert report is not None
    assert set(report.scores) == {"linear", "poly2", "mlp", "svr", "krr", "ensemble"}
    assert report.chosen == sadm.kind
    assert report.scores[report.chosen] == min(report.scores.values())
    assert report.scores[report.chosen] <= report.scores["linear"] * (1 + 1e-9)
    # The scores are the weighted CV error of each kind at its chosen hyper-parameters.
    assert report.scores["linear"] == pytest.approx(
        cv_error(("linear",), {"linear": {}}, z, t, sigmas_g), rel=1e-9)
    # On fresh data the chosen model is about as good as linear, and far better than zero.
    zq = rng.normal(size=(200, 3))
    tq = zq @ weights.T
    chosen = _mse(sadm.predict(zq * sigmas_s) / sigmas_g, tq)
    linear = _mse(fit_linear(z, t).predict(zq), tq)
    assert chosen < 1.5 * linear + 0.01
    assert chosen < 0.1 * _mse(np.zeros_like(tq), tq)


def test_too_few_frames_falls_back_to_linear():
    rng = np.random.default_rng(25)
    z = rng.normal(size=(2 * CV_BLOCKS - 1, 2))
    sadm, report = fit_sadm(z, z @ np.eye(2), np.ones(2), np.ones(2), "auto")
    assert sadm.kind == "linear" and report is None


@pytest.mark.parametrize("kind", ["forest", "", "Linear", "auto "])
def test_bad_regressor_name_is_a_sadm_error(kind):
    z = np.random.default_rng(0).normal(size=(20, 2))
    with pytest.raises(SadmError, match="regressor") as info:
        fit_sadm(z, z, np.ones(2), np.ones(2), kind)
    assert all(choice in str(info.value) for choice in CHOICES)


# -------------------------------------------------------------------------------- Sadm object


def test_sadm_scales_inputs_and_outputs():
    rng = np.random.default_rng(26)
    w = rng.normal(size=(2, 3)) * 0.3
    shape_sigmas, texture_sigmas = np.array([2.0, 4.0, 0.5]), np.array([10.0, 3.0])
    sadm = Sadm(shape_sigmas=shape_sigmas, texture_sigmas=texture_sigmas, members=[ArrayMap("linear", {"weights": w})])
    b_s = rng.normal(size=(5, 3)) * shape_sigmas * 0.5
    np.testing.assert_allclose(sadm.predict(b_s), (b_s / shape_sigmas) @ w.T * texture_sigmas, atol=1e-12)
    single = sadm.predict(b_s[0])
    assert single.shape == (2,)
    np.testing.assert_allclose(single, sadm.predict(b_s)[0])


def test_sadm_clamps_outputs_to_three_sigma():
    texture_sigmas = np.array([10.0, 3.0, 0.5])
    weights = np.array([[100.0, 0.0], [-100.0, 0.0], [0.0, 1.0]])
    sadm = Sadm(shape_sigmas=np.ones(2), texture_sigmas=texture_sigmas,
                members=[ArrayMap("linear", {"weights": weights})])
    out = sadm.predict(np.array([[1.0, 0.5], [-1.0, -9.0]]))
    np.testing.assert_allclose(out[0], [30.0, -9.0, 0.25])
    np.testing.assert_allclose(out[1], [-30.0, 9.0, -1.5])
    assert np.all(np.abs(out) <= 3 * texture_sigmas)


def test_sadm_with_pose_needs_the_pose():
    sadm, _ = fit_sadm(np.random.default_rng(0).normal(size=(6, 2)), np.random.default_rng(1).normal(size=(6, 2)),
                       np.ones(2), np.ones(2), "linear", poses=np.random.default_rng(2).normal(size=(6, 4)))
    assert sadm.uses_pose
    with pytest.raises(ValueError):
        sadm.predict(np.zeros(2))
    assert sadm.predict(np.zeros(2), np.zeros(4)).shape == (2,)


def test_sadm_takes_scale_and_position_but_not_roll_and_clamps_its_inputs():
    """The pose enters as (log scale, x, y), each clamped like b_s to +-3 training spreads: a pose
    far outside the training range predicts what the edge of the range predicts, and the roll
    (sampled out of the texture) changes nothing."""
    rng = np.random.default_rng(5)
    shape_params, poses = rng.normal(size=(40, 2)), rng.normal(size=(40, 4))
    targets = np.stack([shape_params[:, 0] + poses[:, 2], poses[:, 0] - poses[:, 3]], axis=1)
    sadm, _ = fit_sadm(shape_params, targets, np.ones(2), np.full(2, 10.0), "linear", poses=poses)
    assert sadm.pose_terms == POSE_TERMS == (0, 2, 3)
    np.testing.assert_allclose(sadm.pose_mean, poses[:, [0, 2, 3]].mean(axis=0))
    query = np.array([0.2, 0.1, -0.3, 0.4])
    rolled = query.copy()
    rolled[1] = 25.0
    np.testing.assert_array_equal(sadm.predict(np.zeros(2), rolled), sadm.predict(np.zeros(2), query))
    moved = query + [0.0, 0.0, 0.5, 0.0]  # x is an input: the map learnt d b_g / d x = (1, 0)
    np.testing.assert_allclose(sadm.predict(np.zeros(2), moved) - sadm.predict(np.zeros(2), query), [0.5, 0.0],
                               atol=0.05)
    edge, beyond = query.copy(), query.copy()
    edge[2] = sadm.pose_mean[1] + 3.0 * sadm.pose_scale[1]
    beyond[2] = sadm.pose_mean[1] + 40.0 * sadm.pose_scale[1]
    np.testing.assert_array_equal(sadm.predict(np.zeros(2), beyond), sadm.predict(np.zeros(2), edge))
    assert sadm.predict(np.zeros(2), beyond)[0] > sadm.predict(np.zeros(2), query)[0] + 1.0


@pytest.mark.parametrize("kind", ["linear", "poly2", "mlp", "svr", "krr", "ensemble"])
@pytest.mark.parametrize("with_pose", [False, True])
def test_sadm_npz_round_trip_gives_identical_predictions(kind, with_pose, tmp_path, nonlinear):
    z, t, zq, _ = nonlinear
    rng = np.random.default_rng(27)
    shape_sigmas, texture_sigmas = np.array([1.0, 2.0, 0.5]), np.array([0.8, 1.5])
    poses = rng.normal(size=(len(z), 4)) if with_pose else None
    hyper = {"linear": {}, "poly2": {"alpha": 1.0}, "mlp": {"hidden": 4, "alpha": 10.0},
             "svr": {"C": 1.0, "gamma": 0.2, "epsilon": 0.1}, "krr": {"alpha": 0.3, "gamma": 0.2}}
    sadm, _ = fit_sadm(z * shape_sigmas, t * texture_sigmas, shape_sigmas, texture_sigmas, kind, poses=poses,
                       hyper=hyper)
    assert sadm.kind == kind and sadm.uses_pose == with_pose
    path = tmp_path / "sadm.npz"
    np.savez(path, **sadm.to_npz())
    with np.load(path, allow_pickle=False) as data:
        loaded = Sadm.from_npz({k: data[k] for k in data.files}, shape_sigmas, texture_sigmas)
    assert loaded.kind == kind and loaded.uses_pose == with_pose
    query_poses = rng.normal(size=(len(zq), 4)) if with_pose else None
    np.testing.assert_array_equal(loaded.predict(zq * shape_sigmas, query_poses),
                                  sadm.predict(zq * shape_sigmas, query_poses))
