"""Writing and reading whole streams; one incremental parser serves files and sockets.

``PacketParser.feed(chunk)`` accepts bytes as they arrive (from a socket or a file) and returns
the items completed so far: the StreamHeader, ModelData, Packet, LayerItem, EndMarker, and Event
objects for anything that went wrong. It never raises on damaged items: a CRC mismatch or garbage
becomes an Event (with byte offset and reason), and parsing resumes at the next sync marker. Only
an unusable stream header (wrong magic, newer version, CRC) raises BitstreamError, since nothing
after it could be interpreted. ``StreamReader`` is the same parser driven from a file object or bytes.

Memory is bounded: input is consumed in slices of FEED_SLICE bytes, and after each slice the
buffer holds at most one incomplete item, whose size was checked against the format's bounds
when its length field was parsed (so the buffer never exceeds MAX_BUFFER bytes).
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Iterator
from dataclasses import dataclass
from typing import BinaryIO

from .accounting import LayerStats, PacketStats, StreamAccount
from .checksum import model_fingerprint
from .errors import BitstreamError
from .format import (
    ITEM_SYNCS,
    MAX_HEADER_BYTES,
    MAX_LAYER_PAYLOAD,
    MAX_PAYLOAD,
    MAX_PREFIX_BYTES,
    MODEL_CHUNK_BYTES,
    SYNC,
    EndMarker,
    IncompleteError,
    InvalidItemError,
    LayerItem,
    ModelChunk,
    Packet,
    StreamHeader,
    encode_end,
    encode_header,
    encode_layer_item,
    encode_model_chunks,
    encode_packet,
    layer_name,
    parse_header,
    parse_item,
)

FEED_SLICE = 64 * 1024
"""Bytes the parser takes from its input at a time."""
MAX_ITEM_BYTES = MAX_PREFIX_BYTES + max(MAX_PAYLOAD, MODEL_CHUNK_BYTES, MAX_LAYER_PAYLOAD) + 4
"""Largest item (bytes): a layer item of MAX_LAYER_PAYLOAD bytes (packets and model chunks are
under 64 KiB)."""
MAX_BUFFER = max(MAX_ITEM_BYTES, MAX_HEADER_BYTES) + FEED_SLICE
"""Most bytes the parser ever buffers."""


class EventKind(str, enum.Enum):
    """What an Event reports."""

    RESYNC = "resync"  # bytes skipped (bad CRC, garbage, invalid field, an item the header rules out)
    GAP = "gap"  # packet (or one layer's item) sequence numbers jumped: items were lost
    TRUNCATED = "truncated"  # the stream ended early (inside an item, or without an end marker)
    MODEL = "model"  # embedded model incomplete, inconsistent or not matching the fingerprint
    TRAILING = "trailing"  # bytes after the end marker
    BOUND = "bound"  # frames not output: past the declared length, a resynchronising jump, or the cap


@dataclass(frozen=True)
class Event:
    """A problem found while reading; ``offset`` is the absolute byte position it starts at."""

    kind: EventKind
    offset: int
    length: int
    reason: str

    def __str__(self) -> str:
        return f"{self.kind.value} at byte {self.offset} ({self.length} bytes): {self.reason}"


@dataclass(frozen=True)
class ModelData:
    """The reassembled embedded model; ``fingerprint_ok`` compares it with the header's fingerprint."""

    data: bytes
    offset: int
    fingerprint_ok: bool


Item = StreamHeader | ModelData | Packet | LayerItem | EndMarker | Event


