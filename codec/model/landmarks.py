"""The 68 facial landmarks of every frame: detected once, then tracked, checked and smoothed.

The codec's shape model is built from these points and every frame's shape parameters are measured
from them, so landmark noise becomes both bits and texture error. This module therefore aims for
points that are (1) on the right face, (2) flagged when they are not, (3) temporally steady, and
(4) cheap enough to run at well over real time.

How a frame is processed (all coordinates are pixels of the full-resolution luma, x right, y down):

* **Detection** - dlib's HOG frontal face detector, run only on the first frame, after a shot
  change, and when the fit is lost. The detector needs faces of at least ~80 px, so small frames
  are upsampled by the detector's pyramid (176x144: ``upsample_num_times=1``) and large frames are
  detected on a downscaled copy (720x528: 0.55x) - see :func:`detector_plan`.
* **Tracking** - otherwise the 68-point predictor is fitted in a box derived from the previous
  frame's landmarks, placed and sized relative to their centroid and RMS radius by one fixed
  :data:`BOX_CALIBRATION`: the average detector box, so that boxes derived from landmarks look to
  the predictor like the detector boxes it was trained on (otherwise tracking drifts in scale).
  The calibration is a constant, not re-measured on each detection: dlib's points depend on the
  box, and single detector boxes scatter by 7% in size, so a per-detection calibration gave two
  tracks of carphone started at different frames landmarks 0.4-0.8 px apart on average (a model
  trained on one track then mis-registers the other's texture).
  The predictor's capture range is only ~10% of the face size, so the face's frame-to-frame motion
  is first measured by phase correlation and the box is moved by it.
* **Canonical crop** - every fit runs on a crop warped so that the box is 128 px wide and upright
  (head roll removed). dlib returns integer landmark positions; on a 50 px face that is a 2% step,
  in the crop it is 0.4 px of a 176x144 frame. Large faces are taken from a 2:1 pyramid level so
  that the warp never has to downscale by more than 1.5x.
* **Fit quality** - the normalised cross-correlation of the (blurred) image sampled on a small grid
  around each landmark, between this frame and the previous one. Grids follow the landmarks, so
  expression changes keep it high (carphone: >= 0.87) while a lost fit, a blank or a noise frame
  drops it (< 0.35). Below :data:`QUALITY_THRESHOLD` the detector is run.
* **Smoothing** - One-Euro filters (Casiez et al., CHI 2012) per coordinate: first-order low-passes
  whose cutoff rises with the coordinate's speed, so still faces are smoothed hard and fast motion
  passes with little lag. The landmark centroid (the face's translation) and the shape (landmarks
  minus centroid) are filtered separately: the centroid is ~8x less noisy than a single point, so
  it can follow fast head motion closely while the shape is still smoothed hard. The filters are
  reset whenever the detector restarts the track.

A frame without a usable face gives ``found=False`` and landmarks that are all NaN: nothing is
invented, and any arithmetic on them visibly propagates the gap.

The smoother is `codec.model.landmark_filters`', the geometry and measures of a set of points
`codec.model.landmark_geometry`'s; this module is the tracker and what it returns.
"""

from __future__ import annotations

import functools
import importlib.util
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from codec.errors import SadmError
from codec.model.exact_image import phase_shift, warp_affine_u8
from codec.model.landmark_filters import (
    DEFAULT_BETA,
    DEFAULT_D_CUTOFF,
    DEFAULT_MIN_CUTOFF,
    DEFAULT_TRANSLATION_BETA,
    OneEuroFilter,
)
from codec.model.landmark_geometry import (
    box_distance,
    detector_plan,
    face_size,
    landmark_box,
    landmark_pose,
    ncc,
    rotation_matrix,
)

N_POINTS = 68
"""Points of the iBUG 300-W markup that dlib's predictor returns."""

