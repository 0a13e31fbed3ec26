"""argparse value types shared by every ``sadm`` command: bounded whole and real numbers.

Each returns a converter that raises ``argparse.ArgumentTypeError`` with a short message naming
the value and its allowed range, which the parser turns into the one-line ``sadm: error: ...``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def whole_number(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """A converter for integers in [lo, hi] (no upper bound when ``hi`` is None)."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < lo or (hi is not None and value > hi):
            allowed = f"at least {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"{text!r} must be {allowed}")
        return value

    return convert


def real_number(lo: float, hi: float = math.inf, *, include_lo: bool = True, include_hi: bool = True,
                hint: str = "") -> Callable[[str], float]:
    """A converter for finite reals between ``lo`` and ``hi`` (each end open or closed)."""

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        above = value >= lo if include_lo else value > lo
        below = value <= hi if include_hi else value < hi
        if not (math.isfinite(value) and above and below):
            if math.isinf(hi):
                allowed = f"{'>=' if include_lo else '>'} {lo:g}"
            else:
                allowed = f"in {'[' if include_lo else '('}{lo:g}, {hi:g}{']' if include_hi else ')'}"
            raise argparse.ArgumentTypeError(f"{text!r} must be a finite number {allowed}{hint}")
        return value

    return convert
