"""Landmark tracking on carphone and on synthetic clips made from it (codec/model/landmarks.py).

Speed is not tested here (timing tests flake); ``python3 -m tools.landmark_bench`` prints it.
"""

from __future__ import annotations

import importlib.util

import cv2
import numpy as np
import pytest

from codec.errors import SadmError
from codec.model import landmarks as lm
from codec.model.landmark_geometry import jitter
from tests.expected_figures import below
from tools.landmark_bench import (
    CLIP_FPS,
    delay_frames,
    fast_trajectory,
    load_lumas,
    still_clip,
    translate,
)


@pytest.fixture(scope="module")
def lumas() -> np.ndarray:
    return load_lumas()


@pytest.fixture(scope="module")
def tracked(lumas):
    return lm.track_frames(lumas, CLIP_FPS)


def _carphone_width(lumas) -> int:
    return lumas.shape[2]


# -- the models --------------------------------------------------------------------------------


def test_predictor_path_points_at_the_shipped_model():
    path = lm.predictor_path()
    assert path.endswith("shape_predictor_68_face_landmarks.dat")


def test_missing_model_package_is_a_one_line_sadm_error(monkeypatch):
    real = importlib.util.find_spec

    def fake(name, *args, **kwargs):
        return None if name == "face_recognition_models" else real(name, *args, **kwargs)

    monkeypatch.setattr(importlib.util, "find_spec", fake)
    with pytest.raises(SadmError) as err:
        lm.predictor_path()
    assert "\n" not in str(err.value) and "face-recognition-models" in str(err.value)


# -- carphone ----------------------------------------------------------------------------------


def test_face_found_on_every_frame_with_few_detector_runs(tracked):
    assert tracked.landmarks.shape == (120, 68, 2) and tracked.landmarks.dtype == np.float64
    assert tracked.found.all()
    assert tracked.detected[0]
    assert tracked.detected.sum() <= 3
    assert not tracked.shot_change.any()
    assert np.isfinite(tracked.landmarks).all()


def test_quality_is_high_on_tracked_frames(tracked):
    q = tracked.quality
    assert ((q >= 0) & (q <= 1)).all()
    assert q[~tracked.detected].min() >= lm.QUALITY_THRESHOLD + 0.1


def test_tracking_agrees_with_plain_dlib_detect_every_frame(lumas, tracked):
    """Independent of the module's crops: dlib's own detector box and predictor on each frame."""
    dlib, detector, predictor = lm._models()
    errors = []
    for luma, marks in zip(lumas, tracked.raw_landmarks, strict=True):
        image = np.ascontiguousarray(luma)
        rects = detector(image, 1)
        if len(rects) != 1:
            continue
        shape = predictor(image, rects[0])
        ref = np.array([(p.x, p.y) for p in shape.parts()], dtype=np.float64)
        errors.append(np.linalg.norm(marks - ref, axis=1).mean())
    assert len(errors) >= 100  # dlib misses a few late frames (head tilted)
    assert np.mean(errors) < 1.5
    assert np.max(errors) < 5.0


def test_tracking_agrees_with_the_detect_every_frame_mode(lumas, tracked):
    base = lm.track_frames(lumas, CLIP_FPS, smooth=False, detect_every_frame=True)
    assert base.detected.all()
    ok = base.found & tracked.found
    assert ok.sum() >= 110
    err = np.linalg.norm(base.landmarks[ok] - tracked.raw_landmarks[ok], axis=2).mean(axis=1)
    assert err.mean() < 1.5


def test_tracks_started_on_different_frames_agree(lumas, tracked):
    """A model trained on one track must fit another: the box convention may not depend on which
    detection started the track. (With a box calibrated on each detection, tracks of carphone
    started at frames 24, 48, 72 and 96 disagreed with the whole-clip track by 0.42-0.82 px on
    average; with the fixed calibration 0.29-0.33 px.)"""
    for start in (24, 48, 72, 96):
        fresh = lm.track_frames(lumas[start:], CLIP_FPS, smooth=False)
        ok = fresh.found & tracked.found[start:]
        assert ok.sum() >= 0.9 * len(ok)
        gap = np.linalg.norm(fresh.raw_landmarks[ok] - tracked.raw_landmarks[start:][ok], axis=2).mean()
        assert gap < below("landmarks.restart_gap_px"), (start, gap)