class PacketParser:
    """Incremental stream parser: ``feed(bytes) -> items``, then ``finish() -> items`` at end of input.

    Pass ``header`` when it arrived out of band (e.g. a receiver joining a live stream); otherwise
    the first bytes must be the stream header.
    """

    def __init__(self, header: StreamHeader | None = None):
        self.header = header
        self._buf = bytearray()
        self._pos = 0
        self._base = 0  # absolute offset of self._buf[0]
        self._skip: tuple[int, str, bool] | None = None  # (start offset, reason, started truncated)
        self._expected_seq: int | None = None
        self._expected_layer_seq: dict[int, int] = {}
        self._next_frame: int | None = None
        self._n_packets = 0
        self._ended = False
        self._trailing = 0
        self._chunks: dict[int, bytes] = {}
        self._chunk_shape: tuple[int, int] | None = None
        self._model_done = False
        self._finished = False
        self.account = StreamAccount()

    @property
    def buffered(self) -> int:
        """Bytes currently held (bounded by MAX_BUFFER)."""
        return len(self._buf) - self._pos

    def feed(self, data: bytes | bytearray | memoryview) -> list[Item]:
        """Add received bytes; returns the items they completed, in stream order."""
        if self._finished:
            raise BitstreamError("parser already finished")
        view = memoryview(data).cast("B")
        out: list[Item] = []
        for i in range(0, len(view), FEED_SLICE):
            self._buf += view[i : i + FEED_SLICE]
            out += self._drain(final=False)
        return out

    def finish(self) -> list[Item]:
        """Declare the end of input: reports truncation, incomplete model and trailing bytes."""
        if self._finished:
            return []
        out = self._drain(final=True)
        self._finished = True
        end = self._base + len(self._buf)
        tail = self._flush_skip(end)
        if self._ended and self._trailing:
            tail.append(Event(EventKind.TRAILING, end - self._trailing, self._trailing,
                              f"{self._trailing} bytes after the end marker ignored"))
        if self._chunks and not self._model_done:
            count = self._chunk_shape[0] if self._chunk_shape else 0
            out.append(Event(EventKind.MODEL, end, 0, f"model incomplete: {len(self._chunks)} of {count} chunks"))
        elif self.header is not None and self.header.model_embedded and not self._model_done:
            out.append(Event(EventKind.MODEL, end, 0, "header says the model is embedded, but none arrived"))
        out += tail
        truncated = any(e.kind is EventKind.TRUNCATED for e in tail)
        if not self._ended and not truncated:
            out.append(Event(EventKind.TRUNCATED, end, 0, f"stream ends at byte {end} without an end marker"))
        return out

    # ----------------------------------------------------------------------------- internals
    def _flush_skip(self, upto: int) -> list[Event]:
        if self._skip is None:
            return []
        start, reason, truncated = self._skip
        self._skip = None
        kind = EventKind.TRUNCATED if truncated and upto == self._base + len(self._buf) else EventKind.RESYNC
        return [Event(kind, start, upto - start, reason)]

    def _mark_skip(self, offset: int, reason: str, truncated: bool = False) -> None:
        if self._skip is None:
            self._skip = (offset, reason, truncated)

    def _drain(self, final: bool) -> list[Item]:
        out: list[Item] = []
        mv = memoryview(self._buf)
        try:
            while self._pos < len(self._buf) or (final and self.header is None):
                if self.header is None:
                    if not self._take_header(mv, final, out):
                        break
                    continue
                if self._ended:
                    self._trailing += len(self._buf) - self._pos
                    self._pos = len(self._buf)
                    break
                if not self._step(mv, final, out):
                    break
        finally:
            mv.release()
        del self._buf[: self._pos]
        self._base += self._pos
        self._pos = 0
        return out

    def _take_header(self, mv: memoryview, final: bool, out: list[Item]) -> bool:
        try:
            self.header = parse_header(mv[self._pos :], self._base + self._pos)
        except IncompleteError:
            have = len(self._buf) - self._pos
            if final:
                if have == 0:
                    raise BitstreamError("empty stream: no stream header") from None
                raise BitstreamError(f"stream ends inside the stream header ({have} bytes)") from None
            if have > MAX_HEADER_BYTES:
                raise BitstreamError(f"byte {self._base}: stream header longer than {MAX_HEADER_BYTES} bytes") from None
            return False
        self._pos += self.header.size
        self.account.header_bytes += self.header.size
        out.append(self.header)
        return True

    def _step(self, mv: memoryview, final: bool, out: list[Item]) -> bool:
        """Parse or skip at the current position; False when more input is needed."""
        pos = self._pos
        offset = self._base + pos
        if mv[pos] != SYNC or (len(mv) - pos >= 2 and bytes(mv[pos : pos + 2]) not in ITEM_SYNCS):
            self._mark_skip(offset, "no sync marker")
            self._advance_to_sync(pos + 1)
            return True
        try:
            item = parse_item(mv, pos, self.header, offset)
        except IncompleteError as need:
            if not final:
                return False
            have = len(mv) - pos
            self._mark_skip(offset, f"stream ends inside an item at byte {offset} ({have} of >= {need.needed} bytes)",
                            truncated=True)
            self._advance_to_sync(pos + 1)
            return True
        except InvalidItemError as bad:
            self._mark_skip(offset, bad.reason)
            self._advance_to_sync(pos + 1)
            return True
        out += self._flush_skip(offset)
        self._pos = pos + item.size
        self._accept(item, out)
        return True

    def _advance_to_sync(self, start: int) -> None:
        nxt = self._buf.find(bytes([SYNC]), start)
        self._pos = len(self._buf) if nxt < 0 else nxt

    def _accept(self, item: Packet | ModelChunk | LayerItem | EndMarker, out: list[Item]) -> None:
        if isinstance(item, Packet):
            out += self._accept_packet(item)
        elif isinstance(item, ModelChunk):
            out += self._accept_chunk(item)
        elif isinstance(item, LayerItem):
            out += self._accept_layer(item)
        else:
            self._ended = True
            self.account.end_bytes += item.size
            out.append(item)
            if item.n_packets != self._n_packets:
                lost = item.n_packets - self._n_packets
                out.append(Event(EventKind.GAP, item.offset, 0,
                                 f"end marker: writer sent {item.n_packets} packets, {self._n_packets} received "
                                 f"({lost} missing)"))

    def _accept_packet(self, pkt: Packet) -> list[Item]:
        out: list[Item] = []
        if self._expected_seq is not None and pkt.seq != self._expected_seq:
            lost = (pkt.seq - self._expected_seq) % 256
            out.append(Event(EventKind.GAP, pkt.offset, 0,
                             f"packet at byte {pkt.offset}: sequence {pkt.seq}, expected {self._expected_seq} "
                             f"({lost} lost)"))
            self._next_frame = None
        self._expected_seq = (pkt.seq + 1) % 256
        first = pkt.first_frame if pkt.has_index else self._next_frame
        self._next_frame = None if first is None else first + pkt.n_frames
        self._n_packets += 1
        pkt = dataclasses.replace(pkt, first_frame=first)
        self.account.add_packet(pkt.stats)
        out.append(pkt)
        return out

    def _accept_layer(self, item: LayerItem) -> list[Item]:
        """A layer item, checked against the header's layer flag and the layer's sequence."""
        name = layer_name(item.layer)
        if not self.header.layers:
            return [Event(EventKind.RESYNC, item.offset, item.size,
                          f"{name} item for frame {item.frame} in a stream whose header declares no layers: skipped")]
        out: list[Item] = []
        expected = self._expected_layer_seq.get(item.layer)
        if expected is not None and item.seq != expected:
            lost = (item.seq - expected) % 256
            out.append(Event(EventKind.GAP, item.offset, 0,
                             f"{name} item at byte {item.offset}: sequence {item.seq}, expected {expected} "
                             f"({lost} lost)"))
        self._expected_layer_seq[item.layer] = (item.seq + 1) % 256
        self.account.add_layer(item.stats)
        out.append(item)
        return out

    def _accept_chunk(self, chunk: ModelChunk) -> list[Item]:
        if self._model_done:
            return []  # repeated model (carousel on a live stream)
        shape = (chunk.count, chunk.total)
        if self._chunk_shape is None:
            self._chunk_shape = shape
        elif shape != self._chunk_shape:
            return [Event(EventKind.MODEL, chunk.offset, chunk.size,
                          f"model chunk {chunk.index}: {chunk.count} chunks / {chunk.total} bytes disagrees with "
                          f"{self._chunk_shape[0]} / {self._chunk_shape[1]}")]
        if chunk.index in self._chunks:
            return []
        stored = sum(len(c) for c in self._chunks.values())
        if stored + len(chunk.data) > chunk.total:
            return [Event(EventKind.MODEL, chunk.offset, chunk.size, "model chunks exceed the model length")]
        self._chunks[chunk.index] = chunk.data
        self.account.model_bytes += chunk.size
        if len(self._chunks) < chunk.count:
            return []
        data = b"".join(self._chunks[i] for i in range(chunk.count))
        self._model_done = True
        self._chunks.clear()
        if len(data) != chunk.total:
            return [Event(EventKind.MODEL, chunk.offset, 0, f"model is {len(data)} bytes, header said {chunk.total}")]
        ok = model_fingerprint(data) == self.header.fingerprint
        out: list[Item] = [ModelData(data, chunk.offset, ok)]
        if not ok:
            out.append(Event(EventKind.MODEL, chunk.offset, 0, "embedded model does not match the header fingerprint"))
        return out


