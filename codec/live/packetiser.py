"""The sender's frame-by-frame encoder: parameter vectors in, the packets they complete out (the same
packets as ``sadm encode`` codes).
"""

from __future__ import annotations

import numpy as np

from bitstream import quant
from bitstream.accounting import PacketStats
from bitstream.entropy import EntropyCoder
from bitstream.format import (
    MAX_PREFIX_BYTES,
    StreamHeader,
)
from bitstream.stream import StreamWriter


class LiveEncoder:
    """Frame-by-frame encoder: one (D,) parameter vector in, the packets it completes out.

    Grouping follows `bitstream.pipeline.plan_packets`: a packet holds up to ``frames_per_packet``
    frames and every intra frame starts one, so the packets equal those of ``encode_stream``. A
    packet closes as soon as its last frame is known (the next frame's kind is fixed by its index),
    so no frame waits for a later one. ``max_packet_bytes`` (UDP: one datagram) splits a group
    whose packet would be longer; it never happens at normal rates (a packet is ~30-60 bytes).
    """

    def __init__(self, header: StreamHeader, writer: StreamWriter, *, max_packet_bytes: int | None = None,
                 origin: np.ndarray | None = None, rounding: float = quant.DEFAULT_ROUNDING):
        self.header = header
        self.writer = writer
        #: what the coded vectors are relative to (`codec.encoder.neutral_vector`; zero: code as given)
        self.origin = np.zeros(header.n_components) if origin is None else np.asarray(origin, dtype=np.float64)
        self.max_packet_bytes = max_packet_bytes
        self.coder = EntropyCoder(header.scales)
        self.dpcm = quant.DpcmEncoder(header.steps, header.intra_offsets, rounding, header.momentum)
        self.frame = 0
        self._symbols: list[np.ndarray] = []
        self._first = 0
        self._intra = False
        self._stamp: int | None = None
        self.reconstruction: list[np.ndarray] = []

    def is_intra(self, index: int) -> bool:
        """Frame 0 and every intra_period-th frame (period 0: only frame 0)."""
        period = self.header.intra_period
        return index == 0 if period == 0 else index % period == 0

    def push(self, values: np.ndarray, timestamp_us: int | None = None, *,
             shot_change: bool = False) -> list[PacketStats]:
        """Code one frame (``timestamp_us``: its capture time, see TIMESTAMP_MODULUS_US).

        ``shot_change``: the frame starts a new shot, so it is coded intra and starts a packet (as
        ``encode_parameters(shot_changes=...)`` does); the group before it is sent first.
        """
        intra = self.is_intra(self.frame) or bool(shot_change)
        out = self.flush() if intra and self._symbols else []
        q, recon = self.dpcm.encode_frame(np.asarray(values, dtype=np.float64) - self.origin, intra)
        self.reconstruction.append(recon + self.origin)
        if not self._symbols:
            self._first, self._intra, self._stamp = self.frame, intra, timestamp_us
        self._symbols.append(q)
        self.frame += 1
        if len(self._symbols) >= self.header.frames_per_packet or self.is_intra(self.frame):
            out += self.flush()
        return out

    def flush(self) -> list[PacketStats]:
        """Send the frames still grouped (at the end, or on Ctrl-C)."""
        if not self._symbols:
            return []
        block = np.stack(self._symbols)
        mask = np.zeros(len(block), dtype=bool)
        mask[0] = self._intra
        self._symbols = []
        return self._write(block, mask, self._first, self._stamp)

    def _write(self, block: np.ndarray, mask: np.ndarray, first: int, stamp: int | None) -> list[PacketStats]:
        payload = self.coder.encode_group(block, mask)
        if self.max_packet_bytes and len(payload) + MAX_PREFIX_BYTES + 2 > self.max_packet_bytes and len(block) > 1:
            h = len(block) // 2
            later = None if stamp is None else (stamp + round(h * 1e6 / float(self.header.frame_rate))) % (1 << 35)
            return self._write(block[:h], mask[:h], first, stamp) + self._write(block[h:], mask[h:], first + h, later)
        return [self.writer.write_packet(payload, n_frames=len(block), intra=bool(mask[0]), first_frame=first,
                                         timestamp_us=stamp, ideal_bits=self.coder.information_bits(block, mask))]
