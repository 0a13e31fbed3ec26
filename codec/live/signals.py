"""Signals on a live call: SIGTERM and SIGHUP end it exactly as Ctrl-C does, a second one aborts.

The first SIGINT, SIGTERM or SIGHUP takes the one path Ctrl-C takes: it calls ``on_first`` (the
receiver: `Receiver.stop`, so the loop ends between two steps and no frame is half shown) or,
without one, raises KeyboardInterrupt in the main thread (the sender sends its end marker). The
receiver then shows the frames it holds, finishes and renames its output, and prints its report.
Any further signal while that is under way raises `Abort`: the caller discards what it was
finishing (no output passed off as complete, no hidden partial file) and exits.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

STOP_SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None))
                     if s is not None)


class Abort(BaseException):
    """A second stop signal arrived while the first was being handled."""

    def __init__(self, signum: int):
        super().__init__(f"aborted by a second signal ({signal.Signals(signum).name})")
        self.signum = signum


class StopSignals:
    """Context manager installing the handlers above (only in the main thread; elsewhere it does
    nothing, the default handlers stay)."""

    def __init__(self, on_first: Callable[[], None] | None = None) -> None:
        self.on_first = on_first
        self.received: list[int] = []
        self._saved: dict[int, object] = {}

    def _handler(self, signum: int, frame) -> None:
        self.received.append(signum)
        if len(self.received) == 1:
            if self.on_first is None:
                raise KeyboardInterrupt
            self.on_first()
            return
        raise Abort(signum)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                self._saved[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        for s, handler in self._saved.items():
            signal.signal(s, handler)
        self._saved = {}
