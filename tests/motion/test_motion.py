"""Camera motion (codec.motion): the estimate recovers a known affine on a synthetic scene, the
layer's coding round-trips exactly, damage and featureless input fall back without a crash."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bitstream.layout import BACKGROUND
from codec.motion.coding import (
    N_PARAMS,
    STEP_PX,
    MotionDecoder,
    affine_to_displacements,
    affine_to_point_displacements,
    control_offsets,
    displacements_to_affine,
    encode_layer,
    point_displacements_to_affine,
)
from codec.motion.estimate import background_mask, estimate_motion, warp_plate

W, H = 176, 144


def scene(seed: int = 0) -> np.ndarray:
    """A textured luma image (H, W) uint8: smoothed noise plus a few shapes, like a room."""
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 2.0)
    image = cv2.normalize(image, None, 20, 235, cv2.NORM_MINMAX)
    cv2.rectangle(image, (20, 20), (60, 70), 250, -1)
    cv2.circle(image, (130, 100), 18, 10, -1)
    return np.clip(image, 0, 255).astype(np.uint8)


def head() -> np.ndarray:
    """A band polygon (27, 2) in the middle of the frame, standing in for the head."""
    angles = np.linspace(0, 2 * np.pi, 27, endpoint=False)
    return np.stack([88 + 25 * np.cos(angles), 72 + 32 * np.sin(angles)], 1)


def known_affine(angle_deg: float = 0.8, shift=(2.3, -1.6), scale: float = 1.01) -> np.ndarray:
    return cv2.getRotationMatrix2D((W / 2, H / 2), angle_deg, scale) + np.array([[0, 0, shift[0]], [0, 0, shift[1]]])


def test_estimate_recovers_a_known_affine_outside_the_head():
    plate = scene()
    truth = known_affine()
    frame = warp_plate(plate, truth).copy()
    cv2.fillPoly(frame, [np.round(head()).astype(np.int32)], 128)  # a head the fit must ignore
    mask = background_mask((H, W), head())
    estimate = estimate_motion(plate, frame, mask)
    assert estimate is not None
    error = affine_to_displacements(estimate, W, H) - affine_to_displacements(truth, W, H)
    assert np.abs(error).max() < 0.25, error  # corners within a quarter pixel (the shift is 2.3 px)


def test_estimate_refuses_a_featureless_scene_and_a_head_filling_the_frame():
    flat = np.full((H, W), 120, np.uint8)
    assert estimate_motion(flat, flat, background_mask((H, W), head())) is None
    plate = scene()
    whole = np.array([[-10, -10], [W + 10, -10], [W + 10, H + 10], [-10, H + 10]], float)
    assert estimate_motion(plate, plate, background_mask((H, W), whole)) is None


def test_estimate_refuses_a_scene_with_nothing_static():
    plate, other = scene(0), scene(1)  # the frame shows another scene altogether
    estimate = estimate_motion(plate, other, background_mask((H, W), head()))
    if estimate is not None:  # ECC may converge on noise; it must not then be worse than no motion
        diff = lambda a: np.mean((warp_plate(plate, a).astype(float) - other) ** 2)  # noqa: E731
        assert diff(estimate) < diff(np.eye(2, 3))


def test_corner_displacements_fix_the_affine():
    truth = known_affine(1.5, (-3.0, 4.0), 0.98)
    back = displacements_to_affine(affine_to_displacements(truth, W, H), W, H)
    assert np.allclose(back, truth, atol=1e-9)


def test_body_point_displacements_fix_the_affine():
    points = np.array([[12.0, 90.0], [160.0, 90.0], [12.0, 144.0]])
    truth = known_affine(2.0, (1.5, -2.5), 1.02)
    moved = affine_to_point_displacements(truth, points)
    assert np.allclose(points + moved.reshape(3, 2), points @ truth[:, :2].T + truth[:, 2])
    assert np.allclose(point_displacements_to_affine(moved, points), truth, atol=1e-9)
    assert np.array_equal(point_displacements_to_affine(np.zeros(6), points), np.eye(2, 3))


def drift(n: int, seed: int = 2) -> np.ndarray:
    """A smooth handheld drift (n, 12) of the camera's and the body's corner displacements, pixels."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(0, 0.4, (n, N_PARAMS)), axis=0) + np.array([3, -2, 4, -1, 2, -3, 1, 0, 1, 0, 2, 1])


