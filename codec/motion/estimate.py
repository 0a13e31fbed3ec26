"""Global background motion of one frame relative to the plate: a masked ECC affine fit.

Why the plate is the reference: it is what the decoder draws behind the head, so the motion that
maps the plate onto the frame is exactly the warp that puts the decoder's scenery where the camera
saw it. The fit is OpenCV's enhanced correlation coefficient (`cv2.findTransformECC`,
``MOTION_AFFINE``) on luma, over the frame's pixels away from the person (its head band dilated by
`HEAD_MARGIN_PX`), started from the previous frame's motion. ECC uses every background pixel and
is insensitive to exposure changes; on single_face (test 43:72) it left the background at 31.6 dB
where corners tracked by Lucas-Kanade and a RANSAC affine left 25.8 dB (21.0 dB unwarped). A
homography fitted 33.1 dB there but followed the moving scenery in carphone's car window (17.4 dB,
below the 17.6 dB of no motion), so the model is affine.

A fit is refused (None) when too little background shows (`MIN_BACKGROUND_SHARE`: the head fills
the frame), when the background is featureless (`MIN_GRADIENT`), when ECC does not converge, or
when its warp does not bring the plate closer to the frame than no motion at all, judged on the
`GUARD_PERCENTILE`-th percentile of the absolute luma error over the background (a scene with
nothing static, or a fit pulled by what moves on its own). The caller then holds the previous
motion. Why a percentile and not the mean: in carphone the camera is fixed to the car, and ECC,
pulled by the man's shoulders and the scenery in the window, found a zoom of a few pixels that
lowered the mean squared error (full frame +0.3 dB) while it moved the car's pillars and the
plate beside the head off their place (head -0.45 dB); the 75th percentile refuses it on every
frame there and accepts it on every frame of single_face's handheld drift.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

#: Pixels added around the head band before a pixel counts as background (hair and ears reach
#: past the band; the shoulders below are outvoted by the scene).
HEAD_MARGIN_PX = 12
#: Least share of the frame that must be background for a fit.
MIN_BACKGROUND_SHARE = 0.10
#: Least mean absolute luma gradient (grey levels per pixel, Sobel/8) of the plate's background:
#: below it the correlation has nothing to lock onto.
MIN_GRADIENT = 1.0
#: The fit must lower this percentile of the background's absolute luma error (see the docstring).
GUARD_PERCENTILE = 75.0
#: ECC iterations, convergence (change of the warp), and the Gaussian pre-filter (pixels).
ECC_ITERATIONS = 50
ECC_EPSILON = 1e-5
ECC_FILTER_PX = 5
#: ... and the pre-filter of a fit at reduced size (`fit_factor` > 1).
REDUCED_FILTER_PX = 3
#: Fits run on the frame reduced by a power of two until it is at most this wide (pixels): at
#: 640x360 the camera's and the body's fits of one control frame took about 60 ms at full size;
#: the layer codes the motion in half-pixel steps, which a fit at half size (a quarter at
#: 1280x720) still resolves (the guard is judged at full size).
FIT_MAX_WIDTH = 320
#: `ecc_fit` runs coarse to fine where the fitted size is at least twice this wide (pixels) ...
COARSE_MIN_WIDTH = 80
#: ... refining the coarse fit for at most this many iterations at the fitted size (5 lost 0.01
#: dB on carphone for no time saved) ...
REFINE_ITERATIONS = 10
#: ... with the coarse level converged at this many times the fit's epsilon (the fine level
#: tightens it; at the fit's own epsilon the coarse level ran to its 50 iterations and saved nothing).
COARSE_EPSILON_FACTOR = 10.0


def fit_factor(width: int) -> int:
    """The reduction (1, 2, 4, ...) at which a frame ``width`` pixels wide is fitted."""
    factor = 1
    while width / factor > FIT_MAX_WIDTH:
        factor *= 2
    return factor


def reduce(image: np.ndarray, factor: int, *, mask: bool = False) -> np.ndarray:
    """``image`` shrunk ``factor`` times (area average); a ``mask`` keeps only the pixels wholly
    inside it (255 where every pixel it averages was 255)."""
    if factor == 1:
        return image
    h, w = image.shape[:2]
    # Whole blocks only (a ragged last row or column is left out), so that `rescale_affine`'s
    # pixel centres hold exactly.
    h, w = h // factor * factor, w // factor * factor
    small = cv2.resize(image[:h, :w], (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    return np.where(small >= 255, 255, 0).astype(np.uint8) if mask else small


def rescale_affine(affine: np.ndarray, factor: float) -> np.ndarray:
    """The (2, 3) ``affine`` in pixels of an image ``factor`` times larger (``1 / factor``:
    smaller), with the pixel centres of `reduce` (pixel i of the small image is centred on
    factor * i + (factor - 1) / 2 of the large one)."""
    affine = np.asarray(affine, np.float64)
    if factor == 1:
        return affine.copy()
    # Large x = f * small x + c, c = (f - 1) / 2: t_large = f t_small + (I - L) c, for either way.
    f = float(factor)
    c = (f - 1.0) / 2.0 if f > 1 else (1.0 / f - 1.0) / 2.0
    linear = affine[:, :2]
    if f > 1:
        shift = f * affine[:, 2] + (np.eye(2) - linear) @ np.array([c, c])
    else:
        shift = (affine[:, 2] - (np.eye(2) - linear) @ np.array([c, c])) * f
    return np.concatenate([linear, shift[:, None]], axis=1)


def background_mask(shape: tuple[int, int], band: np.ndarray | None, margin_px: int = HEAD_MARGIN_PX) -> np.ndarray:
    """uint8 (H, W) mask: 255 where a pixel counts as background, 0 on the head band (27, 2 image
    pixels; None: no head) dilated by ``margin_px``."""
    mask = np.full(shape, 255, np.uint8)
    if band is not None:
        cv2.fillPoly(mask, [np.round(band * 16).astype(np.int32)], 0, lineType=cv2.LINE_8, shift=4)
        mask = cv2.erode(mask, np.ones((2 * margin_px + 1,) * 2, np.uint8))
    return mask


def warp_plate(plate: np.ndarray, affine: np.ndarray | None) -> np.ndarray:
    """The plate (H, W[, C]) moved by the plate-to-frame ``affine`` (2, 3); edges replicated where
    the camera has moved past what the plate shows. None: the plate itself."""
    if affine is None:
        return plate
    h, w = plate.shape[:2]
    return cv2.warpAffine(plate, np.asarray(affine, np.float64), (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def background_error(plate_luma: np.ndarray, frame_luma: np.ndarray, mask: np.ndarray, affine: np.ndarray) -> float:
    """The `GUARD_PERCENTILE`-th percentile of |plate moved by ``affine`` - frame| over ``mask`` (grey levels).

    For uint8 luma the differences are whole grey levels, so the percentile is read off their
    histogram (`cv2.calcHist` under the mask) with numpy's linear interpolation between the two
    order statistics either side: the same value as ``np.percentile`` of the masked differences
    (tested), without sorting a frame of them (at 1280x720 the sort took 12 of a control frame's
    60 ms)."""
    moved = warp_plate(plate_luma, affine)
    if moved.dtype != np.uint8 or frame_luma.dtype != np.uint8:
        diff = np.abs(moved.astype(np.float32) - frame_luma)
        return float(np.percentile(diff[mask > 0], GUARD_PERCENTILE))
    hist = cv2.calcHist([cv2.absdiff(moved, frame_luma)], [0], mask, [256], [0, 256]).ravel()
    return percentile_of_histogram(np.rint(hist).astype(np.int64), GUARD_PERCENTILE)


def percentile_of_histogram(counts: np.ndarray, q: float) -> float:
    """``np.percentile`` (linear method) of the values 0, 1, ... occurring ``counts`` times each:
    the order statistics at floor and ceil of q/100 (n - 1), interpolated. Exact: both are whole
    numbers and the fraction is a multiple of 1/4 for the quartiles (any fraction: a float64 lerp
    of two small integers, as numpy's)."""
    total = int(counts.sum())
    if total == 0:
        return float("nan")  # nothing to judge by: every comparison with it is False (refused)
    cumulative = np.cumsum(counts)
    index = q / 100.0 * (total - 1)
    low = int(np.floor(index))
    high = min(low + 1, total - 1)
    a, b = (float(np.searchsorted(cumulative, k, side="right")) for k in (low, high))
    fraction = index - low
    return a + (b - a) * fraction if fraction < 0.5 else b - (b - a) * (1.0 - fraction)


def has_texture(plate_luma: np.ndarray, mask: np.ndarray, min_share: float = MIN_BACKGROUND_SHARE) -> bool:
    """Whether the plate's background (``mask``, at least ``min_share`` of the frame) has enough
    detail for a fit (see the module docstring)."""
    if np.count_nonzero(mask) < min_share * mask.size:
        return False
    gx = cv2.Sobel(plate_luma, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(plate_luma, cv2.CV_32F, 0, 1, ksize=3)
    return float(np.mean((np.abs(gx) + np.abs(gy))[mask > 0])) / 8.0 >= MIN_GRADIENT


class FitInputs(NamedTuple):
    """One level of what `ecc_fit` fits on: the template and the image as float32, the uint8 mask,
    their reduction from the frame, and the level at half this size (None: too small for one)."""

    template: np.ndarray
    image: np.ndarray
    mask: np.ndarray
    factor: int
    coarse: FitInputs | None = None


def reduced_inputs(template_luma: np.ndarray, image_luma: np.ndarray, mask: np.ndarray) -> FitInputs:
    """What `ecc_fit` fits on: the template, the image and the mask reduced by `fit_factor` of the
    frame's width, with their coarse level where `ecc_fit` runs coarse to fine. Made once per
    frame, shared by every fit of it (the camera's from each start, the body's two)."""
    factor = fit_factor(template_luma.shape[1])
    template, image = reduce(template_luma, factor).astype(np.float32), reduce(image_luma, factor).astype(np.float32)
    small_mask = reduce(mask, factor, mask=True)
    coarse = None
    if template.shape[1] >= 2 * COARSE_MIN_WIDTH:
        coarse = FitInputs(reduce(template, 2), reduce(image, 2), reduce(small_mask, 2, mask=True), factor * 2)
    return FitInputs(template, image, small_mask, factor, coarse)


def ecc_fit(inputs: FitInputs, start: np.ndarray, kind: int, criteria: tuple) -> np.ndarray | None:
    """OpenCV's ECC (``kind``: ``cv2.MOTION_*``) on `reduced_inputs`, started from ``start`` (2, 3)
    in full-size pixels: the fit (2, 3) in full-size pixels, or None when ECC does not converge or
    its warp is not finite.

    Coarse to fine: ECC costs about 1 ms an iteration at 320x180 and a fit takes 10-40 of them, so
    where the fitted size is at least `COARSE_MIN_WIDTH` * 2 wide the fit runs first at half that
    size (``criteria``, epsilon `COARSE_EPSILON_FACTOR` times looser), then at the fitted size for
    at most `REFINE_ITERATIONS` from there; when the coarse level fails, the one-level fit. A
    control frame's fits (the camera's and the body's) went from 38-48 to 26 ms at 640x360
    (single_face; 21 with the coarse level made once per frame, `reduced_inputs`) and from 15-18 to
    14 at 176x144 (carphone) on one thread, with the same held-out
    figures within 0.01 dB (`tools.camera_motion_bench`): the live sender runs them per control
    frame (`codec.live.motion`), and a packet waits for its last frame's."""
    if inputs.coarse is not None:
        found = _ecc(inputs.coarse, start, kind, (criteria[0], criteria[1], criteria[2] * COARSE_EPSILON_FACTOR))
        if found is not None:
            refine = (criteria[0], REFINE_ITERATIONS, criteria[2])
            fine = _ecc(inputs, found, kind, refine)
            return fine if fine is not None else found
    return _ecc(inputs, start, kind, criteria)


def _ecc(level: FitInputs, start: np.ndarray, kind: int, criteria: tuple) -> np.ndarray | None:
    """One ECC run on one level of `ecc_fit`."""
    try:
        _, matrix = cv2.findTransformECC(level.template, level.image,
                                         rescale_affine(start, 1.0 / level.factor).astype(np.float32), kind, criteria,
                                         level.mask, ECC_FILTER_PX if level.factor == 1 else REDUCED_FILTER_PX)
    except cv2.error:  # did not converge, or the correlation is degenerate
        return None
    matrix = rescale_affine(matrix, level.factor)
    return matrix if np.all(np.isfinite(matrix)) else None


def estimate_motion(plate_luma: np.ndarray, frame_luma: np.ndarray, mask: np.ndarray,
                    guess: np.ndarray | None = None) -> np.ndarray | None:
    """The (2, 3) affine mapping plate pixels to frame pixels (luma uint8 (H, W) both), or None when
    it cannot be trusted. ``mask``: the frame's background (`background_mask`); ``guess``: where to
    start (the previous frame's motion; identity when None)."""
    if not has_texture(plate_luma, mask):
        return None
    identity = np.eye(2, 3)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, ECC_ITERATIONS, ECC_EPSILON)
    inputs = reduced_inputs(plate_luma, frame_luma, mask)
    unmoved = background_error(plate_luma, frame_luma, mask, identity)
    for start in ((guess, identity) if guess is not None else (identity,)):
        affine = ecc_fit(inputs, start, cv2.MOTION_AFFINE, criteria)
        if affine is not None and background_error(plate_luma, frame_luma, mask, affine) < unmoved:
            return affine
    return None
