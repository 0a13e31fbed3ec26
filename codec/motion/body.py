"""The shoulders follow the person (issue 17 part 2, first step): a coded body translation.

The plate holds the person's body where the training frames had it (the median of frames in which
the head band did not cover it). When the person leans or the car brakes, the shoulders move a few
pixels, the camera does not, and the plate's shoulders are drawn in the wrong place: in carphone
the body drifts by up to 9 px over the held-out frames. The body region is a trapezoid below the
neutral head band (`body_weight`: its top `BODY_TOP` band widths under the chin, so the neck beside
the head stays with the plate; `BODY_TOP_WIDTH` band widths wide there and `BODY_BOTTOM_WIDTH` at
the frame's bottom; feathered by `BODY_FEATHER_PX`), known to both ends from the model alone. Per
frame the encoder fits a translation of that region (ECC, ``MOTION_TRANSLATION``) against the plate
already moved by the camera, and the layer codes it beside the corners (`codec.motion.coding`).

Measured on held-out frames (full-frame / head luma PSNR, dB) with a quick prototype of this
region, half-pixel shifts: carphone 18.36 / 17.97 -> 20.15 / 18.37, single_face (camera motion
on) 31.07 / 30.19 -> 31.28 / 30.40; the face is untouched. A top at the band's bottom instead
(0 band widths) moved the neck too: carphone head 17.99 dB.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from codec.model.shape import apply_pose
from codec.motion.estimate import ECC_FILTER_PX, background_error, background_mask, has_texture, warp_plate

BODY_TOP = 0.2
BODY_TOP_WIDTH = 1.6
BODY_BOTTOM_WIDTH = 4.0
BODY_FEATHER_PX = 8.0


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


def shift_image(image: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``image`` translated by ``shift`` (dx, dy) pixels, edges replicated."""
    h, w = image.shape[:2]
    matrix = np.array([[1.0, 0.0, float(shift[0])], [0.0, 1.0, float(shift[1])]])
    return cv2.warpAffine(image, matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@dataclass
class PlateMotion:
    """How the decoder moves the plate for one frame: the camera's plate-to-frame ``affine`` (2, 3)
    or None, then the body region (``weight``, plate pixels) translated by ``body_shift`` (dx, dy)
    pixels or None."""

    affine: np.ndarray | None = None
    body_shift: np.ndarray | None = None
    weight: np.ndarray | None = None

    def apply(self, plate: np.ndarray) -> np.ndarray:
        """The moved plate (H, W, C) uint8."""
        moved = warp_plate(plate, self.affine)
        if self.body_shift is None or self.weight is None or not np.any(self.body_shift):
            return moved if moved is not plate else plate.copy()
        alpha = warp_plate(self.weight, self.affine)
        return cv2.blendLinear(moved, shift_image(moved, self.body_shift), 1.0 - alpha, alpha)


def estimate_body_shift(moved_plate_luma: np.ndarray, frame_luma: np.ndarray, region: np.ndarray,
                        guess: np.ndarray | None = None) -> np.ndarray | None:
    """The (dx, dy) pixels that bring the body region of the plate (already moved by the camera)
    onto the frame, or None when the region has no detail, ECC does not converge, or the shift does
    not lower the region's error (`background_error`). ``region``: uint8 mask of the body outside
    the head band in frame pixels."""
    if not has_texture(moved_plate_luma, region, min_share=0.02):
        return None
    start = np.eye(2, 3, dtype=np.float32)
    if guess is not None:
        start[:, 2] = guess
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    try:
        _, matrix = cv2.findTransformECC(moved_plate_luma.astype(np.float32), frame_luma.astype(np.float32), start,
                                         cv2.MOTION_TRANSLATION, criteria, region, ECC_FILTER_PX)
    except cv2.error:
        return None
    shift = matrix[:, 2].astype(np.float64)
    if not np.all(np.isfinite(shift)):
        return None
    as_affine = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]])
    if background_error(moved_plate_luma, frame_luma, region, as_affine) >= \
            background_error(moved_plate_luma, frame_luma, region, np.eye(2, 3)):
        return None
    return shift


def body_region(weight: np.ndarray, affine: np.ndarray | None, band: np.ndarray) -> np.ndarray:
    """uint8 mask in frame pixels where the body shift is fitted: the body region moved by the
    camera, outside the frame's head band."""
    inside = warp_plate(weight, affine) > 0.5
    return (inside & (background_mask(weight.shape, band, 4) > 0)).astype(np.uint8) * 255
