"""Texture model: shape-normalised YCrCb pixels and their PCA (paper Eq. 2, ``g = g_mean + P_g b_g``).

Each training frame is warped piecewise-affinely onto the mean shape (the reference layout, in the
texture's own pixel grid, about one texture pixel per image pixel at the mean face size). The
texture vector holds the luma of every reference pixel inside the mesh, then Cr and Cb at half
resolution in each direction (a quarter of the samples: the eye is far less sensitive to chroma
detail, and chroma barely changes with expression).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from codec.model.mesh import ReferenceSampler
from codec.model.pca import Pca, fit_pca

#: Reference pixels left around the mesh's bounding box.
MARGIN_PX = 2
#: Width (reference pixels) over which the pasted face fades out towards the mesh edge.
FEATHER_PX = 3.0


@dataclass
class TextureLayout:
    """Where the mesh lies in the texture grid: reference points (V, 2), triangles (T, 3), grid size."""

    points: np.ndarray
    triangles: np.ndarray
    height: int
    width: int

    @classmethod
    def from_mean_shape(cls, mean_points: np.ndarray, triangles: np.ndarray, scale: float = 1.0) -> TextureLayout:
        """Place the (extended) mean shape, scaled by ``scale`` texture pixels per pixel, in a grid."""
        pts = mean_points * scale
        low = pts.min(axis=0) - MARGIN_PX
        pts = pts - low
        # Even sizes, so the half-resolution chroma grid lines up with the luma grid exactly.
        width = int(np.ceil(pts[:, 0].max() + MARGIN_PX)) + 1
        height = int(np.ceil(pts[:, 1].max() + MARGIN_PX)) + 1
        return cls(points=pts, triangles=triangles, height=height + (height & 1), width=width + (width & 1))


class TextureSpace:
    """Sampling frames into texture vectors and turning texture vectors back into images.

    Built from a `TextureLayout`; holds the precomputed luma and chroma samplers, the masks, the
    fill indices (each pixel outside the mesh copies its nearest inside pixel, so bilinear sampling
    at the mesh edge never mixes in black) and the feathered alpha used when pasting.
    """

    def __init__(self, layout: TextureLayout):
        self.layout = layout
        shape = (layout.height, layout.width)
        self.luma = ReferenceSampler(layout.points, layout.triangles, shape)
        half = (layout.height // 2, layout.width // 2)
        # Half-resolution grid: pixel centre (i, j) of the chroma grid sits at luma (2i + 0.5, 2j + 0.5).
        self.chroma = ReferenceSampler((layout.points - 0.5) / 2.0, layout.triangles, half)
        self.n_luma = int(self.luma.mask.sum())
        self.n_chroma = int(self.chroma.mask.sum())
        self.size = self.n_luma + 2 * self.n_chroma
        self._luma_fill = _nearest_inside(self.luma.mask)
        self._chroma_fill = _nearest_inside(self.chroma.mask)
        distance = cv2.distanceTransform(np.pad(self.luma.mask, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        self.alpha = np.clip((distance - 0.5) / FEATHER_PX, 0.0, 1.0).astype(np.float32)

    def sample(self, frame: np.ndarray, mesh_points: np.ndarray) -> np.ndarray:
        """Texture vector (float32, ``size``) of a YCrCb frame whose mesh lies at ``mesh_points`` (V, 2)."""
        y = self.luma.sample(frame[..., 0], mesh_points)
        small = cv2.resize(frame[..., 1:], (frame.shape[1] // 2, frame.shape[0] // 2), interpolation=cv2.INTER_AREA)
        # The half-size image's pixel (i, j) covers full-size pixels 2i..2i+1: its centre is 2i + 0.5.
        chroma = self.chroma.sample(small, (mesh_points - 0.5) / 2.0)
        return np.concatenate([y, chroma[:, 0], chroma[:, 1]])

    def to_image(self, g: np.ndarray) -> np.ndarray:
        """Reference-grid YCrCb float32 image (H, W, 3) of a texture vector, edge-filled outside."""
        h, w = self.layout.height, self.layout.width
        y = g[: self.n_luma]
        cr = g[self.n_luma : self.n_luma + self.n_chroma]
        cb = g[self.n_luma + self.n_chroma :]
        luma = np.zeros(h * w, np.float32)
        luma[self.luma.mask.ravel()] = y
        luma = luma[self._luma_fill].reshape(h, w)
        chroma = np.zeros((self.chroma.mask.size, 2), np.float32)
        chroma[self.chroma.mask.ravel(), 0] = cr
        chroma[self.chroma.mask.ravel(), 1] = cb
        chroma = chroma[self._chroma_fill].reshape(h // 2, w // 2, 2)
        chroma = cv2.resize(chroma, (w, h), interpolation=cv2.INTER_LINEAR)
        return np.dstack([luma, chroma])


def _nearest_inside(mask: np.ndarray) -> np.ndarray:
    """Flat index, for every pixel, of the nearest pixel inside ``mask`` (itself when inside)."""
    _, (rows, cols) = ndimage.distance_transform_edt(~mask, return_indices=True)
    return (rows * mask.shape[1] + cols).ravel()


@dataclass
class TextureModel:
    """The texture space and the PCA of training texture vectors."""

    space: TextureSpace
    pca: Pca

    @property
    def n_components(self) -> int:
        return self.pca.n_components

    def reconstruct(self, params: np.ndarray) -> np.ndarray:
        """Texture vector from b_g (clamped to +-3 sqrt(lambda), paper Eq. 6)."""
        return self.pca.reconstruct(params, clamp=True).astype(np.float32)


def fit_texture_model(
    textures: np.ndarray, space: TextureSpace, *, components: int | None = None, variance: float | None = None
) -> tuple[TextureModel, np.ndarray]:
    """PCA of the training texture vectors (M, size); returns the model and the training b_g (M, n)."""
    pca = fit_pca(textures.astype(np.float64), components=components, variance=variance, what="texture")
    return TextureModel(space=space, pca=pca), pca.project(textures, clamp=False)
