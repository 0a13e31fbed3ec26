"""Mesh geometry, piecewise-affine warping and the texture space (codec/model/mesh.py, codec/model/texture.py,
codec/model/compose.warp_region) on synthetic images with known answers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from codec.model.compose import warp_region
from codec.model.mesh import (
    N_FACE_POINTS,
    N_LANDMARKS,
    N_RING,
    ReferenceSampler,
    border_points,
    extend_landmarks,
    face_outline,
    head_band,
    triangle_areas,
    triangulate,
)
from codec.model.shape import apply_pose
from codec.model.texture import TextureLayout, TextureSpace, canonical_scale, inter_ocular_distance

SIZE = 160  # synthetic frames are SIZE x SIZE
CENTRE = np.array([80.0, 75.0])


def _affine(points, matrix, shift):
    return points @ np.asarray(matrix).T + shift


def _smooth(x, y):
    """A low-frequency test image (float)."""
    return 100.0 + 40.0 * np.sin(x / 15.0) + 30.0 * np.cos(y / 20.0) + 0.2 * x


def _grid(shape):
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    return xs, ys


def _mesh_mask(points, triangles, shape, erode=0):
    """Bool mask of the pixels inside the triangulated mesh, eroded by ``erode`` pixels."""
    mask = np.zeros(shape, np.uint8)
    for tri in triangles:
        cv2.fillConvexPoly(mask, np.round(points[tri] * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    if erode:
        mask = cv2.erode(mask, np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
    return mask.astype(bool)


@pytest.fixture
def face_mesh(face68):
    """Extended face mesh (105 points) placed in a SIZE x SIZE frame, and its triangles."""
    points = extend_landmarks(face68 + CENTRE)
    return points, triangulate(points)


# ----------------------------------------------------------------------------------- geometry


def test_extend_landmarks_layout(face68):
    ext = extend_landmarks(face68)
    assert ext.shape == (N_FACE_POINTS, 2)
    np.testing.assert_array_equal(ext[:N_LANDMARKS], face68)
    # The ring lies outside the face outline: further from the centroid, on the same rays.
    centre = face68.mean(axis=0)
    outline = face_outline(face68)
    ring = ext[-N_RING:]
    np.testing.assert_allclose(ring - centre, 1.12 * (outline - centre), rtol=1e-12)
    # The forehead row lies above the brows (smaller y: the chin is below them).
    assert np.all(ext[N_LANDMARKS : N_LANDMARKS + 10, 1] < face68[17:27, 1])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_extend_landmarks_commutes_with_similarities(seed):
    rng = np.random.default_rng(seed)
    points = rng.normal(0, 40, (68, 2))
    pose = np.array([rng.uniform(-1, 1), rng.uniform(-3, 3), rng.uniform(-100, 100), rng.uniform(-100, 100)])
    np.testing.assert_allclose(extend_landmarks(apply_pose(points, pose)),
                               apply_pose(extend_landmarks(points), pose), atol=1e-8)
    np.testing.assert_allclose(head_band(apply_pose(points, pose), 0.35, 0.15),
                               apply_pose(head_band(points, 0.35, 0.15), pose), atol=1e-8)


def test_extend_landmarks_is_vectorised_over_frames():
    rng = np.random.default_rng(0)
    stack = rng.normal(0, 40, (5, 68, 2))
    np.testing.assert_allclose(extend_landmarks(stack), np.stack([extend_landmarks(p) for p in stack]))


def test_triangulate_covers_the_hull_without_slivers(face_mesh):
    points, triangles = face_mesh
    areas = triangle_areas(points, triangles)
    assert np.all(np.abs(areas) > 1e-6)
    assert np.abs(areas).sum() == pytest.approx(ConvexHull(points).volume, rel=1e-9)


def test_border_points_are_on_the_border():
    pts = border_points(176, 144, per_side=4)
    assert len(pts) == 4 * 4
    assert len({tuple(p) for p in pts}) == len(pts)
    on_border = (pts[:, 0] == 0) | (pts[:, 0] == 175) | (pts[:, 1] == 0) | (pts[:, 1] == 143)
    assert on_border.all()
    for corner in [(0, 0), (175, 0), (0, 143), (175, 143)]:
        assert corner in {tuple(p) for p in pts}


# ------------------------------------------------------------------------------------- warping


def test_warp_region_with_an_affine_mesh_motion_is_that_affine_warp(face_mesh):
    points, triangles = face_mesh
    matrix = np.array([[1.05, 0.12], [-0.08, 0.97]])
    shift = np.array([-4.0, 3.0])
    moved = _affine(points, matrix, shift)
    xs, ys = _grid((SIZE, SIZE))
    source = _smooth(xs, ys).astype(np.float32)
    warped = warp_region(source, points, moved, triangles, (0, 0, SIZE, SIZE))
    # Every target pixel x shows the source at M^-1 (x - t).
    back = _affine(np.stack([xs, ys], -1).reshape(-1, 2) - shift, np.linalg.inv(matrix), 0.0)
    expected = _smooth(back[:, 0], back[:, 1]).reshape(SIZE, SIZE)
    inside = _mesh_mask(moved, triangles, (SIZE, SIZE), erode=1)
    assert inside.sum() > 5000
    error = np.abs(warped - expected)[inside]
    assert error.max() < 0.1, error.max()
    # ... which is not the identity.
    assert np.abs(warped - source)[inside].max() > 5.0


def test_warp_region_box_matches_full_frame(face_mesh):
    points, triangles = face_mesh
    moved = points + [3.5, -2.0]
    xs, ys = _grid((SIZE, SIZE))
    source = _smooth(xs, ys).astype(np.float32)
    full = warp_region(source, points, moved, triangles, (0, 0, SIZE, SIZE))
    box = (30, 20, 130, 120)
    part = warp_region(source, points, moved, triangles, box)
    assert part.shape == (100, 100)
    inside = _mesh_mask(moved, triangles, (SIZE, SIZE))[20:120, 30:130]
    np.testing.assert_allclose(part[inside], full[20:120, 30:130][inside], atol=1e-4)


def test_piecewise_affine_warp_and_its_inverse_round_trip(face_mesh):
    points_a, triangles = face_mesh
    # Mesh B: a similarity plus a smooth, non-affine wobble of the vertices.
    points_b = apply_pose(points_a - CENTRE, np.array([0.05, 0.1, *CENTRE + [2.0, -1.5]]))
    points_b = points_b + 1.5 * np.stack([np.sin(points_a[:, 1] / 9.0), np.cos(points_a[:, 0] / 11.0)], 1)
    assert np.all(np.sign(triangle_areas(points_a, triangles)) == np.sign(triangle_areas(points_b, triangles)))
    xs, ys = _grid((SIZE, SIZE))
    image = _smooth(xs, ys).astype(np.float32)
    box = (0, 0, SIZE, SIZE)
    on_b = warp_region(image, points_a, points_b, triangles, box)
    back = warp_region(on_b, points_b, points_a, triangles, box)
    inside = _mesh_mask(points_a, triangles, (SIZE, SIZE), erode=3)
    assert inside.sum() > 5000
    error = np.abs(back - image)[inside]
    assert error.max() < 0.5, error.max()
    assert error.mean() < 0.1, error.mean()
    # The intermediate image really is moved.
    assert np.abs(on_b - image)[inside].mean() > 2.0


def test_warp_region_outside_the_mesh(face_mesh):
    points, triangles = face_mesh
    source = np.full((SIZE, SIZE), 50.0, np.float32)
    out = warp_region(source, points, points, triangles, (0, 0, SIZE, SIZE), border_value=7.0)
    outside = ~_mesh_mask(points, triangles, (SIZE, SIZE))
    outside = cv2.erode(outside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert np.all(out[outside] == 7.0)
    kept = warp_region(np.arange(SIZE * SIZE, dtype=np.float32).reshape(SIZE, SIZE), points, points + 5.0,
                       triangles, (0, 0, SIZE, SIZE), keep_missing=True)
    far = np.zeros((SIZE, SIZE), bool)
    far[:5, :5] = True  # far outside the mesh: pixels stay where they are
    np.testing.assert_array_equal(kept[far], np.arange(SIZE * SIZE, dtype=np.float32).reshape(SIZE, SIZE)[far])


# -------------------------------------------------------------------------------- the sampler


@pytest.fixture
def sampler(face68):
    reference = extend_landmarks(face68 + [70.0, 65.0])
    return ReferenceSampler(reference, triangulate(reference), (130, 140))


def test_reference_sampler_coordinates_follow_a_global_affine_exactly(sampler):
    matrix = np.array([[1.1, 0.2], [-0.15, 0.95]])
    shift = np.array([20.0, 15.0])
    coords = sampler.source_coordinates(_affine(sampler.points, matrix, shift))
    pixels = np.stack([sampler.pixel_cols, sampler.pixel_rows], 1).astype(np.float64)
    np.testing.assert_allclose(coords, _affine(pixels, matrix, shift), atol=1e-9)
    # The barycentric weights rebuild each pixel from its triangle's corners (edge pixels that the
    # rasteriser adds just outside a triangle get slightly negative weights: extrapolation).
    np.testing.assert_allclose(sampler.bary.sum(1), 1.0, atol=1e-12)
    corners = sampler.points[sampler.vertex_index]
    np.testing.assert_allclose(np.einsum("pk,pkd->pd", sampler.bary, corners), pixels, atol=1e-9)
    assert np.mean(sampler.bary.min(1) >= -1e-9) > 0.8


def test_reference_sampler_samples_an_affine_image_exactly(sampler):
    rng = np.random.default_rng(11)
    # A non-affine mesh in the image: each reference pixel maps through its own triangle's affine map.
    image_points = _affine(sampler.points, [[1.2, 0.1], [-0.1, 1.1]], [25.0, 10.0])
    image_points = image_points + rng.uniform(-1.5, 1.5, image_points.shape)
    a, b, c = 0.7, -0.4, 90.0
    xs, ys = _grid((220, 220))
    image = (a * xs + b * ys + c).astype(np.float32)
    values = sampler.sample(image, image_points)
    coords = sampler.source_coordinates(image_points)
    assert values.shape == (int(sampler.mask.sum()),) and values.dtype == np.float32
    expected = a * coords[:, 0] + b * coords[:, 1] + c
    # Exact up to OpenCV's 1/32-pixel bilinear weights and float32.
    tolerance = (abs(a) + abs(b)) / 32.0 + 1e-3
    assert np.abs(values - expected).max() <= tolerance
    # Multi-channel: each channel its own affine function.
    stack = np.dstack([image, (0.1 * xs + 0.3 * ys).astype(np.float32), np.full_like(image, 5.0)])
    values3 = sampler.sample(stack, image_points)
    assert values3.shape == (len(coords), 3)
    np.testing.assert_allclose(values3[:, 0], values, atol=1e-4)
    assert np.abs(values3[:, 1] - (0.1 * coords[:, 0] + 0.3 * coords[:, 1])).max() <= 0.4 / 32 + 1e-3
    np.testing.assert_allclose(values3[:, 2], 5.0)


# ------------------------------------------------------------------------------ texture space


@pytest.fixture
def space(face68):
    points = extend_landmarks(face68)
    layout = TextureLayout.from_mean_shape(points, triangulate(points))
    return TextureSpace(layout)


def test_texture_layout_is_even_sized_and_holds_the_mesh(space):
    layout = space.layout
    assert layout.height % 2 == 0 and layout.width % 2 == 0
    assert layout.points.min() >= 2 - 1e-9
    assert layout.points[:, 0].max() <= layout.width - 2 and layout.points[:, 1].max() <= layout.height - 2
    assert space.size == space.n_luma + 2 * space.n_chroma
    assert space.n_luma == int(space.luma.mask.sum())
    assert 3.5 < space.n_luma / space.n_chroma < 4.5
    assert space.alpha.shape == (layout.height, layout.width)
    assert space.alpha.max() == pytest.approx(1.0) and np.all(space.alpha[~space.luma.mask] == 0.0)


def _ycc_function(x, y):
    """A smooth YCrCb image as a function of position: (..., 3) float."""
    return np.stack([128 + 60 * np.sin(x / 25.0) * np.cos(y / 30.0), 128 + 20 * np.sin(y / 30.0),
                     128 + 20 * np.cos(x / 35.0)], -1)


def _smooth_ycc_frame(height, width):
    xs, ys = _grid((height, width))
    return np.clip(np.rint(_ycc_function(xs, ys)), 0, 255).astype(np.uint8)


def test_texture_sample_then_to_image_reproduces_a_smooth_image(space):
    layout = space.layout
    frame = _smooth_ycc_frame(220, 240)
    # The face sits in the frame at a similarity of the reference layout.
    pose = np.array([np.log(1.25), 0.2, 40.0, 20.0])
    mesh_points = apply_pose(layout.points, pose)
    g = space.sample(frame, mesh_points)
    assert g.shape == (space.size,) and g.dtype == np.float32
    image = space.to_image(g)
    assert image.shape == (layout.height, layout.width, 3) and image.dtype == np.float32
    xs, ys = _grid((layout.height, layout.width))
    mapped = apply_pose(np.stack([xs, ys], -1), pose)
    expected = _ycc_function(mapped[..., 0], mapped[..., 1])
    inside = cv2.erode(space.luma.mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert inside.sum() > 0.5 * space.n_luma
    error = np.abs(image - expected)[inside]  # (P, 3)
    assert error[:, 0].max() < 1.25, error[:, 0].max()  # luma: uint8 rounding in and out + bilinear
    assert error[:, 1:].max() < 1.5, error[:, 1:].max()  # chroma: half resolution, then upsampled
    assert error.mean() < 0.5
    # Luma inside the mask is exactly the sampled values, in raster order.
    np.testing.assert_array_equal(image[..., 0][space.luma.mask], g[: space.n_luma])


def test_texture_to_image_fills_outside_with_nearest_inside(space):
    g = np.arange(space.size, dtype=np.float32)
    image = space.to_image(g)
    luma = image[..., 0]
    inside_values = set(g[: space.n_luma].tolist())
    assert set(np.unique(luma[~space.luma.mask]).tolist()) <= inside_values
    assert np.isfinite(image).all()


def test_texture_identity_sampling_of_a_constant_frame(space):
    layout = space.layout
    frame = np.empty((layout.height + 10, layout.width + 10, 3), np.uint8)
    frame[...] = (200, 90, 160)
    g = space.sample(frame, layout.points + 5.0)
    np.testing.assert_array_equal(g[: space.n_luma], 200)
    np.testing.assert_array_equal(g[space.n_luma : space.n_luma + space.n_chroma], 90)
    np.testing.assert_array_equal(g[space.n_luma + space.n_chroma :], 160)


# ------------------------------------------------------------------------------ canonical frame


def test_canonical_scale_shrinks_a_large_face_to_the_canonical_distance_and_never_enlarges_one(face68):
    eyes = inter_ocular_distance(face68)  # about 36 px
    for iod in (16.0, 30.0):
        scale = canonical_scale(face68, iod)
        assert inter_ocular_distance(face68 * scale) == pytest.approx(iod)
    assert canonical_scale(face68, 2.0 * eyes) == 1.0  # a face smaller than the canonical grid stays as it is
    assert canonical_scale(face68, None) == 1.0
    with pytest.raises(ValueError, match="positive"):
        canonical_scale(face68, 0.0)


def test_canonical_layout_size_follows_the_distance_not_the_face(face68):
    points = extend_landmarks(face68)  # eyes about 36 px apart: 2x and 3x are both over 40
    layouts = [TextureLayout.from_mean_shape(p, triangulate(p), canonical_scale(p[:N_LANDMARKS], 40.0))
               for p in (2.0 * points, 3.0 * points)]
    assert (layouts[0].height, layouts[0].width) == (layouts[1].height, layouts[1].width)
    np.testing.assert_allclose(layouts[0].points, layouts[1].points, atol=1e-9)


def test_a_minified_face_is_low_passed_before_it_is_sampled(space):
    """Stripes one pixel wide, sampled at one texture pixel per four image pixels: bilinear sampling
    alone would alias them into the texture at full contrast (+-100 grey levels); filtered, the
    texture holds their mean."""
    layout = space.layout
    h, w = 4 * layout.height + 40, 4 * layout.width + 40
    frame = np.empty((h, w, 3), np.uint8)
    frame[...] = 128
    frame[..., 0] = np.where(np.arange(w) % 2 == 0, 28, 228)[None, :]
    mesh_points = apply_pose(layout.points, np.array([np.log(4.0), 0.0, 20.0, 20.0]))
    assert space.minification(mesh_points) == pytest.approx(4.0)
    luma = space.sample(frame, mesh_points)[: space.n_luma]
    assert abs(float(luma.mean()) - 128.0) < 5.0
    assert float(luma.std()) < 10.0
    # At the grid's own scale nothing is filtered: the stripes come through at full contrast.
    same = space.sample(frame, apply_pose(layout.points, np.array([0.0, 0.0, 20.0, 20.0])))[: space.n_luma]
    assert float(same.std()) > 60.0