QUALITY_THRESHOLD = 0.6
"""Tracked fits with ``quality`` below this are treated as lost and the detector is run.

Measured (tracking forced, shot-change test off): carphone's tracked frames >= 0.87 (also when the
whole frame jumps 60 px); a blank frame 0.0, a noise frame 0.0, a mirrored frame 0.02, a zoomed
view of another part of the clip 0.01, an upside-down frame 0.31."""

DRIFT_THRESHOLD = 0.25
"""Second guard, against slow drift that the frame-to-frame measure cannot see (e.g. a hand moving
slowly over the face): if the landmark appearance correlates less than this with the appearance at
the last detection, the fit counts as lost and its quality is reported as 0. Carphone stays
>= 0.56 over its 4 s (at both 176x144 and 720x528); a noise frame scores 0.07."""

SHOT_CHANGE_THRESHOLD = 0.6
"""A shot change is declared when the best normalised correlation between 40x30 thumbnails of
consecutive frames, over shifts of up to +-5 thumbnail pixels (+-12% of the frame), is below this.
Carphone's camera shake: >= 0.98; the whole frame translated by 25 px at 176x144: 0.86; two
frames 2 s apart: 0.86; a mirrored frame 0.2; a blank frame 0.0."""


REFERENCE_FACE_PX = 50.0
"""Face size (square root of the area of the landmarks' bounding box, pixels) for which the beta
coefficients are stated; carphone's face is ~49 px."""

_CANON_BOX = 128  # side of the predictor's box inside the canonical crop, px
_CANON_CROP = 256  # side of the canonical crop, px (the box plus a margin of half a box each side)
_MAX_DOWNSCALE = 1.5  # the crop warp may downscale at most this much; beyond, use a pyramid level


_MAX_CANDIDATES = 8  # faces considered when several are detected
_GEOMETRY_STEPS = (1 / 64, 1 / 64, 1 / 4096)  # crop centre (px), side (px), roll (rad) snapped to these
_PC_SIZE = 64  # side of the crops that phase correlation compares, px
_PC_MIN_SHIFT = 1.0  # measured shifts below this (canonical-crop px) are ignored as noise
_SAMPLE_BLUR = 2.0  # Gaussian sigma applied to the crop before sampling, canonical-crop px
_THUMB_SIZE = (40, 30)  # (w, h) of the shot-change thumbnail, px
_THUMB_MARGIN = 5  # the shot-change search covers shifts of up to this many thumbnail px


# Sampling grid around each landmark for the fit-quality correlation, in units of the face's RMS
# landmark radius (about a third of the face width): 3x3 points, 0.12 radius apart.
_GRID = np.array([(gx, gy) for gy in (-0.12, 0.0, 0.12) for gx in (-0.12, 0.0, 0.12)])


# ---------------------------------------------------------------------------------------------
# models


def predictor_path() -> str:
    """Path of dlib's 68-point predictor file shipped by the ``face-recognition-models`` package.

    Found through the import system without importing the package (its ``__init__`` imports
    ``pkg_resources``, which recent setuptools no longer ship). Nothing is ever downloaded.
    """
    try:
        spec = importlib.util.find_spec("face_recognition_models")
    except (ImportError, ValueError):
        spec = None
    if spec is None or spec.origin is None:
        raise SadmError(
            "the 68-point landmark model is not installed: pip install face-recognition-models"
        )
    path = os.path.join(
        os.path.dirname(spec.origin), "models", "shape_predictor_68_face_landmarks.dat"
    )
    if not os.path.isfile(path):
        raise SadmError(f"{path}: landmark model file missing; reinstall face-recognition-models")
    return path


@functools.lru_cache(maxsize=1)
def _models():
    """The detector and the predictor, loaded once per process (the predictor is ~100 MB, 1 s)."""
    try:
        import dlib
    except ImportError as err:
        raise SadmError(f"dlib is not installed ({err}): pip install dlib-bin") from None
    path = predictor_path()
    try:
        predictor = dlib.shape_predictor(path)
    except RuntimeError as err:
        raise SadmError(f"{path}: cannot load landmark model: {err}") from None
    return dlib, dlib.get_frontal_face_detector(), predictor


