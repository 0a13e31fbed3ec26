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

from dataclasses import dataclass

import cv2
import numpy as np

from codec.model.mesh import (
    N_RING,
    affine_maps,
    border_points,
    extend_landmarks,
    head_band,
    rasterise,
    sample_maps,
    triangulate,
)
from codec.model.shape import apply_pose, invert_pose

#: The head band sits this fraction outside the face outline (the ring is at 0.12) ...
BAND_EXPAND = 0.20
#: ... and is raised by this fraction of the chin-to-brow vector, to take in the hair.
BAND_LIFT = 0.30
#: Width (pixels, Gaussian sigma) of the fade between the moving head layer and the static plate.
BAND_FEATHER_PX = 2.0
SEAMS = ("feather", "poisson")
BACKGROUNDS = ("layered", "warp", "static")


@dataclass
class FrameMesh:
    """The whole-frame mesh of the neutral frame: ring + band (in head coordinates) + border."""

    neutral_points: np.ndarray  # (V, 2) image pixels in the neutral frame: [ring, band, border]
    band_reference: np.ndarray  # (27, 2) band points in the head's pose-free reference frame
    border: np.ndarray  # (B, 2) fixed image pixels
    triangles: np.ndarray  # (T, 3) indices into [ring, band, border]: spans the whole frame
    head_triangles: np.ndarray  # (T', 3) indices into [ring, band]: spans the band polygon only

    @classmethod
    def build(cls, neutral_landmarks: np.ndarray, neutral_pose: np.ndarray, width: int, height: int, *,
              whole: bool = True) -> FrameMesh:
        """The mesh of a frame whose landmarks (68, 2) pixels and pose are given. ``whole=False``
        leaves out the whole-frame triangulation (``triangles`` empty), which only the ``warp``
        background uses: a surround picture's backdrop (`codec.surround.backdrop`) is always
        ``layered``, and the Delaunay of the whole frame was a fifth of its cost."""
        ring = extend_landmarks(neutral_landmarks)[-N_RING:]
        band = head_band(neutral_landmarks, BAND_EXPAND, BAND_LIFT)
        border = border_points(width, height)
        points = np.concatenate([ring, band, border])
        triangles = triangulate(points) if whole else np.zeros((0, 3), np.int32)
        return cls(neutral_points=points, band_reference=invert_pose(band, neutral_pose), border=border,
                   triangles=triangles, head_triangles=triangulate(points[: 2 * N_RING]))

    def target_points(self, face_points: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Whole-frame mesh for a frame whose extended face points (105, 2) and pose are given."""
        ring = face_points[-N_RING:]
        band = apply_pose(self.band_reference, pose)
        return np.concatenate([ring, band, self.border])

    @staticmethod
    def band_points(target: np.ndarray) -> np.ndarray:
        """The band's points (27, 2) within a whole-frame mesh from `target_points`."""
        return target[N_RING : 2 * N_RING]


@dataclass(frozen=True)
class Backdrop:
    """What a frame's face is composited on (`compose_background`): a picture of the person whose
    head band moves with the pose (``neutral``: the model's neutral frame, or a decoded picture),
    the scene without the person behind it (``plate``), and the mesh of the first (its head's
    landmarks and pose). Images (H, W, 3) uint8 YCrCb."""

    neutral: np.ndarray
    plate: np.ndarray
    mesh: FrameMesh

    def with_plate(self, plate: np.ndarray) -> Backdrop:
        return Backdrop(self.neutral, plate, self.mesh)


def bounding_box(points: np.ndarray, width: int, height: int, margin: int = 0) -> tuple[int, int, int, int]:
    """Integer (x0, y0, x1, y1) box around ``points``, clipped to the frame (x1, y1 exclusive)."""
    x0, y0 = np.floor(points.min(axis=0)).astype(int) - margin
    x1, y1 = np.ceil(points.max(axis=0)).astype(int) + 1 + margin
    return max(int(x0), 0), max(int(y0), 0), min(int(x1), width), min(int(y1), height)


def warp_region(source: np.ndarray, source_points: np.ndarray, target_points: np.ndarray,
                triangles: np.ndarray, box: tuple[int, int, int, int], *, border_value: float | None = None,
                keep_missing: bool = False, coverage: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Piecewise-affine warp of ``source`` onto the box (x0, y0, x1, y1) of a frame whose mesh lies at
    ``target_points``: returns the box's pixels. Pixels outside every triangle sample ``border_value``
    (replicated edge when None), or, with ``keep_missing``, stay where they are.
    """
    x0, y0, x1, y1 = box
    ids = rasterise(target_points, triangles, (y1 - y0, x1 - x0), offset=(x0, y0))
    maps = affine_maps(target_points, source_points, triangles)
    map_x, map_y = sample_maps(ids, maps, offset=(x0, y0))
    if keep_missing:
        ys, xs = np.nonzero(ids < 0)
        map_x[ys, xs], map_y[ys, xs] = xs + x0, ys + y0
    if border_value is None:
        warped = cv2.remap(source, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    else:
        warped = cv2.remap(source, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=(border_value,) * 4)
    return (warped, ids >= 0) if coverage else warped


def head_layer_alpha(band: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Float32 (H, W) weight of the moving head layer: 1 inside the band polygon, feathered edge."""
    mask = np.zeros(shape, np.float32)
    cv2.fillPoly(mask, [np.round(band * 16).astype(np.int32)], 1.0, lineType=cv2.LINE_8, shift=4)
    return cv2.GaussianBlur(mask, (0, 0), BAND_FEATHER_PX)


#: Margin (pixels) added around the head band before a training frame counts as showing the scene
#: behind it. Ears and hair reach a few pixels past the band: with 2 px the plate kept a pink smear
#: of skin beside carphone's jaw, which showed wherever the head moved away; 4 px removes it (held
#: out 72:120: head PSNR +0.11 dB, full +0.09 dB; on 0:48 -0.02 dB).
PLATE_MARGIN_PX = 4


def background_plate(frames: np.ndarray, bands: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """The scene without the person: per pixel, the median of the training frames in which the head
    band (dilated by `PLATE_MARGIN_PX`) does not cover it. Pixels no frame shows are inpainted from
    their neighbours.

    Compositing the moving head over this plate (not over the neutral frame itself) is what keeps
    the neutral frame's own head from showing as a ghost where the head has moved away.
    """
    h, w = frames.shape[1:3]
    covered = np.stack([band_cover(band, (h, w)) for band in bands]) if len(bands) else np.zeros((0, h, w), bool)
    plate = visible_median(frames, covered)
    never = np.isnan(plate[..., 0])
    plate[never] = fallback[never]
    plate = np.clip(np.rint(plate), 0, 255).astype(np.uint8)
    if never.any():
        plate = cv2.inpaint(plate, never.astype(np.uint8), 5, cv2.INPAINT_TELEA)
    return plate


#: Rows of the frame sorted at once by `visible_median`: bounds its memory (frames x rows x width x 3
#: x 2 bytes: 28 MB for 300 frames at 640 px) whatever the clip's length.
MEDIAN_ROWS = 24
_HIDDEN = 256  # sorts after every uint8 value


def visible_median(frames: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """Per pixel and channel, the median (float32, grey levels; x.5 where the count is even) of the
    frames (M, H, W, C) uint8 that ``covered`` (M, H, W) bool does not hide; NaN where every frame
    hides it. The same values as ``np.nanmedian`` over a NaN-masked float stack, ten times faster
    and in bounded memory: each band of `MEDIAN_ROWS` rows is sorted as uint16 with hidden samples
    pushed past 255 (a radix sort along contiguous lanes), and the two middle visible samples are
    picked by count. (nanmedian took 31 of training's 50 CPU seconds on 300 frames of 640x360,
    and 5.5 GB.)"""
    m, h, w, c = frames.shape
    plate = np.full((h, w, c), np.nan, np.float32)
    if m == 0:
        return plate
    for top in range(0, h, MEDIAN_ROWS):
        rows = slice(top, min(h, top + MEDIAN_ROWS))
        block = frames[:, rows].astype(np.uint16)
        hidden = covered[:, rows]
        block[hidden] = _HIDDEN
        lanes = np.ascontiguousarray(np.moveaxis(block, 0, -1))  # (rows, W, C, M)
        lanes.sort(axis=-1, kind="stable")
        shown = (~hidden).sum(axis=0)[..., None, None]  # (rows, W, 1, 1)
        low = np.take_along_axis(lanes, np.broadcast_to(np.maximum(shown - 1, 0) // 2, lanes.shape[:3] + (1,)), -1)
        high = np.take_along_axis(lanes, np.broadcast_to(np.minimum(shown // 2, m - 1), lanes.shape[:3] + (1,)), -1)
        median = (low[..., 0].astype(np.float32) + high[..., 0]) / 2
        median[np.broadcast_to(shown[..., 0] == 0, median.shape)] = np.nan
        plate[rows] = median
    return plate


def band_cover(band: np.ndarray, shape: tuple[int, int], margin: int = PLATE_MARGIN_PX) -> np.ndarray:
    """Bool (H, W): where a frame whose head band is ``band`` (27, 2) pixels may show the person:
    the band polygon dilated by ``margin`` pixels (by default `PLATE_MARGIN_PX`: ears and hair
    reach past it)."""
    covered = np.zeros(shape, np.uint8)
    cv2.fillPoly(covered, [np.round(band * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    if margin <= 0:
        return covered.astype(bool)
    return cv2.dilate(covered, np.ones((2 * margin + 1,) * 2, np.uint8)).astype(bool)


def refreshed_plate(picture: np.ndarray, bands: list[np.ndarray], plate: np.ndarray) -> np.ndarray:
    """A new person-free plate (H, W, 3) uint8 from a decoded picture of the scene: the picture
    wherever the head is not, the old ``plate`` where it may be (the union of ``bands``' covers,
    `band_cover`: the head band where the picture's frame and its neighbours put it).

    Why: the plate is the scene as the training frames showed it; after the conventional layer has
    shown the real scene (an occluded face, a cut back to the same person elsewhere), drawing the
    model's next frames over the trained plate snaps the body and the scenery back to where they
    were in training. Over this plate only the head band moves."""
    out = picture.copy()
    covered = np.logical_or.reduce([band_cover(band, picture.shape[:2]) for band in bands])
    out[covered] = plate[covered]
    return out


#: Gaussian sigma (pixels of the fill's grid) that smooths the nearest-pixel fill of a picture's
#: head band (`plate_from_picture`).
FILL_SIGMA_PX = 2.0


def plate_from_picture(picture: np.ndarray, bands: list[np.ndarray], scale: int = 1,
                       margin: int = PLATE_MARGIN_PX) -> np.ndarray:
    """A person-free plate (H, W, 3) uint8 from a decoded picture alone: the picture, with where
    its head may be (the union of ``bands``' covers, `band_cover`, dilated by ``margin`` px)
    filled from around it: each covered pixel takes the nearest uncovered one (an exact Euclidean
    distance transform), then a Gaussian blur (`FILL_SIGMA_PX`) smooths the fill. With ``scale``
    > 1 the fill is computed at 1/``scale`` size (a picture coded at that size has no finer detail
    to carry in; the cost falls with the area) and enlarged back over the covered pixels only.

    Why not the old plate there (`refreshed_plate`): behind a moving head the old plate is the
    training frames' scene, inpainted where they never showed it, and beside a head that moved it
    shows as a pale blob; the surrounding picture's colours are nearer (carphone, surround layer
    every 4th frame: +0.2 dB full frame, see `codec.surround.backdrop`). Why not Telea's
    inpainting (``cv2.inpaint``, radius 2, used before): it took 3.2 ms a picture at 176x144 and
    7.8 at 640x360 against 1.4 and 5.3 for this fill (at a picture every 4th frame Telea was a
    quarter of the surround's decoding time at 176x144), and measured no better: held out, this
    fill gave +0.013 / +0.011 dB full frame on carphone and +0.007 / +0.006 dB on single_face
    with a picture every 4th / 12th frame (head +0.02 to +0.03 dB). Both smear the scene into the
    band (this one in straighter streaks), where the moved head mostly covers it."""
    from scipy import ndimage

    height, width = picture.shape[:2]
    covered = band_cover(bands[0], (height, width), margin)
    for band in bands[1:]:
        covered |= band_cover(band, (height, width), margin)
    if not covered.any() or covered.all():
        return picture.copy()
    small_size = (max(1, width // scale), max(1, height // scale))
    small = cv2.resize(picture, small_size, interpolation=cv2.INTER_AREA) if scale > 1 else picture
    hole = covered if scale == 1 else cv2.dilate(cv2.resize(covered.view(np.uint8), small_size,
                                                            interpolation=cv2.INTER_NEAREST),
                                                 np.ones((3, 3), np.uint8)).astype(bool)
    ys, xs = np.nonzero(hole)
    reach = int(np.ceil(3.0 * FILL_SIGMA_PX)) + 1  # the blur's reach: the box holds what it reads
    y0, y1 = max(int(ys.min()) - reach, 0), min(int(ys.max()) + reach + 1, hole.shape[0])
    x0, x1 = max(int(xs.min()) - reach, 0), min(int(xs.max()) + reach + 1, hole.shape[1])
    inside = hole[y0:y1, x0:x1]
    if inside.all():  # nothing to fill from in the box: the whole small picture
        y0, y1, x0, x1, inside = 0, hole.shape[0], 0, hole.shape[1], hole
    box = small[y0:y1, x0:x1]
    _, (rows, cols) = ndimage.distance_transform_edt(inside, return_indices=True)
    filled = small.copy()
    filled[y0:y1, x0:x1] = cv2.GaussianBlur(box[rows, cols], (0, 0), FILL_SIGMA_PX)
    if scale > 1:
        filled = cv2.resize(filled, (width, height), interpolation=cv2.INTER_LINEAR)
    np.copyto(filled, picture, where=~covered[..., None])  # the picture itself wherever the head is not
    return filled


def compose_background(neutral: np.ndarray, plate: np.ndarray, mesh: FrameMesh, target: np.ndarray,
                       mode: str = "layered", plate_motion=None) -> np.ndarray:
    """The frame behind the face (H, W, 3) uint8: the neutral frame's head moved onto ``target``.

    ``layered``: the head (inside the band) is warped and laid over the person-free plate, moved
    first by ``plate_motion`` (a `codec.motion.body.PlateMotion`: the camera's motion and the
    body's, from the background layer; None: the plate as trained). The head needs no such move: ``target`` is
    already where the frame shows it;
    ``warp``: the whole neutral frame is warped (scenery near the head is dragged along);
    ``static``: the neutral frame as it is (shows a ghost head where the head has moved).
    """
    h, w = neutral.shape[:2]
    if mode == "static":
        return neutral  # callers paste onto a copy (`paste_face` copies)
    if mode == "warp":
        if not len(mesh.triangles):
            raise ValueError("the warp background needs a whole-frame mesh (FrameMesh.build(whole=True))")
        return warp_region(neutral, mesh.neutral_points, target, mesh.triangles, (0, 0, w, h), keep_missing=True)
    band = mesh.band_points(target)
    box = bounding_box(band, w, h, margin=int(3 * BAND_FEATHER_PX) + 1)
    x0, y0, x1, y1 = box
    out = plate.copy() if plate_motion is None else plate_motion.apply(plate)
    if x1 <= x0 or y1 <= y0:
        return out
    head, covered = warp_region(neutral, mesh.neutral_points, target, mesh.head_triangles, box, coverage=True)
    # The feathered edge reaches a little outside the band's triangles: there the head layer has no
    # pixels, so it must not weigh in (it would blend in whatever the map's border value is).
    beta = head_layer_alpha(band - (x0, y0), (y1 - y0, x1 - x0)) * covered
    blend_into(out[y0:y1, x0:x1], head, beta)
    return out


def paste_face(background: np.ndarray, texture_rgba: np.ndarray, reference_points: np.ndarray,
               face_triangles: np.ndarray, face_points: np.ndarray, seam: str = "feather", *,
               in_place: bool = False) -> np.ndarray:
    """Warp the reference-grid texture (h, w, 4: YCrCb + alpha, float32) onto ``face_points`` and paste.

    Only the face's bounding box is rasterised; the result is a new uint8 frame, or ``background``
    itself with ``in_place`` (a caller whose canvas is its own saves a copy of the frame: 0.3 ms at
    1280x720).
    """
    h, w = background.shape[:2]
    box = bounding_box(face_points, w, h)
    x0, y0, x1, y1 = box
    out = background if in_place else background.copy()
    if x1 <= x0 or y1 <= y0:
        return out  # the face lies wholly outside the frame
    warped = warp_region(texture_rgba, reference_points, face_points, face_triangles, box, border_value=0.0)
    if seam == "poisson":
        return _poisson_paste(out, warped, (x0, y0))
    blend_into(out[y0:y1, x0:x1], warped[..., :3], warped[..., 3])
    return out


def blend_into(region: np.ndarray, layer: np.ndarray, weight: np.ndarray) -> None:
    """``region`` (h, w, 3) uint8, in place, becomes ``(region * (1 - weight) + layer * weight +
    0.5)`` cast to uint8, in float32: ``layer`` (h, w, 3) uint8 or float32 laid over it with the
    float32 ``weight`` (h, w) (an alpha: a feathered edge around a body of ones, zeros outside).

    Why not the formula over the whole box: at 1280x720 the face's box is 170,000 pixels and the
    head's 205,000, and the formula's float temporaries were 8 of a render's 20 ms; yet only the
    edge (6-10 % of the box) has a weight other than exactly 0 or 1. Where it is 0 the formula
    gives ``region`` (``region + 0 + 0.5`` truncated), where it is 1 ``layer + 0.5`` truncated
    (``region * 0`` adds an exact zero), so those pixels are copied and only the edge is computed,
    with the same float32 operations in the same order: the same bytes (tested against the whole-box
    formula)."""
    whole = weight == 1.0
    on = layer if layer.dtype == np.uint8 else (layer + np.float32(0.5)).astype(np.uint8)
    copied = cv2.copyTo(on, whole.view(np.uint8), region)  # a masked copy; numpy's copyto(where=) is 4x slower
    if not np.shares_memory(copied, region):
        region[...] = copied
    edge = np.flatnonzero((weight != 0.0) & ~whole)
    if len(edge):
        rows, cols = np.divmod(edge, weight.shape[1])
        w = weight.ravel()[edge][:, None]
        region[rows, cols] = (region[rows, cols] * (1.0 - w) + layer[rows, cols] * w + 0.5).astype(np.uint8)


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
