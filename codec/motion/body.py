"""The shoulders follow the person (issue 17 part 2): a coded affine motion of the body region.

The plate holds the person's body where the training frames had it (the median of frames in which
the head band did not cover it). When the person leans or the car brakes, the shoulders move a few
pixels and turn a little, the camera does not, and the plate's shoulders are drawn in the wrong
place: in carphone the body drifts by up to 9 px over the held-out frames. The body region is a
trapezoid below the neutral head band (`body_weight`: its top `BODY_TOP` band widths under the
chin, so the neck beside the head stays with the plate; `BODY_TOP_WIDTH` band widths wide there and
`BODY_BOTTOM_WIDTH` at the frame's bottom; feathered by `BODY_FEATHER_PX`), known to both ends from
the model alone. Per frame the encoder fits an affine motion of that region (ECC,
``MOTION_AFFINE``, started from a translation) against the plate already moved by the camera, and
the layer codes it beside the camera's corners as the displacement of three corners of the
region's box (`body_points`, `codec.motion.coding`).

How the decoder draws it (`PlateMotion.apply`): each plate pixel is moved by the body's motion
times the region's weight, one resampling (a displacement field that is the body's motion inside,
none outside, and a blend of the two across the feather). Why not lay the moved plate over the
unmoved one with the weight as alpha (the first version): across the feather every edge was drawn
twice, and carphone's bow tie, which lies there, showed a faded second copy. Measured on held-out
frames (full-frame / head luma PSNR, dB; `python3 -m tools.camera_motion_bench`): carphone 18.35 /
17.96 with no body motion, 19.95 / 18.26 with the translation cross-faded, 20.32 / 18.36 with the
affine resampled, for 0.13 kbit/s more (a translation resampled alone lost 0.17 dB: the rotation
is what pays for drawing one bow tie; docs/experiments.md); single_face, whose body hardly moves,
unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from codec.model.shape import apply_pose
from codec.motion.coding import (
    N_CAMERA,
    affine_to_point_displacements,
    displacements_to_affine,
    point_displacements_to_affine,
)
from codec.motion.estimate import background_error, background_mask, ecc_fit, has_texture, reduced_inputs, warp_plate

BODY_TOP = 0.2
BODY_TOP_WIDTH = 1.6
BODY_BOTTOM_WIDTH = 4.0
BODY_FEATHER_PX = 8.0
#: The body's motion is applied where the region's weight is over this (the feather's far tail
#: moves a pixel by less than a thousandth of the motion).
ALPHA_FLOOR = 1e-3
#: A body fit is refused when a corner of `body_points` would move by more than this share of the
#: box's width (ECC on a thin region can turn it wildly to fit a few pixels).
MAX_BODY_REACH = 0.25
#: ECC's iterations and convergence for the body's fits.
BODY_ECC_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


def body_weight(model) -> np.ndarray:
    """float32 (H, W) in plate pixels: 1 on the body region, 0 away from it, feathered edge."""
    band = apply_pose(model.frame_mesh.band_reference, model.neutral_pose)
    h, w = model.plate.shape[:2]
    x0, x1, bottom = band[:, 0].min(), band[:, 0].max(), band[:, 1].max()
    width, centre = x1 - x0, (x0 + x1) / 2
    top = bottom + BODY_TOP * width
    reach = h + 3 * BODY_FEATHER_PX  # past the frame's bottom, so the feather does not fade it there
    top_half, bottom_half = BODY_TOP_WIDTH * width / 2, BODY_BOTTOM_WIDTH * width / 2
    polygon = np.array([[centre - top_half, top], [centre + top_half, top],
                        [centre + bottom_half, reach], [centre - bottom_half, reach]])
    weight = np.zeros((h, w), np.float32)
    cv2.fillPoly(weight, [np.round(polygon * 16).astype(np.int32)], 1.0, lineType=cv2.LINE_8, shift=4)
    return cv2.GaussianBlur(weight, (0, 0), BODY_FEATHER_PX)


def body_points(weight: np.ndarray) -> np.ndarray:
    """The three points (3, 2) pixels whose displacements code the body's affine: top-left,
    top-right and bottom-left of the box where ``weight`` (`body_weight`) is over one half, its
    bottom the frame's (the region reaches past it). Both ends derive them from the model."""
    rows = np.flatnonzero(weight.max(axis=1) > 0.5)
    cols = np.flatnonzero(weight.max(axis=0) > 0.5)
    h, w = weight.shape
    if not rows.size:
        return np.array([[0.0, 0.0], [float(w), 0.0], [0.0, float(h)]])
    x0, x1, y0 = float(cols[0]), float(cols[-1] + 1), float(rows[0])
    y1 = float(h) if rows[-1] + 1 >= h or h - y0 < 2 else float(rows[-1] + 1)
    return np.array([[x0, y0], [x1, y0], [x0, y1]])


