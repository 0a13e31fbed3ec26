"""Integer scale tables and the integer-only probability tables derived from them.

A component's residual model is p(k) ~ exp(-|k| / b) * exp(-k^2 / (2 sigma^2)) over k in [-R, R],
plus one ESCAPE symbol that carries the tail mass: a Laplace term (scale b), a Gaussian term
(sigma), or their product, which spans everything from peaked/heavy (Laplace) to Gaussian jitter.
b and sigma are in quantisation steps. The stream header stores them only as integers, uint16 in
1/16 of a step (0 switches the term off), per component, separately for intra and inter symbols.

Why every machine derives the same table: everything from the uint16 parameters to the final
integer frequencies is computed with Python integers (exact, arbitrary precision):
exp(-16 / lap) and exp(-128 / gau^2) by an integer Taylor series with 96 guard bits, the
per-symbol ratios and their products by fixed-point (Q48) multiplication with floor, the tail
bound by integer division, and the normalisation to 2**24 - n by floor division with the
remainder given to k = 0. No libm call, no float rounding mode and no summation order is
involved, so the tables are bit-identical everywhere (a test pins their checksum). constriction's
own QuantizedLaplace/QuantizedGaussian evaluate exp/erf in floating point at run time, which is
why they are not used. See ``entropy.py`` for how the integers reach constriction exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .errors import BitstreamError
from .escape import escape_value_bits
from .precision import PRECISION

SCALE_UNIT = 16
"""Stored parameters are in 1/16 of a quantisation step."""

SCALE_MAX = 65535
"""Largest stored parameter (4096 steps); 0 switches a term off, and at least one must be on."""

LAPLACE_TAIL = 12
"""R <= ceil(12 b): exp(-12) = 6e-6 of a Laplace's mass lies beyond; it is escaped."""

GAUSS_TAIL = 5.5
"""R <= ceil(5.5 sigma) (as 11 / 2): 4e-8 of a Gaussian's mass lies beyond."""

R_MIN, R_MAX = 1, 1023
"""Bounds on the coded half-range R (table size 2R + 2 <= 2048 entries)."""

ESC_MIN_SHARE_BITS = 16
"""The escape symbol gets at least 2**-16 of the mass, so an escape costs at most ~16 bits + value."""

_FRAC = 48  # fixed-point fraction bits of the ratios and probabilities
_GUARD = 96  # guard bits of the integer exp series
_ONE = 1 << _FRAC


def _exp_fixed(num: int, den: int) -> int:
    """floor(exp(num / den) * 2**_GUARD), within a few units, using only integer arithmetic."""
    total, term, k = 0, 1 << _GUARD, 0
    while term:
        total += term
        k += 1
        term = term * num // (den * k)
    return total


def _exp_neg_q48(num: int, den: int) -> int:
    """exp(-num / den) in Q48 (floored), integers only."""
    return (1 << (_GUARD + _FRAC)) // _exp_fixed(num, den)


def _check_params(lap: int, gau: int) -> tuple[int, int]:
    lap, gau = int(lap), int(gau)
    if not (0 <= lap <= SCALE_MAX and 0 <= gau <= SCALE_MAX) or lap == gau == 0:
        raise BitstreamError(f"scale pair ({lap}, {gau}) invalid: each 0..{SCALE_MAX}, not both 0")
    return lap, gau


