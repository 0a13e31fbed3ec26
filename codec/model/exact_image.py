"""Bit-exact image resampling and motion estimation: the same pixels and shifts on every CPU.

Why: dlib's 68-point predictor is a cascade of regression trees that compare pixel differences with
thresholds, so a change of one grey level in a few pixels of its input moves its landmarks by up to
a pixel. OpenCV's ``warpAffine`` (INTER_LINEAR, 8-bit) rounds differently in its SIMD and scalar
paths: on carphone's first frame 208 of the 65,536 crop pixels differed by one level between
``cv2.setUseOptimized(True)`` and ``False``, which moved that frame's landmarks by 0.41 px and, through
the tracker and the training, the demo's SADM gain from +0.61 to +0.86 dB (issue 13). The same
happens between CPUs whose OpenCV takes other SIMD paths (AVX2 against AVX-512).

Here every step is exact integer arithmetic after one rounding of each source coordinate to 1/32
pixel (OpenCV's own interpolation precision, ``INTER_BITS = 5``): the coordinates come from
elementwise float64 products and sums (correctly rounded IEEE operations, identical in numpy's
SIMD and scalar loops), the bilinear weights are integers 0..32 and the result is rounded by one
shift. Borders replicate the edge pixels (``BORDER_REPLICATE``).

The tracker's motion estimate (`phase_shift`, phase correlation) decides where the next crop goes,
so its last bits matter too: OpenCV's ``phaseCorrelate`` gave shifts 4e-4 px apart with and without
its SIMD paths. Here it is numpy's FFT (pocketfft, compiled into the wheel without run-time CPU
dispatch) and elementwise arithmetic, with no transcendental function whose SIMD variant could
round differently (the window is made by the C library once and snapped to 2**-24).
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: Source coordinates are rounded to 1/2**SUBPIXEL_BITS pixel.
SUBPIXEL_BITS = 5
_ONE = 1 << SUBPIXEL_BITS
_ROUND = 1 << (2 * SUBPIXEL_BITS - 1)


def warp_affine_u8(image: np.ndarray, matrix: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``image`` (H, W) uint8 warped by the forward affine ``matrix`` (2, 3: source px -> output
    px) into an output of ``size`` = (width, height) px, bilinear, edges replicated: what
    ``cv2.warpAffine(image, matrix, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)``
    computes, to within one grey level, but the same on every machine."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 2:
        raise ValueError(f"warp_affine_u8 takes one channel, got shape {image.shape}")
    h, w = image.shape
    out_w, out_h = int(size[0]), int(size[1])
    m = np.asarray(matrix, np.float64)
    a, b, tx = float(m[0, 0]), float(m[0, 1]), float(m[0, 2])
    c, d, ty = float(m[1, 0]), float(m[1, 1]), float(m[1, 2])
    det = a * d - b * c
    if det == 0.0:
        raise ValueError("warp_affine_u8: the matrix is singular")
    # Inverse map (output px -> source px), written out so that no library routine chooses the order.
    ia, ib, ic, id_ = d / det, -b / det, -c / det, a / det
    ox = -(ia * tx + ib * ty)
    oy = -(ic * tx + id_ * ty)
    xs = np.arange(out_w, dtype=np.float64)
    ys = np.arange(out_h, dtype=np.float64)
    # Fixed-point source coordinates; clipped to one pixel outside the image, which the padding
    # below replicates, so that any coordinate further out takes the edge value. (In place: the
    # same correctly rounded operations in the same order, without the temporaries.)
    fixed_x = _fixed(ia * xs, (ib * ys) + ox, w)
    fixed_y = _fixed(ic * xs, (id_ * ys) + oy, h)
    fx = fixed_x & (_ONE - 1)
    fy = fixed_y & (_ONE - 1)
    # Only the source pixels the output reaches (rows and columns of the edge-padded image, whose
    # index 0 is pixel -1): a face crop of a large frame reads a small part of it.
    fixed_x >>= SUBPIXEL_BITS
    fixed_y >>= SUBPIXEL_BITS
    x0, x1 = int(fixed_x.min()) + 1, int(fixed_x.max()) + 3
    y0, y1 = int(fixed_y.min()) + 1, int(fixed_y.max()) + 3
    top, left = max(0, 1 - y0), max(0, 1 - x0)
    bottom, right = max(0, y1 - 1 - h), max(0, x1 - 1 - w)
    block = image[y0 - 1 + top:y1 - 1 - bottom, x0 - 1 + left:x1 - 1 - right]
    if top or bottom or left or right:
        block = np.pad(block, ((top, bottom), (left, right)), mode="edge")
    # The four neighbours of every pixel packed in one uint32 (bytes: top-left, top-right,
    # bottom-left, bottom-right), so that the output gathers once instead of four times.
    block = block.astype(np.uint32)
    quad = block[:-1, :-1] | (block[:-1, 1:] << 8) | (block[1:, :-1] << 16) | (block[1:, 1:] << 24)
    fixed_y += 1 - y0
    fixed_y *= quad.shape[1]
    fixed_y += fixed_x
    fixed_y += 1 - x0
    packed = quad.ravel()[fixed_y].view(np.int32)  # bytes below 256: the top one's sign bit is the pixel's
    corners = [packed & 0xFF, (packed >> 8) & 0xFF, (packed >> 16) & 0xFF, (packed >> 24) & 0xFF]
    inverse = _ONE - fx
    top = corners[0] * inverse + corners[1] * fx
    bottom = corners[2] * inverse + corners[3] * fx
    return ((top * (_ONE - fy) + bottom * fy + _ROUND) >> (2 * SUBPIXEL_BITS)).astype(np.uint8)


def _fixed(along: np.ndarray, across: np.ndarray, limit: int) -> np.ndarray:
    """``clip(rint((along[None, :] + across[:, None]) * 32), -32, limit * 32 - 1)`` as int32:
    (rows, columns) fixed-point source coordinates."""
    out = np.add(along[None, :], across[:, None])
    out *= _ONE
    np.rint(out, out=out)
    np.clip(out, -_ONE, limit * _ONE - 1, out=out)
    return out.astype(np.int32)


@functools.lru_cache(maxsize=8)
def hann_window(size: int) -> np.ndarray:
    """A (size, size) Hann window, snapped to multiples of 2**-24 so that it is the same on every
    machine whatever the C library's cosine rounds to in its last bit."""
    line = np.array([0.5 - 0.5 * math.cos(2.0 * math.pi * i / (size - 1)) for i in range(size)])
    line = np.round(line * 2.0**24) / 2.0**24
    window = line[:, None] * line[None, :]
    window.setflags(write=False)
    return window


