"""The receiver's playout (jitter) buffer: parsed packets -> one frame per coded frame, in order,
concealing what is missing, each due at its time.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass

import numpy as np

from bitstream.format import (
    Packet,
    StreamHeader,
)
from bitstream.pipeline import PacketDecoder
from codec.live.budget import DEFAULT_MAX_FRAMES, ConcealBudget
from codec.live.clock import unwrap_timestamp

MAX_SPREAD_S = 10.0
"""Longest a packet's frames are spread out in playout (seconds after it arrived): a header may
declare a frame rate of a frame per 2**32 seconds, which would otherwise keep the receiver playing
one packet out for years."""


@dataclass
class _Entry:
    """A frame waiting for display."""

    due: float  # monotonic seconds
    index: int
    values: np.ndarray
    received: bool
    capture: float | None  # wall seconds
    grouping: float  # seconds


class Playout:
    """Parsed packets -> one frame per coded frame, in order, concealing what is missing.

    ``packet(pkt)`` decodes (DPCM resets after a gap; inter packets are refused until the next intra
    one) and queues the frames; frames skipped by the packet's index are queued first, concealed by
    holding the last parameters (the neutral pose and zero shape before any). ``end(total)``
    conceals up to the end marker's frame count. ``pop_due(now)`` hands out the frames in order as
    they fall due (see the module docstring for the pacing).

    Bounded work: the frames concealed are limited by `ConcealBudget` (a jump beyond it is a
    resynchronisation: a short hold, then the next frames received), and the frames given in all by
    ``max_frames``; once it is reached ``full`` is set and nothing more is queued.
    """

    def __init__(self, header: StreamHeader, neutral_pose: np.ndarray, *, max_frames: int = DEFAULT_MAX_FRAMES,
                 started: float | None = None):
        self.header = header
        self.fps = float(header.frame_rate)
        self.decoder = PacketDecoder(header)
        self.next_frame = 0
        self.last = np.concatenate([np.asarray(neutral_pose, dtype=np.float64), np.zeros(header.n_components - 4)])
        self.origin = self.last.copy()  # the coded vectors are relative to the neutral frame's (neutral_vector)
        self.queue: collections.deque[_Entry] = collections.deque()
        self._last_due = 0.0
        self.max_frames = int(max_frames)
        self.full = False
        self.received_frames = 0
        self.budget = ConcealBudget(self.fps, header.intra_period, header.frames_per_packet,
                                    time.monotonic() if started is None else started)
        self.recoveries: list[int] = []  # frames from the first concealed frame to the next decoded one
        self._concealed_run = 0
        self.values: list[np.ndarray] = []
        self.received: list[bool] = []

    def _queue(self, due: float, index: int, values: np.ndarray, received: bool, capture: float | None,
               grouping: float) -> None:
        if len(self.values) >= self.max_frames:
            self.full = True
            return
        due = max(due, self._last_due)
        self._last_due = due
        self.queue.append(_Entry(due, index, values, received, capture, grouping))
        self.values.append(values)
        self.received.append(received)
        if received:
            self.received_frames += 1
            if self._concealed_run:
                self.recoveries.append(self._concealed_run)
            self._concealed_run = 0
        else:
            self._concealed_run += 1

    def _conceal_to(self, stop: int, now: float) -> None:
        """Conceal the frames before ``stop`` (stream index) that the budget grants; the rest of
        the gap is skipped (a resynchronisation), so ``next_frame`` becomes ``stop`` either way."""
        gap = stop - self.next_frame
        if gap <= 0:
            return
        granted = self.budget.grant(gap, now, self.received_frames)
        for k in range(granted):
            if self.full:
                break
            self._queue(now, self.next_frame + k, self.last, False, None, 0.0)
        self.next_frame = stop

    def packet(self, pkt: Packet, now: float) -> None:
        """Decode one packet (``now``: monotonic arrival time) and queue its frames."""
        first = pkt.first_frame
        frames, values = self.decoder.decode(pkt)
        values = values + self.origin
        if first is None or first + pkt.n_frames <= self.next_frame:
            return  # not placeable (after a loss, until the next intra packet), or already shown
        self._conceal_to(first, now)
        n = pkt.n_frames
        grouping = (n - 1) / self.fps
        paced = pkt.timestamp_us is not None
        base = unwrap_timestamp(pkt.timestamp_us) if paced else 0.0
        if not frames.size:  # an inter packet that cannot be decoded yet: its frames are concealed
            self._conceal_to(first + n, now)
            return
        for k in range(n):
            index = first + k
            if index < self.next_frame:
                continue
            due = now + min(k / self.fps, MAX_SPREAD_S) if paced else now
            capture = base + k / self.fps if paced else None
            self.last = values[k]
            self._queue(due, index, values[k], True, capture, grouping)
            self.next_frame = index + 1

    def end(self, total_frames: int, now: float) -> None:
        """The end marker: conceal the frames still missing at the end of the stream."""
        self._conceal_to(total_frames, now)

    def pop_due(self, now: float) -> _Entry | None:
        if self.queue and self.queue[0].due <= now:
            return self.queue.popleft()
        return None

    def next_due(self) -> float | None:
        return self.queue[0].due if self.queue else None
