"""Quality measures, all in dB: luma PSNR over the face, the head and the full frame.

PSNR = 10 log10(255^2 / MSE) (paper Eq. 7), computed on BT.601 luma (channel 0 of our YCrCb).
The face region is the convex hull of the 68 landmarks found on the ORIGINAL frame, so every method
is scored on the same pixels; the head region is that hull scaled 1.6x about its centroid (hair,
ears, neck).
"""

from __future__ import annotations

import cv2
import numpy as np

HEAD_SCALE = 1.6
#: The PSNR reported for identical images (MSE = 0) instead of infinity.
PSNR_CAP_DB = 99.0


def psnr(reference: np.ndarray, test: np.ndarray, mask: np.ndarray | None = None) -> float:
    """PSNR in dB between two uint8 images (any channels), over ``mask`` (bool, HxW) if given."""
    diff = reference.astype(np.float64) - test.astype(np.float64)
    if mask is not None:
        diff = diff[mask]
    mse = float(np.mean(diff * diff)) if diff.size else 0.0
    if mse <= 0.0:
        return PSNR_CAP_DB
    return float(10.0 * np.log10(255.0**2 / mse))


def hull_mask(points: np.ndarray, shape: tuple[int, int], scale: float = 1.0) -> np.ndarray:
    """Boolean (H, W) mask of the convex hull of ``points`` (N, 2) pixels, scaled about the centroid."""
    pts = np.asarray(points, np.float64)
    if scale != 1.0:
        centre = pts.mean(axis=0)
        pts = centre + scale * (pts - centre)
    hull = cv2.convexHull(np.round(pts * 16).astype(np.int32))
    mask = np.zeros(shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def frame_scores(reference: np.ndarray, test: np.ndarray, landmarks: np.ndarray) -> dict[str, float]:
    """Luma PSNR (dB) of one YCrCb frame over the face hull, the 1.6x head hull and the full frame,
    plus colour PSNR (Y, Cb, Cr weighted 6:1:1 by MSE)."""
    y_ref, y_test = reference[..., 0], test[..., 0]
    face = hull_mask(landmarks, y_ref.shape)
    head = hull_mask(landmarks, y_ref.shape, HEAD_SCALE)
    return {
        "face_psnr": psnr(y_ref, y_test, face),
        "head_psnr": psnr(y_ref, y_test, head),
        "full_psnr": psnr(y_ref, y_test),
        "colour_psnr": colour_psnr(reference, test),
    }


def colour_psnr(reference: np.ndarray, test: np.ndarray) -> float:
    """YCbCr PSNR in dB with the 6:1:1 weighting of the per-channel MSE used in video coding."""
    diff = reference.astype(np.float64) - test.astype(np.float64)
    mse = np.mean(diff * diff, axis=(0, 1))
    weighted = (6 * mse[0] + mse[1] + mse[2]) / 8.0
    if weighted <= 0:
        return PSNR_CAP_DB
    return float(10.0 * np.log10(255.0**2 / weighted))


def clip_scores(references: np.ndarray, tests: np.ndarray, landmarks: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame scores for a clip: dict of name -> (N,) arrays in dB."""
    rows = [frame_scores(r, t, lm) for r, t, lm in zip(references, tests, landmarks, strict=True)]
    return {key: np.array([row[key] for row in rows]) for key in rows[0]}
