"""Momentum prediction coefficients: their 4-bit header codes and the encoder's fit.

An inter frame is predicted as ``prev + a * (prev - prev2)`` (see `quant`), one ``a`` per
component. The header carries each ``a`` as a 4-bit code c (0..15) standing for (c - 6) / 8, i.e.
-0.75 .. 1.125 in eighths: values exact in binary floating point, so every decoder predicts with
exactly the encoder's coefficient, and a grid fine enough that the best eighth is within a few
hundredths of a bit per symbol of the best real coefficient.

The encoder picks ``a`` per component by trying every code on the vectors to be coded (or on
training vectors) with the real closed-loop quantiser and keeping the one whose symbols the
entropy coder would code in the fewest bits (`tables.best_params`, exact integer-table cost).
Components are independent in both the quantiser and the coder, so all codes of all components
run as one (T, D x 16) quantisation. Negative coefficients win at coarse steps, where the
reconstruction moves in whole steps and a step is often followed by a step back.
"""

from __future__ import annotations

import numpy as np

from . import quant
from .errors import BitstreamError
from .tables import best_params, table_cost_bits

MOMENTUM_CODES = 16
MOMENTUM_CODE_BIAS = 6
MOMENTUM_CODE_VALUES = (np.arange(MOMENTUM_CODES) - MOMENTUM_CODE_BIAS) / 8.0
"""Coefficient of each 4-bit code: (c - 6) / 8, from -0.75 to 1.125; code 6 is 0 (plain DPCM)."""

MIN_FIT_INTER_FRAMES = 8
"""Fewest inter frames worth fitting coefficients on; with fewer every coefficient stays 0."""

SHORTLIST = 4
"""Coefficients per component whose exact coded size is computed (the best by `_laplace_bits`,
plus 0); the closed-form estimate ranks them, the integer tables decide."""


def momentum_codes(momentum: object) -> np.ndarray:
    """4-bit codes (uint8, 0..15) of coefficients on the grid; refuses values off it."""
    a = np.asarray(momentum, dtype=np.float64).reshape(-1)
    codes = np.rint(a * 8.0) + MOMENTUM_CODE_BIAS
    bad = ~((codes >= 0) & (codes < MOMENTUM_CODES) & (codes - MOMENTUM_CODE_BIAS == a * 8.0))
    if bad.any():
        d = int(np.flatnonzero(bad)[0])
        raise BitstreamError(f"momentum {a[d]!r} of component {d} is not one of "
                             f"{MOMENTUM_CODE_VALUES[0]:g}..{MOMENTUM_CODE_VALUES[-1]:g} in eighths")
    return codes.astype(np.uint8)


def fit_momentum(values: object, steps: object, intra_mask: object,
                 rounding: float = quant.DEFAULT_ROUNDING, *, worth_bits: float = 0.0) -> np.ndarray:
    """Coefficients (D,) on the code grid that code (T, D) ``values`` in the fewest bits with the
    given steps and intra frames (ties go to the smaller |a|, then to 0).

    ``worth_bits``: all zeros unless the coefficients save more than this many bits on ``values``
    (what sending them costs, when ``values`` is the whole clip to be coded)."""
    x = np.asarray(values, dtype=np.float64)
    step_vec = quant._steps_vector(steps)
    mask = np.asarray(intra_mask, dtype=bool).reshape(-1)
    if x.ndim != 2 or x.shape[1] != step_vec.size or mask.size != x.shape[0]:
        raise BitstreamError(f"fit_momentum: need (T, {step_vec.size}) values and (T,) mask, got {x.shape}, "
                             f"{mask.shape}")
    d = x.shape[1]
    inter = ~mask
    if int(inter.sum()) < MIN_FIT_INTER_FRAMES:
        return np.zeros(d)
    k = MOMENTUM_CODES
    # column c * k + j: component c with coefficient j
    wide = np.repeat(x, k, axis=1)
    symbols, _ = quant.encode(wide, np.repeat(step_vec, k), mask, rounding=rounding,
                              momentum=np.tile(MOMENTUM_CODE_VALUES, d))
    inter_symbols = symbols[inter]
    rough = _laplace_bits(inter_symbols).reshape(d, k)
    costs = np.full((d, k), np.inf)
    zero = int(np.flatnonzero(MOMENTUM_CODE_VALUES == 0.0)[0])
    for c in range(d):  # the exact table cost of plain DPCM and of the few best by the closed-form estimate
        for j in {zero, *np.argsort(rough[c], kind="stable")[:SHORTLIST].tolist()}:
            column = inter_symbols[:, c * k + j]
            keys, counts = np.unique(column, return_counts=True)
            costs[c, j] = table_cost_bits(*best_params(column), keys, counts.astype(np.float64))
    order = np.argsort(np.abs(MOMENTUM_CODE_VALUES), kind="stable")  # 0 first, then +-1/8, ...
    best = order[np.argmin(costs[:, order], axis=1)]  # the first of equal costs: the smallest |a|
    if float((costs[:, zero] - costs[np.arange(d), best]).sum()) <= worth_bits:
        return np.zeros(d)
    return MOMENTUM_CODE_VALUES[best]


def _laplace_bits(symbols: np.ndarray) -> np.ndarray:
    """Bits per column (N, C) of integer symbols under the maximum-likelihood two-sided geometric
    distribution P(k) = (1 - t) / (1 + t) * t^|k| (the table family's Laplace term, in closed form)."""
    a = np.abs(symbols).astype(np.float64)
    m = a.mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(m > 0, (np.sqrt(1.0 + m * m) - 1.0) / m, 0.0)  # ML: E|k| = 2t / (1 - t^2)
        bits = -(a.shape[0] * np.log2((1.0 - t) / (1.0 + t)) + a.sum(axis=0) * np.where(t > 0, np.log2(t), 0.0))
    return bits
