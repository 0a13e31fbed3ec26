"""How many frames a decoder may output for the stream it received: one rule for every decoder.

A stream's frame indices, gaps and frame counts are claims made by its bytes. A packet of a few
bytes with a valid CRC can say it starts at frame 4,000,000,000, and an end marker can say the
clip had 2**35 frames; a decoder that conceals every frame such claims leave missing turns 140
bytes into gigabytes of video. So what a decoder outputs is bounded by what it received, by the
duration the stream declares, and by a hard cap the user can raise:

1. **Declared length.** Frames at or past the stream's declared frame count (the header's total,
   else the end marker's, when known) are not output.
2. **Gaps.** Before each decoded frame, the frames missing since the last output one are
   concealed one by one (the decoder shows the last parameters again) only if there are at most
   `concealable_gap(header)` of them: ``CONCEAL_INTRA_PERIODS`` intra periods plus one packet
   (``frames_per_packet``), never more than ``MAX_CONCEALED_GAP`` frames. A real loss leaves
   a gap that ends at the next intra frame the receiver gets, so a gap that long means that more
   than ``CONCEAL_INTRA_PERIODS - 1`` intra packets in a row were lost, or a forged index. Such a
   jump is a resynchronisation: ``RESYNC_HOLD_FRAMES`` frames are held (a visible pause marks
   the cut) and the rest are not output, so the output closes up. The frames missing at the end
   (up to the end marker's count) follow the same rule.
3. **Hard cap.** At most ``OutputLimits.max_frames`` frames and ``OutputLimits.max_bytes`` bytes
   of decoded pixels (width x height x 3 per frame) per stream (`sadm decode --max-frames`,
   ``--max-bytes``); the decoder stops there and says so.

So a stream of P decodable packets yields at most (frames in those packets) + (P + 1) x
``concealable_gap`` frames, and never more than the declared count or the cap: the bound grows
with the bytes received, not with the numbers written in them. Every decision that drops frames
is reported as an Event of kind ``BOUND``.

`FrameTimeline` applies the rule as frames arrive, for the concealing decoder every receiver is
built on (`bitstream.concealment`: `sadm decode`, ``codec.session.FrameDecoder``, the live
receiver). A live session replaces rule 2 with its ``budget`` (`codec.live.budget.ConcealBudget`:
an allowance that grows with the frames received and the time elapsed, since a live stream has no
intra-period promise to hold the sender to); rules 1 and 3 are the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from .format import StreamHeader
from .stream import Event, EventKind

CONCEAL_INTRA_PERIODS = 4
"""Intra periods of missing frames concealed one by one (three intra packets lost in a row)."""
MAX_CONCEALED_GAP = 1800
"""Most frames one gap is concealed over, whatever the header's intra period (60 s at 30 fps)."""
RESYNC_HOLD_FRAMES = 10
"""Frames held at a resynchronisation (a third of a second at 30 fps)."""
DEFAULT_MAX_FRAMES = 216_000
"""Default cap on the frames decoded from one stream (2 hours at 30 fps)."""
DEFAULT_MAX_BYTES = 64 << 30
"""Default cap on the decoded pixels of one stream (64 GiB; width x height x 3 bytes a frame)."""


def concealable_gap(header: StreamHeader) -> int:
    """Longest run of missing frames (frames) concealed one by one: ``CONCEAL_INTRA_PERIODS``
    intra periods plus one packet, at most ``MAX_CONCEALED_GAP``. A stream with only frame 0
    intra (period 0) counts one packet as its period: after a loss it never recovers anyway."""
    period = header.intra_period if header.intra_period > 0 else header.frames_per_packet
    return min(CONCEAL_INTRA_PERIODS * period + header.frames_per_packet, MAX_CONCEALED_GAP)


def frame_bytes(header: StreamHeader) -> int:
    """Bytes of one decoded frame (width x height x 3), what the byte cap counts."""
    return max(header.width * header.height * 3, 1)


