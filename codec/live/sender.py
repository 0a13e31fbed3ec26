"""The sending end of a live call (``sadm stream send``): handshake, frames paced and coded one by
one, end marker, and the sender's closing report.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

from bitstream.accounting import PacketStats
from bitstream.format import (
    StreamHeader,
)
from bitstream.layout import APPEARANCE, BACKGROUND, CONVENTIONAL
from bitstream.packetiser import Packetiser
from bitstream.stream import StreamWriter
from bitstream.transport import (
    DEFAULT_TIMEOUT_S,
    MAX_DATAGRAM_BYTES,
    ControlKind,
    ControlParser,
    DatagramSink,
    TcpSink,
    TransportError,
    connect_tcp,
    connect_udp,
    encode_control,
    recv_control,
)
from codec.conventional.video import VideoCodecError
from codec.encoder import (
    DEFAULT_FRAMES_PER_PACKET,
    DEFAULT_QUALITY,
    EncoderSettings,
    make_header,
)
from codec.errors import SadmError
from codec.live.analyser import FrameAnalyser
from codec.live.clock import _wall_us
from codec.live.figures import FIGURES_PERIOD_S, FigurePrinter, LiveFigures
from codec.live.keyed import sender_handshake
from codec.live.keys import CallKey
from codec.live.sealing import TAG_BYTES, SealedControlParser, TcpSealer, UdpSealer
from codec.live.source import CameraSource, ClipSource
from codec.parameters import neutral_vector
from codec.refine import AUTO
from codec.wire import WireModel

BYE_WAIT_S = 3.0
"""How long the sender waits for the receiver's BYE after its end marker (seconds); the receiver
sends it as soon as the end marker arrives."""



@dataclass
class SendOptions:
    """What `run_sender` does: where to, how (UDP or TCP), quality, pacing and loss simulation."""

    host: str
    port: int
    udp: bool = False
    quality: int = DEFAULT_QUALITY
    realtime: bool = True
    drop: float = 0.0
    seed: int = 0
    frames_per_packet: int = DEFAULT_FRAMES_PER_PACKET
    intra_period: int | None = None
    timeout: float = DEFAULT_TIMEOUT_S
    #: Refinement iterations per frame (`codec.refine`'s search, after the fitter; 0: none).
    refine_iterations: int = 0
    #: How each frame's parameters are refined (`codec.live.analyser.FrameAnalyser`): `AUTO`
    #: (Gauss-Newton where it measured no worse than the search: `codec.refine.auto_method`),
    #: `GAUSS_NEWTON`, or `SEARCH` (the tracked parameters, refined only by ``refine_iterations``).
    fitter: str = AUTO
    #: Pre-shared key (``--key``): the call is sealed (`codec.live.sealing`); None: in the clear.
    key: CallKey | None = None
    #: Codec of the conventional layer (`codec.conventional.CODEC_NAMES`; frames the model cannot
    #: draw go as ordinary video, `codec.live.conventional`); None: no layer, the stream as before.
    conventional: str | None = None
    #: The conventional codec's quality knob (None: `codec.conventional.clip.codec_quality_for` ``quality``).
    conventional_quality: int | None = None
    #: Also judge frames with a face by the decoder's render (scene cut, poor fit, another person);
    #: False: only frames without a face go to the conventional layer (no render per frame).
    conventional_fit: bool = True
    #: Sender time per frame (ms, average) that judgement may take; "auto": by the frame size
    #: (`codec.live.conventional.fit_budget_ms_of`); None: judge every frame with a face, whatever it
    #: costs (reproducible: tests, benchmarks).
    conventional_fit_budget_ms: float | str | None = "auto"
    #: Run the appearance layer (`codec.live.appearance`): the model keeps learning during the call.
    appearance: bool = False
    #: Target rate (kbit/s, everything the call sends per frame; the model excluded): the appearance
    #: layer's lambda follows a leaky bucket (`codec.live.appearance.RateController`); implies ``appearance``.
    rate_kbps: float | None = None
    #: Keep the sender's state digest and texture after every frame (tests; costs memory).
    appearance_record: bool = False
    #: Sender time per frame (ms, average) the appearance layer's decisions may take
    #: (`codec.live.appearance.BUDGET_MS`); None: decide every frame (reproducible: tests, benchmarks).
    appearance_budget_ms: float | None = None
    #: Send the camera-motion layer (`codec.live.motion`): the receiver moves the plate with the
    #: camera and the shoulders with the person, as ``sadm encode --camera-motion`` does.
    camera_motion: bool = False


@dataclass
class SendReport:
    """What a send session did (bytes, frames, and what the receiver said at the end)."""

    frames: int
    header_bytes: int
    model_bytes: int
    model_needed: bool
    figures: dict
    receiver_frames: int | None
    interrupted: bool = False
    track_ms_per_frame: float = 0.0
    #: Refinement iterations per frame (included in ``track_ms_per_frame``).
    refine_iterations: int = 0
    reconstruction: np.ndarray | None = None
    intra_period: int = 0
    frames_per_packet: int = 0
    #: The conventional layer's counts (`codec.live.conventional.ConventionalCounts`), None without it.
    conventional: object | None = None
    #: Per frame: the decision's cost (render and scores) and the conventional encoder's (ms).
    decide_ms_per_frame: float = 0.0
    conventional_ms_per_frame: float = 0.0
    #: UDP: layer items sent as fragment datagrams, and datagrams of layer items dropped (--drop).
    items_fragmented: int = 0
    layer_datagrams_dropped: int = 0
    #: A call without ``-m``: what enrolment did (`codec.live.enrol_sender.EnrolReport`), else None.
    enrolment: object | None = None
    #: The appearance layer's sender (`codec.live.appearance.AppearanceSender`: its counts, and with
    #: ``appearance_record`` its digests and textures), None without it.
    appearance: object | None = None
    #: The camera-motion layer's counts (`codec.live.motion.MotionCounts`), None without it.
    motion: object | None = None


UDP_INTRA_FRAMES = 10
"""Over UDP an intra frame starts every packet (every 10 frames when packets are smaller): a lost
datagram then costs only its own frames, not the rest of a 1-second intra period. On carphone this
costs ~45 bit/s of payload (0.60 instead of 0.55 kbit/s) and halves the PSNR lost at 5 % loss
(tools/loss_bench.py: -0.4 instead of -0.8 dB)."""


def _settings(options: SendOptions) -> EncoderSettings:
    return EncoderSettings(quality=options.quality, intra_period=default_intra_period(options),
                           frames_per_packet=options.frames_per_packet)


def stream_header(wire: WireModel, options: SendOptions, fps: Fraction) -> StreamHeader:
    """The stream header `run_sender` sends for ``options`` (before the layer flag)."""
    return make_header(wire, _settings(options), fps)


def default_intra_period(options: SendOptions) -> int | None:
    """The intra period (frames) the sender uses: as given; over UDP the smallest multiple of the
    packet size that is >= UDP_INTRA_FRAMES; over TCP None (one second, the codec's default)."""
    if options.intra_period is not None or not options.udp:
        return options.intra_period
    fpp = options.frames_per_packet
    return fpp * -(-UDP_INTRA_FRAMES // fpp)


@dataclass
class Link:
    """The call's connection to the receiver: TCP (and UDP with ``--udp``), the sealing keys of a
    keyed call and the parser of the receiver's answers (`connect`)."""

    tcp: socket.socket
    side: TcpSink
    control: object
    udp: socket.socket | None = None
    keys: object | None = None

    def close(self) -> None:
        self.tcp.close()
        if self.udp is not None:
            self.udp.close()


def connect(options: SendOptions) -> Link:
    """Connect to the receiver (and, with a key, run the keyed hello); SadmError on failure."""
    where = f"{options.host}:{options.port}"
    try:
        tcp = connect_tcp(options.host, options.port, options.timeout)
    except TransportError as exc:
        if "refused" in str(exc):
            raise SadmError(f"nothing listens on {where} (connection refused): start 'sadm stream receive "
                            f"--listen {where}{' --udp' if options.udp else ''}' there first") from None
        raise SadmError(str(exc)) from None
    link = Link(tcp, TcpSink(tcp, options.timeout), ControlParser())
    try:
        if options.udp:
            try:
                link.udp = connect_udp(options.host, options.port)
            except TransportError as exc:
                raise SadmError(str(exc)) from None
        if options.key is not None:
            link.keys = sender_handshake(tcp, options.key, options.timeout, f"receiver at {where}")
            link.side.seal = TcpSealer(link.keys.sender_tcp).seal
            link.control = SealedControlParser(link.keys.receiver_tcp)
    except TransportError as exc:
        link.close()
        raise SadmError(str(exc)) from None
    except BaseException:
        link.close()
        raise
    return link


def run_sender(wire: WireModel, source: ClipSource | CameraSource, options: SendOptions, *,
               printer: FigurePrinter | None = None, analyser: Callable[[np.ndarray], np.ndarray] | None = None,
               stop: threading.Event | None = None, link: Link | None = None,
               pace_origin: float | None = None, header: StreamHeader | None = None) -> SendReport:
    """Stream ``source`` to a receiver: handshake, then frames until the source ends (or ``stop``
    is set, or Ctrl-C), then the end marker. Raises SadmError on anything the user can fix.

    ``analyser`` (frame -> parameters) replaces the live tracker (tests, benchmarks). ``link``: a
    connection already open (after enrolment, `codec.live.enrol_sender`; closed here as well), and
    ``pace_origin`` the monotonic time of the source's frame 0 (real-time pacing goes on from it);
    ``header``: `stream_header` made beforehand (it fits the entropy tables: 0.2 s).
    """
    printer = printer or FigurePrinter.silent()
    if options.drop and not options.udp:
        raise SadmError("--drop needs --udp (TCP does not lose packets)")
    if (source.size[0], source.size[1]) != (wire.model.width, wire.model.height):
        raise SadmError(f"{source.path}: frames are {source.size[0]}x{source.size[1]}, the model was trained on "
                        f"{wire.model.width}x{wire.model.height}")
    fps = Fraction(source.fps)
    settings = _settings(options)
    header = stream_header(wire, options, fps) if header is None else header
    layer = None
    if options.conventional is not None:
        from codec.conventional.clip import codec_quality_for
        from codec.live.conventional import ConventionalSender

        header = replace(header, layers=True)
        quality = options.conventional_quality
        try:
            layer = ConventionalSender(wire.model, header.width, header.height, fps, codec=options.conventional,
                                       quality=codec_quality_for(options.quality, options.conventional)
                                       if quality is None else quality, fit=options.conventional_fit,
                                       fit_budget_ms=options.conventional_fit_budget_ms)
        except (VideoCodecError, KeyError) as exc:
            if link is not None:
                link.close()
            raise SadmError(f"{exc} (--no-conventional sends without it)") from None
    appearance = None
    if options.appearance or options.rate_kbps is not None:
        from codec.appearance.coding import NOT_WITH_TEXTURE, AppearanceSettings, lambda_for_quality
        from codec.live.appearance import AppearanceSender

        if header.texture_present:
            raise SadmError(NOT_WITH_TEXTURE)
        header = replace(header, layers=True)
        appearance = AppearanceSender(wire.model, AppearanceSettings(lam=lambda_for_quality(options.quality)),
                                      every_packet=options.udp, fps=float(fps), rate_kbps=options.rate_kbps,
                                      digests=options.appearance_record, textures=options.appearance_record,
                                      budget_ms=options.appearance_budget_ms)
    motion = None
    if options.camera_motion:
        from codec.live.motion import MotionSender

        header = replace(header, layers=True)
        motion = MotionSender(wire.model, header.frames_per_packet, header.intra_period, notice=printer.notice)
    if analyser is None:
        analyser = FrameAnalyser(wire.model, float(fps), refine_iterations=options.refine_iterations,
                                 fitter=options.fitter)
    where = f"{options.host}:{options.port}"
    link = link or connect(options)
    tcp, udp = link.tcp, link.udp
    udp_layer = (0, 0)
    figures = LiveFigures("send", "udp" if options.udp else "tcp", float(fps))
    try:
        side = link.side
        sink = DatagramSink(udp, side, drop=options.drop, seed=options.seed) if options.udp else side
        held = _HeldSink(sink)  # with the layer: a packet waits for its frames' layer item, then both go
        layered = layer is not None or appearance is not None or motion is not None
        writer = StreamWriter(held if layered else sink, flush=True, index_every_packet=options.udp)
        control = link.control
        if link.keys is not None:
            if options.udp:
                sink.seal = UdpSealer(link.keys.sender_udp, header).seal
            figures.seal_bytes = TAG_BYTES
        model_bytes, needed = _handshake(writer, header, wire, tcp, control, options, where)
        if options.udp:
            side.write(encode_control(ControlKind.UDP_SOURCE, udp.getsockname()[1].to_bytes(2, "big")))
        via = "UDP" if options.udp else "TCP"
        printer.notice(f"streaming to {where} over {via}: header {writer.account.header_bytes} bytes, model "
                       f"{model_bytes} bytes " + ("(the receiver lacked it)" if needed else
                                                  "(the receiver already holds it)"))
        datagram = MAX_DATAGRAM_BYTES - figures.seal_bytes
        encoder = Packetiser(header, writer, max_packet_bytes=datagram if options.udp else None,
                             origin=neutral_vector(wire.model, header.n_texture), rounding=settings.rounding)
        interrupted = False
        live_layer = (_LiveLayer(layer, writer, held, tcp, control, header, figures, appearance, motion)
                      if layered else None)
        try:
            _send_frames(source, analyser, encoder, figures, sink, options, printer, stop, fps, live_layer,
                         pace_origin)
        except KeyboardInterrupt:
            interrupted = True
        except VideoCodecError as exc:
            raise SadmError(f"conventional layer after {figures.frames} frames: {exc}") from None
        receiver_frames = None
        try:
            if live_layer is not None:
                held.hold()
            if motion is not None:
                motion.finish()
            flushed = encoder.flush()
            _count_packets(flushed, figures)
            if live_layer is not None:
                live_layer.write(flushed)
                held.release()
            writer.close()
            if options.udp:
                side.write(encode_control(ControlKind.END, sink.end_marker or b""))
        except TransportError:
            if not interrupted:
                raise
        try:
            deadline = time.monotonic() + BYE_WAIT_S
            bye = recv_control(tcp, control, BYE_WAIT_S, f"receiver at {where}")
            while bye.kind == ControlKind.KEY_PICTURE:  # asked for while the end marker was on its way
                bye = recv_control(tcp, control, max(deadline - time.monotonic(), 0.01), f"receiver at {where}")
            if bye.kind == ControlKind.BYE:
                receiver_frames = int(bye.text) if bye.text.isdigit() else None
        except TransportError as exc:
            printer.notice(f"the receiver did not confirm the end of the stream ({exc})")
        if options.udp:
            figures.dropped_datagrams = sink.datagrams_dropped
            figures.lost_packets = sink.packets_dropped
            udp_layer = (sink.items_fragmented, sink.layer_datagrams_dropped)
    except TransportError as exc:
        raise SadmError(f"{exc} (after {figures.frames} frames)") from None
    finally:
        link.close()
        source.close()
        printer.close()
        if motion is not None:
            motion.close()
    track_ms = 1000 * getattr(analyser, "seconds", 0.0) / max(figures.frames, 1)
    report = SendReport(frames=figures.frames, header_bytes=writer.account.header_bytes, model_bytes=model_bytes,
                        model_needed=needed, figures=figures.totals(), receiver_frames=receiver_frames,
                        interrupted=interrupted, track_ms_per_frame=track_ms,
                        refine_iterations=getattr(analyser, "refine_iterations", 0),
                        reconstruction=np.array(encoder.reconstruction), intra_period=header.intra_period,
                        frames_per_packet=header.frames_per_packet,
                        conventional=None if layer is None else layer.counts,
                        decide_ms_per_frame=0.0 if layer is None else 1000 * layer.decide_s / max(figures.frames, 1),
                        conventional_ms_per_frame=0.0 if layer is None else
                        1000 * layer.code_s / max(figures.frames, 1),
                        items_fragmented=udp_layer[0], layer_datagrams_dropped=udp_layer[1],
                        appearance=appearance, motion=None if motion is None else motion.counts)
    if appearance is not None:
        appearance.finish()
    if interrupted:
        raise _Interrupted(report)
    return report


class _Interrupted(KeyboardInterrupt):
    """Ctrl-C after the stream was closed cleanly; carries the report."""

    def __init__(self, report: SendReport):
        super().__init__()
        self.report = report


def _handshake(writer: StreamWriter, header: StreamHeader, wire: WireModel, tcp: socket.socket,
               control: ControlParser, options: SendOptions, where: str) -> tuple[int, bool]:
    """Header, answer, model if asked: returns (model bytes sent, whether the receiver needed it)."""
    writer.write_header(header)
    try:
        reply = recv_control(tcp, control, options.timeout, f"receiver at {where}")
    except TransportError as exc:
        if options.key is None and "closed the connection" in str(exc):
            raise SadmError(f"{exc} at the handshake (a receiver started with --key drops senders without "
                            "its key)") from None
        raise
    if reply.kind in (ControlKind.BUSY, ControlKind.REFUSED):
        raise SadmError(f"receiver at {where} refused the session: {reply.text}")
    if reply.kind == ControlKind.HAVE_MODEL:
        return 0, False
    if reply.kind != ControlKind.NEED_MODEL:
        raise SadmError(f"receiver at {where}: unexpected {reply.kind.name} message in the handshake")
    sent = writer.write_model(wire.data)
    reply = recv_control(tcp, control, options.timeout, f"receiver at {where}")
    if reply.kind != ControlKind.READY:
        raise SadmError(f"receiver at {where} refused the session after the model: {reply.text or reply.kind.name}")
    return sent, True


def _count_packets(stats: list[PacketStats], figures: LiveFigures) -> None:
    for s in stats:
        figures.packet(s)


class _HeldSink:
    """A sink that, between `hold` and `release`, keeps what is written and then sends it in order:
    a packet closed by frame t is held while frame t is coded conventionally, and goes just after
    its layer item (`ahead`), so the receiver never has a packet long before its pictures, and
    knows on the packet's arrival whether an item came for it."""

    def __init__(self, sink):
        self.sink = sink
        self._held: list[bytes] | None = None
        self._ahead: list[bytes] | None = None  # between `ahead` and `behind`: sent before what is held

    def hold(self) -> None:
        if self._held is None:  # still held (Ctrl-C between hold and release): kept, sent at the next release
            self._held = []

    def ahead(self) -> None:
        """What is written from now until `behind` goes before what is already held (a packet's
        layer items before the packet: `codec.live.conventional`'s framing)."""
        if self._held is not None and self._ahead is None:
            self._ahead = []

    def behind(self) -> None:
        ahead, self._ahead = self._ahead or [], None
        if self._held is not None:
            self._held[:0] = ahead

    def release(self) -> None:
        self.behind()
        held, self._held = self._held or [], None
        for data in held:
            self.sink.write(data)

    def write(self, data: bytes) -> int:
        if self._held is None:
            return self.sink.write(data)
        (self._ahead if self._ahead is not None else self._held).append(bytes(data))
        return len(data)

    def flush(self) -> None:
        """Nothing to do: the sinks send at once (what is held goes at `release`)."""


class _LiveLayer:
    """The sender's layers in the loop: the conventional layer's decision and coding per frame, the
    appearance layer's update per frame (`codec.live.appearance`), the camera motion's fits
    (`codec.live.motion`), the layer items before each packet, and the receiver's key-picture and
    appearance-reset requests read off the TCP side
    channel without blocking (other messages are kept for the end: BYE)."""

    def __init__(self, layer, writer: StreamWriter, held: _HeldSink, tcp: socket.socket, control,
                 header: StreamHeader, figures: LiveFigures, appearance=None, motion=None):
        self.layer, self.writer, self.held, self.tcp, self.control = layer, writer, held, tcp, control
        self.header, self.figures, self.appearance, self.motion = header, figures, appearance, motion

    def frame(self, index: int, frame: np.ndarray, analyser, coded: np.ndarray, closes_packet: bool = False,
              values: np.ndarray | None = None) -> None:
        """Frame ``index`` through the layers: ``coded`` its parameters as the receiver decodes
        them, ``values`` as tracked (the camera motion's head band: `codec.motion.clip`)."""
        if self.motion is not None:
            self.motion.frame(index, frame, coded if values is None else values)
        found = bool(getattr(analyser, "found", True))
        reason = "model" if found else "no face"
        if self.layer is not None:
            reason = self.layer.reason(frame, coded, found, getattr(analyser, "landmarks", None),
                                       self.header.n_shape, self.header.n_texture,
                                       bool(getattr(analyser, "shot_change", False)), closes_packet=closes_packet)
            self.layer.frame(index, frame, reason)
        if self.appearance is not None:  # frames the conventional layer draws walk the state without a target
            self.appearance.frame(index, frame, coded, found and reason == "model")

    def write(self, stats: list[PacketStats]) -> None:
        """The layer items of the packets ``stats`` (held, not yet sent), ahead of those packets."""
        self.held.ahead()
        item_bytes = 0
        try:
            if self.motion is not None:
                for key, payload in self.motion.items():
                    written = self.writer.write_layer(BACKGROUND, key, payload)
                    self.figures.layer(written)
                    self.motion.counts.item_bytes += written.item_bytes
                    item_bytes += written.item_bytes  # under --rate, the appearance layer's bucket counts it
            if self.layer is not None:
                for key, payload in self.layer.items(stats):
                    written = self.writer.write_layer(CONVENTIONAL, key, payload)
                    self.figures.layer(written)
                    item_bytes += written.item_bytes
            if self.appearance is not None:
                for key, payload in self.appearance.items(stats):
                    written = self.writer.write_layer(APPEARANCE, key, payload)
                    self.figures.layer(written)
                    item_bytes += written.item_bytes
                    self.appearance.counts.item_bytes += written.item_bytes
        finally:
            self.held.behind()
        if self.appearance is not None:
            self.appearance.sent(stats, item_bytes)

    def poll(self) -> None:
        """Read what the receiver sent, if anything (never waits)."""
        while select.select([self.tcp], [], [], 0)[0]:
            try:
                data = self.tcp.recv(4096)
            except OSError:
                return  # the next write reports the broken connection
            if not data:
                return
            for message in self.control.feed(data):
                if message.kind == ControlKind.KEY_PICTURE and self.layer is not None:
                    self.layer.request_key()
                elif message.kind == ControlKind.APPEARANCE_RESET and self.appearance is not None:
                    text = message.text
                    self.appearance.request_reset(int(text) if text.isdigit() else 0)
                else:
                    self.control.queue.append(message)


def _send_frames(source, analyser, encoder: Packetiser, figures: LiveFigures, sink, options: SendOptions,
                 printer: FigurePrinter, stop: threading.Event | None, fps: Fraction,
                 layer: _LiveLayer | None = None, pace_origin: float | None = None) -> None:
    period = 1.0 / float(fps)
    started = time.monotonic() if pace_origin is None else pace_origin
    next_tick = started + FIGURES_PERIOD_S
    pace = options.realtime and not getattr(source, "realtime_capable", False)
    for index, frame in enumerate(source):
        if stop is not None and stop.is_set():
            break
        if pace:
            wait = started + index * period - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # blocking sleep: no CPU while waiting for the frame's time
        stamp = _wall_us() if options.realtime else None
        # When the frame was captured (monotonic s): a paced clip's due time, even when the sender
        # is behind it; a camera's frame has just been read.
        captured = started + index * period if pace else time.monotonic()
        values = analyser(frame)
        if layer is not None:
            layer.poll()
            layer.held.hold()
        stats = encoder.push(values, stamp, shot_change=getattr(analyser, "shot_change", False))
        _count_packets(stats, figures)
        if layer is not None:
            layer.frame(index, frame, analyser, encoder.reconstruction[-1], closes_packet=bool(stats), values=values)
            layer.write(stats)
            layer.held.release()
        if stats and options.realtime:
            figures.sent(time.monotonic() - captured)
        figures.frame()
        now = time.monotonic()
        if now >= next_tick:
            if isinstance(sink, DatagramSink):
                figures.dropped_datagrams = sink.datagrams_dropped
                figures.lost_packets = sink.packets_dropped
            printer.figures(figures.window(now))
            next_tick += FIGURES_PERIOD_S * max(1, int((now - next_tick) / FIGURES_PERIOD_S) + 1)


def sender_text(report: SendReport, transport: str) -> str:
    """The sender's closing lines: model bytes apart from per-frame bytes."""
    f = report.figures
    over = "IP/UDP" if transport == "udp" else "IP/TCP"
    model = (f"{report.model_bytes} bytes sent (the receiver lacked it)" if report.model_needed
             else "0 bytes (the receiver already held it)")
    lines = [f"sent {report.frames} frames in {f['packets']} packets"
             + (f", {f['lost_packets']} of them dropped on purpose (--drop; {f['dropped_datagrams']} datagrams "
                "with the end marker's)" if f["dropped_datagrams"] else "")
             + ("" if report.receiver_frames is None else f"; the receiver got {report.receiver_frames} frames"),
             f"  per-frame bytes: payload {f['payload_bytes']}, packets {f['packet_bytes']}, with {over} headers "
             f"{f['wire_bytes']}; header {report.header_bytes} bytes; model: {model}",
             f"  rate: payload {f['kbps_payload']:.3f} kbit/s, packets {f['kbps_packets']:.3f}, +{over} "
             f"{f['kbps_wire']:.3f} kbit/s; tracking "
             + (f"+ refinement ({report.refine_iterations} iterations) " if report.refine_iterations else "")
             + f"{report.track_ms_per_frame:.1f} ms/frame"
             + ("" if f.get("send_delay_ms") is None else
                f"; capture to send {f['send_delay_ms']:.1f} ms beyond grouping (95th percentile "
                f"{f['send_delay_p95_ms']:.1f}, max {f['send_delay_max_ms']:.1f})")]
    c = report.conventional
    appearance_bytes = 0 if report.appearance is None else report.appearance.counts.item_bytes
    motion_bytes = 0 if report.motion is None else report.motion.item_bytes
    conventional_bytes = f.get("layer_bytes", 0) - appearance_bytes - motion_bytes
    kbps = f.get("kbps_layers", 0.0)
    per_byte = kbps / max(f.get("layer_bytes", 0), 1)  # kbit/s per byte of layer items
    if c is not None:
        why = ", ".join(f"{n} {reason}" for reason, n in sorted((c.reasons or {}).items()))
        lines.append(f"  conventional layer: {c.frames} of {report.frames} frames ({why}), {c.segments} key frames "
                     f"({c.key_requests} asked for by the receiver), {conventional_bytes} bytes "
                     f"({per_byte * conventional_bytes:.2f} kbit/s); {c.judged} frames with a face judged by the "
                     f"decoder's render; deciding {report.decide_ms_per_frame:.1f} ms/frame, "
                     f"coding {report.conventional_ms_per_frame:.1f} ms/frame")
    a = report.appearance
    if a is not None:
        n = a.counts
        lines.append(f"  appearance layer: {n.innovations} innovations, {n.corrections} corrections in {n.items} "
                     f"items, {n.resets} resets ({n.reset_requests} asked for), state {n.slots} learned slots and "
                     f"{n.entries} expressions ({n.state_bytes} bytes); {n.decided} frames decided; lambda {n.lam:.3g}"
                     + ("" if a.rate is None else f" (rate control: {a.rate.kbps:.2f} kbit/s "
                        f"against {a.rate.rate / 1000:.2f})")
                     + f"; {n.item_bytes} bytes ({per_byte * n.item_bytes:.2f} kbit/s), "
                     f"{1000 * a.code_s / max(report.frames, 1):.1f} ms/frame")
    m = report.motion
    if m is not None:
        lines.append(f"  camera motion: {m.controls} control frames fitted, {m.estimated} with the camera's motion and "
                     f"{m.body_estimated} with the body's; {m.items} items, {m.item_bytes} bytes "
                     f"({per_byte * m.item_bytes:.2f} kbit/s); waiting for the fits "
                     f"{1000 * m.wait_s / max(report.frames, 1):.1f} ms/frame")
    if report.enrolment is not None:
        from codec.live.enrol_report import enrol_text

        lines.insert(0, enrol_text(report.enrolment).strip() + "; then, with the trained model:")
    return "\n".join(lines)


def sender_record(report: SendReport, transport: str) -> dict:
    return {"type": "sent", "transport": transport, "frames": report.frames, "header_bytes": report.header_bytes,
            "model_bytes": report.model_bytes, "model_needed": report.model_needed,
            "receiver_frames": report.receiver_frames, "track_ms_per_frame": report.track_ms_per_frame,
            "interrupted": report.interrupted, **report.figures,
            **({} if report.conventional is None else
               {"conventional": vars(report.conventional), "decide_ms_per_frame": report.decide_ms_per_frame,
                "conventional_ms_per_frame": report.conventional_ms_per_frame}),
            **({} if report.appearance is None else
               {"appearance": vars(report.appearance.counts),
                "appearance_ms_per_frame": 1000 * report.appearance.code_s / max(report.frames, 1)}),
            **({} if report.motion is None else {"motion": vars(report.motion)}),
            **({} if report.enrolment is None else {"enrolment": vars(report.enrolment)})}
