"""The items after the header: packets, model chunks, layer items and the end marker, written and
parsed (each length checked before it is used, CRCs checked before a payload is trusted; see
`bitstream.format`)."""

from __future__ import annotations

from dataclasses import dataclass

import construct as cs
import numpy as np

from .accounting import LayerStats, PacketStats
from .checksum import crc16, crc32
from .errors import BitstreamError
from .header import IncompleteError, StreamHeader
from .layout import (
    END_PREFIX,
    LAYER_PREFIX,
    MAX_FRAME_INDEX,
    MAX_FRAMES_PER_PACKET,
    MAX_LAYER_ID,
    MAX_LAYER_PAYLOAD,
    MAX_MODEL_BYTES,
    MAX_MODEL_CHUNKS,
    MAX_PAYLOAD,
    MAX_PREFIX_BYTES,
    MAX_TIMESTAMP_US,
    MODEL_CHUNK_BYTES,
    MODEL_PREFIX,
    PACKET_PREFIX,
    item_kind_of,
    one_line,
    payload_bound,
)


@dataclass(frozen=True)
class Packet:
    """A parsed packet: ``n_frames`` frames starting at ``first_frame`` (None if unknown after a loss)."""

    seq: int
    n_frames: int
    intra: bool
    payload: bytes
    first_frame: int | None = None
    timestamp_us: int | None = None
    offset: int = 0
    size: int = 0
    has_index: bool = False

    @property
    def intra_mask(self) -> np.ndarray:
        """(n_frames,) bool: only the first frame of an intra packet is intra."""
        mask = np.zeros(self.n_frames, dtype=bool)
        mask[0] = self.intra
        return mask

    @property
    def stats(self) -> PacketStats:
        """Its sizes as a byte account counts them (first frame -1 when unknown)."""
        return PacketStats(self.seq, -1 if self.first_frame is None else self.first_frame, self.n_frames,
                           self.size, len(self.payload))

    @property
    def framing_bytes(self) -> int:
        """Bytes of the packet that are not payload (sync, fields, CRC)."""
        return self.stats.framing_bytes


@dataclass(frozen=True)
class ModelChunk:
    """One piece of an embedded model."""

    index: int
    count: int
    total: int
    data: bytes
    offset: int = 0
    size: int = 0


@dataclass(frozen=True)
class EndMarker:
    """End of stream: what the writer says it wrote."""

    total_frames: int
    n_packets: int
    offset: int = 0
    size: int = 0


@dataclass(frozen=True)
class LayerItem:
    """One frame's bytes of one layer (``layer``: a layer id, e.g. `layout.APPEARANCE`), carried
    beside the parameter packets; ``seq`` counts the layer's items (per layer, wrapping at 256) so
    that a reader sees a lost one as a gap in that layer. The payload is opaque to the bitstream."""

    layer: int
    frame: int
    seq: int
    payload: bytes
    offset: int = 0
    size: int = 0

    @property
    def stats(self) -> LayerStats:
        """Its sizes as a byte account counts them."""
        return LayerStats(self.layer, self.frame, self.seq, self.size, len(self.payload))

    @property
    def framing_bytes(self) -> int:
        """Bytes of the item that are not payload (sync, fields, CRC)."""
        return self.stats.framing_bytes


def encode_packet(
    seq: int,
    payload: bytes,
    n_frames: int,
    intra: bool,
    *,
    first_frame: int | None = None,
    timestamp_us: int | None = None,
    default_frames: int | None = None,
    n_components: int | None = None,
) -> bytes:
    """Serialise one packet. The frame count is omitted when it equals ``default_frames``.

    ``n_components`` (D), when given, enforces the reader's payload bound.
    """
    if not 0 <= seq <= 255:
        raise BitstreamError(f"packet: sequence number {seq} outside 0..255")
    if not 1 <= n_frames <= MAX_FRAMES_PER_PACKET:
        raise BitstreamError(f"packet: frame count {n_frames} outside 1..{MAX_FRAMES_PER_PACKET}")
    bound = payload_bound(n_frames, n_components) if n_components else MAX_PAYLOAD
    if len(payload) > bound:
        raise BitstreamError(f"packet: payload of {len(payload)} bytes exceeds bound {bound}")
    if first_frame is not None and not 0 <= first_frame <= MAX_FRAME_INDEX:
        raise BitstreamError(f"packet: first frame index {first_frame} outside 0..{MAX_FRAME_INDEX}")
    if timestamp_us is not None and not 0 <= timestamp_us <= MAX_TIMESTAMP_US:
        raise BitstreamError(f"packet: timestamp {timestamp_us} us outside 0..{MAX_TIMESTAMP_US}")
    has_count = n_frames != default_frames
    prefix = PACKET_PREFIX.build(
        dict(
            seq=seq,
            info=dict(has_count=has_count, has_timestamp=timestamp_us is not None,
                      has_index=first_frame is not None, intra=bool(intra)),
            first_frame=first_frame,
            n_frames=n_frames if has_count else None,
            timestamp_us=timestamp_us,
            length=len(payload),
        )
    )
    data = prefix + bytes(payload)
    return data + crc16(data).to_bytes(2, "big")