def preload() -> None:
    """Load dlib's detector and predictor now (1 s), not at the first frame tracked: a live sender
    that will track later (enrolment, `codec.live.enrol_sender`) does it before it starts sending."""
    _models()


# ---------------------------------------------------------------------------------------------
# results


@dataclass
class TrackResult:
    """Landmarks of one frame.

    ``landmarks`` is (68, 2) float64, x, y in pixels of the frame, smoothed if the tracker smooths;
    all NaN when ``found`` is False. ``raw_landmarks`` is the unsmoothed fit (NaN likewise).
    ``detected`` says the full face detector ran on this frame (whether or not it found a face).
    ``quality`` in [0, 1]: for tracked frames the landmark-appearance correlation with the previous
    frame (see :data:`QUALITY_THRESHOLD`); 1.0 on frames where the detector started the track;
    for ``found=False`` frames the quality of the rejected fit, or 0 if none was tried.
    ``shot_change`` says this frame was judged to start a new shot.
    """

    landmarks: np.ndarray
    found: bool
    detected: bool
    quality: float
    raw_landmarks: np.ndarray
    shot_change: bool = False


@dataclass
class TrackedLandmarks:
    """Landmarks of a clip: ``landmarks`` and ``raw_landmarks`` (N, 68, 2) float64 pixels (NaN
    where not found), ``found``, ``detected``, ``shot_change`` (N,) bool, ``quality`` (N,) float64
    in [0, 1]. Fields mean the same as in :class:`TrackResult`."""

    landmarks: np.ndarray
    found: np.ndarray
    detected: np.ndarray
    quality: np.ndarray
    raw_landmarks: np.ndarray
    shot_change: np.ndarray

    def __len__(self) -> int:
        return len(self.found)


# ---------------------------------------------------------------------------------------------
# the tracker


class _Frame:
    """One luma frame (a private C-contiguous copy) and its 2:1 pyramid levels, made on demand."""

    def __init__(self, luma: np.ndarray) -> None:
        # A copy, because callers may reuse their buffer for the next frame; C order, because
        # dlib 20 reads non-contiguous arrays wrongly (detections vanish once a predictor exists).
        self.levels = [np.array(luma, dtype=np.uint8, order="C", copy=True)]
        self._thumb: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.levels[0].shape

    def level(self, n: int) -> np.ndarray:
        while len(self.levels) <= n:
            self.levels.append(cv2.pyrDown(self.levels[-1]))
        return self.levels[n]

    def thumb(self) -> np.ndarray:
        if self._thumb is None:
            self._thumb = cv2.resize(self.levels[0], _THUMB_SIZE, interpolation=cv2.INTER_AREA).astype(
                np.float32
            )
        return self._thumb


@dataclass(frozen=True)
class BoxCalibration:
    """A detector box relative to the landmarks fitted in it: ``offset`` (x, y) of the box centre
    from the landmark centroid, in the face's (roll-removed) axes and units of the RMS landmark
    radius; ``size`` = box side / RMS radius."""

    offset: tuple[float, float]
    size: float


BOX_CALIBRATION = BoxCalibration(offset=(0.0, -0.22), size=2.69)
"""The box tracked fits use: the detector's average. `tools.landmark_bench` measures it
(`detector_box_calibration` on every frame, median per run) on carphone at 176x144 and 720x528,
each also mirrored: offset x -0.08..+0.04 (mirroring flips its sign, so 0 by symmetry), y
-0.27..-0.17 (mean -0.21; -0.22 with a 352x288 run as well), size 2.63..2.74 (mean 2.69). Single
detections scatter about these by 0.09, 0.09 and 0.13-0.19 (standard deviations)."""


