"""Which frames the model draws and which go to the conventional layer, from what the encoder sees.

The encoder already renders what the decoder will show for every model frame, so it can score its
own output against the source. A frame goes to the conventional layer when

* ``no face``: the tracker found none (the model has nothing to draw; it must never draw its face);
* ``scene``: the model's picture misses the whole frame (full-frame luma PSNR under
  `FULL_PSNR_FLOOR_DB`): a cut to another scene, where the model would show the old background;
* ``other person``: the face's texture is far from the model's appearance space (its residual
  after projection on the texture PCA over `OTHER_PERSON_RESIDUAL` grey levels RMS);
* ``poor fit``: the model's face misses the face (face-hull luma PSNR under `FACE_PSNR_FLOOR_DB`):
  a hand, a cup, the face turned beyond what it learned. Where the misfit is one compact region
  (an occluder), `codec.conventional.regions` then codes only that region ("occluded").

Thresholds, measured with the carphone model trained on carphone frames 0:72 (the figures
`frame_fit` and `texture_residual` give; ``python3 -m tools.scene_cut_bench`` prints the choice):
carphone's own frames score 22.5..36 dB on the face (22.5 the worst held-out frame), 17.5..27 dB
on the full frame, 0.7..21.5 grey levels of residual; the same frames with a flat patch over the
mouth 18.4..20.2 dB on the face; a false face detection on bikes 10.6 dB face, 8.4 dB full; another
person (../shared/data/single_face.mp4 cut to 176x144) 19.4..20.5 dB face, 7.8..8.0 dB full,
30.5..32.3 grey levels. On another clip with its own model (single_face, trained on 0:43, frames
0:72) every frame stays with the model: 27.9..39 dB face, 19.3..31 dB full, at most 6.3 grey
levels. The face floor (21 dB) has 1.3 dB of margin on either side: a measured
compromise for this model, not a law (the worst square patch of the face, tried too, did not
separate the occluder from the held-out frames' misfits).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from codec.metrics import PSNR_CAP_DB, hull_mask

FACE_PSNR_FLOOR_DB = 21.0
FULL_PSNR_FLOOR_DB = 13.0
OTHER_PERSON_RESIDUAL = 27.0

REASONS = ("model", "no face", "scene", "poor fit", "other person", "bridge", "occluded")
"""Why a frame is coded as it is; "bridge": a few model frames between two conventional runs, coded
with them (`codec.conventional.clip.BRIDGE_FRAMES`); "occluded": the model's frame with a region
coded over it (`codec.conventional.regions`)."""


@dataclass
class FrameFit:
    """How well the model's picture of one frame matches it (dB; nan where there is no face)."""

    face_db: float
    full_db: float


def frame_fit(source: np.ndarray, rendered: np.ndarray, points: np.ndarray | None) -> FrameFit:
    """Luma PSNR (dB) of the model's picture over the face hull and the full frame, one YCrCb frame.

    The same figures as `codec.metrics.psnr` of the luma planes over the full frame and over
    `hull_mask` (sums of squared integer differences, exact either way), but with OpenCV's
    ``norm`` over the planes and the hull drawn in its own box only: at 1280x720 float64 planes and
    a full-frame mask took 9.8 of the live judgement's 38 ms a frame (`codec.live.conventional`)."""
    luma, model = cv2.extractChannel(source, 0), cv2.extractChannel(rendered, 0)
    full = _psnr_of(cv2.norm(luma, model, cv2.NORM_L2SQR), luma.size)
    if points is None or not np.all(np.isfinite(points)):
        return FrameFit(float("nan"), full)
    h, w = luma.shape
    x0, y0 = (max(int(v), 0) for v in np.floor(points.min(axis=0)) - 1)
    x1, y1 = min(int(np.ceil(points[:, 0].max())) + 2, w), min(int(np.ceil(points[:, 1].max())) + 2, h)
    if x1 <= x0 or y1 <= y0:
        return FrameFit(float("nan"), full)
    face = hull_mask(points - (x0, y0), (y1 - y0, x1 - x0)).view(np.uint8)
    count = cv2.countNonZero(face)
    if not count:
        return FrameFit(float("nan"), full)
    sse = cv2.norm(luma[y0:y1, x0:x1], model[y0:y1, x0:x1], cv2.NORM_L2SQR, face)
    return FrameFit(_psnr_of(sse, count), full)


def _psnr_of(sse: float, count: int) -> float:
    """`codec.metrics.psnr` from a sum of squared differences over ``count`` samples."""
    mse = float(round(sse)) / count  # an integer: OpenCV's double sum can be off in its last bits
    return PSNR_CAP_DB if mse <= 0.0 else float(10.0 * np.log10(255.0**2 / mse))


def reason_for(found: bool, fit: FrameFit | None, residual: float = 0.0) -> str:
    """The layer a frame goes to and why: one of `REASONS` (``residual``: `texture_residual`)."""
    if not found:
        return "no face"
    if residual > OTHER_PERSON_RESIDUAL:
        return "other person"
    if fit is not None and fit.full_db < FULL_PSNR_FLOOR_DB:
        return "scene"
    if fit is not None and fit.face_db < FACE_PSNR_FLOOR_DB:
        return "poor fit"
    return "model"


def texture_residual(model, frame: np.ndarray, pose: np.ndarray, shape_params: np.ndarray) -> float:
    """RMS (grey levels) of a frame's shape-normalised texture after projection on the model's
    texture PCA: how far the face's appearance is from anything the model learned."""
    space, pca = model.texture.space, model.texture.pca
    sample = space.sample(frame, model.face_points(pose, shape_params))
    back = pca.reconstruct(pca.project(sample))
    return float(np.sqrt(np.mean((np.asarray(sample, np.float64) - back) ** 2)))