def test_layer_round_trip_matches_the_encoders_reconstruction():
    n, per_item, period = 47, 10, 30
    target = drift(n)
    valid = np.ones((n, N_PARAMS), bool)
    valid[17] = False  # an estimate that failed: held
    valid[24, 6:] = False  # a body fit that failed: its shift held, the camera's sent
    items, decoded = encode_layer(target, valid, per_item, period)
    assert sorted(items) == list(range(0, n, per_item))
    points = np.array([[10.0, 80.0], [170.0, 80.0], [10.0, 144.0]])
    walk = MotionDecoder(items, n, per_item, period, W, H, points)
    assert walk.notices == []
    assert np.array_equal(walk.displacements, decoded)
    controls = np.concatenate([key + control_offsets(min(per_item, n - key)) for key in range(0, n, per_item)])
    error = np.abs(decoded[controls] - target[controls])[valid[controls]]
    assert error.max() <= STEP_PX / 2 + 1e-9
    assert np.array_equal(decoded[24, 6:], decoded[19, 6:]) and not np.array_equal(decoded[24, :6], decoded[19, :6])
    assert np.allclose(walk.affine(5), displacements_to_affine(decoded[5], W, H))
    assert np.allclose(walk.body(5), point_displacements_to_affine(decoded[5, 6:], points))
    assert MotionDecoder(items, n, per_item, period, W, H).body(5) is None  # no body points: no body motion
    bits = 8 * sum(len(v) for v in items.values()) / n
    assert bits < 48, bits  # a few bits a frame (framing apart)


def test_damaged_and_missing_items_fall_back_without_a_crash():
    n, per_item, period = 60, 10, 30
    items, decoded = encode_layer(drift(n), np.ones((n, N_PARAMS), bool), per_item, period)
    damaged = dict(items)
    damaged[10] = b"\xff\xff\xff"  # does not parse
    del damaged[40]  # lost
    walk = MotionDecoder(damaged, n, per_item, period, W, H)
    assert len(walk.notices) == 1 and "background layer" in walk.notices[0]
    # Controls up to frame 9 and those of the intra item at 30 decode as sent (the damage at 10
    # breaks the chain until 30; the loss of 40 breaks it from 40 on); the frames between are
    # interpolated from what decoded.
    assert np.array_equal(walk.displacements[4:10], decoded[4:10])
    assert np.array_equal(walk.displacements[34:40], decoded[34:40])
    assert not np.array_equal(walk.displacements[40:], decoded[40:])
    assert all(walk.affine(t) is not None for t in range(n))
    garbage = MotionDecoder({0: b"\x00", 7: b"x"}, n, per_item, period, W, H)
    assert garbage.affine(3) is None and garbage.notices
    assert MotionDecoder({}, n, per_item, period, W, H).affine(0) is None


def test_code_motion_on_a_featureless_clip_sends_nothing_and_says_so(wire_free_model):
    from codec.motion.clip import code_motion

    model, frames, values = wire_free_model
    layers, report = code_motion(model, frames, values, 30, 10)
    assert layers == {} and report.estimated == 0 and len(report.notices) == 1


@pytest.fixture
def wire_free_model():
    """A stand-in model (plate, frame mesh) over flat frames: nothing to estimate."""
    from types import SimpleNamespace

    from codec.model.shape import invert_pose

    pose = np.array([0.0, 0.0, 88.0, 72.0])
    mesh = SimpleNamespace(band_reference=invert_pose(head(), pose))
    model = SimpleNamespace(plate=np.full((H, W, 3), 120, np.uint8), frame_mesh=mesh, neutral_pose=pose,
                            shape=SimpleNamespace(n_components=2))
    frames = np.full((4, H, W, 3), 120, np.uint8)
    values = np.tile(np.r_[pose, 0.0, 0.0], (4, 1))
    return model, frames, values


def test_layer_id_is_the_reserved_background_id():
    assert BACKGROUND == 2


def test_body_motion_is_recovered_and_moves_only_the_body_region():
    from codec.motion.body import PlateMotion, body_points, estimate_body_motion

    plate = scene(3)
    weight = np.zeros((H, W), np.float32)
    weight[90:, 40:140] = 1.0  # the "body": bottom middle of the frame
    points = body_points(weight)
    assert np.array_equal(points, [[40, 90], [140, 90], [40, H]])
    truth = cv2.getRotationMatrix2D((90.0, 120.0), 1.5, 1.0) + np.array([[0, 0, 2.5], [0, 0, -1.5]])
    frame = plate.copy()
    frame[90:, 40:140] = warp_plate(plate, truth)[90:, 40:140]
    region = np.zeros((H, W), np.uint8)
    region[100:, 50:130] = 255  # well inside the moved part
    body = estimate_body_motion(plate, frame, region, points)
    assert body is not None
    error = affine_to_point_displacements(body, points) - affine_to_point_displacements(truth, points)
    assert np.abs(error).max() < 0.3, error  # the rotation too, not only the shift
    moved = PlateMotion(None, body, weight).apply(np.dstack([plate] * 3))[..., 0]
    assert np.abs(moved[100:, 50:130].astype(int) - frame[100:, 50:130]).mean() < 2.0
    assert np.array_equal(moved[:80], plate[:80])  # away from the body: the plate as it was
    flat = np.full((H, W), 90, np.uint8)
    assert estimate_body_motion(flat, flat, region, points) is None


