"""Where the model cannot explain part of the face (a hand, a cup over the mouth): the region rule.

Why: a frame the model fits badly is coded whole by the conventional layer (`codec.conventional.decide`,
"poor fit"); when the misfit is one compact region and the model fits the rest of the face, coding
only that region (`codec.conventional.region_layer`) costs a fraction of the bits and keeps the
model's face elsewhere. The encoder sees the decoder's own render, so the rule reads the per-pixel
luma error between the source and that render:

1. *seeds*: pixels inside the face hull whose error is over `STRONG_ERROR_GREY` grey levels,
   opened with a `SEED_OPEN_PX` square: the model's misfits along the face's contours and features
   are lines a few pixels thin and go, an occluder's error is a blob and stays; components under
   `MIN_SEED_FRACTION` of the face hull go too;
2. *region*: the pixels over `WEAK_ERROR_GREY` connected to a seed, within the seeds' box grown by
   2 `MARGIN_PX` (hysteresis: the occluder's low-contrast parts join its high-contrast ones), as
   their box grown by `MARGIN_PX` pixels;
3. the frame is *occluded* when the face outside that box fits (face-hull luma PSNR over
   `codec.conventional.decide.FACE_PSNR_FLOOR_DB`) and the box covers at most `MAX_BOX_FRACTION`
   of the face hull; otherwise the model misses the face everywhere and the frame stays whole.

Only frames the whole-frame rule already sends away are tried: "poor fit" ones, and "no face" ones
inside a tracker gap (`fill_tracker_gaps`: an occluder over the mouth makes the landmark tracker
lose the face; between two tracked frames the points are interpolated, and the model is rendered
from them). So a frame the model fits never changes layer, and streams of clips without an
occluder stay byte for byte what they were. Figures: ``python3 -m tools.occlusion_bench``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from codec.conventional.decide import FACE_PSNR_FLOOR_DB
from codec.metrics import hull_mask, psnr

STRONG_ERROR_GREY = 40
WEAK_ERROR_GREY = 20
SEED_OPEN_PX = 5
MIN_SEED_FRACTION = 0.01
MARGIN_PX = 6
MAX_BOX_FRACTION = 0.85
#: Longest run of frames without a tracked face that is interpolated between its two tracked ends
#: (frames; 2 s at 30 fps): past that, the face may have moved anywhere.
MAX_GAP_FRAMES = 60


@dataclass(frozen=True)
class Box:
    """A rectangle of the frame in pixels, half-open: columns x0..x1-1, rows y0..y1-1."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def slices(self) -> tuple[slice, slice]:
        """(rows, columns) to index an image with."""
        return slice(self.y0, self.y1), slice(self.x0, self.x1)

    def union(self, other: Box) -> Box:
        return Box(min(self.x0, other.x0), min(self.y0, other.y0), max(self.x1, other.x1), max(self.y1, other.y1))

    def grown(self, margin: int, width: int, height: int) -> Box:
        """The box grown by ``margin`` pixels on every side, cut to a ``width`` x ``height`` frame."""
        return Box(max(self.x0 - margin, 0), max(self.y0 - margin, 0), min(self.x1 + margin, width),
                   min(self.y1 + margin, height))

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        out = np.zeros(shape[:2], bool)
        out[self.slices] = True
        return out