def test_detector_box_calibration_is_near_the_tracker_constant(lumas):
    boxes = [lm.detector_box_calibration(luma) for luma in lumas[::10]]
    values = np.array([[*b.offset, b.size] for b in boxes if b is not None])
    assert len(values) >= 10
    expected = np.array([*lm.BOX_CALIBRATION.offset, lm.BOX_CALIBRATION.size])
    assert np.all(np.abs(np.median(values, axis=0) - expected) < [0.1, 0.1, 0.15])
    assert lm.detector_box_calibration(np.full((144, 176), 128, np.uint8)) is None


def test_smoothing_reduces_jitter(lumas, tracked):
    assert jitter(tracked.landmarks) < 0.75 * jitter(tracked.raw_landmarks)
    still = lm.track_frames(still_clip(lumas[0], 40), CLIP_FPS)
    assert still.found.all() and still.detected.sum() == 1
    assert jitter(still.landmarks) < 0.4 * jitter(still.raw_landmarks)


def test_unsmoothed_output_is_the_raw_fit(lumas, tracked):
    raw = lm.track_frames(lumas[:20], CLIP_FPS, smooth=False)
    np.testing.assert_allclose(raw.landmarks, raw.raw_landmarks)
    np.testing.assert_allclose(raw.raw_landmarks, tracked.raw_landmarks[:20])


# -- fast motion -------------------------------------------------------------------------------


@pytest.mark.parametrize(("amplitude", "freq"), [(25.0, 1.5), (15.0, 3.0)])
def test_fast_translation_is_followed_without_big_lag(lumas, amplitude, freq):
    shifts = fast_trajectory(75, CLIP_FPS, amplitude, freq=freq)
    assert np.abs(np.diff(shifts, axis=0)).max() > 7  # px per frame: ~15% of the face width
    frames = translate(lumas[0], shifts)
    for smooth, rms_bound, max_bound in ((False, 0.6, 1.5), (True, 1.2, 4.0)):
        res = lm.track_frames(frames, CLIP_FPS, smooth=smooth)
        assert res.found.all() and res.detected.sum() == 1
        centre = res.landmarks.mean(axis=1)
        truth = res.raw_landmarks[0].mean(axis=0) + shifts - shifts[0]
        err = np.linalg.norm(centre - truth, axis=1)
        assert np.sqrt(np.mean(err**2)) < rms_bound
        assert err.max() < max_bound
        assert abs(delay_frames(centre, truth)) <= 0.25


# -- no face, several faces, shot changes ------------------------------------------------------


@pytest.mark.parametrize("kind", ["blank", "noise"])
@pytest.mark.parametrize("shot_test", [True, False])
def test_frame_without_face_is_flagged_not_invented(lumas, kind, shot_test):
    rng = np.random.default_rng(3)
    bad = np.full_like(lumas[0], 128) if kind == "blank" else rng.integers(0, 256, lumas[0].shape, dtype=np.uint8)
    # shot_threshold=-1 turns the shot-change test off, so the loss must be caught by the quality
    tracker = lm.LandmarkTracker(shot_threshold=lm.SHOT_CHANGE_THRESHOLD if shot_test else -1.0)
    for luma in lumas[:5]:
        assert tracker.track(luma).found
    res = tracker.track(bad)
    assert not res.found and res.detected
    assert np.isnan(res.landmarks).all() and np.isnan(res.raw_landmarks).all()
    assert res.quality < lm.QUALITY_THRESHOLD
    again = tracker.track(lumas[6])
    assert again.found and again.detected


def _two_faces(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.hstack([left, right]))


def _enlarged(luma: np.ndarray, factor: float = 1.15) -> np.ndarray:
    """The frame zoomed about its centre (a second, larger face for the other half)."""
    h, w = luma.shape
    big = cv2.resize(luma, None, fx=factor, fy=factor, interpolation=cv2.INTER_CUBIC)
    top, left = (big.shape[0] - h) // 2, (big.shape[1] - w) // 2
    return big[top : top + h, left : left + w]


