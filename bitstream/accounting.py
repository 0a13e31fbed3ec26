"""Where the bits go: header, model, packet payload (symbols + coder flush) and packet framing.

The codec reports bits/frame split into ``symbols`` (range-coded payload, flush included) and
``framing`` (packet sync, fields and CRC), with the one-off header/end marker and the model
amortised separately, since they dominate short clips and vanish on long ones.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PacketStats:
    """Size of one packet (bytes): the whole packet and its payload."""

    seq: int
    first_frame: int
    n_frames: int
    packet_bytes: int
    payload_bytes: int

    @property
    def framing_bytes(self) -> int:
        """Packet bytes that are not payload (sync, fields, CRC)."""
        return self.packet_bytes - self.payload_bytes

    @property
    def payload_bits(self) -> int:
        """Payload size in bits."""
        return 8 * self.payload_bytes

    @property
    def framing_bits(self) -> int:
        """Framing size in bits."""
        return 8 * self.framing_bytes


@dataclass
class StreamAccount:
    """Running byte totals of a stream (writer side, or what a reader received)."""

    header_bytes: int = 0
    model_bytes: int = 0
    end_bytes: int = 0
    packet_bytes: int = 0
    payload_bytes: int = 0
    n_packets: int = 0
    n_frames: int = 0
    ideal_symbol_bits: float | None = None
    """Sum of the entropy coder's ideal code lengths (bits) if the caller tracked it."""

    def add_packet(self, stats: PacketStats, ideal_bits: float | None = None) -> None:
        """Count one packet (and optionally its ideal symbol bits, for the flush overhead)."""
        self.packet_bytes += stats.packet_bytes
        self.payload_bytes += stats.payload_bytes
        self.n_packets += 1
        self.n_frames += stats.n_frames
        if ideal_bits is not None:
            self.ideal_symbol_bits = (self.ideal_symbol_bits or 0.0) + ideal_bits

    @property
    def framing_bytes(self) -> int:
        """Packet framing bytes (excludes header, end marker and model)."""
        return self.packet_bytes - self.payload_bytes

    @property
    def total_bytes(self) -> int:
        """Every byte of the stream, model included."""
        return self.header_bytes + self.model_bytes + self.packet_bytes + self.end_bytes

    def bits_per_frame(self) -> dict[str, float]:
        """Bits per frame by category; ``total`` excludes the model, ``total_with_model`` includes it.

        Keys: symbols (payload), flush (payload minus ideal code length, if known), framing (packet
        overhead), stream (header + end marker, amortised), model (amortised), total,
        total_with_model.
        """
        n = max(self.n_frames, 1)
        out = {
            "symbols": 8 * self.payload_bytes / n,
            "framing": 8 * self.framing_bytes / n,
            "stream": 8 * (self.header_bytes + self.end_bytes) / n,
            "model": 8 * self.model_bytes / n,
        }
        if self.ideal_symbol_bits is not None:
            out["flush"] = (8 * self.payload_bytes - self.ideal_symbol_bits) / n
        out["total"] = out["symbols"] + out["framing"] + out["stream"]
        out["total_with_model"] = out["total"] + out["model"]
        return out

    def summary(self) -> str:
        """One line: bits/frame split, for logs and the CLI."""
        b = self.bits_per_frame()
        return (
            f"{self.n_frames} frames in {self.n_packets} packets: {b['total']:.2f} bits/frame "
            f"(symbols {b['symbols']:.2f}, framing {b['framing']:.2f}, header+end {b['stream']:.2f}); "
            f"model {self.model_bytes} bytes"
        )
