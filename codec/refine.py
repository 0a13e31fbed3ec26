"""Encoder-side analysis by synthesis: choose the pose and b_s that the decoder renders best.

Why: the tracked landmarks give a pose and b_s that describe the face's geometry, but the decoder
never sees the geometry on its own: it shows the SADM texture warped to that shape. The encoder has
the original frame, so it can search, near the tracked parameters, for the ones whose decoded frame
is closest to the original over the face (the hull of the tracked landmarks), as a conventional
encoder's rate-distortion search picks among decodable choices. Nothing changes at the decoder
and the stream carries the same numbers; only the encoder's choice of them, and its speed, differ
(about 150 renders a frame: a few frames per second, so it is for file encodes, not live ones).

The search is Powell's method over (pose, b_s) in units of the quantities' natural spreads
(`SEARCH_UNITS`, and 0.3 sqrt(lambda) for each b_s), starting at the tracked values; b_s stays
clamped to +-3 sqrt(lambda), as everywhere else. The error is the mean squared luma error (8-bit
levels squared) of `FaceModel.render` over the face hull.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from codec.metrics import hull_mask
from codec.model import FaceModel
from codec.synthesis import progress

#: Search step units for the pose [log scale, rotation (rad), tx (px), ty (px)].
SEARCH_UNITS = np.array([0.01, 0.01, 0.5, 0.5])
#: Search step unit for each b_s component, in its standard deviations.
SHAPE_UNIT_SIGMAS = 0.3
#: Renders allowed per frame: 150 gains about 1 dB face PSNR on carphone (see the README).
DEFAULT_EVALUATIONS = 150


def face_error(model: FaceModel, frame: np.ndarray, mask: np.ndarray, values: np.ndarray,
               texture_params: np.ndarray | None = None) -> float:
    """Mean squared luma error (levels^2) over ``mask`` of the frame rendered from ``values``
    (pose (4,) then b_s) against ``frame`` (H, W, 3) YCrCb: SADM's texture, or ``texture_params``
    (b_g) when given (zeros: the mean texture, the reference SADM is measured against)."""
    n_s = model.shape.n_components
    rendered = model.render(values[:4], model.shape.pca.clamp(values[4 : 4 + n_s]), texture_params)
    difference = rendered[..., 0][mask].astype(np.float64) - frame[..., 0][mask]
    return float(np.mean(difference * difference))


def refine_frame(model: FaceModel, frame: np.ndarray, landmarks: np.ndarray, values: np.ndarray, *,
                 evaluations: int = DEFAULT_EVALUATIONS, texture_params: np.ndarray | None = None) -> np.ndarray:
    """The (pose, b_s) vector near ``values`` whose decoded face best matches ``frame``.

    ``landmarks`` (68, 2) pixels are the tracked ones (they fix the face region scored); ``values``
    is the tracked (pose (4,), b_s) vector. Never worse than ``values`` by the face error: the
    search starts there and keeps its best point. ``texture_params``: as in `face_error`.
    """
    n_s = model.shape.n_components
    start = np.asarray(values, dtype=np.float64)[: 4 + n_s]
    units = np.concatenate([SEARCH_UNITS, SHAPE_UNIT_SIGMAS * model.shape.pca.sigmas])
    mask = hull_mask(landmarks, frame.shape[:2])
    if not mask.any():
        return start.copy()

    def error(step: np.ndarray) -> float:
        return face_error(model, frame, mask, start + step * units, texture_params)

    result = minimize(error, np.zeros_like(start), method="Powell",
                      options={"maxfev": int(evaluations), "xtol": 1e-2, "ftol": 1e-3})
    best = start + result.x * units
    if error(result.x) > error(np.zeros_like(start)):  # Powell keeps its best, but be sure
        best = start.copy()
    best[4:] = model.shape.pca.clamp(best[4:])
    return best


def refine_clip(model: FaceModel, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                values: np.ndarray, *, evaluations: int = DEFAULT_EVALUATIONS,
                texture_params: np.ndarray | None = None) -> np.ndarray:
    """`refine_frame` on every frame with a face; (T, 4 + n_s) like ``values``. Frames without a
    face keep their values (they repeat the previous frame's, which the refined one replaces)."""
    out = np.array(values, dtype=np.float64, copy=True)
    previous = None
    for index in progress(range(len(frames)), len(frames), "refine"):
        if found[index]:
            out[index] = refine_frame(model, frames[index], landmarks[index], values[index],
                                      evaluations=evaluations, texture_params=texture_params)
            previous = out[index]
        elif previous is not None:
            out[index] = previous
    return out
