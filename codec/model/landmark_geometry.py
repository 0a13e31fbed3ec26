"""Geometry and measures of a set of 68 landmarks (pixels): its pose (centre, size, roll), box, face
size, the detector's input scale for a frame, patch correlation, and a track's jitter."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

_DETECT_SHORT_SIDE = 288  # detector input short side, px: faces >= ~28% of the frame height are found


_LEFT_EYE = slice(36, 42)  # image-left eye (the person's right eye)
_RIGHT_EYE = slice(42, 48)


def rotation_matrix(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def landmark_pose(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Centroid (px), RMS distance of the points from it (px) and roll angle (radians, from the
    line through the eye centres) of a (68, 2) landmark set."""
    centre = points.mean(axis=0)
    radius = float(np.sqrt(((points - centre) ** 2).sum(axis=1).mean()))
    eyes = points[_RIGHT_EYE].mean(axis=0) - points[_LEFT_EYE].mean(axis=0)
    return centre, radius, math.atan2(eyes[1], eyes[0])


def landmark_box(points: np.ndarray) -> tuple[float, float, float, float]:
    """Bounding box ``(left, top, right, bottom)`` of a landmark set, pixels.

    This is the convention of ``reference_box`` in :class:`LandmarkTracker`.
    """
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def box_distance(a: Sequence[float], b: Sequence[float]) -> float:
    """Dissimilarity of two (left, top, right, bottom) boxes: centre distance in units of ``b``'s
    size plus the absolute log size ratio (0 for identical boxes)."""
    ca = np.array([(a[0] + a[2]) / 2, (a[1] + a[3]) / 2])
    cb = np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])
    sa = math.sqrt(max(a[2] - a[0], 1e-6) * max(a[3] - a[1], 1e-6))
    sb = math.sqrt(max(b[2] - b[0], 1e-6) * max(b[3] - b[1], 1e-6))
    return float(np.linalg.norm(ca - cb) / sb + abs(math.log(sa / sb)))


def face_size(points: np.ndarray) -> float:
    """Square root of the area of the landmarks' bounding box, pixels."""
    left, top, right, bottom = landmark_box(points)
    return math.sqrt(max(right - left, 1.0) * max(bottom - top, 1.0))


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised cross-correlation of two sample vectors; 0 if either is constant."""
    a = a - a.mean()
    b = b - b.mean()
    denom = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / denom if denom > 1e-9 else 0.0


def detector_plan(height: int, width: int) -> tuple[float, int]:
    """How to run the detector on a ``height`` x ``width`` frame: ``(resize factor, upsample)``.

    dlib's detector scans an 80 px window over an image pyramid, so faces smaller than ~80 px are
    missed unless the image is upsampled first, and large frames waste time on faces no talking
    head has. The detector input is brought near :data:`_DETECT_SHORT_SIDE` (288 px) on its short
    side: 176x144 -> (1.0, 1) (dlib doubles it); 720x528 -> (0.545, 0) (cv2 downscale to 393x288).
    Either way faces down to ~28% of the frame's short side are found.
    """
    factor = _DETECT_SHORT_SIDE / max(1, min(height, width))
    if factor > 1.25:
        return 1.0, max(1, round(math.log2(factor)))
    if factor < 0.8:
        return factor, 0
    return 1.0, 0


def jitter(landmarks: np.ndarray) -> float:
    """Landmark jitter of an (N, 68, 2) track, pixels: RMS of the frame-to-frame second difference
    divided by sqrt(6), i.e. the standard deviation of white noise that would give the same second
    differences. Smooth motion contributes little (its second difference is its acceleration), so
    on a still or slowly moving face this is the per-frame landmark noise. Triples of frames with
    a NaN are skipped; NaN if none is left."""
    pts = np.asarray(landmarks, dtype=np.float64)
    if len(pts) < 3:
        return float("nan")
    d2 = pts[2:] - 2 * pts[1:-1] + pts[:-2]
    ok = np.isfinite(d2).all(axis=(1, 2))
    if not ok.any():
        return float("nan")
    return float(np.sqrt(np.mean(d2[ok] ** 2)) / math.sqrt(6.0))