def test_body_motion_draws_an_edge_across_the_feather_once():
    """Across the region's feathered edge the body's motion fades out as a displacement: an edge
    there is drawn once, moved part of the way, not as two faded copies (a cross-fade of the moved
    and the unmoved plate shows two half-height steps)."""
    from codec.motion.body import PlateMotion

    plate = np.full((H, W), 40, np.uint8)
    plate[:, 88:] = 200  # one vertical edge through the whole frame
    weight = np.zeros((H, W), np.float32)
    weight[80:, :] = 1.0
    weight = cv2.GaussianBlur(weight, (0, 0), 8.0)
    shift = np.array([[1.0, 0.0, 8.0], [0.0, 1.0, 0.0]])
    moved = PlateMotion(None, shift, weight).apply(np.dstack([plate] * 3))[..., 0].astype(int)
    between = ((moved > 60) & (moved < 180)).sum(axis=1)  # pixels of each row between the two levels
    assert between.max() <= 1, between
    edge = np.argmax(moved > 120, axis=1)
    assert edge[10] == 88 and edge[-1] == 96  # unmoved far above the body, moved by 8 px inside it
    assert np.all(np.diff(edge) >= 0)  # and in between a single edge moving smoothly


def test_code_motion_estimates_the_control_frames_only(wire_free_model, monkeypatch):
    """The decoder interpolates the frames between controls, so only the controls are fitted."""
    import codec.motion.clip as clip
    from codec.motion.clip import code_motion, control_frames

    assert control_frames(23, 10).tolist() == [4, 9, 14, 19, 22]
    calls = []
    real = clip.estimate_motion
    monkeypatch.setattr(clip, "estimate_motion", lambda *args: calls.append(1) or real(*args))
    model, frames, values = wire_free_model
    frames, values = np.repeat(frames, 6, axis=0), np.repeat(values, 6, axis=0)  # 24 frames
    _, report = code_motion(model, frames, values, 30, 10)
    assert len(calls) == report.controls == len(control_frames(24, 10)) == 5  # 4, 9, 14, 19, 23


def test_a_large_frame_is_fitted_reduced_and_its_motion_given_at_full_size():
    """640x360 frames are fitted at half size (`fit_factor`); the affine comes back in full-size
    pixels, corners within half a pixel (the layer's step) of the truth."""
    from codec.motion.estimate import fit_factor, rescale_affine

    assert (fit_factor(176), fit_factor(320), fit_factor(640), fit_factor(1280)) == (1, 1, 2, 4)
    truth = known_affine(0.6, (3.3, -2.2), 1.008)
    assert np.allclose(rescale_affine(rescale_affine(truth, 0.5), 2), truth)
    for w, h in ((640, 360), (639, 361)):  # the second not a multiple of the factor: whole blocks only
        _assert_recovers_at(w, h)


def test_a_reduced_frame_keeps_the_pixel_centres_the_affines_assume():
    """Pixel i of a frame reduced f times is centred on f * i + (f - 1) / 2 of the full frame (what
    `rescale_affine` converts with), also for a width that is not a multiple of f."""
    from codec.motion.estimate import reduce

    for width in (640, 639):
        ramp = np.tile(np.arange(width, dtype=np.float32), (7, 1))  # each pixel's value: its x
        small = reduce(ramp, 2)
        assert np.allclose(small[1], 2 * np.arange(small.shape[1]) + 0.5, atol=1e-3), width


def _assert_recovers_at(w: int, h: int) -> None:
    from codec.motion.estimate import fit_factor

    assert fit_factor(w) == 2
    plate = cv2.resize(scene(5), (w, h), interpolation=cv2.INTER_CUBIC)
    truth = cv2.getRotationMatrix2D((w / 2, h / 2), 0.6, 1.008) + np.array([[0, 0, 3.3], [0, 0, -2.2]])
    frame = warp_plate(plate, truth).copy()
    band = head() * [w / W, h / H]
    cv2.fillPoly(frame, [np.round(band).astype(np.int32)], 128)
    estimate = estimate_motion(plate, frame, background_mask((h, w), band))
    assert estimate is not None
    error = affine_to_displacements(estimate, w, h) - affine_to_displacements(truth, w, h)
    assert np.abs(error).max() < 0.5, error


