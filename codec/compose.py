"""Whole-frame composition: one head, in the right place.

Pasting a rebuilt face onto a static neutral frame leaves the neutral frame's own head visible
wherever the head has moved (a ghost head). So the neutral frame itself is warped first, with a mesh
that spans the whole frame:

* the ring of derived points just outside the face (it follows the face's shape),
* a band further out (hair, ears, neck) that moves rigidly with the head pose, and
* fixed points on the frame border, so the scenery far from the head stays put.

The band is kept narrow (``BAND_EXPAND``) so window frames and furniture are not dragged along.
Then the rebuilt face texture is warped onto the face mesh and pasted with an alpha that fades out
between the face outline and the ring (a feathered seam, outside the scored face region). Poisson
cloning (``cv2.seamlessClone``) is available as an option; it shifts intensities and costs dB.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from codec.mesh import (
    N_RING,
    affine_maps,
    border_points,
    extend_landmarks,
    head_band,
    rasterise,
    sample_maps,
    triangulate,
)
from codec.shape import apply_pose, invert_pose

#: The head band sits this fraction outside the face outline (the ring is at 0.12) ...
BAND_EXPAND = 0.35
#: ... and is raised by this fraction of the chin-to-brow vector, to take in the hair.
BAND_LIFT = 0.15
#: Width (pixels, Gaussian sigma) of the fade between the moving head layer and the static plate.
BAND_FEATHER_PX = 2.0
SEAMS = ("feather", "poisson")
BACKGROUNDS = ("layered", "warp", "static")


@dataclass
class FrameMesh:
    """The whole-frame mesh of the neutral frame: ring + band (in head coordinates) + border."""

    neutral_points: np.ndarray  # (V, 2) image pixels in the neutral frame
    band_reference: np.ndarray  # (27, 2) band points in the head's pose-free reference frame
    border: np.ndarray  # (B, 2) fixed image pixels
    triangles: np.ndarray  # (T, 3) indices into [ring, band, border]

    @classmethod
    def build(cls, neutral_landmarks: np.ndarray, neutral_pose: np.ndarray, width: int, height: int) -> FrameMesh:
        ring = extend_landmarks(neutral_landmarks)[-N_RING:]
        band = head_band(neutral_landmarks, BAND_EXPAND, BAND_LIFT)
        border = border_points(width, height)
        points = np.concatenate([ring, band, border])
        return cls(neutral_points=points, band_reference=invert_pose(band, neutral_pose), border=border,
                   triangles=triangulate(points))

    def target_points(self, face_points: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Whole-frame mesh for a frame whose extended face points (105, 2) and pose are given."""
        ring = face_points[-N_RING:]
        band = apply_pose(self.band_reference, pose)
        return np.concatenate([ring, band, self.border])


    def band_points(self, target: np.ndarray) -> np.ndarray:
        """The band's points (27, 2) within a whole-frame mesh from `target_points`."""
        return target[N_RING : 2 * N_RING]


