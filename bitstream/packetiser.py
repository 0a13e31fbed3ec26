"""Frames in, packets out: the rule that makes frames intra and groups them into packets, and the
frame-by-frame packetiser that both ``encode_stream`` (a whole clip) and the live sender run.

Packets never straddle an intra frame: each intra frame starts a packet, so an intra packet is a
self-contained recovery point after losses. With the intra period a multiple of the frames per
packet every packet has the default count and carries no count field. A packet closes as soon as
its last frame is known (the next frame's kind is fixed by its index), so no frame waits for a
later one: a live sender and a file encoder write the same packets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quant
from .accounting import PacketStats
from .entropy import EntropyCoder
from .errors import BitstreamError
from .format import MAX_FRAMES_PER_PACKET, MAX_PREFIX_BYTES, StreamHeader
from .stream import StreamWriter

TIMESTAMP_MODULUS_US = 1 << 35
"""Capture timestamps are the wall clock in microseconds modulo 2**35 (9.5 hours): 5 varint bytes
per packet instead of 8 for the full time since 1970 (24 bit/s less at 3 packets/s). The receiver
unwraps them to the value nearest its own clock (`codec.live.clock.unwrap_timestamp`). A packet
split off a group (``max_packet_bytes``) gets its first frame's time in the same modulus."""


def periodic_intra(index: int | np.ndarray, intra_period: int) -> bool | np.ndarray:
    """Whether frame ``index`` (an int, or an array of them) is intra by the period: frame 0 and
    every ``intra_period``-th frame (period 0: only frame 0)."""
    return index % intra_period == 0 if intra_period > 0 else index == 0


def extra_intra_flags(n_frames: int, extra_intra: object | None) -> np.ndarray:
    """``extra_intra`` as (T,) bool (all False when None), refusing a count other than T."""
    if extra_intra is None:
        return np.zeros(int(n_frames), dtype=bool)
    extra = np.asarray(extra_intra, dtype=bool).reshape(-1)
    if extra.size != int(n_frames):
        raise BitstreamError(f"extra intra flags: {extra.size} for {int(n_frames)} frames")
    return extra


def intra_mask_for(n_frames: int, intra_period: int, extra_intra: object | None = None) -> np.ndarray:
    """(T,) bool: the `periodic_intra` frames, plus the frames flagged in ``extra_intra`` ((T,) bool,
    e.g. shot changes)."""
    periodic = np.asarray(periodic_intra(np.arange(int(n_frames)), intra_period), dtype=bool)
    return periodic | extra_intra_flags(n_frames, extra_intra)


class PacketGrouping:
    """The grouping rule, one frame at a time: ``place`` says whether the next frame is intra, whether
    it starts a packet and whether the packet ends with it. A packet holds up to
    ``frames_per_packet`` frames and every intra frame (periodic, or a shot change) starts one."""

    def __init__(self, frames_per_packet: int, intra_period: int):
        if not 1 <= frames_per_packet <= MAX_FRAMES_PER_PACKET:
            raise BitstreamError(f"frames per packet {frames_per_packet} outside 1..{MAX_FRAMES_PER_PACKET}")
        self.frames_per_packet = int(frames_per_packet)
        self.intra_period = int(intra_period)
        self.frame = 0
        """Index of the next frame to place."""
        self.open = 0
        """Frames in the packet not yet closed."""

    def place(self, shot_change: bool = False) -> tuple[bool, bool, bool]:
        """Place the next frame: (intra, starts a packet, ends its packet). An intra frame closes the
        open packet before it (``starts`` then also says that a packet ended before the frame)."""
        intra = bool(periodic_intra(self.frame, self.intra_period)) or bool(shot_change)
        starts = intra or self.open == 0
        self.open = 1 if starts else self.open + 1
        self.frame += 1
        ends = self.open >= self.frames_per_packet or bool(periodic_intra(self.frame, self.intra_period))
        if ends:
            self.open = 0
        return intra, starts, ends

    def close(self) -> None:
        """The open packet was sent early (a flush): the next frame starts a packet."""
        self.open = 0


@dataclass(frozen=True)
class PacketPlan:
    """Frames [start, start + n_frames) in one packet; ``intra``: its first frame is intra."""

    start: int
    n_frames: int
    intra: bool


def plan_packets(n_frames: int, frames_per_packet: int, intra_period: int,
                 extra_intra: object | None = None) -> list[PacketPlan]:
    """The packets `PacketGrouping` makes of T frames (``extra_intra`` (T,) bool: shot changes)."""
    grouping = PacketGrouping(frames_per_packet, intra_period)
    shots = extra_intra_flags(n_frames, extra_intra)
    starts: list[tuple[int, bool]] = []
    for t in range(int(n_frames)):
        intra, starts_packet, _ = grouping.place(bool(shots[t]))
        if starts_packet:
            starts.append((t, intra))
    ends = [s for s, _ in starts[1:]] + [int(n_frames)]
    return [PacketPlan(s, e - s, intra) for (s, intra), e in zip(starts, ends, strict=True)]


