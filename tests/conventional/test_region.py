"""Occlusion by region on synthetic data: the region rule finds a blob the render does not explain
(and not thin contour misfits nor a face missed everywhere), tracker gaps follow the face's motion,
the feathered composite, and the region layer's items round-trip, are bounded and concealed."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest

from bitstream.errors import BitstreamError
from codec.conventional.clip import bridge_gaps
from codec.conventional.occlusion import (
    MIN_SEED_FRACTION,
    Box,
    error_region,
    fill_tracker_gaps,
    find_occlusion,
)
from codec.conventional.region_layer import (
    REGION_VERSION,
    RegionPictures,
    code_regions,
    composite,
    feather_weights,
    parse_entry,
    payload_bytes,
)
from codec.conventional.video import CODEC_NAMES
from codec.metrics import hull_mask, psnr

FPS = Fraction(30)
VP9 = CODEC_NAMES["vp9"]


def face_scene(face68: np.ndarray, width: int = 160, height: int = 140, seed: int = 0):
    """A smooth YCrCb 'render', the landmarks placed in it, and a source equal to it plus noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    luma = 110 + 40 * np.sin(x / 17.0) * np.cos(y / 23.0)
    render = np.clip(np.stack([luma, 128 + 0 * x, 128 + 0 * y], axis=-1), 0, 255).astype(np.uint8)
    points = face68 + (width / 2, height / 2)
    source = np.clip(render + rng.normal(0, 2.0, render.shape), 0, 255).astype(np.uint8)
    return render, source, points


def test_a_blob_over_the_mouth_is_a_region_and_the_rest_fits(face68):
    render, source, points = face_scene(face68)
    mouth = points[48:68]
    (x0, y0), (x1, y1) = np.floor(mouth.min(axis=0)).astype(int) - 4, np.ceil(mouth.max(axis=0)).astype(int) + 4
    source[y0:y1, x0:x1, 0] = np.clip(source[y0:y1, x0:x1, 0].astype(int) + 90, 0, 255)
    verdict = find_occlusion(source, render, points)
    assert verdict.occluded, verdict
    box = verdict.box
    assert box.x0 <= x0 and box.y0 <= y0 and box.x1 >= x1 and box.y1 >= y1  # the whole occluder is in the box
    assert verdict.box_fraction < 0.5 and verdict.seed_fraction > 5 * MIN_SEED_FRACTION
    assert verdict.outside_db > 35.0


def test_thin_contour_misfits_and_noise_are_not_a_region(face68):
    render, source, points = face_scene(face68)
    hull = hull_mask(points, render.shape[:2]).astype(np.uint8)
    contours, _ = cv2.findContours(hull, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    edge = np.zeros_like(hull)
    cv2.drawContours(edge, contours, -1, 1, thickness=2)  # a 2-pixel misfit all round the face
    cv2.line(edge, tuple(np.round(points[36]).astype(int)), tuple(np.round(points[45]).astype(int)), 1, 2)
    source[..., 0] = np.where(edge > 0, 250, source[..., 0])
    region, seed = error_region(source, render, points)
    assert not region.any() and seed == 0.0
    assert not find_occlusion(source, render, points).occluded


def test_a_face_missed_everywhere_stays_whole(face68):
    render, source, points = face_scene(face68)
    source[..., 0] = 255 - source[..., 0]  # nothing of the face is explained
    verdict = find_occlusion(source, render, points)
    assert not verdict.occluded and verdict.box is not None and verdict.box_fraction > 0.9


def textured(width: int = 96, height: int = 80, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (height + 40, width + 40)), (0, 0), 2.0)
    return np.clip((base - base.mean()) * 4 + 128, 0, 255).astype(np.uint8)


def test_tracker_gaps_follow_the_face_from_both_ends(face68):
    big = textured(220, 200)
    shifts = [(0, 0), (2, 1), (4, 2), (6, 3), (8, 4), (10, 5)]
    frames = np.stack([np.dstack([big[20 + dy:160 + dy, 20 + dx:180 + dx]] * 3) for dx, dy in shifts])
    points = face68 * 0.8 + (80, 70)
    landmarks = np.stack([points - (dx, dy) for dx, dy in shifts])  # the content moves up-left
    found = np.array([True, False, False, False, True, False])
    filled_points, filled = fill_tracker_gaps(frames, np.where(found[:, None, None], landmarks, np.nan), found)
    np.testing.assert_array_equal(filled, [False, True, True, True, False, True])
    np.testing.assert_allclose(filled_points[filled], landmarks[filled], atol=0.5)
    start_gap = np.array([False, True, True, True, True, True])  # followed back from frame 1
    filled_points, filled = fill_tracker_gaps(frames, landmarks, start_gap)
    np.testing.assert_array_equal(filled, [True, False, False, False, False, False])
    np.testing.assert_allclose(filled_points[0], landmarks[0], atol=0.5)
    _, filled = fill_tracker_gaps(frames, landmarks, np.zeros(6, bool))
    assert filled.sum() == 0  # nothing to carry from
    _, filled = fill_tracker_gaps(frames, landmarks, found, max_gap=2)
    np.testing.assert_array_equal(filled, [False, False, False, False, False, True])


