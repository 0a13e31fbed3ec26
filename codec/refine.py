"""Encoder-side analysis by synthesis: choose the pose and b_s that the decoder renders best.

Why: the tracked landmarks give a pose and b_s that describe the face's geometry, but the decoder
never sees the geometry on its own: it shows the SADM texture warped to that shape. The encoder has
the original frame, so it can search, near the tracked parameters, for the ones whose decoded frame
is closest to the original over the face (the hull of the tracked landmarks), as a conventional
encoder's rate-distortion search picks among decodable choices. Nothing changes at the decoder
and the stream carries the same numbers; only the encoder's choice of them, and its speed, differ
(about 40 renders a frame, some 80 ms here: for file encodes, not live ones).

The search is Levenberg-Marquardt on the face's luma residuals (8-bit levels), over (pose, b_s) in
units of their natural spreads (`SEARCH_UNITS`, and 0.3 sqrt(lambda) for each b_s), starting at
the tracked values. The Jacobian is a forward difference of one unit: the rendered frame is 8-bit,
so a tiny step sees no change at all. b_s stays clamped to +-3 sqrt(lambda), as everywhere else.
A step is taken only when it lowers the error, so the result is never worse than the start.
Against Powell's method with 150 renders a frame (measured once, on carphone's two held-out splits):
0.02-0.08 dB less face PSNR, 3.5 times faster.

A faster fitter stands beside this search: Gauss-Newton in the canonical texture frame
(`codec.canonical_fit`, as active appearance model trackers fit), which samples the frame instead
of rendering it. `refine_clip` and `fit_landmarks` take either (``method``: `SEARCH`,
`GAUSS_NEWTON`, or `AUTO`, the default, which picks by the model's face size where each measured
no worse in held-out face PSNR: see `auto_method`).

The same search, with the texture target `SPAN`, is also a landmark tracker: model-based fitting
in the manner of an active appearance model. At each candidate geometry the frame's own texture is
sampled and projected onto the texture model's span (the best b_g any sender could send there), and
the search finds the geometry whose best-explained frame is closest to the original. SADM plays no
part in it, so the fitted geometry is the same whichever texture is then rendered on it: `sadm
synth` scores SADM and the mean texture on one shared, fitted geometry (see `codec.synthesis`).
"""

from __future__ import annotations

import numpy as np

from codec.metrics import hull_mask
from codec.model.face_model import FaceModel
from codec.parameters import ParameterLayout
from codec.progress import progress
from codec.search_space import SEARCH_UNITS, SHAPE_UNIT_SIGMAS, SPAN

#: Levenberg-Marquardt iterations per frame (each: one render per parameter for the Jacobian, and
#: one or more for the step): 4 gains about 1 dB face PSNR on carphone (see the README).
DEFAULT_ITERATIONS = 4
#: The most iterations a caller may ask for (the command lines and `FrameEncoder` refuse more): a
#: bound on encoder time, about 20 ms an iteration at carphone size.
MAX_ITERATIONS = 100
#: Initial damping, relative to the diagonal of J^T J; divided by 3 after a step that lowers the
#: error, multiplied by 4 after one that does not, and the search stops beyond `MAX_DAMPING`.
INITIAL_DAMPING = 1.0
MAX_DAMPING = 1e4

#: What is rendered on each candidate geometry: None (SADM's prediction), b_g, or `SPAN`.
TextureTarget = np.ndarray | str | None
#: Fitting methods: this module's search (renders the frame), Gauss-Newton in the canonical frame
#: (`codec.canonical_fit`), or the one of the two `auto_method` picks for the model.
SEARCH = "search"
GAUSS_NEWTON = "gauss-newton"
AUTO = "auto"
METHODS = (AUTO, SEARCH, GAUSS_NEWTON)
#: `AUTO` picks Gauss-Newton for a model whose mean face has its eyes at least this far apart
#: (image pixels at pose scale 1), the search below it. Measured by ``tools.speed_bench`` (held-out
#: face PSNR, the README's speed section): Gauss-Newton was no worse than the 4-iteration search on
#: single_face at 640x360 (eyes 70 px apart) and 1280x720 (139 px), and worse on carphone (22 px)
#: and carphone upscaled to 352x288 (43 px), where the frame's pixels, not the texture model's,
#: decide the fit (see `codec.canonical_fit`).
AUTO_MIN_IOD_PX = 56.0