def error_region(source: np.ndarray, rendered: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, float]:
    """(H, W) bool: the pixels of the face the model's render does not explain (steps 1-2 of the
    module docstring), from two YCrCb frames and the face's 68 points (pixels); and the largest
    seed component's share of the face hull (0 when there is none: the rule's margin)."""
    height, width = source.shape[:2]
    error = np.abs(source[..., 0].astype(np.int16) - rendered[..., 0].astype(np.int16))
    face = hull_mask(points, source.shape[:2])
    kernel = np.ones((SEED_OPEN_PX, SEED_OPEN_PX), np.uint8)
    seeds = cv2.morphologyEx(((error > STRONG_ERROR_GREY) & face).astype(np.uint8), cv2.MORPH_OPEN, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(seeds, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA] / max(int(face.sum()), 1)
    largest = float(areas.max()) if len(areas) else 0.0
    big = np.flatnonzero(areas >= MIN_SEED_FRACTION) + 1
    if not len(big):
        return np.zeros(source.shape[:2], bool), largest
    strong = np.isin(labels, big)
    near = bounding_box(strong).grown(2 * MARGIN_PX, width, height).mask(source.shape[:2])
    weak = ((error > WEAK_ERROR_GREY) & near) | strong
    count, labels = cv2.connectedComponents(weak.astype(np.uint8), connectivity=8)
    touched = np.unique(labels[strong])
    return np.isin(labels, touched[touched > 0]), largest


def bounding_box(mask: np.ndarray) -> Box | None:
    """The smallest box holding every True pixel of an (H, W) mask, or None for an empty one."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return None
    return Box(int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


@dataclass(frozen=True)
class Occlusion:
    """One frame's verdict: the region box (None: nothing local found), the face-hull luma PSNR
    outside it (dB), the share of the face hull the box covers and the largest seed's share."""

    box: Box | None
    outside_db: float
    box_fraction: float
    seed_fraction: float = 0.0

    @property
    def occluded(self) -> bool:
        return (self.box is not None and self.outside_db >= FACE_PSNR_FLOOR_DB
                and self.box_fraction <= MAX_BOX_FRACTION)


def find_occlusion(source: np.ndarray, rendered: np.ndarray, points: np.ndarray) -> Occlusion:
    """Step 3 of the module docstring on one frame (YCrCb source and render, 68 points in pixels)."""
    height, width = source.shape[:2]
    region, seed = error_region(source, rendered, points)
    box = bounding_box(region)
    if box is None:
        return Occlusion(None, float("nan"), 0.0, seed)
    box = box.grown(MARGIN_PX, width, height)
    face = hull_mask(points, source.shape[:2])
    inside = box.mask(source.shape[:2])
    covered = float((face & inside).sum()) / max(int(face.sum()), 1)
    rest = face & ~inside
    outside = psnr(source[..., 0], rendered[..., 0], rest) if rest.any() else float("nan")
    return Occlusion(box, outside, covered, seed)


#: The landmarks followed through a tracker gap: brows, nose and eyes (0-based 68-point indices),
#: the points an occluder over the mouth leaves visible.
UPPER_FACE = slice(17, 48)


def fill_tracker_gaps(frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                      max_gap: int = MAX_GAP_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """Landmarks (T, 68, 2) with every run of at most ``max_gap`` untracked frames next to a tracked
    one filled, and the (T,) mask of the frames filled. A tracked frame's points are carried into
    the run by the motion of its upper face (`UPPER_FACE`): pyramidal Lucas-Kanade optical flow from
    frame to frame on luma, then a similarity transform fitted to the flow by RANSAC moves all 68
    points (the mouth's shape comes along: it is what the occluder hides). The encoder has the whole
    clip, so a run between two tracked frames is followed from both ends and the two blended
    linearly by distance (the drift of each ends where the other starts, and the mouth's shape goes
    from the one before to the one after); a run with one tracked end is followed from it alone.
    Following stops where the flow is lost (fewer than 6 points followed)."""
    from codec.conventional.layer import runs

    found = np.asarray(found, bool)
    points = np.array(landmarks, np.float64, copy=True)
    filled = np.zeros(len(found), bool)
    for start, stop in runs(~found):
        if stop - start > max_gap or (start == 0 and stop == len(found)):
            continue
        forward = _carry(frames, points[start - 1], range(start, stop), -1) if start > 0 else {}
        backward = _carry(frames, points[stop], range(stop - 1, start - 1, -1), +1) if stop < len(found) else {}
        for t in range(start, stop):
            if t in forward and t in backward:
                weight = (t - start + 1) / float(stop - start + 1)
                points[t] = (1.0 - weight) * forward[t] + weight * backward[t]
            elif t in forward or t in backward:
                points[t] = forward.get(t, backward.get(t))
            else:
                continue
            filled[t] = True
    return points, filled


def _carry(frames: np.ndarray, points: np.ndarray, order: range, step: int) -> dict[int, np.ndarray]:
    """``points`` carried frame to frame through ``order`` (each frame from the one ``step`` away),
    until the flow is lost: frame -> (68, 2) points."""
    out = {}
    for t in order:
        moved = _follow(frames[t + step][..., 0], frames[t][..., 0], points)
        if moved is None:
            break
        out[t] = points = moved
    return out


def _follow(previous: np.ndarray, current: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """``points`` (68, 2) moved from the ``previous`` to the ``current`` luma frame (see
    `fill_tracker_gaps`), or None when the flow does not follow enough of the upper face."""
    upper = np.ascontiguousarray(points[UPPER_FACE], np.float32).reshape(-1, 1, 2)
    moved, status, _ = cv2.calcOpticalFlowPyrLK(previous, current, upper, None, winSize=(15, 15), maxLevel=2)
    ok = status.ravel() == 1
    if ok.sum() < 6:
        return None
    transform, _ = cv2.estimateAffinePartial2D(upper[ok], moved[ok], method=cv2.RANSAC,
                                               ransacReprojThreshold=2.0)
    if transform is None:
        return None
    return points @ transform[:, :2].T + transform[:, 2]
