"""The background refresh (`codec.motion.refresh`) on synthetic scenes: a block that changes is
refreshed and stays right through a moving camera, a still scene sends nothing, a lost or damaged
item leaves the plate as it was, and the decoder's plate is the encoder's, bit for bit."""

from __future__ import annotations

from fractions import Fraction
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from bitstream.errors import BitstreamError
from codec.conventional import CODEC_NAMES
from codec.metrics import psnr
from codec.motion.body import PlateMotion
from codec.motion.refresh import RefreshWalk, code_refresh, parse_item

W, H, T = 192, 144, 12
BLOCK = (slice(30, 70), slice(120, 170))  # rows, columns of the scene that change from frame CHANGE on
CHANGE = 3
FPS = Fraction(30)


def scene(seed: int) -> np.ndarray:
    """A smooth textured YCrCb picture (H, W, 3) uint8."""
    rng = np.random.default_rng(seed)
    small = rng.integers(40, 216, (H // 8, W // 8, 3), dtype=np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC), (0, 0), 1.5)


def band(x: float, y: float) -> np.ndarray:
    """A head band (27, 2): a small circle of points at (x, y)."""
    angles = np.linspace(0, 2 * np.pi, 27, endpoint=False)
    return np.stack([x + 14 * np.cos(angles), y + 18 * np.sin(angles)], axis=1)


def shift(i: int) -> np.ndarray:
    """Frame ``i``'s plate-to-frame affine: the camera drifts 0.5 px a frame right and 0.25 down."""
    return np.array([[1.0, 0.0, 0.5 * i], [0.0, 1.0, 0.25 * i]])


def clip(change: bool, moving: bool):
    """(model with a plate, frames, bands, motions): the scene seen through the camera, its block
    replaced by a checkerboard (8 px squares, luma 30 / 230 blurred, another picture's chroma) from frame
    `CHANGE` on when ``change``."""
    plate, other = scene(1), scene(2)
    rows, cols = np.indices(other.shape[:2])
    board = np.where((rows // 8 + cols // 8) % 2, 230, 30).astype(np.uint8)
    other[..., 0] = cv2.GaussianBlur(board, (0, 0), 1.5)  # soft edges: a real scene is not aliased
    frames, motions = [], []
    for i in range(T):
        world = plate.copy()
        if change and i >= CHANGE:
            world[BLOCK] = other[BLOCK]
        affine = shift(i) if moving else None
        motions.append(None if affine is None else PlateMotion(affine))
        frames.append(world if affine is None else cv2.warpAffine(world, affine, (W, H), flags=cv2.INTER_LINEAR,
                                                                  borderMode=cv2.BORDER_REPLICATE))
    bands = np.stack([band(40, 110)] * T)
    return SimpleNamespace(plate=plate), np.stack(frames), bands, motions


def code(model, frames, bands, motions, lam=73.0):
    return code_refresh(model, frames, bands, motions, codec=CODEC_NAMES["vp9"], quality=30, lam=lam, fps=FPS)


def walk(model, items, motions):
    """What the decoder draws outside the head, per frame, and the walk."""
    refresh = RefreshWalk(items, model.plate)
    shown = []
    for t, motion in enumerate(motions):
        plate = refresh.before(t, None if motion is None else motion.affine)
        drawn = plate if motion is None else motion.apply(plate)
        shown.append(refresh.after(drawn))
    return np.stack(shown), refresh


def block_psnr(frames, shown, t):
    """Luma PSNR over the changed block as frame ``t`` sees it (inside by a margin for the drift)."""
    rows, cols = slice(BLOCK[0].start + 6, BLOCK[0].stop), slice(BLOCK[1].start + 8, BLOCK[1].stop)
    return psnr(frames[t][rows, cols, 0], shown[t][rows, cols, 0])


@pytest.mark.parametrize("moving", [False, True])
def test_a_changed_block_is_refreshed_and_stays_right(moving):
    model, frames, bands, motions = clip(change=True, moving=moving)
    source = frames.copy()
    items, report = code(model, frames, bands, motions)
    assert np.array_equal(frames, source)  # the encoder's pass leaves the source alone
    assert report.persistent and report.persistent[0][0] == CHANGE and not report.runs  # a plate update
    without, _ = walk(model, {}, motions)
    shown, refresh = walk(model, items, motions)
    assert not refresh.notices
    for t in range(CHANGE, T):  # restored on every frame after it, the camera moving or not
        assert block_psnr(frames, without, t) < 20.0
        assert block_psnr(frames, shown, t) > 30.0
    # the decoder's plate is the encoder's, bit for bit
    assert np.array_equal(refresh.plate, report.plate)


def test_a_still_scene_sends_nothing():
    model, frames, bands, motions = clip(change=False, moving=True)
    rng = np.random.default_rng(3)
    noisy = np.clip(frames.astype(np.int16) + rng.integers(-3, 4, frames.shape), 0, 255).astype(np.uint8)
    items, report = code(model, noisy, bands, motions)
    assert items == {} and report.detected == 0


def test_a_lost_or_damaged_refresh_holds_the_old_plate():
    model, frames, bands, motions = clip(change=True, moving=True)
    items, _ = code(model, frames, bands, motions)
    first = min(items)
    lost = {t: p for t, p in items.items() if t != first}
    damaged = {**items, first: items[first][:7] + bytes(len(items[first]) - 7)}  # the codec's bytes zeroed
    for payloads in (lost, damaged, {first: b"\x09\x02"}):
        shown, refresh = walk(model, payloads, motions)
        assert shown.shape == frames.shape and shown.dtype == np.uint8
        assert np.array_equal(refresh.plate, model.plate) or refresh.written  # only what decoded is written
        if payloads is not lost:
            assert refresh.notices and "\n" not in refresh.notices[0]


def test_a_refused_header_is_one_line():
    with pytest.raises(BitstreamError, match="not inside"):
        parse_item(bytes([1, 2, 1, 30, 1]) + bytes([0x80, 0x02, 0, 10, 10]) + bytes([0, 0, 1]), "s", W, H)
    with pytest.raises(BitstreamError, match="3 vertices"):  # a hole's vertex past the frame
        parse_item(bytes([1, 2, 1, 30, 1, 0, 0, 10, 10, 3, 12]) + bytes([1, 1, 0x80, 0x02, 1, 5, 5, 5, 1]), "s", W, H)
    with pytest.raises(BitstreamError, match="version"):
        parse_item(bytes([7, 2]), "s", W, H)


def test_the_head_is_never_written_into_the_plate():
    """The whole scene dims (a light change) with a head in it: the plate is refreshed around the
    head, and inside the head's hole it keeps the old pixels (the person is never painted in)."""
    from codec.conventional.occlusion import Box
    from codec.motion.refresh import Hole

    model, frames, bands, motions = clip(change=False, moving=False)
    dimmed = frames.copy()
    dimmed[CHANGE:, ..., 0] = (frames[CHANGE:, ..., 0] * 0.7).astype(np.uint8)
    dimmed[:, 96:124, 30:50] = 255  # the "person", inside the head band at (40, 110)
    items, report = code(model, dimmed, bands, motions)
    assert report.persistent
    inside = Hole.around(list(bands), W, H).mask(Box(0, 0, W, H))
    assert np.array_equal(report.plate[inside], model.plate[inside])
    later = dimmed[-1][..., 0][~inside].astype(float)
    before, after = (np.abs(p[..., 0][~inside] - later).mean() for p in (model.plate, report.plate))
    assert after < 0.2 * before, (before, after)
