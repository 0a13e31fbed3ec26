"""Mesh geometry shared by the texture model and the compositor.

Two jobs, both vectorised:

* Derive extra mesh vertices from the 68 landmarks — a forehead row above the brows and a ring about
  12% outside the face outline — so the texture model covers the forehead and its wrinkles and the
  blend seam falls outside the face. They are a fixed function of the 68 points, so nothing extra is
  ever sent. The function commutes with similarity transforms (it only adds and scales vectors), so
  deriving then moving equals moving then deriving.
* Piecewise-affine warping over a triangulation: for every pixel of a destination image, the
  coordinates in a source image that it samples, fed to ``cv2.remap``. Triangles are rasterised by
  OpenCV (one small ``fillConvexPoly`` per triangle, never a Python loop over pixels) and each
  pixel's source coordinate is one gathered affine map.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import Delaunay

N_LANDMARKS = 68
JAW = np.arange(0, 17)
BROWS = np.arange(17, 27)
#: The forehead row sits this fraction of the chin-to-brow distance above each brow point.
FOREHEAD_LIFT = 0.30
#: The ring sits this fraction outside the face outline (jaw + forehead row), about the centroid.
RING_EXPAND = 0.12
#: Number of derived points: 10 forehead + 27 ring.
N_FOREHEAD = len(BROWS)
N_RING = len(JAW) + N_FOREHEAD
N_FACE_POINTS = N_LANDMARKS + N_FOREHEAD + N_RING
#: Sub-pixel precision of the triangle rasteriser (OpenCV ``shift`` bits).
_SHIFT = 4


def face_outline(points: np.ndarray) -> np.ndarray:
    """Closed outline of the face (..., 27, 2): the jaw left to right, then the forehead row back."""
    chin = points[..., 8:9, :]
    brows = points[..., BROWS, :]
    up = brows.mean(axis=-2, keepdims=True) - chin
    forehead = brows + FOREHEAD_LIFT * up
    return np.concatenate([points[..., JAW, :], forehead[..., ::-1, :]], axis=-2)


def extend_landmarks(points: np.ndarray) -> np.ndarray:
    """The 68 landmarks (..., 68, 2) plus the forehead row and the outer ring: (..., 105, 2) pixels."""
    outline = face_outline(points)
    forehead = outline[..., len(JAW) :, :][..., ::-1, :]
    centre = points.mean(axis=-2, keepdims=True)
    ring = centre + (1.0 + RING_EXPAND) * (outline - centre)
    return np.concatenate([points, forehead, ring], axis=-2)


def head_band(points: np.ndarray, expand: float, lift: float = 0.0) -> np.ndarray:
    """Points (..., 27, 2) on the face outline expanded by ``expand`` about the centroid and raised by
    ``lift`` times the chin-to-brow vector (hair grows above the forehead, not below the chin): the
    outline of the hair, ears and neck that move with the head."""
    outline = face_outline(points)
    centre = points.mean(axis=-2, keepdims=True)
    up = points[..., BROWS, :].mean(axis=-2, keepdims=True) - points[..., 8:9, :]
    return centre + (1.0 + expand) * (outline - centre) + lift * up


def border_points(width: int, height: int, per_side: int = 4) -> np.ndarray:
    """Fixed points on the frame border (corners included), ``per_side`` intervals per side."""
    xs = np.linspace(0, width - 1, per_side + 1)
    ys = np.linspace(0, height - 1, per_side + 1)
    top = np.stack([xs, np.zeros_like(xs)], 1)
    bottom = np.stack([xs, np.full_like(xs, height - 1)], 1)
    left = np.stack([np.zeros_like(ys[1:-1]), ys[1:-1]], 1)
    right = np.stack([np.full_like(ys[1:-1], width - 1), ys[1:-1]], 1)
    return np.concatenate([top, bottom, left, right])


def triangulate(points: np.ndarray) -> np.ndarray:
    """Delaunay triangles (T, 3) of vertex indices, dropping slivers of (nearly) zero area."""
    tri = Delaunay(points).simplices.astype(np.int32)
    area = triangle_areas(points, tri)
    return tri[np.abs(area) > 1e-6]


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed areas (T,) in square pixels (positive = counter-clockwise in image coordinates)."""
    a, b, c = points[triangles[:, 0]], points[triangles[:, 1]], points[triangles[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def affine_maps(dst: np.ndarray, src: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-triangle affine maps (T, 2, 3) taking destination pixel coordinates to source ones."""
    d = dst[triangles]  # (T, 3, 2)
    s = src[triangles]
    ones = np.ones((len(triangles), 3, 1))
    d_h = np.concatenate([d, ones], axis=2)  # (T, 3, 3): rows are [x, y, 1]
    # Solve d_h @ M^T = s for each triangle; degenerate triangles get a least-squares map.
    try:
        mt = np.linalg.solve(d_h, s)  # (T, 3, 2)
    except np.linalg.LinAlgError:
        mt = np.stack([np.linalg.lstsq(dh, ss, rcond=None)[0] for dh, ss in zip(d_h, s, strict=True)])
    return mt.transpose(0, 2, 1)


def rasterise(points: np.ndarray, triangles: np.ndarray, shape: tuple[int, int],
              offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Triangle index per pixel (H, W) int32 (-1 outside every triangle).

    ``offset`` is the (x, y) of the raster's top-left pixel, for rasterising only a region of a frame.
    """
    ids = np.full(shape, -1, np.int32)
    polygons = np.round((points - np.asarray(offset, np.float64)) * (1 << _SHIFT)).astype(np.int32)[triangles]
    fill = cv2.fillConvexPoly  # positional arguments: this loop is the renderer's hot spot
    for index in range(len(polygons)):
        fill(ids, polygons[index], index, cv2.LINE_8, _SHIFT)
    return ids


def sample_maps(ids: np.ndarray, maps: np.ndarray, offset: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` coordinate maps (two float32 (H, W)) from a triangle raster and per-triangle maps.

    Pixels outside every triangle get -1 coordinates (sampled as the border value).
    """
    h, w = ids.shape
    xs = np.arange(offset[0], offset[0] + w, dtype=np.float32)[None, :]
    ys = np.arange(offset[1], offset[1] + h, dtype=np.float32)[:, None]
    outside = np.array([[0, 0, -1, 0, 0, -1]], np.float32)  # ids == -1: coordinates (-1, -1)
    if len(maps) < 256:
        # One lookup table per coefficient, indexed by triangle + 1 as uint8 (0: outside): OpenCV's
        # LUT gathers float32 four times faster than numpy's take from int32 indices.
        table = np.zeros((6, 256), np.float32)
        table[:, : len(maps) + 1] = np.concatenate([outside, maps.reshape(-1, 6).astype(np.float32)]).T
        index = (ids + 1).astype(np.uint8)
        c = [cv2.LUT(index, column) for column in table]
    else:
        # One gather per coefficient from its own column (ids == -1 picks the last row), 3x faster
        # than gathering whole rows.
        table = np.concatenate([maps.reshape(-1, 6).astype(np.float32), outside])
        c = [np.take(column, ids) for column in np.ascontiguousarray(table.T)]
    # c0 * x + c1 * y + c2 in float32, in that order, in place (the same values as with temporaries).
    for a, b, k in ((c[0], c[1], c[2]), (c[3], c[4], c[5])):
        a *= xs
        b *= ys
        a += b
        a += k
    return c[0], c[3]


class ReferenceSampler:
    """Sample any image into a fixed reference layout of the mesh, and back.

    The reference layout (the mean shape, in the texture's own pixel grid) never changes, so each
    reference pixel's triangle and barycentric coordinates are computed once; warping an image onto
    the reference is then one small matrix product and one ``cv2.remap``.
    """

    def __init__(self, reference_points: np.ndarray, triangles: np.ndarray, shape: tuple[int, int]):
        self.points = reference_points
        self.triangles = triangles
        self.shape = shape
        self.ids = rasterise(reference_points, triangles, shape)
        self.mask = self.ids >= 0
        ys, xs = np.nonzero(self.mask)
        self.pixel_rows, self.pixel_cols = ys, xs
        tri = triangles[self.ids[self.mask]]
        a, b, c = reference_points[tri[:, 0]], reference_points[tri[:, 1]], reference_points[tri[:, 2]]
        p = np.stack([xs, ys], axis=1).astype(np.float64)
        v0, v1, v2 = b - a, c - a, p - a
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
        self.bary = np.stack([1.0 - w1 - w2, w1, w2], axis=1)  # (P, 3)
        self.vertex_index = tri  # (P, 3)

    def source_coordinates(self, image_points: np.ndarray) -> np.ndarray:
        """(P, 2) image coordinates that the reference pixels sample, for mesh points (V, 2)."""
        corners = image_points[self.vertex_index]  # (P, 3, 2)
        return np.einsum("pk,pkd->pd", self.bary, corners)

    def sample(self, image: np.ndarray, image_points: np.ndarray) -> np.ndarray:
        """Warp ``image`` (H, W[, C]) onto the reference: (P[, C]) float32 values of the masked pixels."""
        values = remap_points(image, self.source_coordinates(image_points))
        return (values[:, 0] if image.ndim == 2 else values).astype(np.float32)


def remap_points(image: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Bilinear samples (P, C) of ``image`` (H, W[, C]) at (P, 2) pixel coordinates (x, y), in the
    image's dtype; beyond its edge the edge pixel is repeated."""
    n = len(coords)
    # remap wants a 2-D map below 32767 per side: fold the pixel list into rows of 256.
    rows = -(-n // 256)
    padded = np.zeros((rows * 256, 2), np.float32)
    padded[:n] = coords
    grid = padded.reshape(rows, 256, 2)
    return cv2.remap(image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(rows * 256, -1)[:n]
