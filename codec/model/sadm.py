"""SADM: the shape-appearance dependence mapping ``b_g = f(b_s)`` (paper Section 4).

Five regressors behind one interface — the paper's linear map (the pseudo-inverse of Eq. 5), a
2nd-order polynomial, a small neural network, SVR, plus kernel ridge — and ``auto``, which picks one
by cross-validation on CONTIGUOUS blocks of training frames. (Interleaved folds leave each held-out
frame's neighbours, nearly identical, in the training folds, and so pick whichever model memorises
best.) Hyper-parameters are chosen on the same blocks.

scikit-learn only fits. Every fitted regressor is turned into plain arrays (`ArrayMap`), which is
what the model file stores and what the decoder evaluates with numpy: decoding needs no pickle and
no scikit-learn object.

Units: inputs are b_s divided by sqrt(lambda_s) (z-scores); the fitted maps predict b_g divided by
sqrt(lambda_g); `Sadm.predict` undoes both and clamps to +-3 sqrt(lambda_g) (Eq. 6). Optionally
the pose's scale and position (normalised by their training mean and spread) are appended to the
inputs (`POSE_TERMS`). Every input is clamped to +-3 training standard deviations before use, as
the parameters are (Eq. 6): kernel and tanh members fall back towards the mean far from their
training inputs, and linear ones extrapolate without bound.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import product

import numpy as np

from codec.errors import SadmError

REGRESSORS = ("linear", "poly2", "mlp", "svr", "krr")
#: The ensemble averages the three non-linear regressors, each at its own best hyper-parameters.
ENSEMBLE_MEMBERS = ("mlp", "svr", "krr")
CHOICES = (*REGRESSORS, "ensemble", "auto")
#: What `sadm train` fits unless told otherwise. Not ``auto``: with one clip's few dozen training
#: frames the cross-validation is too noisy to choose by. On carphone (`python3 -m tools.sadm_gain`)
#: it picked the ensemble for train 0:72 / test 72:120 but the linear map for train 48:120 / test
#: 0:48, which lost 0.68 dB to the mean texture where the ensemble gained 1.31 dB. The ensemble
#: also beat each of its members on the first split (+0.59 dB against +0.16..+0.19 and -0.29).
DEFAULT_REGRESSOR = "ensemble"
#: Number of contiguous blocks for cross-validation.
CV_BLOCKS = 4
#: Entries of the pose (log scale, roll rad, x px, y px) fed to SADM: scale and position, which on
#: a clip lit from one side move the head through the light. Not the roll: the texture is sampled
#: roll-free, and a training clip's roll spread is tiny (carphone 0:72: 0.03 rad), so a new roll
#: lies many spreads away (frames 72:120: -10.7 to -1.2) and the kernel members, seeing a far-off
#: input, fall back to the mean texture. `python3 -m tools.sadm_gain` on carphone: the ensemble
#: gains +0.59 dB over the mean texture without the roll and +0.46 with it on train 0:72 / test
#: 72:120, +1.31 and +1.39 on train 48:120 / test 0:48 (whose test roll lies inside the training
#: range); with no pose at all -0.50 and +0.93.
POSE_TERMS = (0, 2, 3)
#: Regressor inputs are clamped to this many training standard deviations.
INPUT_CLAMP = 3.0
#: Relative cross-validation error within which two candidates count as tied. Machines differ in
#: their arithmetic (OpenCV's SIMD paths, BLAS kernels, thread counts), which moves the training
#: textures by a fraction of a grey level and each candidate's CV error by up to about 0.1 %; an
#: exact argmin then picks other hyper-parameters on another CPU (issue 13). Among candidates
#: within this margin of the best, the first in the listed order wins: the grids list each
#: hyper-parameter from the most to the least regularised, and `auto` lists the simpler regressors first.
SELECTION_TOLERANCE = 0.01


def first_within_tolerance(errors: list[float] | np.ndarray, tolerance: float = SELECTION_TOLERANCE) -> int:
    """Index of the first error within ``tolerance`` (relative) of the smallest: the tie rule of
    every choice training makes by cross-validation, so the choice does not hang on the last bits."""
    errors = np.asarray(errors, np.float64)
    return int(np.flatnonzero(errors <= errors.min() * (1.0 + tolerance))[0])


def valid_pose_terms(terms: tuple[int, ...] | list[int]) -> bool:
    """True when ``terms`` names pose entries (0..3: log scale, roll, x, y), each at most once."""
    return len(set(terms)) == len(terms) and set(terms) <= {0, 1, 2, 3}


# ----------------------------------------------------------------------------------------------
# Arrays-only evaluators


@dataclass
class ArrayMap:
    """A fitted regressor as named arrays: ``kind`` says how to evaluate them."""

    kind: str
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def predict(self, z: np.ndarray) -> np.ndarray:
        """Predict normalised b_g (N, n_g) from normalised b_s (N, n_s)."""
        z = np.atleast_2d(np.asarray(z, np.float64))
        a = self.arrays
        if self.kind == "linear":
            return z @ a["weights"].T
        if self.kind == "poly2":
            return poly2_features(z) @ a["weights"].T + a["bias"]
        if self.kind == "mlp":
            h = z
            layers = int(a["layers"][0])
            for i in range(layers):
                h = h @ a[f"w{i}"] + a[f"b{i}"]
                if i < layers - 1:
                    h = np.tanh(h)
            return h
        if self.kind in ("svr", "krr"):
            support = a["support"]
            d2 = (z * z).sum(1)[:, None] + (support * support).sum(1)[None, :] - 2.0 * z @ support.T
            kernel = np.exp(-float(a["gamma"]) * np.maximum(d2, 0.0))
            return kernel @ a["dual"] + a["bias"]
        raise SadmError(f"unknown regressor kind {self.kind!r} in model file")

    def to_npz(self, prefix: str) -> dict[str, np.ndarray]:
        out = {f"{prefix}kind": np.array(self.kind)}
        out.update({f"{prefix}{k}": v for k, v in self.arrays.items()})
        return out

    @classmethod
    def from_npz(cls, data: dict[str, np.ndarray], prefix: str) -> ArrayMap:
        kind = str(data[f"{prefix}kind"])
        arrays = {k[len(prefix):]: np.asarray(v) for k, v in data.items()
                  if k.startswith(prefix) and k != f"{prefix}kind"}
        return cls(kind=kind, arrays=arrays)


def poly2_features(z: np.ndarray) -> np.ndarray:
    """[z_i, z_i z_j for i <= j]: the 2nd-order polynomial terms (the bias is separate)."""
    i, j = np.triu_indices(z.shape[1])
    return np.concatenate([z, z[:, i] * z[:, j]], axis=1)


# ----------------------------------------------------------------------------------------------
# Fitting (scikit-learn), each returning an ArrayMap


def fit_linear(z: np.ndarray, t: np.ndarray) -> ArrayMap:
    """Paper Eq. 5: ``A = G S^T (S S^T)^-1`` (columns are frames; b_s and b_g have zero mean)."""
    S, G = z.T, t.T
    A = G @ S.T @ np.linalg.pinv(S @ S.T)
    return ArrayMap("linear", {"weights": A})


def fit_poly2(z: np.ndarray, t: np.ndarray, alpha: float = 1.0) -> ArrayMap:
    from sklearn.linear_model import Ridge

    ridge = Ridge(alpha=alpha).fit(poly2_features(z), t)
    return ArrayMap("poly2", {"weights": np.atleast_2d(ridge.coef_), "bias": np.atleast_1d(ridge.intercept_)})


def fit_mlp(z: np.ndarray, t: np.ndarray, hidden: int = 32, alpha: float = 0.1) -> ArrayMap:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor

    # One scale for all outputs keeps the loss proportional to texture-space (pixel) error.
    scale = float(np.abs(t).std()) or 1.0
    net = MLPRegressor(hidden_layer_sizes=(hidden,), activation="tanh", solver="lbfgs", alpha=alpha,
                       max_iter=3000, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        net.fit(z, t / scale)
    arrays = {"layers": np.array([len(net.coefs_)])}
    for i, (w, b) in enumerate(zip(net.coefs_, net.intercepts_, strict=True)):
        last = i == len(net.coefs_) - 1
        arrays[f"w{i}"] = w * scale if last else w
        arrays[f"b{i}"] = b * scale if last else b
    return ArrayMap("mlp", arrays)


def fit_svr(z: np.ndarray, t: np.ndarray, C: float = 10.0, gamma: float = 0.1, epsilon: float = 0.1) -> ArrayMap:
    """One RBF SVR per output; stored as one kernel expansion over the union of support vectors."""
    from sklearn.svm import SVR

    dual = np.zeros((len(z), t.shape[1]))
    bias = np.zeros(t.shape[1])
    for j in range(t.shape[1]):
        model = SVR(kernel="rbf", C=C, gamma=gamma, epsilon=epsilon).fit(z, t[:, j])
        dual[model.support_, j] = model.dual_coef_[0]
        bias[j] = model.intercept_[0]
    used = np.abs(dual).sum(1) > 0
    return ArrayMap("svr", {"support": z[used], "dual": dual[used], "bias": bias, "gamma": np.array(gamma)})


def fit_krr(z: np.ndarray, t: np.ndarray, alpha: float = 0.1, gamma: float = 0.1) -> ArrayMap:
    from sklearn.kernel_ridge import KernelRidge

    model = KernelRidge(kernel="rbf", alpha=alpha, gamma=gamma).fit(z, t)
    dual = np.asarray(model.dual_coef_).reshape(len(z), -1)
    return ArrayMap("krr", {"support": z.copy(), "dual": dual, "bias": np.zeros(dual.shape[1]),
                            "gamma": np.array(gamma)})


FITTERS: dict[str, Callable[..., ArrayMap]] = {
    "linear": fit_linear, "poly2": fit_poly2, "mlp": fit_mlp, "svr": fit_svr, "krr": fit_krr,
}

#: Hyper-parameter grids searched by contiguous-block cross-validation, each value list from the
#: most to the least regularised (larger ridge penalty, smaller C, smoother kernel first), so that
#: the tie rule (`first_within_tolerance`) prefers the smoother map when the CV cannot tell them apart.
GRIDS: dict[str, dict[str, list]] = {
    "linear": {},
    "poly2": {"alpha": [100.0, 10.0, 1.0, 0.1]},
    "mlp": {"hidden": [16, 32], "alpha": [10.0, 1.0, 0.1]},
    "svr": {"C": [1.0, 10.0], "gamma": [0.02, 0.05, 0.2], "epsilon": [0.1]},
    "krr": {"alpha": [3.0, 0.3, 0.03], "gamma": [0.02, 0.05, 0.2]},
}


def contiguous_blocks(n: int, blocks: int = CV_BLOCKS) -> list[np.ndarray]:
    """Indices of ``blocks`` contiguous, nearly equal runs of range(n)."""
    return [np.asarray(b) for b in np.array_split(np.arange(n), min(blocks, n))]


def fit_members(kinds: tuple[str, ...], params: dict[str, dict], z: np.ndarray, t: np.ndarray) -> list[ArrayMap]:
    return [FITTERS[kind](z, t, **params[kind]) for kind in kinds]


def predict_members(members: list[ArrayMap], z: np.ndarray) -> np.ndarray:
    """Average prediction of one or more fitted maps."""
    return np.mean([m.predict(z) for m in members], axis=0)


def cv_error(kinds: tuple[str, ...], params: dict[str, dict], z: np.ndarray, t: np.ndarray,
             weights: np.ndarray, blocks: int = CV_BLOCKS, cache: dict | None = None) -> float:
    """Mean squared texture error per frame (sum over b_g of weighted squared error) on held-out
    contiguous blocks, for one regressor or the average of several.

    ``cache`` (kept by the caller across calls on the same ``z``, ``t``) holds each regressor's
    held-out predictions by kind and parameters: the ensemble's score then reuses its members'
    fits from the grid search instead of fitting them again (the same numbers: every fit is
    deterministic; on 300 frames of 640x360 about a seventh of the search's time)."""
    cache = {} if cache is None else cache
    folds = contiguous_blocks(len(z), blocks)
    per_kind = [_held_out_predictions(kind, params[kind], z, t, folds, cache) for kind in kinds]
    errors = []
    for i, held in enumerate(folds):
        predicted = np.mean([predictions[i] for predictions in per_kind], axis=0)
        diff = (np.clip(predicted, -3.0, 3.0) - t[held]) * weights
        errors.append((diff * diff).sum(1))
    return float(np.concatenate(errors).mean())


def _held_out_predictions(kind: str, params: dict, z: np.ndarray, t: np.ndarray, folds: list[np.ndarray],
                          cache: dict) -> list[np.ndarray]:
    """One regressor's prediction of each held-out block, fitted on the other blocks (cached)."""
    key = (kind, tuple(sorted(params.items())), len(folds))
    if key not in cache:
        everything = np.arange(len(z))
        cache[key] = [FITTERS[kind](z[np.setdiff1d(everything, held)], t[np.setdiff1d(everything, held)],
                                    **params).predict(z[held]) for held in folds]
    return cache[key]


@dataclass
class SelectionReport:
    """Cross-validated error (mean squared texture error per frame, in squared grey levels x pixels)
    of each regressor at its best hyper-parameters."""

    scores: dict[str, float]
    params: dict[str, dict]
    chosen: str


def select(z: np.ndarray, t: np.ndarray, weights: np.ndarray, kinds: tuple[str, ...]) -> SelectionReport:
    """Best hyper-parameters for each kind and the best kind, by contiguous-block cross-validation.

    ``kinds`` may include ``ensemble`` (scored with its members at their own best settings).
    """
    scores, best_params, cache = {}, {}, {}
    singles = tuple(dict.fromkeys(k for kind in kinds
                                  for k in (ENSEMBLE_MEMBERS if kind == "ensemble" else (kind,))))
    for kind in singles:
        grid = GRIDS[kind]
        candidates = [dict(zip(grid, values, strict=True)) for values in product(*grid.values())] or [{}]
        errors = [cv_error((kind,), {kind: p}, z, t, weights, cache=cache) for p in candidates]
        best = first_within_tolerance(errors)
        scores[kind], best_params[kind] = errors[best], candidates[best]
    if "ensemble" in kinds:
        scores["ensemble"] = cv_error(ENSEMBLE_MEMBERS, best_params, z, t, weights, cache=cache)
    scores = {k: v for k, v in scores.items() if k in kinds}
    names = list(scores)
    chosen = names[first_within_tolerance([scores[k] for k in names])]
    return SelectionReport(scores=scores, params=best_params, chosen=chosen)


@dataclass
class Sadm:
    """The mapping with its input/output scalings and the clamp of Eq. 6.

    The inputs are b_s and, when ``pose_mean`` is set, the pose entries ``pose_terms`` too (the
    pose is sent anyway; on a clip lit from one side, where the head sits changes its shading).
    """

    shape_sigmas: np.ndarray
    texture_sigmas: np.ndarray
    members: list[ArrayMap]
    pose_mean: np.ndarray | None = None  # (len(pose_terms),)
    pose_scale: np.ndarray | None = None
    pose_terms: tuple[int, ...] = POSE_TERMS

    @property
    def kind(self) -> str:
        return self.members[0].kind if len(self.members) == 1 else "ensemble"

    @property
    def uses_pose(self) -> bool:
        return self.pose_mean is not None

    def inputs(self, shape_params: np.ndarray, poses: np.ndarray | None) -> np.ndarray:
        """Normalised regressor inputs (N, n_s [+ len(pose_terms)]), clamped to +-`INPUT_CLAMP`."""
        z = np.atleast_2d(shape_params) / self.shape_sigmas
        if self.pose_mean is not None:
            if poses is None:
                raise ValueError("this SADM model needs the pose as input")
            pose = np.atleast_2d(poses)[:, list(self.pose_terms)]
            z = np.hstack([z, (pose - self.pose_mean) / self.pose_scale])
        return np.clip(z, -INPUT_CLAMP, INPUT_CLAMP)

    def predict(self, shape_params: np.ndarray, poses: np.ndarray | None = None) -> np.ndarray:
        """b_g (N, n_g) or (n_g,) predicted from b_s (N, n_s) or (n_s,) [and poses], clamped to
        +-3 sqrt(lambda_g)."""
        single = np.ndim(shape_params) == 1
        normalised = np.clip(predict_members(self.members, self.inputs(shape_params, poses)), -3.0, 3.0)
        params = normalised * self.texture_sigmas
        return params[0] if single else params

    def to_npz(self) -> dict[str, np.ndarray]:
        out = {"sadm_members": np.array(len(self.members))}
        if self.pose_mean is not None:
            out["sadm_pose_mean"], out["sadm_pose_scale"] = self.pose_mean, self.pose_scale
            out["sadm_pose_terms"] = np.array(self.pose_terms, np.int64)
        for i, member in enumerate(self.members):
            out.update(member.to_npz(f"sadm{i}_"))
        return out

    @classmethod
    def from_npz(cls, data: dict[str, np.ndarray], shape_sigmas: np.ndarray, texture_sigmas: np.ndarray) -> Sadm:
        count = int(data["sadm_members"])
        if not 1 <= count <= 8:
            raise ValueError(f"{count} SADM members")
        members = [ArrayMap.from_npz(data, f"sadm{i}_") for i in range(count)]
        pose_mean, pose_terms = data.get("sadm_pose_mean"), POSE_TERMS
        if pose_mean is not None:
            pose_terms = tuple(int(t) for t in np.asarray(data["sadm_pose_terms"]).ravel())
            if not valid_pose_terms(pose_terms) or np.shape(pose_mean) != (len(pose_terms),):
                raise ValueError("bad SADM pose terms")
        return cls(shape_sigmas=shape_sigmas, texture_sigmas=texture_sigmas, members=members,
                   pose_mean=pose_mean, pose_scale=data.get("sadm_pose_scale"), pose_terms=pose_terms)


def fit_sadm(shape_params: np.ndarray, texture_params: np.ndarray, shape_sigmas: np.ndarray,
             texture_sigmas: np.ndarray, kind: str = "auto", poses: np.ndarray | None = None,
             hyper: dict[str, dict] | None = None,
             pose_terms: tuple[int, ...] = POSE_TERMS) -> tuple[Sadm, SelectionReport | None]:
    """Fit the mapping (b_s[, pose]) -> b_g on training frames; ``kind='auto'`` cross-validates
    all five regressors and their ensemble and keeps the best.

    ``hyper`` (kind -> parameters) fixes the hyper-parameters, skipping the search. ``pose_terms``:
    which pose entries are inputs when ``poses`` are given (default `POSE_TERMS`).
    """
    if kind not in CHOICES:
        raise SadmError(f"--regressor {kind!r}: choose one of {', '.join(CHOICES)}")
    pose_mean = pose_scale = None
    if poses is not None:
        used = np.asarray(poses)[:, list(pose_terms)]
        pose_mean = used.mean(axis=0)
        pose_scale = used.std(axis=0) + 1e-6
    sadm = Sadm(shape_sigmas=shape_sigmas, texture_sigmas=texture_sigmas, members=[],
                pose_mean=pose_mean, pose_scale=pose_scale, pose_terms=tuple(pose_terms))
    z = sadm.inputs(shape_params, poses)
    t = texture_params / texture_sigmas
    report = None
    if hyper is not None:
        params = hyper
        if kind == "auto":
            kind = "ensemble"
    elif len(z) < 2 * CV_BLOCKS:
        # Too few frames to cross-validate: the paper's linear map, no hyper-parameters.
        kind, params = "linear", {"linear": {}}
    else:
        report = select(z, t, texture_sigmas, (*REGRESSORS, "ensemble") if kind == "auto" else (kind,))
        kind, params = report.chosen, report.params
    members = ENSEMBLE_MEMBERS if kind == "ensemble" else (kind,)
    sadm.members = fit_members(members, params, z, t)
    return sadm, report
