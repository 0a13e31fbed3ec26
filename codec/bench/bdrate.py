"""Bjøntegaard delta rate and delta PSNR between two rate-distortion curves.

Why: "SADM at 1 kbit/s vs x265 at its 7 kbit/s floor" compares two points; a BD number compares
two *curves* by their average horizontal (rate) or vertical (quality) distance where they overlap.

The method (G. Bjøntegaard, VCEG-M33, 2001):

* BD-rate: fit log10(rate) as a function of PSNR for each curve, integrate both fits over the
  PSNR interval the two curves *share*, take the mean difference ``d`` (B minus A) of log10(rate),
  and report ``(10**d - 1) * 100`` percent: the average rate change of B relative to A at equal
  quality.  Negative = B needs fewer bits (B is better).
* BD-PSNR: fit PSNR as a function of log10(rate), integrate over the shared log-rate interval,
  and report the mean PSNR difference (B minus A) in dB.  Positive = B is better.

Interpolation (``method``):

* ``"pchip"`` (default): piecewise cubic Hermite interpolation through the points, as in the
  JCT-VC/JVET common-test-condition spreadsheets (JCTVC-L1100, JVET-T2010) and the FAU-LMS
  ``bjontegaard`` package.  It passes through every point, never overshoots between them and works
  from 2 points (2 points: a straight line, reported as ``"linear"``).  The default because the
  single cubic of VCEG-M33 can swing wildly between points (known from HEVC standardisation), and
  our curves are short, uneven ladders near codec floors.
* ``"cubic"``: the original VCEG-M33 third-order polynomial (least squares when there are more
  than 4 points).  It needs >= 4 points; a curve with 3 points falls back to pchip and one with 2 to
  a straight line, and `BDResult.method` / `BDResult.notes` say so.

Only the overlapping interval is used.  When the ranges do not overlap at all, there is nothing to
average, and the functions return a `BDResult` with ``overlap=False``, ``value=None`` and both
ranges, rather than extrapolating; callers must check ``result.overlap`` (``bool(result)`` is
False too).  A small overlap is legal but fragile: see `BDResult.overlap_fraction`.

Rates may be in any unit (kbit/s, bits per frame ...) as long as both curves use the same one;
only ratios matter.  Inputs need not be sorted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

__all__ = ["METHODS", "BDResult", "bd_psnr", "bd_rate"]

METHODS: tuple[str, ...] = ("pchip", "cubic")
"""Interpolation methods `bd_rate` and `bd_psnr` accept; ``"pchip"`` is the default."""


@dataclass(frozen=True)
class BDResult:
    """A Bjøntegaard delta, or the reason there is none.

    Attributes:
        value: BD-rate in percent (`bd_rate`) or BD-PSNR in dB (`bd_psnr`); None if no overlap.
        unit: ``"%"`` or ``"dB"``.
        overlap: whether the two curves share an interval of the integration axis.
        method: interpolation actually used: ``"pchip"``, ``"cubic"`` or ``"linear"``; two names
            joined by ``"/"`` (A/B) when the curves needed different ones (e.g. ``"cubic/pchip"``).
        interval: the shared integration interval: PSNR in dB for `bd_rate`, rate (input units) for
            `bd_psnr`; None without overlap.
        range_a: the range of curve A on the integration axis (same units as `interval`).
        range_b: likewise for curve B.
        overlap_fraction: length of `interval` over the length of the shorter range (on the
            log-rate axis for `bd_psnr`); 1.0 = one curve's range lies inside the other's.
        notes: anything a reader should know: fallbacks, merged duplicate points, a curve that is
            not monotonic.
    """

    value: float | None
    unit: str
    overlap: bool
    method: str
    interval: tuple[float, float] | None
    range_a: tuple[float, float]
    range_b: tuple[float, float]
    overlap_fraction: float
    notes: tuple[str, ...] = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return self.overlap

    def __str__(self) -> str:
        if not self.overlap:
            return f"no overlap (A {self.range_a[0]:g}-{self.range_a[1]:g}, B {self.range_b[0]:g}-{self.range_b[1]:g})"
        assert self.value is not None and self.interval is not None
        lo, hi = self.interval
        return f"{self.value:+.2f} {self.unit} ({self.method}, over {lo:g}-{hi:g})"


def _curve(rate: Sequence[float], psnr: Sequence[float], name: str) -> tuple[np.ndarray, np.ndarray]:
    """Validated (log10 rate, PSNR dB) arrays of one curve."""
    r = np.asarray(rate, dtype=np.float64).ravel()
    q = np.asarray(psnr, dtype=np.float64).ravel()
    if r.shape != q.shape:
        raise ValueError(f"curve {name}: {r.size} rates but {q.size} PSNR values")
    if r.size < 2:
        raise ValueError(f"curve {name}: need at least 2 rate-distortion points, got {r.size}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(q))):
        raise ValueError(f"curve {name}: rates and PSNR values must be finite")
    if np.any(r <= 0):
        raise ValueError(f"curve {name}: rates must be > 0 (they are log-transformed)")
    return np.log10(r), q


def _prepare(x: np.ndarray, y: np.ndarray, name: str, notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Sort by x and merge points with equal x (mean y), so the interpolant is a function of x."""
    xs, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    if xs.size < x.size:
        ys = np.bincount(inverse, weights=y) / counts
        notes.append(f"curve {name}: {x.size - xs.size} point(s) with equal abscissa merged (mean)")
    else:
        order = np.argsort(x)
        ys = y[order]
    if xs.size < 2:
        raise ValueError(f"curve {name}: all points have the same abscissa; no curve to integrate")
    return xs, ys