def phase_shift(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """Translation (dx, dy) in pixels that moves ``before`` onto ``after`` (two equal square images),
    by phase correlation with a Hann window and a 3x3 centroid around the correlation peak for the
    sub-pixel part; the convention of ``cv2.phaseCorrelate(before, after, window)``."""
    # Means removed: the window's own spectrum, which does not move, would otherwise pull the
    # peak towards zero shift on smooth content.
    a = np.asarray(before, np.float64)
    b = np.asarray(after, np.float64)
    a = a - a.mean()
    b = b - b.mean()
    n = a.shape[0]
    window = hann_window(n)
    fa = np.fft.rfft2(a * window)
    fb = np.fft.rfft2(b * window)
    cross = fb * np.conj(fa)
    magnitude = np.sqrt(cross.real * cross.real + cross.imag * cross.imag)
    cross = cross / np.maximum(magnitude, 1e-12)
    surface = np.fft.irfft2(cross, s=a.shape)
    py, px = np.unravel_index(int(np.argmax(surface)), surface.shape)
    rows = (np.arange(py - 1, py + 2) % n)[:, None]
    cols = (np.arange(px - 1, px + 2) % n)[None, :]
    patch = np.maximum(surface[rows, cols], 0.0)
    total = float(patch.sum())
    offsets = np.array([-1.0, 0.0, 1.0])
    dy = float((patch.sum(axis=1) * offsets).sum()) / total if total > 0 else 0.0
    dx = float((patch.sum(axis=0) * offsets).sum()) / total if total > 0 else 0.0
    sx = px + dx
    sy = py + dy
    return (sx - n if sx >= n / 2 else sx), (sy - n if sy >= n / 2 else sy)