class _Crop:
    """A canonical crop: the box ``centre`` (px), ``side`` (px), ``theta`` (rad) of the frame,
    warped to a _CANON_CROP square with the box _CANON_BOX px wide and upright in its middle.

    The geometry is snapped to a grid (`_GEOMETRY_STEPS`) and the crop the predictor sees is
    resampled bit-exactly (`codec.model.exact_image`), so that the same landmarks come out on every CPU:
    the predictor's trees turn a one-level pixel difference into up to a pixel of landmark motion,
    and the motion estimate that places the box differs between machines in its last bits.
    """

    def __init__(self, frame: _Frame, centre: np.ndarray, side: float, theta: float) -> None:
        centre_step, side_step, theta_step = _GEOMETRY_STEPS
        centre = np.round(np.asarray(centre, np.float64) / centre_step) * centre_step
        side = round(float(side) / side_step) * side_step
        theta = round(float(theta) / theta_step) * theta_step
        self.centre = centre
        self.side = side
        self.A = (_CANON_BOX / side) * rotation_matrix(-theta)  # frame px -> crop px, linear part
        mid = (_CANON_CROP - _CANON_BOX) // 2 + (_CANON_BOX - 1) / 2.0
        self.t = np.array([mid, mid]) - self.A @ centre
        self._frame = frame
        self._image: np.ndarray | None = None

    def _resample(self, frame: _Frame, scale: float = 1.0) -> np.ndarray:
        """``frame`` through this crop's geometry at ``scale`` times the canonical size, bit-exact,
        from the pyramid level that keeps the downscale under _MAX_DOWNSCALE."""
        level = 0
        while self.side / 2**level > _MAX_DOWNSCALE * _CANON_BOX * scale and level < 6:
            level += 1
        # Pixel i of pyramid level n sits at frame pixel 2**n * i, so scale A to the level's grid;
        # canonical pixel i covers scaled pixel (i - offset) * scale, as an area average would.
        offset = 0.5 * (1.0 / scale - 1.0)
        matrix = np.hstack([self.A * 2.0**level * scale, ((self.t - offset) * scale)[:, None]])
        size = round(_CANON_CROP * scale)
        return warp_affine_u8(frame.level(level), matrix, (size, size))

    @property
    def image(self) -> np.ndarray:
        """The crop as the predictor sees it: bit-exact on every machine (made once, on demand)."""
        if self._image is None:
            self._image = self._resample(self._frame)
        return self._image

    def motion_patch(self, frame: _Frame) -> np.ndarray:
        """``frame`` through this crop's geometry at a quarter of its size (_PC_SIZE px square, from
        the pyramid level that keeps the downscale under _MAX_DOWNSCALE), bit-exact: what the
        motion estimate compares."""
        return self._resample(frame, _PC_SIZE / _CANON_CROP)

    def to_frame(self, u: np.ndarray) -> np.ndarray:
        return (u - self.t) @ np.linalg.inv(self.A).T

    def fit(self) -> tuple[np.ndarray, np.ndarray]:
        """Run the predictor in the crop's box: landmarks in (crop px, frame px)."""
        dlib, _, predictor = _models()
        lo = (_CANON_CROP - _CANON_BOX) // 2
        shape = predictor(self.image, dlib.rectangle(lo, lo, lo + _CANON_BOX - 1, lo + _CANON_BOX - 1))
        u = np.array([(p.x, p.y) for p in shape.parts()], dtype=np.float64)
        return u, self.to_frame(u)

    def samples(self, u: np.ndarray) -> np.ndarray:
        """Blurred crop intensities on the quality grid around each landmark (crop px ``u``)."""
        _, radius, theta = landmark_pose(u)
        offsets = radius * _GRID @ rotation_matrix(theta).T
        pts = (u[:, None, :] + offsets[None]).reshape(1, -1, 2).astype(np.float32)
        blurred = cv2.GaussianBlur(self.image, (0, 0), _SAMPLE_BLUR).astype(np.float32)
        return cv2.remap(
            blurred, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        ).ravel().astype(np.float64)