def half_range(lap: int, gau: int = 0) -> int:
    """Coded half-range R (steps): the smaller of ceil(12 b) and ceil(5.5 sigma), within 1..1023."""
    lap, gau = _check_params(lap, gau)
    r = R_MAX
    if lap:
        r = min(r, -(-LAPLACE_TAIL * lap // SCALE_UNIT))
    if gau:
        r = min(r, -(-11 * gau // (2 * SCALE_UNIT)))
    return min(max(r, R_MIN), R_MAX)


@lru_cache(maxsize=4096)
def _weights_tuple(lap: int, gau: int) -> tuple[int, ...]:
    r = half_range(lap, gau)
    # p(k+1) / p(k) = theta_l * theta_g^(2k+1), theta_l = exp(-1/b), theta_g = exp(-1/(2 sigma^2))
    theta_l = _exp_neg_q48(SCALE_UNIT, lap) if lap else _ONE
    theta_g = _exp_neg_q48(SCALE_UNIT * SCALE_UNIT, 2 * gau * gau) if gau else _ONE
    theta_g2 = theta_g * theta_g >> _FRAC
    ratio_g = theta_g  # theta_g^(2k+1) at k = 0
    probs = [_ONE]
    for _ in range(r + 1):
        ratio = theta_l * ratio_g >> _FRAC
        probs.append(probs[-1] * ratio >> _FRAC)
        ratio_g = ratio_g * theta_g2 >> _FRAC
    # ratios keep falling beyond R + 1, so sum_{k > R} p(k) <= p(R+1) / (1 - p(R+2) / p(R+1))
    last_ratio = theta_l * ratio_g >> _FRAC
    tail = probs[r + 1] * _ONE // max(_ONE - last_ratio, 1)
    raw = probs[r:0:-1] + probs[: r + 1]  # p(k) for k = -R..R
    centre_total = sum(raw)
    esc = max(2 * tail, (centre_total >> ESC_MIN_SHARE_BITS) + 1)
    raw.append(esc)
    free = (1 << PRECISION) - len(raw)
    total = centre_total + esc
    weights = [w * free // total for w in raw]
    weights[r] += free - sum(weights)
    return tuple(weights)


def table_weights(lap: int, gau: int = 0) -> np.ndarray:
    """Integer weights w_i (int64, sum 2**24 - n) for indices 0..2R (k = i - R) and 2R + 1 = ESCAPE.

    The coded frequency of index i is w_i + 1 out of 2**24 (constriction's leaky "+1" per symbol,
    see ``entropy.py``), so every index, including ESCAPE, has a nonzero probability.
    """
    return np.array(_weights_tuple(*_check_params(lap, gau)), dtype=np.int64)


def table_frequencies(lap: int, gau: int = 0) -> np.ndarray:
    """Exact coded frequencies (w_i + 1, int64, sum 2**24) of the table for (lap, gau)."""
    return table_weights(lap, gau) + 1


def table_cost_bits(lap: int, gau: int, keys: np.ndarray, counts: np.ndarray) -> float:
    """Exact bits to code ``counts[i]`` copies of each value ``keys[i]`` with the (lap, gau) table.

    Escaped values are charged the escape symbol plus their Exp-Golomb bits (see ``escape.py``).
    """

    bits = PRECISION - np.log2(table_frequencies(lap, gau).astype(np.float64))
    r = half_range(lap, gau)
    inside = np.abs(keys) <= r
    total = float((counts[inside] * bits[keys[inside] + r]).sum())
    for k, c in zip(keys[~inside], counts[~inside], strict=True):
        total += float(c) * (bits[-1] + escape_value_bits(abs(int(k)) - r - 1))
    return total


def _float_costs(keys: np.ndarray, counts: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Float code lengths (bits) for a grid of (u = 1/b, v = 1/(2 sigma^2)); training only."""
    span = int(np.abs(keys).max()) + 8
    k = np.arange(-span, span + 1, dtype=np.float64)
    logp = -np.abs(k)[None, None, :] * u[:, None, None] - (k * k)[None, None, :] * v[None, :, None]
    logp -= logp.max(axis=2, keepdims=True)
    lognorm = np.log(np.exp(logp).sum(axis=2))
    picked = logp[:, :, keys + span]
    return -((picked - lognorm[:, :, None]) * counts).sum(axis=2) / np.log(2)


_FIT_SPAN = R_MAX + 64  # the float search never looks beyond this (escapes anyway)


def _to_param(x: float) -> int:
    return int(min(max(round(x), 1), SCALE_MAX))


def best_params(values: object, *, laplace_only: bool = False) -> tuple[int, int]:
    """Stored (lap, gau) minimising the exact coded size of integer ``values`` (a 1-D array);
    ``laplace_only`` keeps gau = 0 (what the header stores for intra symbols).

    Training only (floats are fine: the result is stored as integers). A float grid over the
    Laplace rate u = 1/b and the Gaussian rate v = 1/(2 sigma^2), each including "term off", is
    refined once around its best point; a greedy descent on the exact integer-table cost then
    finishes, so the choice accounts for parameter rounding, truncation, escape and the +1 leak.
    """
    v_arr = np.asarray(values, dtype=np.int64).reshape(-1)
    if v_arr.size == 0:
        return (SCALE_UNIT, 0)
    keys, counts = np.unique(v_arr, return_counts=True)
    counts = counts.astype(np.float64)
    # the float search ignores outliers (they will be escapes); the exact comparison charges them
    cut = min(max(4.0, 2.0 * float(np.quantile(np.abs(v_arr), 0.995, method="lower"))), _FIT_SPAN)
    core = np.abs(keys) <= cut
    fkeys, fcounts = keys[core], counts[core]
    mean_abs = max(float((np.abs(fkeys) * fcounts).sum() / fcounts.sum()), 0.05)
    var = max(float((fkeys.astype(np.float64) ** 2 * fcounts).sum() / fcounts.sum()), 0.05)
    u_grid = np.r_[0.0, np.geomspace(0.02, 50.0, 18) / mean_abs]
    v_grid = np.zeros(1) if laplace_only else np.r_[0.0, np.geomspace(0.01, 50.0, 18) / var]
    costs = _float_costs(fkeys, fcounts, u_grid, v_grid)
    costs[0, 0] = np.inf
    i, j = np.unravel_index(int(np.argmin(costs)), costs.shape)
    u_ref = np.r_[0.0, u_grid[i] * np.geomspace(0.7, 1.43, 9)] if u_grid[i] else np.r_[0.0, u_grid[1:3]]
    v_ref = np.r_[0.0, v_grid[j] * np.geomspace(0.7, 1.43, 9)] if v_grid[j] else np.r_[0.0, v_grid[1:3]]
    costs = _float_costs(fkeys, fcounts, u_ref, v_ref)
    costs[0, 0] = np.inf
    i, j = np.unravel_index(int(np.argmin(costs)), costs.shape)
    lap0 = _to_param(SCALE_UNIT / u_ref[i]) if u_ref[i] else 0
    gau0 = _to_param(SCALE_UNIT / np.sqrt(2 * v_ref[j])) if v_ref[j] else 0
    return _integer_descent((lap0, gau0), keys, counts, laplace_only=laplace_only)


def _neighbours(x: int) -> set[int]:
    out = {x - 1, x + 1, round(x * 0.8), round(x * 0.94), round(x / 0.94), round(x * 1.25), 0}
    return {v for v in out if 0 <= v <= SCALE_MAX}


def _integer_descent(start: tuple[int, int], keys: np.ndarray, counts: np.ndarray, *,
                     laplace_only: bool = False) -> tuple[int, int]:
    """Greedy descent on the exact integer-table cost from ``start`` (moves of +-1 and +-6..25 %)."""

    def cost(p: tuple[int, int]) -> float:
        return table_cost_bits(p[0], p[1], keys, counts) if p != (0, 0) else np.inf

    best, best_cost = start, cost(start)
    for _ in range(64):
        moves = [(a, best[1]) for a in _neighbours(best[0])] + [(best[0], b) for b in _neighbours(best[1])]
        if best[0] == 0:
            moves += [(a, best[1]) for a in (SCALE_UNIT, 4 * SCALE_UNIT, 16 * SCALE_UNIT)]
        if best[1] == 0:
            moves += [(best[0], b) for b in (SCALE_UNIT, 4 * SCALE_UNIT, 16 * SCALE_UNIT)]
        if laplace_only:
            moves = [m for m in moves if m[1] == 0]
        cand = min(sorted(set(moves)), key=cost)
        cand_cost = cost(cand)
        if not cand_cost < best_cost - 1e-9:
            break
        best, best_cost = cand, cand_cost
    return best


def _scale_code_values() -> np.ndarray:
    """The 256 parameter values a stream header can carry in one byte each: 0, then a geometric
    ladder (ratio 2**(1/15), about 4.7 % per code: a parameter off by half a rung costs < 0.1 % in
    coded size) that reaches SCALE_MAX."""
    values = [0]
    for code in range(1, 256):
        values.append(min(SCALE_MAX, max(values[-1] + 1, round(2.0 ** (code / 15.0)))))
    return np.array(values, dtype=np.int64)


SCALE_CODE_VALUES = _scale_code_values()
"""Value of each one-byte scale code (non-decreasing; codes past SCALE_MAX repeat it)."""

INTRA_SCALE_CODE_VALUES = np.r_[0, np.round(2.0 ** (np.arange(1, 16) / 2.0 + 2.0))].astype(np.int64)
"""Value of each 4-bit intra Laplace scale code 1..15 (code 0 is invalid: intra tables are Laplace
only): a half-octave ladder 6 .. 724, i.e. 0.35 .. 45 steps. Intra frames come once a second, so a
scale off by up to a quarter octave costs ~0.02 bits per intra symbol, under 0.01 bits/frame, for
half the header bytes of one-byte codes."""


def scale_codes(values: object) -> np.ndarray:
    """One-byte codes (uint8) of the representable value nearest to each parameter (in log terms;
    0 stays 0)."""
    v = np.asarray(values, dtype=np.int64)
    ladder = np.log(np.maximum(SCALE_CODE_VALUES[1:], 1)).astype(np.float64)
    logs = np.log(np.maximum(v, 1)).astype(np.float64)
    nearest = np.abs(logs[..., None] - ladder).argmin(axis=-1) + 1
    return np.where(v == 0, 0, nearest).astype(np.uint8)


def snap_scales(values: object) -> np.ndarray:
    """Parameters rounded to what one-byte codes can carry (see `scale_codes`)."""
    return SCALE_CODE_VALUES[scale_codes(values)].astype(np.uint16)


def intra_scale_codes(values: object) -> np.ndarray:
    """4-bit codes (uint8, 1..15) of the intra ladder value nearest (in log terms) to each Laplace
    scale; refuses 0 (an intra table must have its Laplace term)."""
    v = np.asarray(values, dtype=np.int64)
    if np.any(v <= 0):
        raise BitstreamError("intra scales: every component needs a Laplace scale > 0")
    ladder = np.log(INTRA_SCALE_CODE_VALUES[1:].astype(np.float64))
    return (np.abs(np.log(v.astype(np.float64))[..., None] - ladder).argmin(axis=-1) + 1).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class ScaleTables:
    """Stored model parameters, uint16 in 1/16 step: ``intra`` and ``inter``, each (2, D).

    Row 0 is the Laplace scale b, row 1 the Gaussian sigma, column d the component; 0 switches a
    term off. A (D,) array is accepted as Laplace-only.
    """

    intra: np.ndarray
    inter: np.ndarray

    def __post_init__(self) -> None:
        for name in ("intra", "inter"):
            arr = np.asarray(getattr(self, name))
            if arr.ndim == 1:
                arr = np.stack([arr, np.zeros_like(arr)])
            if arr.ndim != 2 or arr.shape[0] != 2 or not np.issubdtype(arr.dtype, np.integer):
                raise BitstreamError(f"{name} scales: need a (2, D) integer array, got {arr.dtype} {arr.shape}")
            if arr.size and (arr.min() < 0 or arr.max() > SCALE_MAX or np.any((arr[0] == 0) & (arr[1] == 0))):
                raise BitstreamError(f"{name} scales: each 0..{SCALE_MAX}, Laplace and Gaussian not both 0")
            object.__setattr__(self, name, arr.astype(np.uint16))
        if self.intra.shape != self.inter.shape:
            raise BitstreamError(f"scales: intra {self.intra.shape} vs inter {self.inter.shape}")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ScaleTables) and np.array_equal(self.as_array(), other.as_array())

    def __hash__(self) -> int:
        return hash(self.as_array().tobytes())

    @property
    def n_components(self) -> int:
        """D, the number of components the tables cover."""
        return int(self.intra.shape[1])

    def snapped(self) -> ScaleTables:
        """The same tables as headers carry them: inter parameters on the one-byte ladder, intra
        Laplace scales on the 4-bit ladder (`INTRA_SCALE_CODE_VALUES`; intra Gaussians are not
        carried and must be 0)."""
        if np.any(self.intra[1]):
            raise BitstreamError("intra scales: the header carries Laplace scales only")
        intra = np.stack([INTRA_SCALE_CODE_VALUES[intra_scale_codes(self.intra[0])], self.intra[1]])
        return ScaleTables(intra.astype(np.uint16), snap_scales(self.inter))

    def pairs(self, intra: bool) -> list[tuple[int, int]]:
        """(lap, gau) per component for intra or inter symbols."""
        arr = self.intra if intra else self.inter
        return [(int(a), int(b)) for a, b in zip(arr[0], arr[1], strict=True)]

    def as_array(self) -> np.ndarray:
        """(4, D) uint16: intra b, intra sigma, inter b, inter sigma (the header's layout)."""
        return np.concatenate([self.intra, self.inter])

    @classmethod
    def from_array(cls, arr: object) -> ScaleTables:
        """Inverse of ``as_array``."""
        a = np.asarray(arr)
        if a.ndim != 2 or a.shape[0] != 4:
            raise BitstreamError(f"scale array must have shape (4, D), got {a.shape}")
        return cls(a[:2], a[2:])

    @classmethod
    def constant(cls, d: int, intra: tuple[int, int] = (256, 0), inter: tuple[int, int] = (16, 0)) -> ScaleTables:
        """Untrained tables: every component gets the (lap, gau) pairs ``intra`` and ``inter``."""
        return cls(np.tile(np.array(intra, dtype=np.uint16)[:, None], d),
                   np.tile(np.array(inter, dtype=np.uint16)[:, None], d))


def fit_scales_from(intra_symbols: object, inter_symbols: object) -> ScaleTables:
    """Fit intra and inter parameters from separate (N, D) symbol sets (either may have N = 0).

    A component with no training symbols in a set gets the untrained default (Laplace 16 steps
    intra, 1 step inter). Intra parameters are Laplace only: intra frames come once a second, so the
    Gaussian term would buy a fraction of a bit per second for a header byte per component.
    """
    a = np.asarray(intra_symbols)
    b = np.asarray(inter_symbols)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise BitstreamError(f"training symbols: need (N, D) arrays with equal D, got {a.shape}, {b.shape}")
    d = a.shape[1]
    default = ScaleTables.constant(d)
    intra = [best_params(a[:, i], laplace_only=True) if a.shape[0] else default.pairs(True)[i] for i in range(d)]
    inter = [best_params(b[:, i]) if b.shape[0] else default.pairs(False)[i] for i in range(d)]
    return ScaleTables(
        np.array(intra, dtype=np.uint16).T.reshape(2, d), np.array(inter, dtype=np.uint16).T.reshape(2, d)
    )


def fit_scales(symbols: object, intra_mask: object) -> ScaleTables:
    """Fit parameters from DPCM training symbols (T, D): intra rows train intra, the rest inter.

    Short clips have few intra frames; to train intra tables on every frame use
    ``fit_scales_from(quant.intra_symbols(values, steps, offsets), inter_rows)``.
    """
    s = np.asarray(symbols)
    mask = np.asarray(intra_mask, dtype=bool).reshape(-1)
    if s.ndim != 2 or mask.size != s.shape[0]:
        raise BitstreamError(f"fit_scales: need (T, D) symbols and (T,) mask, got {s.shape}, {mask.shape}")
    return fit_scales_from(s[mask], s[~mask])