@dataclass(frozen=True)
class OutputLimits:
    """The hard cap per stream: frames, and bytes of decoded pixels (0 = no cap on that one)."""

    max_frames: int = DEFAULT_MAX_FRAMES
    max_bytes: int = DEFAULT_MAX_BYTES

    def frames_for(self, frame_bytes: int) -> int | None:
        """Most frames of ``frame_bytes`` bytes each within both caps (None: no cap)."""
        caps = []
        if self.max_frames > 0:
            caps.append(self.max_frames)
        if self.max_bytes > 0:
            caps.append(self.max_bytes // max(int(frame_bytes), 1))
        return min(caps) if caps else None

    def describe(self, frame_bytes: int) -> str:
        """Which cap binds, as the flag that raises it."""
        by_bytes = self.max_bytes // max(int(frame_bytes), 1) if self.max_bytes > 0 else None
        if by_bytes is not None and (self.max_frames <= 0 or by_bytes < self.max_frames):
            return f"--max-bytes {self.max_bytes}, {by_bytes} frames of {frame_bytes} bytes"
        return f"--max-frames {self.max_frames}"


class GapBudget(Protocol):
    """A live session's rule for gaps (`codec.live.budget.ConcealBudget`), in place of
    `concealable_gap`: how many of ``gap`` missing frames to conceal at ``now`` (monotonic
    seconds), given the ``received_frames`` output so far. It counts its own resynchronisations."""

    def grant(self, gap: int, now: float, received_frames: int) -> int: ...


@dataclass(frozen=True)
class Placement:
    """What to output for a run of decoded frames: ``held`` concealed frames (the last shown frame
    again) and then ``count`` decoded frames, stream frames ``start .. start + count - 1``."""

    held: int
    start: int
    count: int


@dataclass
class FrameTimeline:
    """Applies the rule above to one stream's decoded frames, in order.

    ``declared``: the stream's declared frame count (None: unknown); ``budget``: a live session's
    gap rule (None: `concealable_gap`'s, with a BOUND event per resynchronisation). Call `place`
    for each run of decoded frames (ascending stream indices), `conceal_to` for frames known to be
    missing (a packet that cannot be decoded), `finish` at the end of the stream; read ``events``,
    ``output`` (frames output so far), ``concealed`` and ``dropped`` (frames neither decoded nor
    concealed) and ``stopped`` (the cap was reached). ``now`` (monotonic seconds) is for the
    budget only.
    """

    header: StreamHeader
    limits: OutputLimits = field(default_factory=OutputLimits)
    declared: int | None = None
    budget: GapBudget | None = None
    events: list[Event] = field(default_factory=list)
    output: int = 0
    concealed: int = 0
    dropped: int = 0
    stopped: bool = False
    next: int = 0  # stream index of the frame after the last one output
    _past_declared: bool = False

    @property
    def frame_bytes(self) -> int:
        """Bytes of one decoded frame (width x height x 3)."""
        return frame_bytes(self.header)

    @property
    def max_output(self) -> int | None:
        """Most frames this stream may output (the cap; None: no cap)."""
        return self.limits.frames_for(self.frame_bytes)

    @property
    def received(self) -> int:
        """Decoded frames output so far."""
        return self.output - self.concealed

    def place(self, first: int, count: int, offset: int = 0, now: float = 0.0) -> Placement:
        """Decoded stream frames ``first .. first + count - 1`` arrived (``offset``: the packet's
        byte position, for events): how many frames to hold before them and which to output."""
        start, end = max(int(first), self.next), int(first) + int(count)
        if self.declared is not None and end > self.declared:
            if not self._past_declared:
                self._past_declared = True
                self.events.append(Event(EventKind.BOUND, offset, 0,
                                         f"frames from {max(start, self.declared)} on are past the stream's "
                                         f"declared {self.declared} frames: not output"))
            end = min(end, self.declared)
        if self.stopped or start >= end:
            return Placement(0, start, 0)
        held = self._gap(start - self.next, offset, f"frame {start}", now)
        count = self._room(end - start, offset)
        self.next = start + count
        return Placement(held, start, count)

    def conceal_to(self, stop: int, offset: int = 0, now: float = 0.0) -> int:
        """The frames before stream frame ``stop`` are missing (a live receiver knows a packet's
        frames are lost when it cannot decode it, and shows them on time): how many to hold now."""
        return self._skip_to(int(stop), offset, f"frame {int(stop)}", now)

    def finish(self, total: int | None, offset: int = 0, now: float = 0.0) -> int:
        """End of the stream, whose end marker says ``total`` frames (None: no end marker): how
        many frames to hold at the end."""
        if total is None:
            return 0
        return self._skip_to(int(total), offset, "the end", now)

    # ----------------------------------------------------------------------------- internals
    def _skip_to(self, stop: int, offset: int, until: str, now: float) -> int:
        """Frames to hold for the frames missing before ``stop`` (at most the declared count)."""
        if self.declared is not None:
            stop = min(stop, self.declared)
        if self.stopped or stop <= self.next:
            return 0
        held = self._gap(stop - self.next, offset, until, now)
        self.next = stop
        return held

    def _gap(self, gap: int, offset: int, until: str, now: float) -> int:
        """Frames to hold for ``gap`` missing frames before ``until`` (counts them as output)."""
        if gap <= 0:
            return 0
        if self.budget is not None:
            held = self.budget.grant(gap, now, self.received)
        else:
            limit = concealable_gap(self.header)
            held = gap
            if gap > limit:
                held = min(gap, RESYNC_HOLD_FRAMES)
                self.events.append(Event(EventKind.BOUND, offset, 0,
                                         f"{gap} frames missing before {until}, more than the {limit} a loss can "
                                         f"leave at this intra period: resynchronised, {held} held, "
                                         f"{gap - held} not output"))
        room = self._room(held, offset)
        self.dropped += gap - room
        self.concealed += room
        return room

    def _room(self, wanted: int, offset: int) -> int:
        """Up to ``wanted`` more output frames within the cap; stops the timeline at the cap."""
        cap = self.max_output
        if self.stopped:
            return 0
        if cap is not None and self.output + wanted > cap:
            granted = max(cap - self.output, 0)
            self.stopped = True
            self.events.append(Event(EventKind.BOUND, offset, 0,
                                     f"output stopped at {cap} frames, the cap "
                                     f"({self.limits.describe(self.frame_bytes)}): raise it to decode more"))
        else:
            granted = wanted
        self.output += granted
        return granted
