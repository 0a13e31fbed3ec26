"""How many frames a session may make up: concealment bounded by what the peer actually sent.

A packet or end marker can claim any frame index (up to 2**32 - 1), so a receiver that conceals
every frame it skips would write gigabytes for a 93-byte stream. `ConcealBudget` says how many
frames a session may conceal in all, from what it has really received and how long it has run:

    allowance = margin + LOSS_RATIO * received frames + (elapsed s + SLACK_S) * min(fps, MAX_FPS)

- ``margin``: one intra period (a lost intra packet costs up to the next one) plus two packets,
  at most MAX_MARGIN_FRAMES (a header may declare a 65535-frame intra period);
- ``LOSS_RATIO`` concealed frames per received frame: a stream that lost 80 % of its packets is
  still concealed frame for frame (``--drop 0.5`` needs 1);
- elapsed time at the frame rate: a real-time sender cannot be further ahead than the clock, so a
  paced stream with a long loss is still concealed frame for frame.

A gap beyond the allowance is a resynchronisation, not a loss: the receiver holds the last
picture for at most RESYNC_HOLD_S and continues with the next frame it receives. Chains of jumps
draw on the same allowance, so together they are bounded too.
"""

from __future__ import annotations

LOSS_RATIO = 4
"""Concealed frames allowed per received frame (4: up to 80 % of packets lost)."""
SLACK_S = 2.0
"""Seconds of frames allowed on top of the time elapsed (start-up, jitter)."""
MAX_FPS = 120.0
"""Frame rate the time term counts at most (a header may declare up to 2**32 frames/s)."""
MAX_MARGIN_FRAMES = 600
"""Largest margin (frames: 20 s at 30 frames/s), whatever intra period and packet size the header declares."""
RESYNC_HOLD_S = 0.5
"""Longest hold of the last picture when a jump is a resynchronisation (seconds)."""
DEFAULT_MAX_FRAMES = 108_000
"""Most frames one session may give (one hour at 30 frames/s); ``--max-frames`` overrides it."""


class ConcealBudget:
    """The concealment allowance of one session (see the module docstring): the live playout's
    gap rule (`bitstream.output_bound.GapBudget`), in place of a file's `concealable_gap`.

    ``fps``: frames/s; ``intra_period`` and ``frames_per_packet``: frames (the header's);
    ``started``: monotonic seconds when the session began.
    """

    def __init__(self, fps: float, intra_period: int, frames_per_packet: int, started: float):
        self.rate = min(max(float(fps), 0.0), MAX_FPS)
        period = intra_period if intra_period > 0 else round(self.rate)
        self.margin = min(period + 2 * frames_per_packet, MAX_MARGIN_FRAMES)
        self.started = started
        self.concealed = 0
        self.resyncs = 0
        self.skipped = 0

    def allowance(self, now: float, received_frames: int) -> int:
        """Frames that may still be concealed at ``now`` (monotonic s)."""
        elapsed = max(now - self.started, 0.0)
        total = self.margin + LOSS_RATIO * received_frames + (elapsed + SLACK_S) * self.rate
        return max(int(total) - self.concealed, 0)

    def grant(self, gap: int, now: float, received_frames: int) -> int:
        """How many of ``gap`` skipped frames to conceal: all when the allowance covers them, else a
        resynchronisation: at most RESYNC_HOLD_S of hold (and never past the allowance)."""
        left = self.allowance(now, received_frames)
        if gap <= left:
            granted = gap
        else:
            granted = min(left, round(RESYNC_HOLD_S * self.rate), gap)
            self.resyncs += 1
            self.skipped += gap - granted
        self.concealed += granted
        return granted
