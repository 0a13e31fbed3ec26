"""Halving and doubling for the compact model: the texture basis and the images are stored at a
reduced resolution and doubled back by interpolation at the receiver.

Why: the texture basis of a canonical-frame model (`codec.model.texture`) and the background
images grow with the pixels they cover; the basis holds the expression's changes, which are
smooth, and the images hold the scene behind the face, which face PSNR does not score. Storing
them at half (or a quarter of) the resolution keeps the compact model within its budget at any
camera resolution (issue 16).

The pair is chosen so that compaction stays a projection (`codec.model.compact`): `double`
interpolates THROUGH the samples it is given (even pixels are copies, odd ones the mean of their
two neighbours, the last row and column repeated), and `halve` of a doubled image keeps exactly the
even pixels, so ``halve(double(x)) == x`` bit for bit. An image that is not already a doubled one
(a camera frame) is low-pass filtered before its even pixels are taken (`cv2.pyrDown`), so the
stored half-size image holds no aliasing.
"""

from __future__ import annotations

import cv2
import numpy as np


def _double_axis(x: np.ndarray, axis: int, size: int) -> np.ndarray:
    """``x`` doubled along ``axis`` and cut to ``size`` samples there."""
    x = np.moveaxis(x, axis, 0)
    nxt = np.concatenate([x[1:], x[-1:]])
    if x.dtype == np.uint8:
        odd = ((x.astype(np.uint16) + nxt + 1) >> 1).astype(np.uint8)
    else:
        odd = (x + nxt) * x.dtype.type(0.5)
    out = np.empty((2 * len(x), *x.shape[1:]), x.dtype)
    out[0::2], out[1::2] = x, odd
    return np.moveaxis(out[:size], 0, axis)


def double(x: np.ndarray, height: int, width: int) -> np.ndarray:
    """Image(s) (..., h, w[, C] for uint8 images; (..., h, w) float) doubled to (height, width):
    ``height`` is ``2h - 1`` or ``2h``, likewise ``width``. Rows (axis -2 of a float stack, 0 of an
    image) then columns."""
    rows_axis = 0 if x.dtype == np.uint8 else x.ndim - 2
    return _double_axis(_double_axis(x, rows_axis, height), rows_axis + 1, width)


def halved_size(size: int) -> int:
    return (size + 1) // 2


def halve_exact(x: np.ndarray) -> np.ndarray:
    """The even pixels of an image (h, w[, C]) or a float stack (..., h, w)."""
    return x[0::2, 0::2] if x.dtype == np.uint8 else x[..., 0::2, 0::2]


def halve_image(image: np.ndarray) -> np.ndarray:
    """A uint8 image (h, w[, C]) at half size (rounded up): its even pixels when it is a doubled
    image already, else low-pass filtered first (`cv2.pyrDown`, whose output is the same size)."""
    h, w = image.shape[:2]
    even = halve_exact(image)
    if np.array_equal(double(even, h, w), image):
        return np.ascontiguousarray(even)
    return cv2.pyrDown(image, dstsize=(halved_size(w), halved_size(h)))


def image_levels(height: int, width: int, side: int) -> int:
    """How many halvings bring a frame's longer side to at most ``side`` pixels."""
    levels = 0
    while max(height, width) > side << levels:
        levels += 1
    return levels


def doubled_levels(image: np.ndarray, most: int = 3) -> int:
    """How many times ``image`` is a doubled image (at most ``most``): the levels a receiver grew it
    by, so that a writer given it halves it exactly as often."""
    levels = 0
    while levels < most and min(image.shape[:2]) > 1:
        even = halve_exact(image)
        if not np.array_equal(double(even, *image.shape[:2]), image):
            break
        image, levels = even, levels + 1
    return levels


def shrink_image(image: np.ndarray, levels: int) -> np.ndarray:
    for _ in range(levels):
        image = halve_image(image)
    return image


def grow_image(image: np.ndarray, height: int, width: int, levels: int) -> np.ndarray:
    """`shrink_image`'s inverse up to the lost detail: (height, width) again."""
    sizes = [(height, width)]
    for _ in range(levels):
        sizes.append((halved_size(sizes[-1][0]), halved_size(sizes[-1][1])))
    for h, w in reversed(sizes[:-1]):
        image = double(image, h, w)
    return np.ascontiguousarray(image)
