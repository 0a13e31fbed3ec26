"""Decoded packets -> one parameter vector per coded frame, in order: the concealing decoder that
every receiver is built on.

A receiver decodes runs of frames (a packet's, or a file's consecutive frames) that each start at
a known stream frame index; the frames it never decodes (lost or damaged packets, inter packets
after a loss until the next intra one) are missing. `ConcealingDecoder` turns those runs into what
is shown: one vector per coded frame, in order, a missing frame holding the last received vector
(``origin``, the neutral frame's, before any), which shows a still picture rather than invented
motion. How many missing frames are filled and how many frames are output in all is
`FrameTimeline`'s decision (`bitstream.output_bound`: the declared length, the gap rule or a live
session's budget, the hard cap on frames and bytes).

It knows only vectors: the coded vectors are relative to ``origin`` (both ends subtract / add it)
and the decoder adds it back. Its users keep their own concern and none has its own copy of the
hold: `codec.decoder.decode_bytes` (a whole file, via `DecodedStream.playout`),
`codec.session.FrameDecoder` (bytes as they come, rendered frame by frame) and the live
receiver's playout (`codec.live.playout`: each frame due at its time).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .format import StreamHeader
from .output_bound import FrameTimeline, GapBudget, OutputLimits


@dataclass(frozen=True)
class Shown:
    """What one call outputs, in order: ``held`` frames showing ``hold`` again (concealed; stream
    frames ``held_from ..``, or fewer indices than the gap after a resynchronisation), then
    ``values`` (count, D), the received vectors of stream frames ``start .. start + count - 1``."""

    held_from: int
    held: int
    hold: np.ndarray
    start: int
    values: np.ndarray

    @property
    def count(self) -> int:
        return len(self.values)

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(vectors (held + count, D), received (held + count,) bool), a held row per concealed frame."""
        held = np.broadcast_to(self.hold, (self.held, self.hold.size))
        received = np.r_[np.zeros(self.held, dtype=bool), np.ones(self.count, dtype=bool)]
        return np.concatenate([held, self.values]), received


def stack_rows(shown: Sequence[Shown], n_components: int) -> tuple[np.ndarray, np.ndarray]:
    """All the rows of ``shown``, in order: (vectors (T, D), received (T,) bool)."""
    parts = [s.rows() for s in shown]
    if not parts:
        return np.zeros((0, n_components)), np.zeros(0, dtype=bool)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


class ConcealingDecoder:
    """Decoded runs of frames in, one vector per coded frame out (see the module docstring).

    ``origin`` (D,): what the coded vectors are relative to and what is held before the first
    received frame (None: zeros, the coded vectors as they are). ``limits``, ``declared`` and
    ``budget`` go to the `FrameTimeline` (``timeline``: its events and counts). Call `packet` for
    each decoded run, `lost` for frames known to be missing, `end` at the end marker; each returns
    the `Shown` frames it completes. ``now`` (monotonic seconds) matters only to a ``budget``.
    """

    def __init__(self, header: StreamHeader, origin: np.ndarray | None = None, limits: OutputLimits | None = None,
                 *, declared: int | None = None, budget: GapBudget | None = None):
        d = header.n_components
        self.origin = np.zeros(d) if origin is None else np.asarray(origin, dtype=np.float64).reshape(d)
        self.timeline = FrameTimeline(header, limits or OutputLimits(), declared=declared, budget=budget)
        self.last = self.origin  # the vector a concealed frame shows

    def packet(self, first: int, values: np.ndarray, *, offset: int = 0, now: float = 0.0) -> Shown:
        """Decoded coded vectors (n, D) of stream frames ``first .. first + n - 1`` (``offset``:
        the packet's byte position, for events): the frames missing before them held, then the
        ones not shown yet, within the bound."""
        held_from, first = self.timeline.next, int(first)
        placed = self.timeline.place(first, len(values), offset, now)
        hold, skip = self.last, placed.start - first
        shown = np.asarray(values, dtype=np.float64)[skip : skip + placed.count] + self.origin
        if placed.count:
            self.last = shown[-1]
        return Shown(held_from, placed.held, hold, placed.start, shown)

    def lost(self, stop: int, *, offset: int = 0, now: float = 0.0) -> Shown:
        """The frames before stream frame ``stop`` are known to be missing: hold them now."""
        held_from = self.timeline.next
        return self._held(held_from, self.timeline.conceal_to(stop, offset, now))

    def end(self, total: int | None, *, offset: int = 0, now: float = 0.0) -> Shown:
        """The end marker says ``total`` frames (None: there is none): the frames missing at the end."""
        held_from = self.timeline.next
        return self._held(held_from, self.timeline.finish(total, offset, now))

    def _held(self, held_from: int, held: int) -> Shown:
        return Shown(held_from, held, self.last, self.timeline.next, np.zeros((0, self.origin.size)))