def encode_model_chunks(model: bytes, chunk_bytes: int = MODEL_CHUNK_BYTES) -> list[bytes]:
    """Serialise a model as chunks of at most ``chunk_bytes`` bytes each."""
    if not 1 <= chunk_bytes <= MODEL_CHUNK_BYTES:
        raise BitstreamError(f"model chunk size {chunk_bytes} outside 1..{MODEL_CHUNK_BYTES}")
    if not 1 <= len(model) <= MAX_MODEL_BYTES:
        raise BitstreamError(f"model of {len(model)} bytes outside 1..{MAX_MODEL_BYTES}")
    pieces = [model[i : i + chunk_bytes] for i in range(0, len(model), chunk_bytes)]
    if len(pieces) > MAX_MODEL_CHUNKS:
        raise BitstreamError(f"model needs {len(pieces)} chunks, more than {MAX_MODEL_CHUNKS}")
    out = []
    for i, piece in enumerate(pieces):
        data = MODEL_PREFIX.build(dict(index=i, count=len(pieces), total=len(model), length=len(piece))) + piece
        out.append(data + crc32(data).to_bytes(4, "big"))
    return out


def encode_layer_item(layer: int, frame: int, seq: int, payload: bytes) -> bytes:
    """Serialise one layer item: ``payload`` (<= MAX_LAYER_PAYLOAD bytes) of frame ``frame`` in
    layer ``layer`` (1..MAX_LAYER_ID), ``seq`` the layer's item count modulo 256."""
    if not 1 <= layer <= MAX_LAYER_ID:
        raise BitstreamError(f"layer item: layer id {layer} outside 1..{MAX_LAYER_ID}")
    if not 0 <= frame <= MAX_FRAME_INDEX:
        raise BitstreamError(f"layer item: frame index {frame} outside 0..{MAX_FRAME_INDEX}")
    if not 0 <= seq <= 255:
        raise BitstreamError(f"layer item: sequence number {seq} outside 0..255")
    if len(payload) > MAX_LAYER_PAYLOAD:
        raise BitstreamError(f"layer item: payload of {len(payload)} bytes exceeds bound {MAX_LAYER_PAYLOAD}")
    data = LAYER_PREFIX.build(dict(layer=layer, frame=frame, seq=seq, length=len(payload))) + bytes(payload)
    return data + crc32(data).to_bytes(4, "big")


def encode_end(total_frames: int, n_packets: int) -> bytes:
    """Serialise the end marker."""
    data = END_PREFIX.build(dict(total_frames=total_frames, n_packets=n_packets))
    return data + crc16(data).to_bytes(2, "big")


