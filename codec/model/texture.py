"""Texture model: shape-normalised YCrCb pixels and their PCA (paper Eq. 2, ``g = g_mean + P_g b_g``).

Each training frame is warped piecewise-affinely onto the mean shape (the reference layout). The
layout is a CANONICAL frame: the mean shape at the camera's scale, shrunk where its inter-ocular
distance (between the eye centres, landmarks 36-41 and 42-47) is over `CANONICAL_IOD_PX` texture
pixels; so however many pixels a face covers, the texture vector's length, and with it the texture
basis, the model's size and the encoder's per-frame cost, stay bounded. A small face (carphone's
eyes are about 20 px apart) is not enlarged: upsampling it would add no detail, only cost (8.5x the
samples on carphone, and 0.13 dB less face PSNR measured by ``tools.canonical_size``). The
decoder's piecewise-affine warp maps the canonical triangles to the frame's at any output size. A
face larger in the frame than in the canonical grid is low-pass filtered before it is sampled
(`TextureSpace.sample`), so the texture holds no aliasing.

The texture vector holds the luma of every reference pixel inside the mesh, then Cr and Cb at half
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
#: Largest inter-ocular distance of the mean shape in the canonical texture grid, texture pixels
#: (a face whose eyes are closer is sampled at the camera's scale). Chosen by
#: held-out face PSNR and compact model size at 176x144, 640x360 and 1280x720
#: (``python3 -m tools.canonical_size``; the table is in docs/records/canonical_size.json).
CANONICAL_IOD_PX = 64.0
#: Eye landmarks (68-point scheme): the two eyes' six points each.
LEFT_EYE, RIGHT_EYE = slice(36, 42), slice(42, 48)
#: Below this anti-alias blur (image pixels) the frame is sampled as it is (OpenCV's 8-bit Gaussian
#: kernel is the identity there anyway).
MIN_BLUR_SIGMA = 0.2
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


def inter_ocular_distance(landmarks: np.ndarray) -> float:
    """Distance (pixels) between the two eye centres of 68 landmarks (68, 2)."""
    return float(np.linalg.norm(landmarks[LEFT_EYE].mean(axis=0) - landmarks[RIGHT_EYE].mean(axis=0)))


def canonical_scale(mean_shape: np.ndarray, iod_px: float | None = CANONICAL_IOD_PX) -> float:
    """Texture pixels per reference pixel that put the mean shape's (68, 2) eyes at most ``iod_px``
    apart: 1.0 (the camera's own scale at the mean face size) for a face whose eyes are closer, so a
    small face is never enlarged; ``None``: always 1.0 (the layout before issue 16)."""
    if iod_px is None:
        return 1.0
    if not (np.isfinite(iod_px) and iod_px > 0):
        raise ValueError(f"canonical inter-ocular distance {iod_px} must be a positive number of pixels")
    return min(1.0, float(iod_px) / inter_ocular_distance(mean_shape))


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
        self.luma_fill = nearest_inside(self.luma.mask)
        self.chroma_fill = nearest_inside(self.chroma.mask)
        distance = cv2.distanceTransform(np.pad(self.luma.mask, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        self.alpha = np.clip((distance - 0.5) / FEATHER_PX, 0.0, 1.0).astype(np.float32)

    def sample(self, frame: np.ndarray, mesh_points: np.ndarray) -> np.ndarray:
        """Texture vector (float32, ``size``) of a YCrCb frame whose mesh lies at ``mesh_points`` (V, 2).

        Where the face is larger in the frame than in the texture grid (by a factor k > 1), the
        face's box is first blurred with a Gaussian of sigma (k - 1) / 2 image pixels (the
        anti-aliasing of ``skimage.transform.rescale``), so bilinear sampling at k-pixel steps does
        not alias fine detail (skin, hair) into the texture.
        """
        frame, mesh_points = self._prefiltered(frame, mesh_points)
        y = self.luma.sample(frame[..., 0], mesh_points)
        small = cv2.resize(frame[..., 1:], (frame.shape[1] // 2, frame.shape[0] // 2), interpolation=cv2.INTER_AREA)
        # The half-size image's pixel (i, j) covers full-size pixels 2i..2i+1: its centre is 2i + 0.5.
        chroma = self.chroma.sample(small, (mesh_points - 0.5) / 2.0)
        return np.concatenate([y, chroma[:, 0], chroma[:, 1]])

    def minification(self, mesh_points: np.ndarray) -> float:
        """Image pixels per texture pixel of a mesh at ``mesh_points`` (V, 2): the RMS spread of the
        image mesh over that of the layout's."""
        image = mesh_points - mesh_points.mean(axis=0)
        grid = self.layout.points - self.layout.points.mean(axis=0)
        return float(np.sqrt((image**2).sum() / max((grid**2).sum(), 1e-12)))

    def _prefiltered(self, frame: np.ndarray, mesh_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame's face box, blurred against aliasing, and the mesh in its coordinates (or both
        unchanged when the face is not minified)."""
        sigma = (self.minification(mesh_points) - 1.0) / 2.0
        if sigma < MIN_BLUR_SIGMA:
            return frame, mesh_points
        box, offset = self._blurred_box(frame, mesh_points, sigma, 0)
        return box, mesh_points - offset

    def prefiltered_box(self, frame: np.ndarray, mesh_points: np.ndarray, *,
                        margin_px: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The box of ``frame`` (H, W[, C]) around a mesh at ``mesh_points`` (V, 2), ``margin_px``
        pixels wider on every side, anti-aliased as `sample` filters it, and its (x, y) offset in
        the frame (pixels): what a fitter samples while the mesh moves a little (`codec.canonical_fit`)."""
        sigma = (self.minification(mesh_points) - 1.0) / 2.0
        return self._blurred_box(frame, mesh_points, sigma if sigma >= MIN_BLUR_SIGMA else 0.0, int(margin_px))

    def _blurred_box(self, frame: np.ndarray, mesh_points: np.ndarray, sigma: float,
                     margin_px: int) -> tuple[np.ndarray, np.ndarray]:
        """The frame's box around the mesh (with the blur's reach and ``margin_px``), blurred with
        ``sigma`` (none at 0), and its (x, y) offset."""
        h, w = frame.shape[:2]
        reach = int(np.ceil(3.0 * sigma)) + 2 + margin_px
        low = np.floor(mesh_points.min(axis=0)).astype(int) - reach
        high = np.ceil(mesh_points.max(axis=0)).astype(int) + reach + 1
        x0, y0 = min(max(int(low[0]), 0), w - 1), min(max(int(low[1]), 0), h - 1)
        x1, y1 = max(min(int(high[0]), w), x0 + 1), max(min(int(high[1]), h), y0 + 1)
        # Even offsets and sides, so the half-resolution chroma grid of the box lines up with the frame's.
        x0, y0 = x0 - (x0 & 1), y0 - (y0 & 1)
        x1, y1 = x0 + max((x1 - x0) // 2 * 2, 2), y0 + max((y1 - y0) // 2 * 2, 2)
        box = frame[y0:y1, x0:x1]
        if sigma > 0:
            box = cv2.GaussianBlur(box, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        return box, np.array([x0, y0], np.float64)

    def to_image(self, g: np.ndarray) -> np.ndarray:
        """Reference-grid YCrCb float32 image (H, W, 3) of a texture vector, edge-filled outside."""
        h, w = self.layout.height, self.layout.width
        y = g[: self.n_luma]
        cr = g[self.n_luma : self.n_luma + self.n_chroma]
        cb = g[self.n_luma + self.n_chroma :]
        luma = np.zeros(h * w, np.float32)
        luma[self.luma.mask.ravel()] = y
        luma = luma[self.luma_fill].reshape(h, w)
        chroma = np.zeros((self.chroma.mask.size, 2), np.float32)
        chroma[self.chroma.mask.ravel(), 0] = cr
        chroma[self.chroma.mask.ravel(), 1] = cb
        chroma = chroma[self.chroma_fill].reshape(h // 2, w // 2, 2)
        chroma = cv2.resize(chroma, (w, h), interpolation=cv2.INTER_LINEAR)
        return np.dstack([luma, chroma])


def nearest_inside(mask: np.ndarray) -> np.ndarray:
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
