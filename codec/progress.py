"""Progress of long loops over frames: a bar on a terminal, a line every few seconds otherwise.

On a terminal stderr shows a tqdm bar that disappears when the loop ends. Under a pipe or in a log
file a bar would be noise, but silence for minutes looks like a hang, so a plain line
``sadm: <what>: <done>/<total> frames (<percent>%), <seconds> s`` is written every
``PROGRESS_SECONDS`` seconds instead (environment variable ``SADM_PROGRESS_SECONDS`` overrides it;
0 turns the lines off). Every long command (train, synth, encode, decode) goes through `progress`.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TextIO, TypeVar

T = TypeVar("T")

PROGRESS_SECONDS = 5.0
"""Seconds between progress lines when stderr is not a terminal."""
PROGRESS_ENV = "SADM_PROGRESS_SECONDS"


def line_interval() -> float:
    """Seconds between progress lines: ``SADM_PROGRESS_SECONDS`` if set to a number, else the default."""
    try:
        return max(float(os.environ.get(PROGRESS_ENV, PROGRESS_SECONDS)), 0.0)
    except ValueError:
        return PROGRESS_SECONDS


def progress(iterable: Iterable[T], total: int, what: str, *, stream: TextIO | None = None,
             interval: float | None = None, clock: Callable[[], float] = time.monotonic) -> Iterable[T]:
    """``iterable`` unchanged, reporting progress over ``total`` frames on ``stream`` (stderr):
    a tqdm bar on a terminal, else a line every ``interval`` seconds (default `line_interval`)."""
    stream = sys.stderr if stream is None else stream
    if stream.isatty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=what, unit="frame", leave=False, file=stream)
    interval = line_interval() if interval is None else interval
    if interval <= 0:
        return iterable
    return _lines(iterable, total, what, stream, interval, clock)


def _lines(iterable: Iterable[T], total: int, what: str, stream: TextIO, interval: float,
           clock: Callable[[], float]) -> Iterator[T]:
    start = last = clock()
    for done, item in enumerate(iterable, 1):
        yield item  # the caller works on ``item`` before asking for the next one
        now = clock()
        if now - last >= interval:
            last = now
            share = f" ({100 * done / total:.0f}%)" if total else ""
            stream.write(f"sadm: {what}: {done}/{total} frames{share}, {now - start:.0f} s\n")
            stream.flush()