def _render_luma(model: FaceModel, frame: np.ndarray, values: np.ndarray, mask: np.ndarray,
                 texture_params: TextureTarget) -> np.ndarray:
    layout = ParameterLayout.of(model)
    pose, shape_params = values[layout.pose], model.shape.pca.clamp(values[layout.shape])
    if isinstance(texture_params, str):
        if texture_params != SPAN:
            raise ValueError(f"texture target {texture_params!r}: None, b_g or {SPAN!r}")
        own = model.texture.space.sample(frame, model.face_points(pose, shape_params))
        texture_params = model.texture.pca.project(own)
    rendered = model.render(pose, shape_params, texture_params)
    return rendered[..., 0][mask].astype(np.float64)


def face_error(model: FaceModel, frame: np.ndarray, mask: np.ndarray, values: np.ndarray,
               texture_params: TextureTarget = None) -> float:
    """Mean squared luma error (levels^2) over ``mask`` of the frame rendered from ``values``
    (pose (4,) then b_s) against ``frame`` (H, W, 3) YCrCb: SADM's texture, or ``texture_params``
    (b_g) when given (zeros: the mean texture, the reference SADM is measured against), or with
    `SPAN` the frame's own texture at that geometry projected on the texture model (clamped b_g)."""
    difference = _render_luma(model, frame, values, mask, texture_params) - frame[..., 0][mask]
    return float(np.mean(difference * difference))


def refine_frame(model: FaceModel, frame: np.ndarray, landmarks: np.ndarray, values: np.ndarray, *,
                 iterations: int = DEFAULT_ITERATIONS, texture_params: TextureTarget = None) -> np.ndarray:
    """The (pose, b_s) vector near ``values`` whose decoded face best matches ``frame``.

    ``landmarks`` (68, 2) pixels are the tracked ones (they fix the face region scored); ``values``
    is the tracked (pose (4,), b_s) vector. Never worse than ``values`` by the face error.
    ``texture_params``: as in `face_error` (`SPAN`: fit the model, see the module docstring).
    """
    layout = ParameterLayout.of(model)
    start = np.asarray(values, dtype=np.float64)[layout.geometry]
    units = np.concatenate([SEARCH_UNITS, SHAPE_UNIT_SIGMAS * model.shape.pca.sigmas])
    mask = hull_mask(landmarks, frame.shape[:2])
    if not mask.any():
        return start.copy()
    target = frame[..., 0][mask].astype(np.float64)

    def residual(step: np.ndarray) -> np.ndarray:
        return _render_luma(model, frame, start + step * units, mask, texture_params) - target

    step = np.zeros_like(start)
    r = residual(step)
    cost = r @ r
    damping = INITIAL_DAMPING
    basis = np.eye(len(start))
    for _ in range(int(iterations)):
        jacobian = np.stack([residual(step + e) - r for e in basis], axis=1)  # one unit forward
        normal, gradient = jacobian.T @ jacobian, jacobian.T @ r
        while damping <= MAX_DAMPING:
            trial = step - np.linalg.solve(normal + damping * np.diag(np.diag(normal) + 1e-6), gradient)
            r_trial = residual(trial)
            if (trial_cost := r_trial @ r_trial) < cost:
                step, r, cost = trial, r_trial, trial_cost
                damping = max(damping / 3, 1e-3)
                break
            damping *= 4
        if damping > MAX_DAMPING:
            break
    best = start + step * units
    best[layout.shape] = model.shape.pca.clamp(best[layout.shape])
    return best


def auto_method(model: FaceModel, method: str = AUTO) -> str:
    """`SEARCH` or `GAUSS_NEWTON`: ``method`` itself, or for `AUTO` the one that measured no worse
    for faces of the model's size (`AUTO_MIN_IOD_PX`)."""
    from codec.model.texture import inter_ocular_distance

    if method not in METHODS:
        raise ValueError(f"fitting method {method!r}: one of {', '.join(METHODS)}")
    if method != AUTO:
        return method
    return GAUSS_NEWTON if inter_ocular_distance(model.shape.mean) >= AUTO_MIN_IOD_PX else SEARCH