def _integral(
    x: np.ndarray, y: np.ndarray, lo: float, hi: float, method: str, name: str, notes: list[str]
) -> tuple[float, str]:
    """Integral of the interpolant of (x, y) over [lo, hi], and the interpolation used."""
    n = x.size
    if method == "cubic" and n >= 4:
        # Polynomial.fit works in a scaled domain: well conditioned even for PSNR ~ 40 dB.
        poly = np.polynomial.Polynomial.fit(x, y, 3).integ()
        return float(poly(hi) - poly(lo)), "cubic"
    if method == "cubic":
        notes.append(
            f"curve {name}: {n} points < 4 needed for the cubic; used "
            f"{'pchip' if n == 3 else 'a straight line'} instead"
        )
    used = "linear" if n == 2 else "pchip"
    return float(PchipInterpolator(x, y, extrapolate=False).integrate(lo, hi)), used


def _monotonic_note(lr: np.ndarray, q: np.ndarray, name: str, notes: list[str]) -> None:
    order = np.argsort(lr, kind="stable")
    if np.any(np.diff(q[order]) < 0):
        notes.append(f"curve {name}: PSNR falls somewhere as rate rises; BD assumes monotonic curves")


def _delta(
    rate_a: Sequence[float],
    psnr_a: Sequence[float],
    rate_b: Sequence[float],
    psnr_b: Sequence[float],
    method: str,
    over_psnr: bool,
) -> BDResult:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    la, qa = _curve(rate_a, psnr_a, "A")
    lb, qb = _curve(rate_b, psnr_b, "B")
    notes: list[str] = []
    _monotonic_note(la, qa, "A", notes)
    _monotonic_note(lb, qb, "B", notes)
    # x = integration axis; y = the quantity whose mean difference is reported.
    xa, ya = (qa, la) if over_psnr else (la, qa)
    xb, yb = (qb, lb) if over_psnr else (lb, qb)
    xa, ya = _prepare(xa, ya, "A", notes)
    xb, yb = _prepare(xb, yb, "B", notes)

    def shown(v: float) -> float:  # integration-axis value in the caller's units
        return float(v) if over_psnr else float(10.0**v)

    range_a = (shown(xa[0]), shown(xa[-1]))
    range_b = (shown(xb[0]), shown(xb[-1]))
    unit = "%" if over_psnr else "dB"
    lo, hi = max(xa[0], xb[0]), min(xa[-1], xb[-1])
    if not hi > lo:
        notes.append("the curves do not overlap on the " + ("PSNR" if over_psnr else "rate") + " axis")
        return BDResult(None, unit, False, method, None, range_a, range_b, 0.0, tuple(notes))

    int_a, used_a = _integral(xa, ya, lo, hi, method, "A", notes)
    int_b, used_b = _integral(xb, yb, lo, hi, method, "B", notes)
    mean_diff = (int_b - int_a) / (hi - lo)
    value = (10.0**mean_diff - 1.0) * 100.0 if over_psnr else mean_diff
    shorter = min(xa[-1] - xa[0], xb[-1] - xb[0])
    used = used_a if used_a == used_b else f"{used_a}/{used_b}"
    return BDResult(
        value=float(value),
        unit=unit,
        overlap=True,
        method=used,
        interval=(shown(lo), shown(hi)),
        range_a=range_a,
        range_b=range_b,
        overlap_fraction=float((hi - lo) / shorter),
        notes=tuple(notes),
    )


def bd_rate(
    rate_a: Sequence[float],
    psnr_a: Sequence[float],
    rate_b: Sequence[float],
    psnr_b: Sequence[float],
    *,
    method: str = "pchip",
) -> BDResult:
    """Average rate change of curve B relative to curve A at equal PSNR, in percent.

    Negative = B saves bits (e.g. B at exactly half of A's rate for every PSNR gives -50.0).
    Integrated over the PSNR interval (dB) both curves cover; ``overlap=False`` and
    ``value=None`` when they cover none.  Rates in any one unit (e.g. kbit/s), PSNR in dB.
    """
    return _delta(rate_a, psnr_a, rate_b, psnr_b, method, over_psnr=True)


def bd_psnr(
    rate_a: Sequence[float],
    psnr_a: Sequence[float],
    rate_b: Sequence[float],
    psnr_b: Sequence[float],
    *,
    method: str = "pchip",
) -> BDResult:
    """Average PSNR difference of curve B minus curve A at equal rate, in dB.

    Positive = B has the better quality.  Integrated over the log10-rate interval both curves
    cover; ``overlap=False`` and ``value=None`` when they cover none.
    """
    return _delta(rate_a, psnr_a, rate_b, psnr_b, method, over_psnr=False)