def _shot_similarity(prev: np.ndarray, cur: np.ndarray) -> float:
    """Best normalised correlation of ``prev``'s centre with ``cur`` over small shifts (see
    :data:`SHOT_CHANGE_THRESHOLD`); 0 when either is flat."""
    m = _THUMB_MARGIN
    template = prev[m:-m, m:-m]
    if template.std() < 1e-3 or cur.std() < 1e-3:
        return 0.0
    result = cv2.matchTemplate(cur, template, cv2.TM_CCOEFF_NORMED)
    return float(np.nan_to_num(result, nan=0.0, posinf=0.0, neginf=0.0).max())


class LandmarkTracker:
    """Track one person's 68 landmarks through a video, one luma frame at a time.

    ``smooth``: One-Euro smoothing of the output (``fps`` in frames/s, ``min_cutoff`` and
    ``d_cutoff`` in Hz, ``beta`` for the shape and ``translation_beta`` for the centroid in Hz per
    px/s for a :data:`REFERENCE_FACE_PX` face; see :data:`DEFAULT_BETA`). Tracking itself always
    works from the unsmoothed fit, so smoothing never makes the tracker lag.
    ``reference_box``: ``(left, top, right, bottom)`` pixels, the expected bounding box of the
    person's landmarks (see :func:`landmark_box`), e.g. from a trained model; when the detector
    restarts a track after a shot change it picks the face that best matches it. Otherwise the
    face nearest (position and size) to the last tracked one is kept, and on the very first
    detection the largest face.
    ``quality_threshold``, ``shot_threshold``: see :data:`QUALITY_THRESHOLD`,
    :data:`SHOT_CHANGE_THRESHOLD`. ``detect_every_frame`` runs the detector on every frame (and
    fits in its box) - the slow baseline that tracking replaces.

    ``detector_runs`` and ``frames`` count detector runs and frames since the last :meth:`reset`.
    """

    def __init__(
        self,
        *,
        smooth: bool = True,
        fps: float = 30.0,
        min_cutoff: float = DEFAULT_MIN_CUTOFF,
        beta: float = DEFAULT_BETA,
        d_cutoff: float = DEFAULT_D_CUTOFF,
        translation_beta: float = DEFAULT_TRANSLATION_BETA,
        reference_box: Sequence[float] | None = None,
        quality_threshold: float = QUALITY_THRESHOLD,
        shot_threshold: float = SHOT_CHANGE_THRESHOLD,
        detect_every_frame: bool = False,
    ) -> None:
        if reference_box is not None:
            reference_box = tuple(float(v) for v in reference_box)
            if len(reference_box) != 4 or not (
                reference_box[2] > reference_box[0] and reference_box[3] > reference_box[1]
            ):
                raise ValueError("reference_box must be (left, top, right, bottom) with right > left, bottom > top")
        self.smooth = smooth
        self.fps = float(fps)
        self.reference_box = reference_box
        self.quality_threshold = quality_threshold
        self.shot_threshold = shot_threshold
        self.detect_every_frame = detect_every_frame
        self._shape_filter = OneEuroFilter(fps, min_cutoff, beta, d_cutoff)
        self._centre_filter = OneEuroFilter(fps, min_cutoff, translation_beta, d_cutoff)
        _models()  # fail early (SadmError) if the models are unusable
        self.reset()

    def reset(self) -> None:
        """Forget everything about past frames (the next frame runs the detector)."""
        self._prev: _Frame | None = None
        self._raw: np.ndarray | None = None  # last accepted unsmoothed fit, None when lost
        self._last_box: tuple[float, float, float, float] | None = None  # of the last found face
        self._prev_samples: np.ndarray | None = None
        self._ref_samples: np.ndarray | None = None
        self._face_px = REFERENCE_FACE_PX
        self._reset_filters()
        self.detector_runs = 0
        self.frames = 0

    # -- detection ----------------------------------------------------------------------------

    def _detect(self, frame: _Frame) -> list[tuple[np.ndarray, float]]:
        """Detector boxes as (centre px, side px), largest first."""
        _, detector, _ = _models()
        h, w = frame.shape
        factor, upsample = detector_plan(h, w)
        image = frame.levels[0]
        if factor != 1.0:
            size = (max(1, round(w * factor)), max(1, round(h * factor)))
            image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            fx, fy = size[0] / w, size[1] / h
        else:
            fx = fy = 1.0
        rects, _, _ = detector.run(image, upsample, 0.0)
        self.detector_runs += 1
        boxes = []
        for r in rects:
            # pixel centres: frame x = (resized x + 0.5) / f - 0.5
            cx = ((r.left() + r.right()) / 2 + 0.5) / fx - 0.5
            cy = ((r.top() + r.bottom()) / 2 + 0.5) / fy - 0.5
            side = math.sqrt(r.width() / fx * r.height() / fy)
            boxes.append((np.array([cx, cy]), side))
        boxes.sort(key=lambda b: -b[1])
        return boxes[:_MAX_CANDIDATES]

    def _acquire(self, frame: _Frame, anchor) -> tuple[np.ndarray, _Crop, np.ndarray] | None:
        """Detect, fit every candidate, keep the best match to ``anchor`` (a landmark box, or None
        for the largest face). Returns (landmarks, crop, crop landmarks)."""
        boxes = self._detect(frame)
        if not boxes:
            return None
        best = None
        for centre, side in boxes:
            crop = _Crop(frame, centre, side, 0.0)
            u, x = crop.fit()
            cost = 0.0 if anchor is None else box_distance(landmark_box(x), anchor)
            if best is None or cost < best[0]:
                best = (cost, x, crop, u)
            if anchor is None:
                break  # largest face
        _, x, crop, u = best
        return x, crop, u

    # -- tracking -----------------------------------------------------------------------------

    def _follow(self, frame: _Frame) -> tuple[np.ndarray, _Crop, np.ndarray]:
        """Fit in the calibrated box of the previous landmarks, moved by the measured motion."""
        c, r, th = landmark_pose(self._raw)
        side = r * BOX_CALIBRATION.size
        centre = c + r * (rotation_matrix(th) @ np.asarray(BOX_CALIBRATION.offset))
        crop = _Crop(frame, centre, side, th)
        if self._prev is not None and self._prev.shape == frame.shape:
            dx, dy = phase_shift(crop.motion_patch(self._prev), crop.motion_patch(frame))
            shift = np.array([dx, dy]) * (_CANON_CROP / _PC_SIZE)
            if math.hypot(*shift) > _PC_MIN_SHIFT:
                centre = centre + np.linalg.solve(crop.A, shift)
                crop = _Crop(frame, centre, side, th)
        u, x = crop.fit()
        return x, crop, u

    def track(self, luma: np.ndarray) -> TrackResult:
        """Landmarks of the next frame: ``luma`` is the frame's (H, W) uint8 luma (Y of YCrCb)."""
        luma = np.asarray(luma)
        if luma.ndim != 2 or luma.dtype != np.uint8 or min(luma.shape) < 16:
            raise ValueError(f"luma must be a 2-D uint8 image of at least 16x16, got {luma.dtype} {luma.shape}")
        frame = _Frame(luma)
        self.frames += 1
        shot = self._prev is not None and (
            self._prev.shape != frame.shape
            or _shot_similarity(self._prev.thumb(), frame.thumb()) < self.shot_threshold
        )
        if shot:
            self._raw = None

        # 1. Track from the previous fit, unless there is none (first frame, lost, new shot).
        fit = None
        quality = 0.0
        if self._raw is not None and not self.detect_every_frame:
            x, crop, u = self._follow(frame)
            samples = crop.samples(u)
            quality = min(1.0, max(0.0, ncc(samples, self._prev_samples)))
            if ncc(samples, self._ref_samples) < DRIFT_THRESHOLD:
                quality = 0.0
            if quality >= self.quality_threshold:
                fit = x, samples

        # 2. Otherwise detect. Which face: after a cut the caller's reference (if any) says more
        # than where the last shot's face was; within a shot, the last face is the best guess.
        detected = fit is None
        if detected:
            restart = self._raw is None or not self.detect_every_frame
            after_cut = shot or self._last_box is None
            anchor = (self.reference_box or self._last_box) if after_cut else self._last_box
            got = self._acquire(frame, anchor)
            if got is not None:
                x, crop, u = got
                samples = crop.samples(u)
                if restart or self._ref_samples is None:
                    self._ref_samples = samples
                    self._reset_filters()
                    self._face_px = face_size(x)
                quality = 1.0
                fit = x, samples

        self._prev = frame
        if fit is None:
            self._raw = None
            self._prev_samples = None
            self._reset_filters()
            nan = np.full((N_POINTS, 2), np.nan)
            return TrackResult(nan, False, detected, float(quality), nan.copy(), shot)

        x, self._prev_samples = fit
        self._raw = x
        self._last_box = landmark_box(x)
        out = self._smoothed(x) if self.smooth else x.copy()
        return TrackResult(out, True, detected, float(quality), x.copy(), shot)

    def _reset_filters(self) -> None:
        self._shape_filter.reset()
        self._centre_filter.reset()

    def _smoothed(self, x: np.ndarray) -> np.ndarray:
        scale = REFERENCE_FACE_PX / self._face_px
        centre = x.mean(axis=0)
        return self._centre_filter(centre, scale) + self._shape_filter(x - centre, scale)


