"""The receiver's playout (jitter) buffer: parsed packets -> one frame per coded frame, in order,
concealing what is missing, each due at its time.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass

import numpy as np

from bitstream.concealment import ConcealingDecoder, Shown
from bitstream.format import (
    Packet,
    StreamHeader,
)
from bitstream.output_bound import OutputLimits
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
    frame: np.ndarray | None = None  # its picture, when the receiver made it ahead of its time


class Playout:
    """Parsed packets -> one frame per coded frame, in order, concealing what is missing.

    ``packet(pkt)`` decodes (DPCM resets after a gap; inter packets are refused until the next intra
    one) and queues the frames; frames skipped by the packet's index are queued first, and the
    frames of a packet that cannot be decoded at once, concealed by the concealing decoder every
    receiver shares (`bitstream.concealment`: the last parameters held, ``origin``, the neutral
    frame's vector, before any). ``end(total)`` conceals up to the end marker's frame count.
    ``pop_due(now)`` hands out the frames in order as they fall due: concealed ones at once, a
    packet's received ones spread over its duration from its arrival.

    Bounded work: the frames concealed are limited by `ConcealBudget` (a jump beyond it is a
    resynchronisation: a short hold, then the next frames received), and the frames given in all by
    ``max_frames``; once it is reached ``full`` is set and nothing more is queued.
    """

    def __init__(self, header: StreamHeader, origin: np.ndarray, *, max_frames: int = DEFAULT_MAX_FRAMES,
                 started: float | None = None):
        self.header = header
        self.fps = float(header.frame_rate)
        self.decoder = PacketDecoder(header)
        self.queue: collections.deque[_Entry] = collections.deque()
        self._last_due = 0.0
        self.max_frames = int(max_frames)
        self.budget = ConcealBudget(self.fps, header.intra_period, header.frames_per_packet,
                                    time.monotonic() if started is None else started)
        self.frames = ConcealingDecoder(header, origin, OutputLimits(max_frames=self.max_frames, max_bytes=0),
                                        budget=self.budget)
        self.recoveries: list[int] = []  # frames from the first concealed frame to the next decoded one
        self._concealed_run = 0
        self.values: list[np.ndarray] = []
        self.received: list[bool] = []

    @property
    def full(self) -> bool:
        """``max_frames`` frames are queued: nothing more will be."""
        return self.frames.timeline.stopped

    @property
    def received_frames(self) -> int:
        """Decoded frames queued so far."""
        return self.frames.timeline.received

    def _queue(self, due: float, index: int, values: np.ndarray, received: bool, capture: float | None,
               grouping: float) -> None:
        due = max(due, self._last_due)
        self._last_due = due
        self.queue.append(_Entry(due, index, values, received, capture, grouping))
        self.values.append(values)
        self.received.append(received)
        if received:
            if self._concealed_run:
                self.recoveries.append(self._concealed_run)
            self._concealed_run = 0
        else:
            self._concealed_run += 1

    def _held(self, shown: Shown, now: float) -> None:
        """Queue the concealed frames of ``shown``, due at once."""
        for k in range(shown.held):
            self._queue(now, shown.held_from + k, shown.hold, False, None, 0.0)

    def packet(self, pkt: Packet, now: float) -> None:
        """Decode one packet (``now``: monotonic arrival time) and queue its frames."""
        first = pkt.first_frame
        frames, values = self.decoder.decode(pkt)
        if first is None:
            return  # not placeable (after a loss, until the next intra packet)
        n = pkt.n_frames
        if not frames.size:  # an inter packet that cannot be decoded yet: its frames are concealed
            self._held(self.frames.lost(first, now=now), now)
            self._held(self.frames.lost(first + n, now=now), now)
            return
        shown = self.frames.packet(first, values, offset=pkt.offset, now=now)
        self._held(shown, now)
        grouping = (n - 1) / self.fps
        paced = pkt.timestamp_us is not None
        base = unwrap_timestamp(pkt.timestamp_us) if paced else 0.0
        for j, vector in enumerate(shown.values):
            k = shown.start - first + j  # the frame's place in its packet
            due = now + min(k / self.fps, MAX_SPREAD_S) if paced else now
            capture = base + k / self.fps if paced else None
            self._queue(due, shown.start + j, vector, True, capture, grouping)

    def end(self, total_frames: int, now: float) -> None:
        """The end marker: conceal the frames still missing at the end of the stream."""
        self._held(self.frames.end(total_frames, now=now), now)

    def pop_due(self, now: float) -> _Entry | None:
        if self.queue and self.queue[0].due <= now:
            return self.queue.popleft()
        return None

    def next_due(self) -> float | None:
        return self.queue[0].due if self.queue else None