def test_feather_weights_ramp_inside_the_box_and_not_along_the_frame_edge():
    weights = feather_weights(Box(10, 0, 30, 12), 3, 64, 48)
    assert weights.shape == (12, 20)
    assert np.all(weights[:, 4:-4][:-4] == 1.0)
    np.testing.assert_allclose(weights[5, :4], [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(weights[-4:, 10], [1.0, 0.75, 0.5, 0.25])
    assert np.all(weights[0, 4:-4] == 1.0)  # the box's top is the frame's top: no ramp there


def test_composite_puts_the_patch_in_the_box_and_leaves_the_rest():
    picture = np.full((48, 64, 3), 50, np.uint8)
    patch = np.full((10, 20, 3), 250, np.uint8)
    box = Box(30, 20, 50, 30)
    out = composite(picture, patch, box, feather=2)
    outside = ~box.mask(picture.shape[:2])
    np.testing.assert_array_equal(out[outside], picture[outside])
    np.testing.assert_array_equal(out[23:27, 33:47], 250)
    assert 50 < out[20, 40, 0] < 250  # the edge blends
    np.testing.assert_array_equal(composite(picture, patch, box, feather=0)[box.slices], patch)


def test_bridge_gaps_never_gives_occluded_frames_to_the_layer():
    choice = bridge_gaps(["no face", "occluded", "occluded", "no face", "model", "no face"])
    assert choice.reasons == ["no face", "occluded", "occluded", "no face", "bridge", "no face"]
    np.testing.assert_array_equal(choice.conventional, [True, False, False, True, True, True])


def region_frames(n: int = 6, width: int = 64, height: int = 48) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    frames = []
    for t in range(n):
        luma = 128 + 60 * np.sin((x + 2 * t) / 6.0) * np.cos(y / 8.0)
        frames.append(np.stack([luma, 128 + 0 * x, 128 + 10 * np.cos(x / 9.0)], axis=-1).astype(np.uint8))
    return np.stack(frames)


def coded_regions(frames: np.ndarray, frames_per_item: int = 2):
    boxes = {1: Box(10, 8, 30, 24), 2: Box(12, 8, 32, 26), 3: Box(12, 10, 30, 26), 5: Box(40, 20, 60, 40)}
    return boxes, *code_regions(frames, boxes, VP9, 20, 1, FPS, frames_per_item)


def test_region_items_round_trip_with_the_run_s_box():
    frames = region_frames()
    boxes, items, report = coded_regions(frames)
    assert [(a, b) for a, b, _ in report.segments] == [(1, 4), (5, 6)]
    assert report.segments[0][2] == Box(10, 8, 32, 26)  # the union of the run's boxes
    walk = RegionPictures(items, 64, 48)
    for t in range(len(frames)):
        patch = walk.patch(t)
        if t not in boxes:
            assert patch is None
            continue
        np.testing.assert_array_equal(patch.pixels, report.patches[t])
        box = patch.box
        assert psnr(frames[t][box.slices][..., 0], patch.pixels[..., 0]) > 30.0
    assert not walk.notices and walk.shown == 4
    parts = payload_bytes(items, 64, 48)
    assert parts["frames"] == 4 and parts["segments"] == 2 and parts["packets"] == report.packet_bytes


def _entries(items: dict[int, bytes]) -> dict[int, bytes]:
    from codec.conventional.layer import split_payloads

    entries, _ = split_payloads(items, "test")
    return entries


def _regroup(entries: dict[int, bytes]) -> dict[int, bytes]:
    from codec.conventional.layer import group_entries

    return group_entries(entries, 2)[0]


def test_a_lost_entry_holds_the_segment_s_last_pixels():
    frames = region_frames()
    _, items, report = coded_regions(frames)
    entries = _entries(items)
    del entries[2]
    walk = RegionPictures(_regroup(entries), 64, 48)
    patches = [walk.patch(t) for t in range(6)]
    np.testing.assert_array_equal(patches[2].pixels, report.patches[1])
    np.testing.assert_array_equal(patches[3].pixels, report.patches[1])  # held until the next key frame
    np.testing.assert_array_equal(patches[5].pixels, report.patches[5])
    assert any("region frame 2 is missing" in n for n in walk.notices)


def test_a_lost_segment_start_freezes_its_frames():
    frames = region_frames()
    _, items, _ = coded_regions(frames)
    entries = _entries(items)
    del entries[1]
    walk = RegionPictures(_regroup(entries), 64, 48)
    patches = [walk.patch(t) for t in range(6)]
    assert patches[1] is None  # nothing says frame 1 had a region
    assert patches[2].frozen and patches[3].frozen and not patches[5].frozen
    assert walk.frozen == 2 and any("start of its segment is missing" in n for n in walk.notices)


@pytest.mark.parametrize("damage, message", [
    (lambda body: body[:3], "cut short"),
    (lambda body: body[:2] + bytes([REGION_VERSION + 1]) + body[3:], "version"),
    (lambda body: body[:5] + bytes([99]) + body[6:], "scale 99"),
])
def test_a_damaged_segment_header_is_refused_in_one_line(damage, message):
    frames = region_frames()
    _, items, _ = coded_regions(frames)
    entries = _entries(items)
    body = damage(entries[5])
    with pytest.raises(BitstreamError, match=message) as caught:
        parse_entry(body, "frame 5", 64, 48)
    assert "\n" not in str(caught.value)
    entries[5] = body
    walk = RegionPictures(_regroup(entries), 64, 48)
    patches = [walk.patch(t) for t in range(6)]
    assert patches[5].frozen and any(message in n for n in walk.notices)


def test_a_box_outside_the_frame_is_refused():
    frames = region_frames()
    _, items, _ = coded_regions(frames)
    body = _entries(items)[5]
    with pytest.raises(BitstreamError, match="not inside the 50x30 frame"):
        parse_entry(body, "frame 5", 50, 30)