# ---------------------------------------------------------------------------------------------
# whole clips and measurements


def track_frames(
    lumas: Sequence[np.ndarray] | np.ndarray,
    fps: float,
    *,
    smooth: bool = True,
    progress: bool = False,
    reference_box: Sequence[float] | None = None,
    detect_every_frame: bool = False,
) -> TrackedLandmarks:
    """Track landmarks through a clip of (H, W) uint8 luma frames shown at ``fps`` frames/s.

    ``progress`` reports progress on stderr (`codec.progress`: a bar on a terminal, a line every
    few seconds otherwise). Other arguments as in
    :class:`LandmarkTracker`.
    """
    tracker = LandmarkTracker(
        smooth=smooth, fps=fps, reference_box=reference_box, detect_every_frame=detect_every_frame
    )
    n = len(lumas)
    marks = np.full((n, N_POINTS, 2), np.nan)
    raw = np.full((n, N_POINTS, 2), np.nan)
    found = np.zeros(n, dtype=bool)
    detected = np.zeros(n, dtype=bool)
    shot = np.zeros(n, dtype=bool)
    quality = np.zeros(n)
    frames = lumas
    if progress:
        from codec.progress import progress as report

        frames = report(lumas, n, "landmarks")
    for i, luma in enumerate(frames):
        res = tracker.track(luma)
        marks[i], raw[i] = res.landmarks, res.raw_landmarks
        found[i], detected[i], shot[i], quality[i] = res.found, res.detected, res.shot_change, res.quality
    return TrackedLandmarks(marks, found, detected, quality, raw, shot)


def detector_box_calibration(luma: np.ndarray) -> BoxCalibration | None:
    """Where the detector's box lies relative to the landmarks fitted in it, on one (H, W) uint8
    luma frame (its largest face); None when no face is found. `BOX_CALIBRATION` is the average."""
    tracker = LandmarkTracker(smooth=False)
    got = tracker._acquire(_Frame(np.ascontiguousarray(luma)), None)
    if got is None:
        return None
    x, crop, _ = got
    c, r, th = landmark_pose(x)
    offset = rotation_matrix(-th) @ (crop.centre - c) / r
    return BoxCalibration(offset=(float(offset[0]), float(offset[1])), size=float(crop.side / r))