class StreamReader:
    """Iterate over the items of a stream held in ``bytes`` or readable from a binary file object.

    Yields the StreamHeader first, then ModelData / Packet / LayerItem / EndMarker / Event in
    stream order.
    ``header`` and ``account`` are filled in as reading proceeds.
    """

    def __init__(self, source: bytes | bytearray | memoryview | BinaryIO, chunk_size: int = FEED_SLICE):
        self.source = source
        self.chunk_size = chunk_size
        self._parser = PacketParser()

    @property
    def header(self) -> StreamHeader | None:
        """The stream header once parsed."""
        return self._parser.header

    @property
    def account(self) -> StreamAccount:
        """Byte totals of what was read."""
        return self._parser.account

    def __iter__(self) -> Iterator[Item]:
        if isinstance(self.source, (bytes, bytearray, memoryview)):
            view = memoryview(self.source).cast("B")
            for i in range(0, len(view), self.chunk_size):
                yield from self._parser.feed(view[i : i + self.chunk_size])
        else:
            read = getattr(self.source, "read1", self.source.read)  # read1: return what has arrived
            while True:
                chunk = read(self.chunk_size)
                if not chunk:
                    break
                yield from self._parser.feed(chunk)
        yield from self._parser.finish()


class StreamWriter:
    """Write a stream to a binary file object (a file, ``socket.makefile("wb")``, BytesIO, ...).

    Call ``write_header`` once, optionally ``write_model``, then ``write_packet`` per packet (and,
    when the header has ``layers``, ``write_layer`` for each frame's layer bytes) and ``close`` to
    append the end marker (the file object itself is left open). ``account`` keeps the byte
    totals. Every method returns what it wrote (bytes count, PacketStats or LayerStats). For live streams
    pass ``flush=True`` so a buffered file object sends each packet as soon as it is written.
    """

    def __init__(self, fileobj: BinaryIO, *, index_every_packet: bool = False, flush: bool = False):
        self.fileobj = fileobj
        self.index_every_packet = index_every_packet
        self.flush = flush
        self.header: StreamHeader | None = None
        self.account = StreamAccount()
        self._seq = 0
        self._layer_seq: dict[int, int] = {}
        self._next_frame = 0
        self._closed = False

    def _write(self, data: bytes) -> None:
        self.fileobj.write(data)
        if self.flush and hasattr(self.fileobj, "flush"):
            self.fileobj.flush()

    def _need_header(self) -> StreamHeader:
        if self.header is None:
            raise BitstreamError("stream writer: write_header must come first")
        if self._closed:
            raise BitstreamError("stream writer: already closed")
        return self.header

    def write_header(self, header: StreamHeader) -> int:
        """Write the stream header; returns its size in bytes."""
        if self.header is not None:
            raise BitstreamError("stream writer: header already written")
        data = encode_header(header)
        self._write(data)
        self.header = header
        self.account.header_bytes += len(data)
        return len(data)

    def write_model(self, model: bytes, chunk_bytes: int = MODEL_CHUNK_BYTES) -> int:
        """Embed an opaque model as CRC-32-checked chunks; returns bytes written."""
        self._need_header()
        n = 0
        for chunk in encode_model_chunks(bytes(model), chunk_bytes):
            self._write(chunk)
            n += len(chunk)
        self.account.model_bytes += n
        return n

    def write_packet(
        self,
        payload: bytes,
        *,
        n_frames: int,
        intra: bool,
        first_frame: int | None = None,
        timestamp_us: int | None = None,
        ideal_bits: float | None = None,
    ) -> PacketStats:
        """Write one packet of ``n_frames`` frames (``first_frame`` defaults to the next frame).

        The first-frame index is sent on intra packets, on the first packet and whenever frames
        were skipped (or on every packet with ``index_every_packet``); readers infer it otherwise.
        ``ideal_bits`` (EntropyCoder.information_bits) feeds the flush accounting.
        """
        header = self._need_header()
        first = self._next_frame if first_frame is None else int(first_frame)
        if first < self._next_frame:
            raise BitstreamError(f"packet {self.account.n_packets}: first frame {first} before {self._next_frame}")
        send_index = intra or self.index_every_packet or self.account.n_packets == 0 or first != self._next_frame
        data = encode_packet(
            self._seq, payload, n_frames, intra,
            first_frame=first if send_index else None, timestamp_us=timestamp_us,
            default_frames=header.frames_per_packet, n_components=header.n_components,
        )
        self._write(data)
        stats = PacketStats(self._seq, first, n_frames, len(data), len(payload))
        self.account.add_packet(stats, ideal_bits)
        self._seq = (self._seq + 1) % 256
        self._next_frame = first + n_frames
        return stats

    def write_layer(self, layer: int, frame: int, payload: bytes) -> LayerStats:
        """Write one layer item: ``payload`` (<= MAX_LAYER_PAYLOAD bytes, opaque here) of frame
        ``frame`` in layer ``layer`` (an id such as `layout.APPEARANCE`), numbered by the layer's
        own sequence counter. The header must have ``layers`` set (FLAG_LAYERS); the writer does
        not order layer items against packets (`bitstream.layers.LayerInterleaver` does)."""
        header = self._need_header()
        if not header.layers:
            raise BitstreamError("stream writer: layer item in a stream whose header declares no layers")
        seq = self._layer_seq.get(layer, 0)
        data = encode_layer_item(int(layer), int(frame), seq, bytes(payload))
        self._write(data)
        stats = LayerStats(int(layer), int(frame), seq, len(data), len(payload))
        self.account.add_layer(stats)
        self._layer_seq[layer] = (seq + 1) % 256
        return stats

    def close(self) -> StreamAccount:
        """Append the end marker (total frames, packets); returns the final account."""
        self._need_header()
        data = encode_end(self._next_frame, self.account.n_packets)
        self._write(data)
        self.account.end_bytes += len(data)
        self._closed = True
        return self.account

    def __enter__(self) -> StreamWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None and not self._closed and self.header is not None:
            self.close()
