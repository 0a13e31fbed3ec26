"""Parameter vectors <-> stream, end to end: packetising (DPCM, grouping, range coding, framing)
and decoding.

This is the convenience path the codec uses for a whole clip (and the bench and tests use). It
runs the same frame-by-frame `bitstream.packetiser.Packetiser` as a live sender, so a clip's
packets are the live ones; receivers use PacketParser + ``PacketDecoder``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np

from . import quant
from .accounting import StreamAccount
from .concealment import ConcealingDecoder, stack_rows
from .entropy import EntropyCoder
from .errors import BitstreamError
from .format import EndMarker, LayerItem, Packet, StreamHeader
from .layers import LayerFrames, LayerInterleaver, check_layers
from .output_bound import FrameTimeline, OutputLimits, frame_bytes
from .packetiser import Packetiser, extra_intra_flags
from .stream import Event, EventKind, ModelData, StreamReader, StreamWriter


@dataclass
class EncodedStream:
    """What ``encode_stream`` wrote: byte account, the symbols and the sender's reconstruction."""

    account: StreamAccount
    symbols: np.ndarray
    reconstruction: np.ndarray


def encode_stream(
    fileobj: BinaryIO,
    header: StreamHeader,
    values: object,
    *,
    model: bytes | None = None,
    timestamps_us: object | None = None,
    extra_intra: object | None = None,
    rounding: float = quant.DEFAULT_ROUNDING,
    layers: LayerFrames | None = None,
) -> EncodedStream:
    """Quantise, code and write (T, D) ``values`` as a complete stream (header .. end marker).

    ``rounding``: the encoder's dead-zone rounding offset (``quant.DEFAULT_ROUNDING``; 0.5 = round to
    nearest); decoders need not know it.
    ``timestamps_us`` (T,) optional capture times; each packet carries its first frame's.
    ``extra_intra`` (T,) bool: more intra frames beyond the periodic ones (shot changes).
    ``layers``: layer id -> frame index -> payload bytes, each written as a layer item right after
    the packet that carries its frame (`bitstream.layers.LayerInterleaver`); the header must
    have ``layers`` set. Without it (or with it empty) the stream is what it was before layers.
    Frames are coded as they are written: a value the quantiser refuses (non-finite, or beyond
    ``quant.MAX_SYMBOL`` steps) raises BitstreamError with the stream cut short in ``fileobj``.
    """
    x = np.asarray(values, dtype=np.float64)
    d = header.n_components
    if x.ndim != 2 or x.shape[1] != d:
        raise BitstreamError(f"values: need shape (T, {d}), got {x.shape}")
    t = x.shape[0]
    shots = extra_intra_flags(t, extra_intra)
    stamps = None if timestamps_us is None else np.asarray(timestamps_us, dtype=np.int64).reshape(-1)
    if stamps is not None and stamps.size != t:
        raise BitstreamError(f"timestamps: {stamps.size} for {t} frames")
    if layers:
        if not header.layers:
            raise BitstreamError("layers: the stream header does not declare layers (StreamHeader.layers)")
        check_layers(layers, t)
    writer = StreamWriter(fileobj)
    writer.write_header(header)
    if model is not None:
        writer.write_model(model)
    packetiser = Packetiser(header, writer, rounding=rounding, keep_symbols=True)
    interleaver = LayerInterleaver(writer)
    for layer, frames in (layers or {}).items():
        for frame, payload in frames.items():
            interleaver.add(layer, frame, payload)
    for i in range(t):
        interleaver.packets_written(
            packetiser.push(x[i], None if stamps is None else int(stamps[i]), shot_change=bool(shots[i])))
    interleaver.packets_written(packetiser.flush())
    symbols = np.stack(packetiser.symbols) if t else np.zeros((0, d), dtype=np.int32)
    recon = np.stack(packetiser.reconstruction) if t else np.zeros((0, d))
    return EncodedStream(writer.close(), symbols, recon)


@dataclass
class PayloadTally:
    """Where a stream's payload bits went, summed over the packets that decoded: the coder's ideal
    code length per component (bits, (D,)), the payload bits those packets really took (the
    difference is the coder's flush) and the frames they carried."""

    component_bits: np.ndarray
    payload_bits: int = 0
    frames: int = 0

    def add(self, component_bits: np.ndarray, payload_bytes: int, frames: int) -> None:
        self.component_bits += component_bits
        self.payload_bits += 8 * payload_bytes
        self.frames += frames