def refine_clip(model: FaceModel, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                values: np.ndarray, *, iterations: int = DEFAULT_ITERATIONS,
                texture_params: TextureTarget = None, method: str = AUTO) -> np.ndarray:
    """`refine_frame` on every frame with a face; (T, 4 + n_s) like ``values``. Frames without a
    face keep their values (they repeat the previous frame's, which the refined one replaces).

    ``method`` (`auto_method`): with `GAUSS_NEWTON` (SADM's texture only: ``texture_params``
    None) each frame is fitted by `codec.canonical_fit` from its tracked values or the previous
    frame's fit, whichever the model explains better; ``iterations`` then counts the search's
    iterations only, and the Gauss-Newton fit takes its own default."""
    out = np.array(values, dtype=np.float64, copy=True)
    fitter = _fast_fitter(model, method, texture_params)
    previous = None
    for index in progress(range(len(frames)), len(frames), "refine"):
        if found[index]:
            if fitter is not None:
                from codec.canonical_fit import SADM

                starts = () if previous is None else (previous,)
                fitted = fitter.fit(frames[index], values[index], target=SADM, starts=starts, region=landmarks[index])
                out[index, ParameterLayout.of(model).geometry] = fitted.values
            else:
                out[index] = refine_frame(model, frames[index], landmarks[index], values[index],
                                          iterations=iterations, texture_params=texture_params)
            previous = out[index]
        elif previous is not None:
            out[index] = previous
    return out


def _fast_fitter(model: FaceModel, method: str, texture_params: TextureTarget = None):
    """A `codec.canonical_fit.CanonicalFitter` when ``method`` resolves to Gauss-Newton (which fits
    SADM's texture or the span, not a given b_g), else None (the search)."""
    if auto_method(model, method) != GAUSS_NEWTON:
        return None
    if texture_params is not None and not isinstance(texture_params, str):
        if method == GAUSS_NEWTON:
            raise ValueError("the Gauss-Newton fitter fits SADM's texture or the span, not a given b_g")
        return None
    from codec.canonical_fit import CanonicalFitter

    return CanonicalFitter(model)


def fit_landmarks(model: FaceModel, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray, *,
                  iterations: int = DEFAULT_ITERATIONS, method: str = AUTO) -> np.ndarray:
    """Model-based landmark tracking: each frame's tracked ``landmarks`` (T, 68, 2) pixels refitted
    to the person's model (the `SPAN` target, over the hull of the tracked points), as the 68 points
    of the fitted pose and b_s (`model.analyse` of them gives those values back). Frames without a
    face (``found`` False) keep their points (NaN).

    Why: dlib's points jitter and drift by a pixel or so against the face's features, which at a
    50-pixel face blurs every texture registered with them. The fitted points are the ones at which
    the texture model explains the frame best; they say nothing about SADM, so the SADM render and
    the mean-texture reference drawn on them are compared like for like.

    ``method`` as in `refine_clip` (Gauss-Newton: `codec.canonical_fit` with the `SPAN` target,
    from the tracked points or the previous frame's fit).
    """
    out = np.array(landmarks, dtype=np.float64, copy=True)
    fitter = _fast_fitter(model, method, SPAN)
    layout = ParameterLayout.of(model)
    previous = None
    for index in progress(range(len(frames)), len(frames), "fit"):
        if found[index]:
            pose, shape_params = model.analyse(landmarks[index])
            tracked = np.concatenate([pose, shape_params])
            if fitter is not None:
                starts = () if previous is None else (previous,)
                fitted = fitter.fit(frames[index], tracked, target=SPAN, starts=starts, region=landmarks[index]).values
            else:
                fitted = refine_frame(model, frames[index], landmarks[index], tracked, iterations=iterations,
                                      texture_params=SPAN)
            previous = fitted
            out[index] = model.shape.to_image(fitted[layout.pose], fitted[layout.shape])
    return out