def head_layer_alpha(band: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Float32 (H, W) weight of the moving head layer: 1 inside the band polygon, feathered edge."""
    mask = np.zeros(shape, np.float32)
    cv2.fillPoly(mask, [np.round(band * 16).astype(np.int32)], 1.0, lineType=cv2.LINE_8, shift=4)
    return cv2.GaussianBlur(mask, (0, 0), BAND_FEATHER_PX)


def background_plate(frames: np.ndarray, bands: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """The scene without the person: per pixel, the median of the training frames in which the head
    band (dilated) does not cover it. Pixels no frame shows are inpainted from their neighbours.

    Compositing the moving head over this plate (not over the neutral frame itself) is what keeps
    the neutral frame's own head from showing as a ghost where the head has moved away.
    """
    h, w = frames.shape[1:3]
    covered = np.zeros((len(frames), h, w), np.uint8)
    for index, band in enumerate(bands):
        cv2.fillPoly(covered[index], [np.round(band * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        covered[index] = cv2.dilate(covered[index], np.ones((5, 5), np.uint8))
    stack = frames.astype(np.float32)
    stack[covered.astype(bool)] = np.nan
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        plate = np.nanmedian(stack, axis=0)
    never = np.isnan(plate[..., 0])
    plate[never] = fallback[never]
    plate = np.clip(np.rint(plate), 0, 255).astype(np.uint8)
    if never.any():
        plate = cv2.inpaint(plate, never.astype(np.uint8), 5, cv2.INPAINT_TELEA)
    return plate


def warp_neutral(neutral: np.ndarray, mesh: FrameMesh, target: np.ndarray) -> np.ndarray:
    """The neutral frame (H, W, 3) uint8 warped so its head lies on the ``target`` whole-frame mesh."""
    h, w = neutral.shape[:2]
    ids = rasterise(target, mesh.triangles, (h, w))
    maps = affine_maps(target, mesh.neutral_points, mesh.triangles)
    map_x, map_y = sample_maps(ids, maps)
    # Pixels the raster missed (none in practice: the border points span the frame) keep their place.
    missing = ids < 0
    if missing.any():
        ys, xs = np.nonzero(missing)
        map_x[ys, xs], map_y[ys, xs] = xs, ys
    return cv2.remap(neutral, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def paste_face(background: np.ndarray, texture_rgba: np.ndarray, reference_points: np.ndarray,
               face_triangles: np.ndarray, face_points: np.ndarray, seam: str = "feather") -> np.ndarray:
    """Warp the reference-grid texture (h, w, 4: YCrCb + alpha, float32) onto ``face_points`` and paste.

    Only the face's bounding box is rasterised; the result is a new uint8 frame.
    """
    h, w = background.shape[:2]
    x0, y0 = np.floor(face_points.min(axis=0)).astype(int)
    x1, y1 = np.ceil(face_points.max(axis=0)).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    out = background.copy()
    if x1 <= x0 or y1 <= y0:
        return out  # the face lies wholly outside the frame
    ids = rasterise(face_points, face_triangles, (y1 - y0, x1 - x0), offset=(x0, y0))
    maps = affine_maps(face_points, reference_points, face_triangles)
    map_x, map_y = sample_maps(ids, maps, offset=(x0, y0))
    warped = cv2.remap(texture_rgba, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=(0, 0, 0, 0))
    alpha = warped[..., 3:4]
    region = out[y0:y1, x0:x1]
    if seam == "poisson":
        return _poisson_paste(out, warped, (x0, y0))
    blended = region.astype(np.float32) * (1.0 - alpha) + warped[..., :3] * alpha
    out[y0:y1, x0:x1] = np.clip(blended + 0.5, 0, 255).astype(np.uint8)
    return out


def _poisson_paste(background: np.ndarray, warped: np.ndarray, offset: tuple[int, int]) -> np.ndarray:
    """Poisson cloning of the warped face (an option: it moves intensities, costing several dB)."""
    mask = (warped[..., 3] > 0.5).astype(np.uint8) * 255
    if mask.sum() == 0:
        return background
    source = np.zeros_like(background)
    x0, y0 = offset
    hh, ww = mask.shape
    source[y0:y0 + hh, x0:x0 + ww] = np.clip(warped[..., :3] + 0.5, 0, 255).astype(np.uint8)
    full_mask = np.zeros(background.shape[:2], np.uint8)
    full_mask[y0:y0 + hh, x0:x0 + ww] = mask
    ys, xs = np.nonzero(full_mask)
    centre = (int((xs.min() + xs.max() + 1) // 2), int((ys.min() + ys.max() + 1) // 2))
    # seamlessClone works on BGR-like 3-channel images; the channel meaning does not matter to it.
    return cv2.seamlessClone(source, background, full_mask, centre, cv2.NORMAL_CLONE)
