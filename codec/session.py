"""Frame-by-frame encoding and decoding, for programs that embed the codec in their own pipeline.

`sadm encode` and `sadm decode` work on whole files and `sadm stream` on sockets. A program with its
own transport (a radio modem, a message queue, a file written as it grows) has frames one at a time
and bytes to move: `FrameEncoder` takes YCrCb frames and returns the stream bytes each one
completes; `FrameDecoder` takes those bytes in order, cut anywhere, and returns the frames they
complete. The bytes are an ordinary `.sadm` stream: saved to a file, they decode with `sadm decode`.

The encoder cannot see frames ahead, so, like a live sender, it fits its entropy tables and
prediction to the model's training frames (`--tables training`: about 3.5 bits/frame more than a
file encode of the same frames on carphone). Frames are grouped ``frames_per_packet`` to a packet
(default 10: a packet's bytes come out when its last frame is encoded, 333 ms of grouping at 30 fps).
The decoder holds the last parameters over frames whose packets were lost or damaged with the
same concealing decoder as `sadm decode` (`bitstream.concealment`), so it returns one frame per
coded frame, within the same bound (`bitstream.output_bound`): a jump longer than a loss can
leave is a resynchronisation, nothing past the declared length is returned, and at most
``limits`` frames and bytes in all.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterable
from fractions import Fraction

import numpy as np

from bitstream.concealment import ConcealingDecoder, Shown
from bitstream.errors import BitstreamError
from bitstream.format import EndMarker, Packet, StreamHeader
from bitstream.items import LayerItem
from bitstream.layout import layer_name
from bitstream.output_bound import OutputLimits
from bitstream.packetiser import Packetiser
from bitstream.pipeline import PacketDecoder
from bitstream.stream import Event, ModelData, PacketParser, StreamWriter
from codec.encoder import DEFAULT_FRAMES_PER_PACKET, DEFAULT_QUALITY, EncoderSettings, make_header
from codec.errors import SadmError
from codec.live import FrameAnalyser
from codec.parameters import neutral_vector, split_vectors
from codec.refine import MAX_ITERATIONS
from codec.wire import WireModel, check_stream_model


def _check_frame(frame: np.ndarray, width: int, height: int) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.shape != (height, width, 3) or frame.dtype != np.uint8:
        raise SadmError(f"frame: need a ({height}, {width}, 3) uint8 YCrCb image (the model's size), "
                        f"got {frame.shape} {frame.dtype}")
    return frame


class FrameEncoder:
    """YCrCb frames (H, W, 3) uint8, one at a time, in; stream bytes out.

    The first call's bytes begin with the stream header (and the compact model when
    ``embed_model``); `close` returns the last packet and the end marker. ``wire``: the model as
    the receiver will hold it (`WireModel.of(model)`, the compact form, to embed it or stream it;
    `WireModel.exact_of(model)` when the receiver has the `.npz` itself). ``refine_iterations``:
    search for better-rendering parameters per frame (`codec.refine`; about 20 ms an iteration at
    carphone size), 0 to send the tracked ones.
    """

    def __init__(self, wire: WireModel, fps: float | Fraction, *, quality: int = DEFAULT_QUALITY,
                 intra_period: int | None = None, frames_per_packet: int = DEFAULT_FRAMES_PER_PACKET,
                 embed_model: bool = False, refine_iterations: int = 0):
        if embed_model and wire.exact:
            raise SadmError("cannot embed the exact model file; embed its compact form (WireModel.of)")
        settings = EncoderSettings(quality=quality, intra_period=intra_period, frames_per_packet=frames_per_packet,
                                   embed_model=embed_model, tables="training")
        self.wire = wire
        try:
            rate = Fraction(fps)
        except (TypeError, ValueError, OverflowError):
            rate = Fraction(0)
        if rate <= 0:
            raise SadmError(f"frame encoder: fps must be a positive frame rate (frames/s), got {fps!r}")
        if not 0 <= refine_iterations <= MAX_ITERATIONS:
            raise SadmError(f"frame encoder: refine_iterations must be 0..{MAX_ITERATIONS}, "
                            f"got {refine_iterations!r}")
        try:
            self.header = make_header(wire, settings, rate)
        except BitstreamError as exc:  # quality, packet size or period out of range
            raise SadmError(f"frame encoder: {exc}") from exc
        self._out = io.BytesIO()
        self._writer = StreamWriter(self._out)
        self._writer.write_header(self.header)
        if embed_model:
            self._writer.write_model(wire.data)
        self._encoder = Packetiser(self.header, self._writer, origin=neutral_vector(wire.model),
                                   rounding=settings.rounding)
        self._analyse = FrameAnalyser(wire.model, float(fps), refine_iterations=refine_iterations)
        self._closed = False

    @property
    def frames(self) -> int:
        """Frames encoded so far."""
        return self._encoder.frame

    @property
    def faces(self) -> int:
        """Frames in which a face was found (the others repeat the previous parameters)."""
        return self._analyse.faces

    @property
    def reconstruction(self) -> np.ndarray:
        """(frames, D) parameters as the decoder will have them (pose, b_s), in encoding order."""
        return np.array(self._encoder.reconstruction)

    def encode(self, frame: np.ndarray) -> bytes:
        """Track the face in one frame and code it; returns the bytes completed (often none: a
        packet is written when its last frame is coded)."""
        if self._closed:
            raise SadmError("frame encoder: already closed")
        model = self.wire.model
        values = self._analyse(_check_frame(frame, model.width, model.height))
        self._encoder.push(values, shot_change=self._analyse.shot_change)
        return self._take()

    def close(self) -> bytes:
        """The frames still grouped and the end marker; the stream is then complete."""
        if self._closed:
            return b""
        self._encoder.flush()
        self._writer.close()
        self._closed = True
        return self._take()

    def _take(self) -> bytes:
        data = self._out.getvalue()
        self._out.seek(0)
        self._out.truncate()
        return data


class FrameDecoder:
    """Stream bytes in (in order, cut anywhere); decoded YCrCb frames (H, W, 3) uint8 out.

    ``wire``: the model to decode with, or None when the stream embeds it. A stream that names
    another model, or has none to use, raises SadmError, as do bytes that do not begin as a
    `.sadm` stream (bad magic, an unreadable header). Damage after the header is never an
    exception: it is listed in `events`, and the lost frames come out as the last decoded frame
    held (`concealed`; the frames of one gap are one read-only array, repeated), as far as
    `bitstream.output_bound` allows (``limits``: the hard cap; once it is reached, `stopped` is
    True and no more frames are returned).
    """

    def __init__(self, wire: WireModel | None = None, limits: OutputLimits | None = None):
        self.wire = wire
        self.limits = limits or OutputLimits()
        self.header: StreamHeader | None = None
        self.events: list[Event] = []
        self._parser = PacketParser()
        self._decoder: PacketDecoder | None = None
        self._conceal: ConcealingDecoder | None = None  # made before the first frame (the model is known)
        self._total: int | None = None
        self._closed = False

    @property
    def frames(self) -> int:
        """Frames returned so far (concealed ones included)."""
        return self._conceal.timeline.output if self._conceal is not None else 0

    @property
    def concealed(self) -> int:
        """Frames returned that held the last parameters."""
        return self._conceal.timeline.concealed if self._conceal is not None else 0

    @property
    def stopped(self) -> bool:
        """The hard cap was reached: the rest of the stream is not decoded."""
        return self._conceal is not None and self._conceal.timeline.stopped

    def decode(self, data: bytes | bytearray | memoryview) -> list[np.ndarray]:
        """Feed received bytes; returns the frames they complete, in order."""
        if self._closed:
            raise SadmError("frame decoder: already closed")
        return self._parse(lambda: self._parser.feed(data))

    def close(self) -> list[np.ndarray]:
        """End of input: the frames still owed (concealed up to the count the end marker gives)."""
        if self._closed:
            return []
        self._closed = True
        out = self._parse(self._parser.finish)
        if self._total is not None and self.header is not None:
            out += self._show(self._start().end(self._total))
            self._flush_bound_events()
        return out

    def _parse(self, items: Callable[[], Iterable[object]]) -> list[np.ndarray]:
        """Handle what the parser yields; bytes that are not a stream become a SadmError."""
        try:
            return self._handle(items())
        except BitstreamError as exc:
            raise SadmError(f"stream: {exc}") from exc

    def _handle(self, items: Iterable[object]) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for item in items:
            if isinstance(item, StreamHeader):
                self.header = item
                self._decoder = PacketDecoder(item)
                self._conceal = None
            elif isinstance(item, ModelData):
                if item.fingerprint_ok:
                    self.wire = WireModel.from_bytes(item.data, "stream")
            elif isinstance(item, Packet) and self._decoder is not None:
                indices, values = self._decoder.decode(item)
                if not indices.size:
                    continue
                out += self._show(self._start().packet(int(indices[0]), values, offset=item.offset))
            elif isinstance(item, LayerItem):
                # This decoder draws the parameters only. Drawing them under a layer's frames would
                # show the model's face where the layer shows something else (the conventional
                # layer's scene cut, the appearance layer's corrected face): refuse, and say what does.
                raise SadmError(f"stream: it carries the {layer_name(item.layer)} layer, which FrameDecoder does "
                                "not draw; decode the whole stream with codec.decoder.decode_bytes and iter_frames "
                                "(as `sadm decode` does)")
            elif isinstance(item, Event):
                self.events.append(item)
            elif isinstance(item, EndMarker):
                self._total = item.total_frames
        if self._decoder is not None:
            self.events += self._decoder.events
            self._decoder.events = []
        self._flush_bound_events()
        return out

    def _flush_bound_events(self) -> None:
        timeline = self._conceal.timeline if self._conceal is not None else None
        if timeline is not None and timeline.events:
            self.events += timeline.events
            timeline.events = []

    def _start(self) -> ConcealingDecoder:
        """The concealing decoder; the model is checked against the stream once, before the first
        frame is rendered."""
        if self._conceal is not None:
            return self._conceal
        header = self.header
        if self.wire is None:
            raise SadmError("stream: no model to decode with (the stream embeds none, or it was damaged); "
                            "pass FrameDecoder(wire)")
        check_stream_model(self.wire, header, "stream")
        self._conceal = ConcealingDecoder(header, neutral_vector(self.wire.model, header.n_texture), self.limits,
                                          declared=header.total_frames)
        return self._conceal

    def _show(self, shown: Shown) -> list[np.ndarray]:
        """The frames of ``shown``: the concealed ones as one read-only array repeated (a long gap
        costs one frame of memory, not one per frame), then the received ones."""
        out: list[np.ndarray] = []
        if shown.held:
            frame = self._render(shown.hold)
            frame.setflags(write=False)
            out = [frame] * shown.held
        return out + [self._render(vector) for vector in shown.values]

    def _render(self, values: np.ndarray) -> np.ndarray:
        poses, shape, texture = split_vectors(self.wire.model, values[None], bool(self.header.n_texture))
        return self.wire.model.render(poses[0], shape[0], None if texture is None else texture[0])