class PacketDecoder:
    """Receiver state: turns parsed packets into reconstructed frames, resetting after losses.

    ``decode(packet)`` returns (frame indices (n,), values (n, D)), empty when the packet cannot be
    decoded (an inter packet after a loss, before the next intra packet, or a corrupt payload).
    With ``tally`` it also sums each decoded packet's ideal code length per component
    (`PayloadTally`, for `sadm info`); off by default, as a live receiver has no use for it.
    """

    def __init__(self, header: StreamHeader, tally: bool = False):
        self.header = header
        self.coder = EntropyCoder(header.scales)
        self.dpcm = quant.DpcmDecoder(header.steps, header.intra_offsets, header.momentum)
        self._next: int | None = None
        self.events: list[Event] = []
        self.tally = PayloadTally(np.zeros(header.n_components)) if tally else None

    def decode(self, pkt: Packet) -> tuple[np.ndarray, np.ndarray]:
        """Frames of one packet (see class docstring)."""
        d = self.header.n_components
        empty = (np.zeros(0, dtype=np.int64), np.zeros((0, d)))
        if pkt.first_frame is None or pkt.first_frame != self._next:
            self.dpcm.reset()
        self._next = None if pkt.first_frame is None else pkt.first_frame + pkt.n_frames
        if not pkt.intra and self.dpcm.prev is None:
            return empty
        try:
            symbols = self.coder.decode_group(pkt.payload, pkt.n_frames, d, pkt.intra_mask)
        except BitstreamError as exc:
            self.events.append(Event(EventKind.RESYNC, pkt.offset, pkt.size, f"packet payload undecodable: {exc}"))
            self.dpcm.reset()
            return empty
        mask = pkt.intra_mask
        if self.tally is not None:
            self.tally.add(self.coder.component_bits(symbols, mask), len(pkt.payload), pkt.n_frames)
        values = np.stack([self.dpcm.decode_frame(symbols[i], bool(mask[i])) for i in range(pkt.n_frames)])
        if pkt.first_frame is None:  # decodable (intra) but not placeable in time
            return empty
        return np.arange(pkt.first_frame, pkt.first_frame + pkt.n_frames, dtype=np.int64), values


@dataclass
class Playout:
    """The frames a decoder outputs for a stream (`bitstream.output_bound`'s rule applied, by
    `bitstream.concealment.ConcealingDecoder`): ``values`` (T, D), a concealed row holding the
    last received one (the origin's before any), ``received`` (T,) bool, and the timeline (its
    events say what was not output and why)."""

    values: np.ndarray
    received: np.ndarray
    timeline: FrameTimeline

    @property
    def events(self) -> list[Event]:
        return self.timeline.events


