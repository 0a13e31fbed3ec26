"""Where the bits go: header, model, packet payload (symbols + coder flush), packet framing and
the layer items (per layer id: payload and framing).

The codec reports bits/frame split into ``symbols`` (range-coded payload, flush included) and
``framing`` (packet sync, fields and CRC), with the one-off header/end marker and the model
amortised separately, since they dominate short clips and vanish on long ones. Layer items
(`bitstream.items.LayerItem`) are counted apart, per layer, so a scalable stream's bits can be
split by layer; a stream without them accounts exactly as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .layout import layer_name


class _ItemBytes:
    """Payload/framing split of one item of ``item_bytes`` bytes, ``payload_bytes`` of them payload."""

    item_bytes: int
    payload_bytes: int

    @property
    def framing_bytes(self) -> int:
        """Item bytes that are not payload (sync, fields, CRC)."""
        return self.item_bytes - self.payload_bytes

    @property
    def payload_bits(self) -> int:
        """Payload size in bits."""
        return 8 * self.payload_bytes

    @property
    def framing_bits(self) -> int:
        """Framing size in bits."""
        return 8 * self.framing_bytes


@dataclass(frozen=True)
class PacketStats(_ItemBytes):
    """Size of one packet (bytes): the whole packet and its payload."""

    seq: int
    first_frame: int
    n_frames: int
    packet_bytes: int
    payload_bytes: int

    @property
    def item_bytes(self) -> int:
        """The whole packet (bytes)."""
        return self.packet_bytes


@dataclass(frozen=True)
class LayerStats(_ItemBytes):
    """Size of one layer item (bytes): the whole item and its payload; ``layer`` its layer id,
    ``frame`` the frame it belongs to, ``seq`` its sequence number in the layer."""

    layer: int
    frame: int
    seq: int
    item_bytes: int
    payload_bytes: int


@dataclass
class LayerTotals(_ItemBytes):
    """Running totals of one layer's items: count, whole-item bytes and payload bytes."""

    items: int = 0
    item_bytes: int = 0
    payload_bytes: int = 0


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
    layers: dict[int, LayerTotals] = field(default_factory=dict)
    """Layer items by layer id (empty for a stream without layers)."""

    def add_packet(self, stats: PacketStats, ideal_bits: float | None = None) -> None:
        """Count one packet (and optionally its ideal symbol bits, for the flush overhead)."""
        self.packet_bytes += stats.packet_bytes
        self.payload_bytes += stats.payload_bytes
        self.n_packets += 1
        self.n_frames += stats.n_frames
        if ideal_bits is not None:
            self.ideal_symbol_bits = (self.ideal_symbol_bits or 0.0) + ideal_bits

    def add_layer(self, stats: LayerStats) -> None:
        """Count one layer item under its layer id."""
        totals = self.layers.setdefault(stats.layer, LayerTotals())
        totals.items += 1
        totals.item_bytes += stats.item_bytes
        totals.payload_bytes += stats.payload_bytes

    @property
    def framing_bytes(self) -> int:
        """Packet framing bytes (excludes header, end marker, model and layer items)."""
        return self.packet_bytes - self.payload_bytes

    @property
    def layer_bytes(self) -> int:
        """Bytes of every layer item, all layers together (payload and framing)."""
        return sum(t.item_bytes for t in self.layers.values())

    @property
    def total_bytes(self) -> int:
        """Every byte of the stream, model and layer items included."""
        return self.header_bytes + self.model_bytes + self.packet_bytes + self.end_bytes + self.layer_bytes

    def bits_per_frame(self) -> dict[str, float]:
        """Bits per frame by category; ``total`` excludes the model, ``total_with_model`` includes it.

        Keys: symbols (payload), flush (payload minus ideal code length, if known), framing (packet
        overhead), stream (header + end marker, amortised), model (amortised), layers (every layer
        item, only when the stream has some; `layer_bits_per_frame` splits it), total (layers
        included), total_with_model.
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
        if self.layers:
            out["layers"] = 8 * self.layer_bytes / n
            out["total"] += out["layers"]
        out["total_with_model"] = out["total"] + out["model"]
        return out

    def layer_bits_per_frame(self) -> dict[int, dict[str, float]]:
        """Per layer id: bits per frame of its ``payload`` and its item ``framing`` (over the
        stream's frames, as `bits_per_frame`), in layer-id order."""
        n = max(self.n_frames, 1)
        return {layer: {"payload": 8 * t.payload_bytes / n, "framing": 8 * t.framing_bytes / n}
                for layer, t in sorted(self.layers.items())}

    def summary(self) -> str:
        """One line: bits/frame split, for logs and the CLI."""
        b = self.bits_per_frame()
        return (
            f"{self.n_frames} frames in {self.n_packets} packets: {b['total']:.2f} bits/frame "
            f"(symbols {b['symbols']:.2f}, framing {b['framing']:.2f}, header+end {b['stream']:.2f}); "
            f"model {self.model_bytes} bytes" + self._layer_summary()
        )

    def _layer_summary(self) -> str:
        """"; layers: appearance 812.40 bits/frame (40 items, framing 56.00)" per layer, or "" when
        the stream has no layer item (so the line reads as before)."""
        if not self.layers:
            return ""
        parts = [f"{layer_name(layer)} {b['payload'] + b['framing']:.2f} bits/frame "
                 f"({self.layers[layer].items} items, framing {b['framing']:.2f})"
                 for layer, b in self.layer_bits_per_frame().items()]
        return "; layers: " + ", ".join(parts)