@dataclass
class PlateMotion:
    """How the decoder moves the plate for one frame: the camera's plate-to-frame ``affine`` (2, 3)
    or None, then the body region (``weight``, plate pixels) moved by ``body`` (2, 3) (an affine
    in frame pixels, of the plate as the camera moved it) or None."""

    affine: np.ndarray | None = None
    body: np.ndarray | None = None
    weight: np.ndarray | None = None

    @classmethod
    def of_values(cls, row: np.ndarray, width: int, height: int, points: np.ndarray,
                  weight: np.ndarray) -> PlateMotion:
        """A frame's motion from its decoded values (12,) pixels (`codec.motion.coding`: the
        camera's corner displacements, then the body's `body_points`'), as every decoder draws it."""
        return cls(displacements_to_affine(row[:N_CAMERA], width, height),
                   point_displacements_to_affine(row[N_CAMERA:], points), weight)

    def apply(self, plate: np.ndarray) -> np.ndarray:
        """The moved plate (H, W, C) uint8, a new array."""
        moved = warp_plate(plate, self.affine)
        out = moved if moved is not plate else plate.copy()
        if self.body is None or self.weight is None or np.array_equal(self.body, np.eye(2, 3)):
            return out
        alpha = warp_plate(self.weight, self.affine)
        rows = np.flatnonzero(alpha.max(axis=1) > ALPHA_FLOOR)
        cols = np.flatnonzero(alpha.max(axis=0) > ALPHA_FLOOR)
        if not rows.size:
            return out
        y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        inverse = cv2.invertAffineTransform(np.asarray(self.body, np.float64))
        xs = np.arange(x0, x1, dtype=np.float32)[None, :]
        ys = np.arange(y0, y1, dtype=np.float32)[:, None]
        weight = alpha[y0:y1, x0:x1]
        # The plate pixel each output pixel shows: the body's inverse motion, times the weight.
        map_x = xs + weight * ((inverse[0, 0] - 1.0) * xs + inverse[0, 1] * ys + inverse[0, 2]).astype(np.float32)
        map_y = ys + weight * (inverse[1, 0] * xs + (inverse[1, 1] - 1.0) * ys + inverse[1, 2]).astype(np.float32)
        out[y0:y1, x0:x1] = cv2.remap(out, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out


def estimate_body_motion(moved_plate_luma: np.ndarray, frame_luma: np.ndarray, region: np.ndarray,
                         points: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray | None:
    """The (2, 3) affine (frame pixels) that brings the body region of the plate (already moved by
    the camera) onto the frame, or None when the region has no detail, ECC does not converge, or no
    fit lowers the region's error (`background_error`). First a translation (from ``guess``'s),
    then an affine from it (or from ``guess``); the affine is kept when it lowers the error further
    and no corner of ``points`` (`body_points`) moves by more than `MAX_BODY_REACH` of the box's
    width. ``region``: uint8 mask of the body outside the head band in frame pixels."""
    if not has_texture(moved_plate_luma, region, min_share=0.02):
        return None
    inputs = reduced_inputs(moved_plate_luma, frame_luma, region)
    identity = np.eye(2, 3)
    start = identity.copy()
    if guess is not None:
        start[:, 2] = guess[:, 2]
    best, best_error = identity, background_error(moved_plate_luma, frame_luma, region, identity)
    translation = ecc_fit(inputs, start, cv2.MOTION_TRANSLATION, BODY_ECC_CRITERIA)
    reach = MAX_BODY_REACH * float(points[1, 0] - points[0, 0])
    affine_start = translation if translation is not None else (identity if guess is None else guess)
    for fit in (translation, ecc_fit(inputs, affine_start, cv2.MOTION_AFFINE, BODY_ECC_CRITERIA)):
        if fit is None or np.abs(affine_to_point_displacements(fit, points)).max() > max(reach, 1.0):
            continue
        error = background_error(moved_plate_luma, frame_luma, region, fit)
        if error < best_error:
            best, best_error = fit, error
    return None if best is identity else best


def body_region(weight: np.ndarray, affine: np.ndarray | None, band: np.ndarray) -> np.ndarray:
    """uint8 mask in frame pixels where the body's motion is fitted: the body region moved by the
    camera, outside the frame's head band."""
    inside = warp_plate(weight, affine) > 0.5
    return (inside & (background_mask(weight.shape, band, 4) > 0)).astype(np.uint8) * 255
