"""The receiver's playout (jitter) buffer: parsed packets -> one frame per coded frame, in order,
concealing what is missing, each due at its time.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from bitstream.format import (
    Packet,
    StreamHeader,
)
from bitstream.pipeline import PacketDecoder
from codec.live.clock import unwrap_timestamp

MAX_JUMP_FRAMES = 36000
"""Most frames a packet or end marker may skip ahead (20 minutes at 30 frames/s): a forged index
beyond that is ignored instead of making the receiver conceal billions of frames."""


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
    """

    def __init__(self, header: StreamHeader, neutral_pose: np.ndarray):
        self.header = header
        self.fps = float(header.frame_rate)
        self.decoder = PacketDecoder(header)
        self.next_frame = 0
        self.last = np.concatenate([np.asarray(neutral_pose, dtype=np.float64), np.zeros(header.n_components - 4)])
        self.origin = self.last.copy()  # the coded vectors are relative to the neutral frame's (neutral_vector)
        self.queue: collections.deque[_Entry] = collections.deque()
        self._last_due = 0.0
        self.implausible = 0
        self.recoveries: list[int] = []  # frames from the first concealed frame to the next decoded one
        self._concealed_run = 0
        self.values: list[np.ndarray] = []
        self.received: list[bool] = []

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

    def _conceal_to(self, stop: int, now: float) -> None:
        while self.next_frame < stop:
            self._queue(now, self.next_frame, self.last, False, None, 0.0)
            self.next_frame += 1

    def packet(self, pkt: Packet, now: float) -> None:
        """Decode one packet (``now``: monotonic arrival time) and queue its frames."""
        first = pkt.first_frame
        if first is not None and first - self.next_frame > MAX_JUMP_FRAMES:
            self.implausible += 1
            return
        frames, values = self.decoder.decode(pkt)
        values = values + self.origin
        if first is None or first + pkt.n_frames <= self.next_frame:
            return  # not placeable (after a loss, until the next intra packet), or already shown
        self._conceal_to(first, now)
        n = pkt.n_frames
        grouping = (n - 1) / self.fps
        paced = pkt.timestamp_us is not None
        base = unwrap_timestamp(pkt.timestamp_us) if paced else 0.0
        for k in range(n):
            index = first + k
            if index < self.next_frame:
                continue
            due = now + k / self.fps if paced else now
            capture = base + k / self.fps if paced else None
            if frames.size:
                self.last = values[k]
                self._queue(due, index, values[k], True, capture, grouping)
            else:
                self._queue(due, index, self.last, False, None, 0.0)
            self.next_frame = index + 1

    def end(self, total_frames: int, now: float) -> None:
        """The end marker: conceal the frames still missing at the end of the stream."""
        if 0 <= total_frames - self.next_frame <= MAX_JUMP_FRAMES:
            self._conceal_to(total_frames, now)

    def pop_due(self, now: float) -> _Entry | None:
        if self.queue and self.queue[0].due <= now:
            return self.queue.popleft()
        return None

    def next_due(self) -> float | None:
        return self.queue[0].due if self.queue else None
