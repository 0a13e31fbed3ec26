"""The render made cheaper for large frames (issue 16, the live call at 1280x720) gives the same
bytes as the plain formulas it replaced: the blend over the whole box, numpy's gathers of the
remap coefficients, and the judgement's float64 PSNR over a full-frame hull mask."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

import codec.model.compose as compose
import codec.model.mesh as mesh
from codec.conventional.decide import FrameFit, frame_fit
from codec.metrics import hull_mask, psnr
from tests.conftest import make_face68


def _plain_blend(region: np.ndarray, layer: np.ndarray, weight: np.ndarray) -> None:
    """The formula `compose.blend_into` computes, over the whole box (as the compositor did)."""
    alpha = weight[..., None]
    region[...] = (region * (1.0 - alpha) + layer * alpha + 0.5).astype(np.uint8)


def _plain_sample_maps(ids, maps, offset=(0, 0)):
    """`mesh.sample_maps` as it was: numpy gathers from int32 ids and temporaries."""
    h, w = ids.shape
    xs = np.arange(offset[0], offset[0] + w, dtype=np.float32)[None, :]
    ys = np.arange(offset[1], offset[1] + h, dtype=np.float32)[:, None]
    table = np.concatenate([maps.reshape(-1, 6), np.array([[0, 0, -1, 0, 0, -1]])]).astype(np.float32)
    c = [np.take(column, ids) for column in np.ascontiguousarray(table.T)]
    return c[0] * xs + c[1] * ys + c[2], c[3] * xs + c[4] * ys + c[5]


def _weights(rng, h: int, w: int) -> np.ndarray:
    """An alpha as the compositor has them: a body of exact ones, a feathered edge, zeros outside,
    and a few values a hair above 1 (interpolated ones)."""
    weight = np.zeros((h, w), np.float32)
    weight[h // 5 : h - h // 5, w // 5 : w - w // 5] = 1.0
    edge = rng.random((h, w)) < 0.15
    weight[edge] = rng.uniform(0.0, 1.0, int(edge.sum())).astype(np.float32)
    weight[rng.random((h, w)) < 0.01] = np.float32(1.0000001)
    return weight


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_blend_into_gives_the_whole_box_formulas_bytes(seed, dtype):
    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(8, 300, 2))
    frame = rng.integers(0, 256, (h + 20, w + 30, 3), dtype=np.uint8)  # the box is a view into a frame
    if dtype == np.uint8:
        layer = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    else:  # a texture may overshoot [0, 255] a little; the cast then wraps the same way
        rgba = rng.uniform(-3.0, 258.0, (h, w, 4)).astype(np.float32)
        layer = rgba[..., :3]  # a view, as the warped face's colour channels are
    weight = _weights(rng, h, w)
    ours, plain = frame.copy(), frame.copy()
    compose.blend_into(ours[10 : 10 + h, 20 : 20 + w], layer, weight)
    _plain_blend(plain[10 : 10 + h, 20 : 20 + w], layer, weight)
    np.testing.assert_array_equal(ours, plain)


@pytest.mark.parametrize("triangles", [1, 100, 255, 300])  # below 256: the lookup tables; from 256: take
def test_sample_maps_equals_the_plain_gathers(triangles):
    rng = np.random.default_rng(triangles)
    ids = rng.integers(-1, triangles, (97, 131)).astype(np.int32)
    maps = rng.normal(0.0, 40.0, (triangles, 2, 3))
    for ours, plain in zip(mesh.sample_maps(ids, maps, (13, 7)), _plain_sample_maps(ids, maps, (13, 7)), strict=True):
        assert ours.dtype == np.float32
        np.testing.assert_array_equal(ours, plain)


def _model(width: int, height: int, seed: int = 0):
    """A small model trained on noise frames of ``width`` x ``height`` with a face about half the
    frame's height (as `tests.tiny_model`, at other sizes)."""
    from codec.model.face_model import TrainConfig, train

    rng = np.random.default_rng(seed)
    scale = height / 240.0
    base = make_face68() * scale + [width / 2, height / 2]
    images = np.full((16, height, width, 3), 128, np.uint8)
    images[..., 0] = rng.integers(60, 200, (16, height, width), dtype=np.uint8)
    images[..., 1] = rng.integers(110, 150, (16, height, width), dtype=np.uint8)
    marks = np.stack([base + rng.normal(0.0, scale, base.shape) + rng.normal(0.0, 2.0 * scale, 2) for _ in range(16)])
    model, _, _ = train(images, marks, Fraction(30), TrainConfig(texture_components=5, regressor="linear"))
    return model, marks


@pytest.mark.parametrize("size", [(176, 144), (320, 240), (640, 360)])
def test_the_render_is_the_plain_compositions_to_the_byte(size, monkeypatch):
    model, marks = _model(*size)
    rng = np.random.default_rng(1)
    frames = []
    for k, points in enumerate(marks[:6]):
        pose, b_s = model.analyse(points + rng.normal(0.0, 3.0, 2))  # moved: the head layer is drawn
        background = ("layered", "warp", "static")[k % 3]
        frames.append((pose, b_s, background, model.render(pose, b_s, background=background)))
    monkeypatch.setattr(compose, "blend_into", _plain_blend)
    monkeypatch.setattr(compose, "sample_maps", _plain_sample_maps)
    for pose, b_s, background, ours in frames:
        np.testing.assert_array_equal(ours, model.render(pose, b_s, background=background))


def _plain_frame_fit(source, rendered, points):
    full = psnr(source[..., 0], rendered[..., 0])
    face = hull_mask(points, source.shape[:2])
    if not face.any():
        return FrameFit(float("nan"), full)
    return FrameFit(psnr(source[..., 0], rendered[..., 0], face), full)


def test_frame_fit_gives_the_float64_figures_exactly():
    rng = np.random.default_rng(3)
    for k in range(60):
        h, w = (int(v) for v in rng.integers(20, 300, 2))
        source = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        rendered = source.copy()
        changed = rng.random((h, w)) < (0.0, 0.01, 0.5, 1.0)[k % 4]
        rendered[changed, 0] += rng.integers(1, 60, int(changed.sum()), dtype=np.uint8)
        # Hulls inside, across the edge of and beyond the frame.
        points = rng.uniform(0.2, 0.8, (68, 2)) * (w, h) if k % 3 else rng.uniform(-0.5, 1.5, (68, 2)) * (w, h)
        ours, plain = frame_fit(source, rendered, points), _plain_frame_fit(source, rendered, points)
        np.testing.assert_array_equal([ours.face_db, ours.full_db], [plain.face_db, plain.full_db])