class InvalidItemError(Exception):
    """Internal: the bytes at this position are not a valid item; ``reason`` is one line."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _prefix(struct: cs.Struct, buf: memoryview, pos: int, name: str):
    try:
        return struct.parse(bytes(buf[pos : pos + MAX_PREFIX_BYTES]))
    except cs.StreamError:
        raise IncompleteError(len(buf) - pos + 1) from None
    except cs.ConstructError as exc:
        raise InvalidItemError(f"bad {name} field: {one_line(exc)}") from None


def parse_item(buf: memoryview, pos: int, header: StreamHeader,
               offset: int) -> Packet | ModelChunk | LayerItem | EndMarker:
    """Parse the item starting at ``buf[pos]`` (``offset`` is its absolute byte position).

    Raises IncompleteError if the buffer ends inside the item, InvalidItemError if the bytes are not
    a valid item. A layer item parses whatever the header's layer flag says: the stream parser
    decides what to do with one in a stream that declares no layers.
    """
    if len(buf) - pos < 2:
        raise IncompleteError(2)
    marker = bytes(buf[pos : pos + 2])
    kind = item_kind_of(marker)
    if kind == "packet":
        return _parse_packet(buf, pos, header, offset)
    if kind == "model":
        return _parse_model(buf, pos, offset)
    if kind == "end":
        return _parse_end(buf, pos, offset)
    if kind == "layer":
        return _parse_layer(buf, pos, offset)
    raise InvalidItemError(f"no sync marker (found {marker.hex()})")


def _check_crc(buf: memoryview, start: int, end: int, n_crc: int, what: str) -> None:
    fn = crc16 if n_crc == 2 else crc32
    if fn(buf[start:end]) != int.from_bytes(buf[end : end + n_crc], "big"):
        raise InvalidItemError(f"{what} CRC mismatch")


def _parse_packet(buf: memoryview, pos: int, header: StreamHeader, offset: int) -> Packet:
    p = _prefix(PACKET_PREFIX, buf, pos, "packet")
    n_frames = p.n_frames if p.info.has_count else header.frames_per_packet
    if not 1 <= n_frames <= MAX_FRAMES_PER_PACKET:
        raise InvalidItemError(f"packet frame count {n_frames} outside 1..{MAX_FRAMES_PER_PACKET}")
    if p.first_frame is not None and p.first_frame > MAX_FRAME_INDEX:
        raise InvalidItemError(f"packet first frame {p.first_frame} above {MAX_FRAME_INDEX}")
    if p.timestamp_us is not None and p.timestamp_us > MAX_TIMESTAMP_US:
        raise InvalidItemError(f"packet timestamp {p.timestamp_us} above {MAX_TIMESTAMP_US}")
    bound = payload_bound(n_frames, header.n_components)
    if p.length > bound:
        raise InvalidItemError(f"packet payload length {p.length} exceeds bound {bound} for {n_frames} frames")
    head = p.end
    end = pos + head + p.length
    if len(buf) < end + 2:
        raise IncompleteError(end + 2 - pos)
    _check_crc(buf, pos, end, 2, "packet")
    return Packet(
        seq=p.seq, n_frames=n_frames, intra=bool(p.info.intra), payload=bytes(buf[pos + head : end]),
        first_frame=p.first_frame, timestamp_us=p.timestamp_us, offset=offset, size=end + 2 - pos,
        has_index=p.first_frame is not None,
    )


def _parse_model(buf: memoryview, pos: int, offset: int) -> ModelChunk:
    p = _prefix(MODEL_PREFIX, buf, pos, "model chunk")
    if not (1 <= p.count <= MAX_MODEL_CHUNKS and p.index < p.count):
        raise InvalidItemError(f"model chunk index {p.index} of {p.count} out of range")
    if not 1 <= p.total <= MAX_MODEL_BYTES:
        raise InvalidItemError(f"model length {p.total} outside 1..{MAX_MODEL_BYTES}")
    if not 1 <= p.length <= min(MODEL_CHUNK_BYTES, p.total):
        raise InvalidItemError(f"model chunk length {p.length} out of range")
    head = p.end
    end = pos + head + p.length
    if len(buf) < end + 4:
        raise IncompleteError(end + 4 - pos)
    _check_crc(buf, pos, end, 4, "model chunk")
    return ModelChunk(p.index, p.count, p.total, bytes(buf[pos + head : end]), offset, end + 4 - pos)


def _parse_end(buf: memoryview, pos: int, offset: int) -> EndMarker:
    p = _prefix(END_PREFIX, buf, pos, "end marker")
    end = pos + p.end
    if len(buf) < end + 2:
        raise IncompleteError(end + 2 - pos)
    _check_crc(buf, pos, end, 2, "end marker")
    return EndMarker(p.total_frames, p.n_packets, offset, end + 2 - pos)


def _parse_layer(buf: memoryview, pos: int, offset: int) -> LayerItem:
    p = _prefix(LAYER_PREFIX, buf, pos, "layer item")
    if not 1 <= p.layer <= MAX_LAYER_ID:
        raise InvalidItemError(f"layer item layer id {p.layer} outside 1..{MAX_LAYER_ID}")
    if p.frame > MAX_FRAME_INDEX:
        raise InvalidItemError(f"layer item frame index {p.frame} above {MAX_FRAME_INDEX}")
    if p.length > MAX_LAYER_PAYLOAD:
        raise InvalidItemError(f"layer item payload length {p.length} exceeds bound {MAX_LAYER_PAYLOAD}")
    head = p.end
    end = pos + head + p.length
    if len(buf) < end + 4:
        raise IncompleteError(end + 4 - pos)
    _check_crc(buf, pos, end, 4, "layer item")
    return LayerItem(p.layer, p.frame, p.seq, bytes(buf[pos + head : end]), offset, end + 4 - pos)