def test_second_face_does_not_steal_the_track(lumas):
    """A larger second face appears; after a lost frame the detector must re-pick the first."""
    w = _carphone_width(lumas)
    filler = np.full_like(lumas[0], 100)
    frames = [_two_faces(lumas[i], filler) for i in range(5)]
    frames += [_two_faces(lumas[i], _enlarged(lumas[i])) for i in range(5, 10)]
    frames += [np.full((144, 2 * w), 128, np.uint8)]  # lost: forces a detection with two faces
    frames += [_two_faces(lumas[i], _enlarged(lumas[i])) for i in range(11, 15)]
    res = lm.track_frames(np.stack(frames), CLIP_FPS)
    assert not res.found[10] and res.detected[11]
    x = res.landmarks[..., 0]
    ok = res.found
    assert ok.sum() == 14
    assert (x[ok] < w).all()  # every point stays on the left-hand face


def test_reference_box_picks_the_matching_face(lumas):
    w = _carphone_width(lumas)
    frames = np.stack([_two_faces(lumas[i], _enlarged(lumas[i])) for i in range(4)])
    alone = lm.track_frames(lumas[:1], CLIP_FPS, smooth=False).landmarks[0]
    left = lm.landmark_box(alone)
    right = (left[0] + w, left[1], left[2] + w, left[3])
    for ref, on_left in ((left, True), (right, False)):
        res = lm.track_frames(frames, CLIP_FPS, reference_box=ref)
        assert res.found.all()
        cx = res.landmarks[..., 0].mean(axis=1)
        assert ((cx < w) == on_left).all()
    # without a reference the largest face is taken
    res = lm.track_frames(frames, CLIP_FPS)
    assert (res.landmarks[..., 0].mean(axis=1) > w).all()


def test_shot_change_triggers_redetection(lumas):
    frames = np.stack([*lumas[:8], np.ascontiguousarray(lumas[8][:, ::-1]), *lumas[9:14]])
    res = lm.track_frames(frames, CLIP_FPS)
    assert res.found.all()
    assert res.shot_change[8] and res.detected[8]
    assert res.shot_change[9] and res.detected[9]  # and the cut back
    assert res.detected.sum() == 3 and res.shot_change.sum() == 2
    # the mirrored frame's face is mirrored: the tracker did re-fit, not carry the old points
    w = lumas.shape[2]
    mirrored = (w - 1) - res.raw_landmarks[8][:, 0]
    assert np.abs(np.sort(mirrored) - np.sort(res.raw_landmarks[7][:, 0])).mean() < 4.0


# -- the tracker object ------------------------------------------------------------------------


def test_reset_forgets_the_track(lumas):
    tracker = lm.LandmarkTracker()
    first = tracker.track(lumas[0])
    assert tracker.track(lumas[1]).detected is False
    tracker.reset()
    again = tracker.track(lumas[0])
    assert again.detected and again.found
    np.testing.assert_allclose(again.landmarks, first.landmarks)


def test_large_frames_are_tracked(lumas):
    big = np.stack([cv2.resize(y, (720, 528), interpolation=cv2.INTER_CUBIC) for y in lumas[:20]])
    res = lm.track_frames(big, CLIP_FPS)
    assert res.found.all() and res.detected.sum() == 1
    small = lm.track_frames(lumas[:20], CLIP_FPS, smooth=False)
    scale = np.array([720 / 176, 528 / 144])
    err = np.linalg.norm(res.raw_landmarks / scale - small.raw_landmarks, axis=2).mean()
    assert err < 1.5  # carphone pixels


def test_bad_input_is_rejected(lumas):
    tracker = lm.LandmarkTracker()
    with pytest.raises(ValueError):
        tracker.track(np.zeros((144, 176, 3), np.uint8))
    with pytest.raises(ValueError):
        tracker.track(lumas[0].astype(np.float32))
    with pytest.raises(ValueError):
        lm.LandmarkTracker(reference_box=(10, 10, 5, 20))


def test_non_contiguous_luma_works(lumas):
    """dlib 20 misreads strided arrays; the tracker must copy them (frame[..., 0] is strided)."""
    ycc = np.stack([lumas[0]] * 3, axis=-1)
    res = lm.LandmarkTracker(smooth=False).track(ycc[..., 0])
    ref = lm.LandmarkTracker(smooth=False).track(lumas[0])
    assert res.found
    np.testing.assert_allclose(res.landmarks, ref.landmarks)
