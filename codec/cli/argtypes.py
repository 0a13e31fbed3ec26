"""argparse value types shared by every ``sadm`` command: bounded whole and real numbers, sizes.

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


def rate_kbps(hi: float) -> Callable[[str], float]:
    """A converter for ``--rate``: kbit/s from 0.1 to ``hi``."""

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not 0.1 <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r}: a rate in kbit/s from 0.1 to {hi:g}")
        return value

    return convert


_SIZE_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def byte_size(text: str) -> int:
    """A byte count, whole, with an optional binary unit: ``4096``, ``512M``, ``16G`` (K, M, G, T =
    2**10, 2**20, 2**30, 2**40 bytes; a trailing ``B`` or ``iB`` is allowed)."""
    raw = text.strip().lower().removesuffix("b").removesuffix("i")
    unit = raw[-1:] if raw[-1:] in _SIZE_UNITS else ""
    try:
        value = int(raw[: len(raw) - len(unit)])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size in bytes (e.g. 4096, 512M, 16G)") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 0")
    return value * _SIZE_UNITS[unit]


def add_fitter_option(parser: argparse.ArgumentParser, what: str) -> None:
    """``--fitter {auto,search,gauss-newton}``: which method ``what`` uses (`codec.refine.auto_method`)."""
    from codec.refine import AUTO, METHODS

    parser.add_argument("--fitter", choices=METHODS, default=AUTO,
                        help=f"{what}: gauss-newton (in the canonical texture frame, real time), search (renders "
                             "the frame per step, 6-90 times slower), or auto (default: gauss-newton for models "
                             "whose face has its eyes at least 56 px apart, where it measured no worse)")