def test_a_fit_runs_coarse_to_fine_and_lands_where_one_level_does(monkeypatch):
    """`ecc_fit` on a 176x144 frame runs ECC at 88x72 first, then at 176x144 for at most
    `REFINE_ITERATIONS`; the fit lands within a tenth of a pixel of the one-level fit's corners,
    and a coarse level that fails falls back to the one-level fit."""
    from codec.motion import estimate

    plate = scene(3)
    truth = known_affine(0.5, (1.7, 2.4), 1.005)
    frame = warp_plate(plate, truth).copy()
    inputs = estimate.reduced_inputs(plate, frame, background_mask((H, W), None))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, estimate.ECC_ITERATIONS, estimate.ECC_EPSILON)
    one_level = estimate._ecc(inputs, np.eye(2, 3), cv2.MOTION_AFFINE, criteria)
    sizes, original = [], cv2.findTransformECC

    def spy(template, image, warp, kind, criteria, mask, filter_px):
        sizes.append((template.shape[1], criteria[1]))
        return original(template, image, warp, kind, criteria, mask, filter_px)

    monkeypatch.setattr(estimate.cv2, "findTransformECC", spy)
    fit = estimate.ecc_fit(inputs, np.eye(2, 3), cv2.MOTION_AFFINE, criteria)
    assert sizes == [(W // 2, estimate.ECC_ITERATIONS), (W, estimate.REFINE_ITERATIONS)]
    gap = affine_to_displacements(fit, W, H) - affine_to_displacements(one_level, W, H)
    assert np.abs(gap).max() < 0.1, gap
    assert np.abs(affine_to_displacements(fit, W, H) - affine_to_displacements(truth, W, H)).max() < 0.25

    def coarse_fails(template, image, warp, kind, criteria, mask, filter_px):
        if template.shape[1] < W:
            raise cv2.error("no convergence")
        return original(template, image, warp, kind, criteria, mask, filter_px)

    monkeypatch.setattr(estimate.cv2, "findTransformECC", coarse_fails)
    fallback = estimate.ecc_fit(inputs, np.eye(2, 3), cv2.MOTION_AFFINE, criteria)
    np.testing.assert_array_equal(fallback, one_level)


def test_estimate_clip_follows_the_camera_on_every_frame(wire_free_model):
    """`estimate_clip` (what `tools.refresh_bench` places its made changes with) fits every frame,
    not only the controls: a camera drifting right by 0.7 px a frame is followed on each."""
    from codec.motion.clip import estimate_clip

    model, _, values = wire_free_model
    plate = scene(2)
    model.plate = np.dstack([plate] * 3)
    frames = np.stack([np.dstack([warp_plate(plate, known_affine(0.0, (0.7 * t, 0.0), 1.0))] * 3) for t in range(4)])
    displacements, valid = estimate_clip(model, frames, values)
    assert valid[1:].all()
    assert np.abs(displacements[1:, 0::2] - 0.7 * np.arange(1, 4)[:, None]).max() < 0.25  # every corner's dx


def test_the_guard_reads_numpys_percentile_off_the_histogram():
    """`background_error` over uint8 luma (a histogram) equals ``np.percentile`` of the masked
    float differences, the formula it replaced, on random scenes, masks and motions; and
    `percentile_of_histogram` equals ``np.percentile`` for any q."""
    from codec.motion.estimate import background_error, percentile_of_histogram

    rng = np.random.default_rng(7)
    for k in range(300):
        h, w = (int(v) for v in rng.integers(3, 90, 2))
        plate = rng.integers(0, 256, (h, w)).astype(np.uint8)
        frame = np.clip(plate.astype(int) + rng.integers(-30, 31, (h, w)), 0, 255).astype(np.uint8)
        mask = (rng.random((h, w)) < rng.uniform(0.05, 1.0)).astype(np.uint8) * 255
        mask.flat[0] = 255
        affine = np.eye(2, 3) + rng.normal(0, [[0.01, 0.01, 1.0], [0.01, 0.01, 1.0]])
        expected = float(np.percentile(np.abs(warp_plate(plate, affine).astype(np.float32) - frame)[mask > 0], 75.0))
        assert background_error(plate, frame, mask, affine) == expected, k
        values = rng.integers(0, 256, int(rng.integers(1, 500)))
        q = float(rng.uniform(0, 100))
        assert percentile_of_histogram(np.bincount(values, minlength=256), q) == float(np.percentile(values, q)), k
