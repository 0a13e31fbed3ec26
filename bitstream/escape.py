"""Coding of escaped values (|v| > R) with an Exp-Golomb code inside the range coder.

An escaped symbol v carries u = |v| - R - 1 >= 0. With u + 1 = 2**k + r (0 <= r < 2**k), it is sent
as: class k (0..30) under a fixed table with P(k) ~ 2**-(k+1), i.e. about k + 1 bits; the k low bits
r as one or two uniform chunks (16 + up to 14 bits); one sign bit. That is the order-0 Exp-Golomb
code (2k + 1 bits) plus a sign, so a value far outside the table costs ~2 log2(u) bits, never
worse, and is bounded: k <= 30 keeps every decoded value within quant.MAX_SYMBOL.

All fields of all escapes in a packet are coded in four vectorised calls (classes, low chunks,
high chunks, signs), after the main symbols.
"""

from __future__ import annotations

import constriction
import numpy as np

from .errors import BitstreamError
from .precision import PRECISION
from .quant import MAX_SYMBOL

N_CLASSES = 32
"""Alphabet of the class symbol; classes above MAX_CLASS are invalid (only garbage decodes them)."""

MAX_CLASS = 30
"""Largest valid Exp-Golomb class: u + 1 < 2**31."""

LOW_BITS = 16
"""Mantissa bits in the first uniform chunk."""


def _class_weights() -> np.ndarray:
    raw = [1 << (40 - k) for k in range(N_CLASSES)]
    free = (1 << PRECISION) - N_CLASSES
    w = [x * free // sum(raw) for x in raw]
    w[0] += free - sum(w)
    return np.array(w, dtype=np.float64)


_CLASS_W = _class_weights()
CLASS_MODEL = constriction.stream.model.Categorical(_CLASS_W, perfect=False)
_CLASS_BITS = PRECISION - np.log2(_CLASS_W + 1)
_UNIFORM = constriction.stream.model.Uniform()
_SIGN = constriction.stream.model.Uniform(2)


def escape_value_bits(u: int) -> float:
    """Bits spent on the escaped magnitude u = |v| - R - 1 (class + mantissa + sign)."""
    k = int(u + 1).bit_length() - 1
    return float(_CLASS_BITS[min(k, N_CLASSES - 1)]) + k + 1


def split(values: np.ndarray, half_ranges: np.ndarray) -> tuple[np.ndarray, ...]:
    """(class, low, high, sign) int32 arrays for escaped ``values`` given each one's table R."""
    v = values.astype(np.int64)
    u1 = np.abs(v) - half_ranges.astype(np.int64)  # u + 1 >= 1
    k = np.zeros(u1.shape, dtype=np.int64)
    nz = u1 > 1
    k[nz] = np.floor(np.log2(u1[nz])).astype(np.int64)
    # fix any float log2 rounding at exact powers of two (integers only from here on)
    k -= (np.left_shift(1, k) > u1).astype(np.int64)
    k += (np.left_shift(1, k + 1) <= u1).astype(np.int64)
    r = u1 - np.left_shift(1, k)
    low = r & ((1 << LOW_BITS) - 1)
    high = r >> LOW_BITS
    sign = (v < 0).astype(np.int64)
    return k.astype(np.int32), low.astype(np.int32), high.astype(np.int32), sign.astype(np.int32)


def _chunk_sizes(k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    low_bits = np.minimum(k, LOW_BITS)
    high_bits = k - low_bits
    has_low = low_bits > 0
    has_high = high_bits > 0
    low_size = np.left_shift(1, low_bits[has_low]).astype(np.int32)
    high_size = np.left_shift(1, high_bits[has_high]).astype(np.int32)
    return has_low, low_size, has_high, high_size


def encode(encoder: constriction.stream.queue.RangeEncoder, values: np.ndarray, half_ranges: np.ndarray) -> None:
    """Append the escape fields of ``values`` (each |v| > its R) to ``encoder``."""
    if values.size == 0:
        return
    k, low, high, sign = split(values, half_ranges)
    has_low, low_size, has_high, high_size = _chunk_sizes(k)
    encoder.encode(k, CLASS_MODEL)
    if low_size.size:
        encoder.encode(low[has_low], _UNIFORM, low_size)
    if high_size.size:
        encoder.encode(high[has_high], _UNIFORM, high_size)
    encoder.encode(sign, _SIGN)


def decode(decoder: constriction.stream.queue.RangeDecoder, half_ranges: np.ndarray) -> np.ndarray:
    """Decode len(half_ranges) escaped values (int64); garbage gives BitstreamError or values."""
    n = half_ranges.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    k = decoder.decode(CLASS_MODEL, n).astype(np.int64)
    if k.max() > MAX_CLASS:
        raise BitstreamError(f"escape class {int(k.max())} exceeds {MAX_CLASS}")
    has_low, low_size, has_high, high_size = _chunk_sizes(k)
    low = np.zeros(n, dtype=np.int64)
    high = np.zeros(n, dtype=np.int64)
    if low_size.size:
        low[has_low] = decoder.decode(_UNIFORM, low_size)
    if high_size.size:
        high[has_high] = decoder.decode(_UNIFORM, high_size)
    sign = decoder.decode(_SIGN, n).astype(np.int64)
    mag = half_ranges.astype(np.int64) + np.left_shift(1, k) + (high << LOW_BITS) + low
    if mag.max() > MAX_SYMBOL:
        raise BitstreamError(f"escaped value {int(mag.max())} exceeds {MAX_SYMBOL}")
    return np.where(sign == 1, -mag, mag)