class Packetiser:
    """Frame-by-frame encoder: one (D,) parameter vector in, the packets it completes out.

    Each frame is coded by closed-loop DPCM (`quant.DpcmEncoder`), grouped by `PacketGrouping`,
    range coded per packet and written with ``writer`` (whose header must already be written);
    ``push`` and ``flush`` return the `PacketStats` of the packets they wrote.
    ``origin`` (D,): what the coded vectors are relative to (`codec.encoder.neutral_vector`; None:
    code them as given). ``max_packet_bytes`` (UDP: one datagram) splits a group whose packet
    would be longer; it never happens at normal rates (a packet is ~30-60 bytes).
    ``reconstruction`` holds every frame as the decoder will have it (in the units of the pushed
    values); with ``keep_symbols`` ``symbols`` holds every frame's DPCM symbols too.
    """

    def __init__(self, header: StreamHeader, writer: StreamWriter, *, max_packet_bytes: int | None = None,
                 origin: object | None = None, rounding: float = quant.DEFAULT_ROUNDING,
                 keep_symbols: bool = False):
        self.header = header
        self.writer = writer
        self.origin = None if origin is None else np.asarray(origin, dtype=np.float64)
        self.max_packet_bytes = max_packet_bytes
        self.grouping = PacketGrouping(header.frames_per_packet, header.intra_period)
        self.coder = EntropyCoder(header.scales)
        self.dpcm = quant.DpcmEncoder(header.steps, header.intra_offsets, rounding, header.momentum)
        self.reconstruction: list[np.ndarray] = []
        self.symbols: list[np.ndarray] | None = [] if keep_symbols else None
        self._group = np.empty((header.frames_per_packet, header.n_components), dtype=np.int32)
        """Symbols of the open packet's frames, the first ``_count`` rows (one buffer: no stacking)."""
        self._count = 0
        self._first = 0
        self._intra = False
        self._stamp: int | None = None

    @property
    def frame(self) -> int:
        """Frames pushed so far (the index of the next one)."""
        return self.grouping.frame

    def push(self, values: object, timestamp_us: int | None = None, *,
             shot_change: bool = False) -> list[PacketStats]:
        """Code one frame (``timestamp_us``: its capture time, see `TIMESTAMP_MODULUS_US`; a packet
        carries its first frame's).

        ``shot_change``: the frame starts a new shot, so it is coded intra and starts a packet (as
        ``encode_parameters(shot_changes=...)`` does); the group before it is sent first.
        """
        index = self.grouping.frame
        intra, starts, ends = self.grouping.place(shot_change)
        out = self._send() if starts and self._count else []
        x = np.asarray(values, dtype=np.float64)
        q, recon = self.dpcm.encode_frame(x if self.origin is None else x - self.origin, intra)
        self.reconstruction.append(recon if self.origin is None else recon + self.origin)
        if self.symbols is not None:
            self.symbols.append(q)
        if starts:
            self._first, self._intra, self._stamp = index, intra, timestamp_us
        self._group[self._count] = q
        self._count += 1
        if ends:
            out += self._send()
        return out

    def flush(self) -> list[PacketStats]:
        """Send the frames still grouped (at the end, or on Ctrl-C)."""
        self.grouping.close()
        return self._send()

    def _send(self) -> list[PacketStats]:
        if not self._count:
            return []
        block = self._group[: self._count]
        mask = np.zeros(self._count, dtype=bool)
        mask[0] = self._intra
        self._count = 0
        return self._write(block, mask, self._first, self._stamp)

    def _write(self, block: np.ndarray, mask: np.ndarray, first: int, stamp: int | None) -> list[PacketStats]:
        payload = self.coder.encode_group(block, mask)
        if self.max_packet_bytes and len(payload) + MAX_PREFIX_BYTES + 2 > self.max_packet_bytes and len(block) > 1:
            h = len(block) // 2
            later = None if stamp is None else \
                (stamp + round(h * 1e6 / float(self.header.frame_rate))) % TIMESTAMP_MODULUS_US
            return self._write(block[:h], mask[:h], first, stamp) + self._write(block[h:], mask[h:], first + h, later)
        return [self.writer.write_packet(payload, n_frames=len(block), intra=bool(mask[0]), first_frame=first,
                                         timestamp_us=stamp, ideal_bits=self.coder.information_bits(block, mask))]