@dataclass
class DecodedStream:
    """Everything ``decode_stream`` recovered: frames actually decoded (and the byte offset of the
    packet each came in), events, model, account, and the layer items that arrived intact
    (``layers``: layer id -> frame index -> payload; a damaged or lost one is simply missing)."""

    header: StreamHeader
    frames: np.ndarray
    values: np.ndarray
    events: list[Event] = field(default_factory=list)
    model: ModelData | None = None
    end: EndMarker | None = None
    account: StreamAccount | None = None
    tally: PayloadTally | None = None
    offsets: np.ndarray | None = None
    layers: dict[int, dict[int, bytes]] = field(default_factory=dict)

    def layer_payload(self, layer: int, frame: int) -> bytes | None:
        """Frame ``frame``'s payload in layer ``layer``, or None if it did not arrive."""
        return self.layers.get(layer, {}).get(frame)

    @property
    def expected_frames(self) -> int | None:
        """Frames the stream says it has: the end marker's count, else the header's (when the
        encoder knew it), else None (a live stream cut short)."""
        if self.end is not None:
            return self.end.total_frames
        return self.header.total_frames

    @property
    def declared_frames(self) -> int | None:
        """The frame count that bounds the output: the header's (written before any packet), else
        the end marker's, else None."""
        if self.header.total_frames is not None:
            return self.header.total_frames
        return None if self.end is None else self.end.total_frames

    @property
    def n_frames(self) -> int:
        """Frames the stream should have: the end marker's count, else one past the last decoded."""
        if self.end is not None:
            return self.end.total_frames
        return int(self.frames.max()) + 1 if self.frames.size else 0

    def playout(self, limits: OutputLimits | None = None, origin: np.ndarray | None = None) -> Playout:
        """The output frames: decoded ones in order, the gaps between them concealed as far as
        `bitstream.output_bound` allows, up to the end marker's count; bounded by the bytes
        received, the declared length and ``limits`` (default `OutputLimits()`). ``origin`` (D,):
        what the coded vectors are relative to (None: zeros, the vectors as coded)."""
        decoder = ConcealingDecoder(self.header, origin, limits, declared=self.declared_frames)
        shown = []
        frames = self.frames
        offsets = self.offsets if self.offsets is not None else np.zeros(frames.size, dtype=np.int64)
        starts = np.flatnonzero(np.diff(frames, prepend=-2) != 1).tolist()  # where each run of frames begins
        for lo, hi in zip(starts, [*starts[1:], frames.size][: len(starts)], strict=True):
            shown.append(decoder.packet(int(frames[lo]), self.values[lo:hi], offset=int(offsets[lo])))
            if decoder.timeline.stopped:
                break
        end_offset = self.end.offset if self.end is not None else 0
        shown.append(decoder.end(None if self.end is None else self.end.total_frames, offset=end_offset))
        values, received = stack_rows(shown, self.header.n_components)
        return Playout(values, received, decoder.timeline)

    def dense(self, limits: OutputLimits | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(values (T, D), received (T,) bool): `playout`'s rows (a lost frame holds the last
        received row, zeros before any)."""
        out = self.playout(limits)
        return out.values, out.received


def decode_stream(source: bytes | bytearray | memoryview | BinaryIO, *, tally: bool = False,
                  limits: OutputLimits | None = None) -> DecodedStream:
    """Read and decode a whole stream; damaged parts become events, never exceptions (except an
    unusable stream header, which raises BitstreamError). ``tally``: also sum where the payload
    bits went (`DecodedStream.tally`), in the same pass. Decoded frames are kept up to the cap of
    ``limits`` (default `OutputLimits()`; no output could use more), so memory stays bounded
    however many frames the packets hold. Layer items are kept as they arrive (the first of a
    repeated (layer, frame)), so they take at most the bytes read."""
    reader = StreamReader(source)
    decoder: PacketDecoder | None = None
    frames, values, offsets, events = [], [], [], []
    model = end = None
    layers: dict[int, dict[int, bytes]] = {}
    limits = limits or OutputLimits()
    room = cap = None  # frames that may still be kept, and the cap
    for item in reader:
        if isinstance(item, StreamHeader):
            decoder = PacketDecoder(item, tally=tally)
            room = cap = limits.frames_for(frame_bytes(item))
        elif isinstance(item, Packet) and decoder is not None:
            f, v = decoder.decode(item)
            if room is not None and f.size > room:
                if room >= 0:
                    events.append(Event(EventKind.BOUND, item.offset, item.size,
                                        f"decoded frames past the first {cap} (the cap) not kept"))
                f, v = f[: max(room, 0)], v[: max(room, 0)]
                room = -1  # reported once
            if f.size:
                if room is not None:
                    room -= f.size
                frames.append(f)
                values.append(v)
                offsets.append(np.full(f.size, item.offset, dtype=np.int64))
        elif isinstance(item, LayerItem):
            layers.setdefault(item.layer, {}).setdefault(item.frame, item.payload)
        elif isinstance(item, Event):
            events.append(item)
        elif isinstance(item, ModelData):
            model = item
        elif isinstance(item, EndMarker):
            end = item
    header = reader.header
    d = header.n_components
    if decoder is not None:
        events += decoder.events
    fr = np.concatenate(frames) if frames else np.zeros(0, dtype=np.int64)
    va = np.concatenate(values) if values else np.zeros((0, d))
    at = np.concatenate(offsets) if offsets else np.zeros(0, dtype=np.int64)
    if fr.size:  # a forged index could repeat frames: keep the first decode of each
        fr, first = np.unique(fr, return_index=True)
        va, at = va[first], at[first]
    return DecodedStream(header, fr, va, events, model, end, reader.account,
                         decoder.tally if decoder is not None else None, at, layers)
