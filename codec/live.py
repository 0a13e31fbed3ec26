"""Live streaming: a sender that tracks, codes and sends frame by frame, and a receiver that decodes
and renders packets as they arrive (``sadm stream send`` / ``sadm stream receive``).

Sender, per frame: capture (paced at the clip's frame rate with ``realtime``) -> landmarks
(`LandmarkTracker`, one frame at a time) -> (pose, b_s) -> closed-loop DPCM -> group of up to
``frames_per_packet`` frames -> range coding -> one packet (its capture timestamp is the group's
first frame's). The frames, symbols and packets are exactly those of ``sadm encode`` on the same
frames; only the timestamps differ.

Over UDP the sender puts an intra frame at the start of every packet (`UDP_INTRA_FRAMES`) and the
first-frame index in every packet, so a lost datagram costs only its own frames; over TCP nothing
is lost and the intra period stays one second. Capture timestamps are wall-clock microseconds
modulo 2**35 (`TIMESTAMP_MODULUS_US`).

Receiver: one thread, one ``selectors`` loop over the listening socket, the connections, the UDP
socket and a wake-up socket; it sleeps in the kernel until a socket is readable or the next frame is
due, so waiting costs no CPU. Connections may be pending (before their stream header) in numbers
(up to `MAX_PENDING`); the first to send a valid header becomes the session. A second sender whose
header arrives while that session is active is REFUSED with a BUSY message and disconnected (not
queued: a live call has one far end, and a queued sender would only stream into a buffer); once the
active sender has sent its end marker, a new header waits until the last frames have played out.
Garbage, an absurd length field, a disconnect mid-packet, a stall (no byte for ``timeout`` seconds)
or a model that does not match the stream end that connection only; the receiver keeps listening,
and its output keeps the frames written so far (every session's frames, appended in order). It
stops after ``sessions`` sessions that reached their end marker, on `Receiver.stop`, or on Ctrl-C,
and in every case shows the frames already received and leaves the output a complete file.

Playout: frames are placed by index; a frame that never arrives (lost packet, or an inter packet
that cannot be decoded before the next intra frame) is concealed by holding the last parameters, so
every coded frame gives exactly one output frame. Packets with a capture timestamp (a realtime
sender) are played out at the rate they were captured: frame k of a packet is due k / fps after the
packet arrived, so every frame waits the same (n - 1) / fps "grouping delay" (the time the sender
waited for the group's last frame) plus the processing and transport time. Without timestamps
(``--fast``) frames are shown as soon as they are decoded.

Both ends use the WIRE model (`codec.encoder.WireModel`), so they render identical frames.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import selectors
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from bitstream import quant
from bitstream.accounting import PacketStats
from bitstream.entropy import EntropyCoder
from bitstream.errors import BitstreamError
from bitstream.format import (
    MAX_PREFIX_BYTES,
    EndMarker,
    Packet,
    StreamHeader,
)
from bitstream.pipeline import PacketDecoder
from bitstream.stream import Event, EventKind, ModelData, PacketParser, StreamWriter
from bitstream.transport import (
    DEFAULT_TIMEOUT_S,
    MAX_DATAGRAM_BYTES,
    RECV_BYTES,
    ControlKind,
    ControlParser,
    DatagramSink,
    SequenceTracker,
    TcpSink,
    TransportError,
    connect_tcp,
    connect_udp,
    describe_socket_error,
    encode_control,
    listen_tcp,
    listen_tcp_and_udp,
    overhead_bytes,
    parse_datagram,
    recv_control,
)
from codec.decoder import model_misfit
from codec.encoder import (
    DEFAULT_FRAMES_PER_PACKET,
    DEFAULT_QUALITY,
    EncoderSettings,
    WireModel,
    make_header,
    neutral_vector,
)
from codec.errors import SadmError

MAX_JUMP_FRAMES = 36000
"""Most frames a packet or end marker may skip ahead (20 minutes at 30 frames/s): a forged index
beyond that is ignored instead of making the receiver conceal billions of frames."""
MAX_PENDING = 8
"""Most connections the receiver holds at once (the session plus ones still in their handshake)."""
MAX_HELD_DATAGRAMS = 64
"""Datagrams kept while the sender's UDP_SOURCE message is still on its way."""
FIGURES_PERIOD_S = 1.0
BYE_WAIT_S = 3.0
"""How long the sender waits for the receiver's BYE after its end marker (seconds); the receiver
sends it as soon as the end marker arrives."""


def _wall() -> float:
    """Wall-clock seconds (the timestamps' clock: both ends of a one-machine call agree on it)."""
    return time.time()


TIMESTAMP_MODULUS_US = 1 << 35
"""Capture timestamps are the wall clock in microseconds modulo 2**35 (9.5 hours): 5 varint bytes
per packet instead of 8 for the full time since 1970 (24 bit/s less at 3 packets/s). The receiver
unwraps them to the value nearest its own clock, which is right while the two clocks agree within
+-4.7 hours (on one machine they are the same clock)."""


def _wall_us() -> int:
    """Wall-clock microseconds modulo TIMESTAMP_MODULUS_US: what a packet's timestamp holds."""
    return (time.time_ns() // 1000) % TIMESTAMP_MODULUS_US


def unwrap_timestamp(stamp_us: int, now_us: int | None = None) -> float:
    """Wall-clock seconds of a packet timestamp: the time nearest ``now_us`` with that residue."""
    now_us = time.time_ns() // 1000 if now_us is None else now_us
    value = now_us - now_us % TIMESTAMP_MODULUS_US + int(stamp_us) % TIMESTAMP_MODULUS_US
    if value - now_us > TIMESTAMP_MODULUS_US // 2:
        value -= TIMESTAMP_MODULUS_US
    elif now_us - value > TIMESTAMP_MODULUS_US // 2:
        value += TIMESTAMP_MODULUS_US
    return value / 1e6


# ===================================================================================== figures
@dataclass
class LiveFigures:
    """Running counts of one end of a session, and the once-a-second window over them.

    Rates are kbit/s: ``payload`` is the range-coded symbols, ``packets`` adds the packet framing
    (sync, fields, timestamp, CRC), ``wire`` adds the IP and UDP/TCP headers of every packet
    (`bitstream.transport.overhead_bytes`). Latencies are seconds from capture to display.
    """

    side: str
    transport: str
    fps: float
    started: float = field(default_factory=time.monotonic)
    frames: int = 0
    packets: int = 0
    payload_bytes: int = 0
    packet_bytes: int = 0
    lost_packets: int = 0
    dropped_datagrams: int = 0
    concealed_frames: int = 0
    latencies: list[float] = field(default_factory=list)
    groupings: list[float] = field(default_factory=list)
    _window: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._reset_window(self.started)

    def _reset_window(self, now: float) -> None:
        self._window = {"t": now, "frames": 0, "payload": 0, "packets_bytes": 0, "packets": 0, "lat": [], "grp": []}

    def packet(self, payload_bytes: int, packet_bytes: int) -> None:
        self.packets += 1
        self.payload_bytes += payload_bytes
        self.packet_bytes += packet_bytes
        w = self._window
        w["packets"] += 1
        w["payload"] += payload_bytes
        w["packets_bytes"] += packet_bytes

    def frame(self, latency_s: float | None = None, grouping_s: float | None = None, concealed: bool = False) -> None:
        self.frames += 1
        self.concealed_frames += bool(concealed)
        self._window["frames"] += 1
        if latency_s is not None:
            self.latencies.append(latency_s)
            self.groupings.append(grouping_s or 0.0)
            self._window["lat"].append(latency_s)
            self._window["grp"].append(grouping_s or 0.0)

    def _rates(self, payload: int, packet_bytes: int, packets: int, seconds: float) -> dict[str, float]:
        seconds = max(seconds, 1e-9)
        wire = packet_bytes + packets * overhead_bytes(self.transport)
        return {"kbps_payload": 8 * payload / seconds / 1000, "kbps_packets": 8 * packet_bytes / seconds / 1000,
                "kbps_wire": 8 * wire / seconds / 1000}

    def window(self, now: float | None = None) -> dict:
        """Figures over the last window (about a second), then start a new window."""
        now = time.monotonic() if now is None else now
        w = self._window
        seconds = now - w["t"]
        out = {"type": "figures", "side": self.side, "transport": self.transport, "t": round(now - self.started, 3),
               "frames": self.frames, "fps": w["frames"] / max(seconds, 1e-9),
               **self._rates(w["payload"], w["packets_bytes"], w["packets"], seconds),
               "lost_packets": self.lost_packets, "dropped_datagrams": self.dropped_datagrams,
               "concealed_frames": self.concealed_frames}
        out.update(_latency_fields(w["lat"], w["grp"]))
        self._reset_window(now)
        return out

    def totals(self, now: float | None = None) -> dict:
        """Figures over the whole session; rates over the video's duration (frames / fps)."""
        now = time.monotonic() if now is None else now
        seconds = self.frames / self.fps if self.fps else now - self.started
        out = {"frames": self.frames, "packets": self.packets, "payload_bytes": self.payload_bytes,
               "packet_bytes": self.packet_bytes, "wire_bytes": self.packet_bytes + self.packets *
               overhead_bytes(self.transport), "seconds": round(now - self.started, 3),
               **self._rates(self.payload_bytes, self.packet_bytes, self.packets, seconds),
               "lost_packets": self.lost_packets, "dropped_datagrams": self.dropped_datagrams,
               "concealed_frames": self.concealed_frames}
        out.update(_latency_fields(self.latencies, self.groupings))
        return out


def _latency_fields(lat: list[float], grp: list[float]) -> dict:
    """Capture-to-display latency in ms: mean and max, the grouping delay part (mean), and what is
    beyond it (mean, 95th percentile, max)."""
    keys = ("latency_ms", "latency_max_ms", "grouping_ms", "beyond_grouping_ms", "beyond_grouping_p95_ms",
            "beyond_grouping_max_ms")
    if not lat:
        return dict.fromkeys(keys)
    a, g = np.asarray(lat) * 1000, np.asarray(grp) * 1000
    b = a - g
    values = (a.mean(), a.max(), g.mean(), b.mean(), np.percentile(b, 95), b.max())
    return {k: float(v) for k, v in zip(keys, values, strict=True)}


def format_figures(d: dict) -> str:
    """One human line of a figures dict (see LiveFigures.window)."""
    over = "IP/UDP" if d["transport"] == "udp" else "IP/TCP"
    text = (f"{d['side']} {d['t']:6.1f} s  {d['frames']:6d} frames {d['fps']:5.1f} fps  payload "
            f"{d['kbps_payload']:.2f} kbit/s, packets {d['kbps_packets']:.2f}, +{over} {d['kbps_wire']:.2f}")
    if d["side"] == "send":
        if d.get("dropped_datagrams"):
            text += f"  dropped {d['dropped_datagrams']}"
    else:
        text += f"  lost {d['lost_packets']} pkt, concealed {d['concealed_frames']}"
        if d.get("latency_ms") is not None:
            text += (f"  latency {d['latency_ms']:.0f} ms ({d['grouping_ms']:.0f} grouping + "
                     f"{d['beyond_grouping_ms']:.0f})")
    return text


class _NullStream:
    """A text stream that drops everything."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        """Nothing to flush."""

    def isatty(self) -> bool:
        return False


_NULL = _NullStream()


class FigurePrinter:
    """Where live figures, notices and results go.

    Figures: once a second on one rewritten line of stderr when it is a terminal, nothing when it
    is not; with ``json_lines`` one JSON object per line on stdout instead (also session results
    and the listening address), so stdout stays machine-readable. Notices (refused sessions,
    garbage, ...) always go to stderr, one line each.
    """

    def __init__(self, json_lines: bool = False, *, live: bool | None = None, out=None, err=None):
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.json_lines = json_lines
        self.live = (self.err.isatty() if live is None else live) and not json_lines
        self._line_shown = False

    @classmethod
    def silent(cls) -> FigurePrinter:
        """A printer that prints nothing (library use: tests, benchmarks)."""
        return cls(False, live=False, out=_NULL, err=_NULL)

    def _clear(self) -> None:
        if self._line_shown:
            self.err.write("\r\033[K")
            self._line_shown = False

    def figures(self, d: dict) -> None:
        if self.json_lines:
            self.out.write(json.dumps(d) + "\n")
            self.out.flush()
        elif self.live:
            self.err.write("\r\033[K" + format_figures(d))
            self.err.flush()
            self._line_shown = True

    def notice(self, text: str) -> None:
        self._clear()
        self.err.write(f"sadm: {text}\n")
        self.err.flush()

    def result(self, text: str, record: dict | None = None) -> None:
        """A result: human text on stdout, or ``record`` as a JSON line with ``json_lines``."""
        self._clear()
        if self.json_lines:
            if record is not None:
                self.out.write(json.dumps(record) + "\n")
        else:
            self.out.write(text + "\n")
        self.out.flush()

    def close(self) -> None:
        self._clear()


# ===================================================================================== sender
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


class FrameAnalyser:
    """Landmarks and model parameters of one frame at a time, as ``sadm encode`` computes them
    (`codec.encoder.analyse_frames`): a frame without a face repeats the previous parameters.

    ``refine_iterations`` > 0 refines each frame's parameters by analysis by synthesis
    (`codec.refine`, as ``sadm encode --refine N``): about 20 ms a frame per iteration at carphone
    size here, so 1 keeps up with 30 frames/s on one core.
    """

    def __init__(self, model, fps: float, *, refine_iterations: int = 0):
        from codec.landmarks import LandmarkTracker, landmark_box
        from codec.synthesis import SMOOTH_LANDMARKS

        self.model = model
        self.refine_iterations = int(refine_iterations)
        # As codec.synthesis.track_clip(model=...): after a cut, re-detect the face that matches the model's.
        self.tracker = LandmarkTracker(smooth=SMOOTH_LANDMARKS, fps=float(fps),
                                       reference_box=landmark_box(model.neutral_landmarks))
        self.previous: np.ndarray | None = None
        self.faces = 0
        self.seconds = 0.0
        self.shot_change = False
        """Whether the last frame started a new shot (the encoder then codes it intra)."""

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        started = time.perf_counter()
        result = self.tracker.track(frame[..., 0])
        self.shot_change = bool(result.shot_change)
        if result.found:
            pose, shape_params = self.model.analyse(result.landmarks)
            self.previous = np.concatenate([pose, shape_params])
            if self.refine_iterations > 0:
                from codec.refine import refine_frame

                self.previous = refine_frame(self.model, frame, result.landmarks, self.previous,
                                             iterations=self.refine_iterations)
            self.faces += 1
        elif self.previous is None:
            self.previous = neutral_vector(self.model)
        self.seconds += time.perf_counter() - started
        return self.previous


class ReplayAnalyser:
    """An analyser that returns precomputed parameter vectors in order, instead of tracking: for
    benchmarks and tests that stream the same parameters several times."""

    def __init__(self, values: np.ndarray):
        self.values, self.index, self.seconds = values, 0, 0.0
        self.shot_change = False

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        self.index += 1
        return self.values[self.index - 1]


class ClipSource:
    """Frames of a video file (YCrCb), paced by the caller; ``fps`` is the clip's frame rate."""

    realtime_capable = False

    def __init__(self, path: str, frame_range: str | None = None):
        from codec.video import read_video

        clip = read_video(path, frame_range)
        self.frames = clip.frames
        self.fps = clip.fps
        self.path = path

    @classmethod
    def from_frames(cls, frames: np.ndarray, fps: Fraction | float, name: str = "array") -> ClipSource:
        """A source over frames already in memory (YCrCb, (N, H, W, 3))."""
        source = cls.__new__(cls)
        source.frames, source.fps, source.path = frames, fps, name
        return source

    @property
    def size(self) -> tuple[int, int]:
        return int(self.frames.shape[2]), int(self.frames.shape[1])

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self.frames)

    def close(self) -> None:
        """Nothing to release."""


class CameraSource:
    """Frames from camera ``index`` through OpenCV, converted to YCrCb; the camera paces them.

    ``frame_range`` ``A:B`` skips A frames and stops after frame B (B empty: until Ctrl-C).
    """

    realtime_capable = True

    def __init__(self, index: int, frame_range: str | None = None):
        import cv2

        self._cv2 = cv2
        self.capture = cv2.VideoCapture(int(index))
        if not self.capture.isOpened():
            raise SadmError(f"--camera {index}: cannot open the camera")
        ok, frame = self.capture.read()
        if not ok:
            self.capture.release()
            raise SadmError(f"--camera {index}: the camera gives no frames")
        self._first = frame
        rate = self.capture.get(cv2.CAP_PROP_FPS) or 30.0
        self.fps = Fraction(rate).limit_denominator(1001) if rate > 0 else Fraction(30)
        start, stop = 0, None
        if frame_range:
            a, _, b = frame_range.partition(":")
            try:
                start, stop = int(a or 0), (int(b) if b.strip() else None)
            except ValueError:
                raise SadmError(f"--frames {frame_range!r}: expected A:B with whole numbers") from None
            if start < 0 or (stop is not None and stop <= start):
                raise SadmError(f"--frames {frame_range!r}: a camera range must be A:B with 0 <= A < B")
        self.start, self.stop = start, stop
        self.path = f"camera {index}"

    @property
    def size(self) -> tuple[int, int]:
        return int(self._first.shape[1]), int(self._first.shape[0])

    def __iter__(self) -> Iterator[np.ndarray]:
        index = 0
        frame = self._first
        while self.stop is None or index < self.stop:
            if frame is None:
                ok, frame = self.capture.read()
                if not ok:
                    return
            if index >= self.start:
                yield self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2YCrCb)
            frame = None
            index += 1

    def close(self) -> None:
        self.capture.release()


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
    #: Refinement iterations per frame (`codec.refine`; 0: send the tracked parameters).
    refine_iterations: int = 0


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


UDP_INTRA_FRAMES = 10
"""Over UDP an intra frame starts every packet (every 10 frames when packets are smaller): a lost
datagram then costs only its own frames, not the rest of a 1-second intra period. On carphone this
costs ~45 bit/s of payload (0.60 instead of 0.55 kbit/s) and halves the PSNR lost at 5 % loss
(tools/loss_bench.py: -0.4 instead of -0.8 dB)."""


def default_intra_period(options: SendOptions) -> int | None:
    """The intra period (frames) the sender uses: as given; over UDP the smallest multiple of the
    packet size that is >= UDP_INTRA_FRAMES; over TCP None (one second, the codec's default)."""
    if options.intra_period is not None or not options.udp:
        return options.intra_period
    fpp = options.frames_per_packet
    return fpp * -(-UDP_INTRA_FRAMES // fpp)


def run_sender(wire: WireModel, source: ClipSource | CameraSource, options: SendOptions, *,
               printer: FigurePrinter | None = None, analyser: Callable[[np.ndarray], np.ndarray] | None = None,
               stop: threading.Event | None = None) -> SendReport:
    """Stream ``source`` to a receiver: handshake, then frames until the source ends (or ``stop``
    is set, or Ctrl-C), then the end marker. Raises SadmError on anything the user can fix.

    ``analyser`` (frame -> parameters) replaces the live tracker (tests, benchmarks).
    """
    printer = printer or FigurePrinter.silent()
    if options.drop and not options.udp:
        raise SadmError("--drop needs --udp (TCP does not lose packets)")
    if (source.size[0], source.size[1]) != (wire.model.width, wire.model.height):
        raise SadmError(f"{source.path}: frames are {source.size[0]}x{source.size[1]}, the model was trained on "
                        f"{wire.model.width}x{wire.model.height}")
    fps = Fraction(source.fps)
    settings = EncoderSettings(quality=options.quality, intra_period=default_intra_period(options),
                               frames_per_packet=options.frames_per_packet)
    header = make_header(wire, settings, fps)
    if analyser is None:
        analyser = FrameAnalyser(wire.model, float(fps), refine_iterations=options.refine_iterations)
    where = f"{options.host}:{options.port}"
    try:
        tcp = connect_tcp(options.host, options.port, options.timeout)
    except TransportError as exc:
        if "refused" in str(exc):
            raise SadmError(f"nothing listens on {where} (connection refused): start 'sadm stream receive "
                            f"--listen {where}{' --udp' if options.udp else ''}' there first") from None
        raise SadmError(str(exc)) from None
    udp = None
    figures = LiveFigures("send", "udp" if options.udp else "tcp", float(fps))
    try:
        side = TcpSink(tcp, options.timeout)
        if options.udp:
            try:
                udp = connect_udp(options.host, options.port)
            except TransportError as exc:
                raise SadmError(str(exc)) from None
            sink = DatagramSink(udp, side, drop=options.drop, seed=options.seed)
        else:
            sink = side
        writer = StreamWriter(sink, flush=True, index_every_packet=options.udp)
        control = ControlParser()
        model_bytes, needed = _handshake(writer, header, wire, tcp, control, options, where)
        if options.udp:
            side.write(encode_control(ControlKind.UDP_SOURCE, udp.getsockname()[1].to_bytes(2, "big")))
        via = "UDP" if options.udp else "TCP"
        printer.notice(f"streaming to {where} over {via}: header {writer.account.header_bytes} bytes, model "
                       f"{model_bytes} bytes " + ("(the receiver lacked it)" if needed else
                                                  "(the receiver already holds it)"))
        encoder = LiveEncoder(header, writer, max_packet_bytes=MAX_DATAGRAM_BYTES if options.udp else None,
                              origin=neutral_vector(wire.model, header.n_texture), rounding=settings.rounding)
        interrupted = False
        try:
            _send_frames(source, analyser, encoder, figures, sink, options, printer, stop, fps)
        except KeyboardInterrupt:
            interrupted = True
        receiver_frames = None
        try:
            _count_packets(encoder.flush(), figures)
            writer.close()
            if options.udp:
                side.write(encode_control(ControlKind.END, sink.end_marker or b""))
        except TransportError:
            if not interrupted:
                raise
        try:
            bye = recv_control(tcp, control, BYE_WAIT_S, f"receiver at {where}")
            if bye.kind == ControlKind.BYE:
                receiver_frames = int(bye.text) if bye.text.isdigit() else None
        except TransportError as exc:
            printer.notice(f"the receiver did not confirm the end of the stream ({exc})")
        if options.udp:
            figures.dropped_datagrams = sink.datagrams_dropped
    except TransportError as exc:
        raise SadmError(f"{exc} (after {figures.frames} frames)") from None
    finally:
        tcp.close()
        if udp is not None:
            udp.close()
        source.close()
        printer.close()
    track_ms = 1000 * getattr(analyser, "seconds", 0.0) / max(figures.frames, 1)
    report = SendReport(frames=figures.frames, header_bytes=writer.account.header_bytes, model_bytes=model_bytes,
                        model_needed=needed, figures=figures.totals(), receiver_frames=receiver_frames,
                        interrupted=interrupted, track_ms_per_frame=track_ms,
                        refine_iterations=getattr(analyser, "refine_iterations", 0),
                        reconstruction=np.array(encoder.reconstruction), intra_period=header.intra_period,
                        frames_per_packet=header.frames_per_packet)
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
    reply = recv_control(tcp, control, options.timeout, f"receiver at {where}")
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
        figures.packet(s.payload_bytes, s.packet_bytes)


def _send_frames(source, analyser, encoder: LiveEncoder, figures: LiveFigures, sink, options: SendOptions,
                 printer: FigurePrinter, stop: threading.Event | None, fps: Fraction) -> None:
    period = 1.0 / float(fps)
    started = time.monotonic()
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
        values = analyser(frame)
        _count_packets(encoder.push(values, stamp, shot_change=getattr(analyser, "shot_change", False)), figures)
        figures.frame()
        now = time.monotonic()
        if now >= next_tick:
            if isinstance(sink, DatagramSink):
                figures.dropped_datagrams = sink.datagrams_dropped
            printer.figures(figures.window(now))
            next_tick += FIGURES_PERIOD_S * max(1, int((now - next_tick) / FIGURES_PERIOD_S) + 1)


# ===================================================================================== receiver
class ModelStore:
    """Models the receiver holds, by fingerprint: ``-m MODEL``, a cache folder, and models received
    during this run. ``cache_dir`` keeps received models as ``<fingerprint hex>.sadmw`` (the wire
    bytes), so the next call with the same person skips the transfer."""

    SUFFIX = ".sadmw"

    def __init__(self, wire: WireModel | None = None, cache_dir: str | None = None):
        self._models: dict[bytes, WireModel] = {}
        if wire is not None:
            self._models[wire.fingerprint] = wire
        if cache_dir is not None and not os.path.isdir(cache_dir):
            try:
                os.makedirs(cache_dir, exist_ok=True)
            except OSError as exc:
                raise SadmError(f"--model-cache {cache_dir}: cannot create the folder ({exc.strerror})") from None
        self.cache_dir = cache_dir

    def _path(self, fingerprint: bytes) -> str:
        return os.path.join(self.cache_dir, fingerprint.hex() + self.SUFFIX)

    def get(self, fingerprint: bytes) -> WireModel | None:
        """The model with this fingerprint, or None (a damaged cache file counts as absent)."""
        if fingerprint in self._models:
            return self._models[fingerprint]
        if self.cache_dir is None or not os.path.isfile(self._path(fingerprint)):
            return None
        try:
            with open(self._path(fingerprint), "rb") as handle:
                wire = WireModel.from_bytes(handle.read(), self._path(fingerprint))
        except (OSError, SadmError):
            return None
        if wire.fingerprint != fingerprint:
            return None
        self._models[fingerprint] = wire
        return wire

    def add(self, wire: WireModel) -> None:
        """Hold a received model (and write it to the cache folder, atomically)."""
        self._models[wire.fingerprint] = wire
        if self.cache_dir is None:
            return
        from codec.video import AtomicPath

        try:
            with AtomicPath(self._path(wire.fingerprint)) as tmp, open(tmp.path, "wb") as handle:
                handle.write(wire.data)
        except (OSError, SadmError):
            pass  # a cache that cannot be written only costs the next transfer


class OutputSink:
    """The receiver's output video: the frames of every session, in order, in one file.

    Opened at the first frame (its frame rate is the first session's); sessions whose frame size or
    rate differ are refused. ``close`` finishes the file, so after Ctrl-C the frames so far form a
    valid file; with no frame at all nothing is written.
    """

    def __init__(self, path: str):
        from codec.video import output_kind

        output_kind(path)  # refuse a bad extension before listening
        self.path = path
        self.writer = None
        self.size: tuple[int, int] | None = None
        self.fps: Fraction | None = None

    @property
    def count(self) -> int:
        return 0 if self.writer is None else self.writer.count

    def refuses(self, header: StreamHeader) -> str | None:
        """Why a stream cannot go into this output (None: it can)."""
        if self.size is not None and (header.width, header.height) != self.size:
            return (f"frame size {header.width}x{header.height} differs from the output's "
                    f"{self.size[0]}x{self.size[1]}")
        if self.fps is not None and header.frame_rate != self.fps:
            return f"frame rate {header.frame_rate} differs from the output's {self.fps}"
        return None

    def start(self, header: StreamHeader) -> None:
        if self.size is None:
            self.size = (header.width, header.height)
            self.fps = header.frame_rate

    def write(self, frame: np.ndarray) -> None:
        if self.writer is None:
            from codec.video import VideoWriter

            self.writer = VideoWriter(self.path, self.fps)
        self.writer.write(frame)

    def close(self) -> int:
        if self.writer is None:
            return 0
        count = self.writer.count
        self.writer.close()
        return count


@dataclass
class _Entry:
    """A frame waiting for display."""

    due: float  # monotonic seconds
    index: int
    values: np.ndarray
    received: bool
    capture: float | None  # wall seconds
    grouping: float  # seconds


class Playout:
    """Parsed packets -> one frame per coded frame, in order, concealing what is missing.

    ``packet(pkt)`` decodes (DPCM resets after a gap; inter packets are refused until the next intra
    one) and queues the frames; frames skipped by the packet's index are queued first, concealed by
    holding the last parameters (the neutral pose and zero shape before any). ``end(total)``
    conceals up to the end marker's frame count. ``pop_due(now)`` hands out the frames in order as
    they fall due (see the module docstring for the pacing).
    """

    def __init__(self, header: StreamHeader, neutral_pose: np.ndarray):
        self.header = header
        self.fps = float(header.frame_rate)
        self.decoder = PacketDecoder(header)
        self.next_frame = 0
        self.last = np.concatenate([np.asarray(neutral_pose, dtype=np.float64), np.zeros(header.n_components - 4)])
        self.origin = self.last.copy()  # the coded vectors are relative to the neutral frame's (neutral_vector)
        self.queue: collections.deque[_Entry] = collections.deque()
        self._last_due = 0.0
        self.implausible = 0
        self.recoveries: list[int] = []  # frames from the first concealed frame to the next decoded one
        self._concealed_run = 0
        self.values: list[np.ndarray] = []
        self.received: list[bool] = []

    def _queue(self, due: float, index: int, values: np.ndarray, received: bool, capture: float | None,
               grouping: float) -> None:
        due = max(due, self._last_due)
        self._last_due = due
        self.queue.append(_Entry(due, index, values, received, capture, grouping))
        self.values.append(values)
        self.received.append(received)
        if received:
            if self._concealed_run:
                self.recoveries.append(self._concealed_run)
            self._concealed_run = 0
        else:
            self._concealed_run += 1

    def _conceal_to(self, stop: int, now: float) -> None:
        while self.next_frame < stop:
            self._queue(now, self.next_frame, self.last, False, None, 0.0)
            self.next_frame += 1

    def packet(self, pkt: Packet, now: float) -> None:
        """Decode one packet (``now``: monotonic arrival time) and queue its frames."""
        first = pkt.first_frame
        if first is not None and first - self.next_frame > MAX_JUMP_FRAMES:
            self.implausible += 1
            return
        frames, values = self.decoder.decode(pkt)
        values = values + self.origin
        if first is None or first + pkt.n_frames <= self.next_frame:
            return  # not placeable (after a loss, until the next intra packet), or already shown
        self._conceal_to(first, now)
        n = pkt.n_frames
        grouping = (n - 1) / self.fps
        paced = pkt.timestamp_us is not None
        base = unwrap_timestamp(pkt.timestamp_us) if paced else 0.0
        for k in range(n):
            index = first + k
            if index < self.next_frame:
                continue
            due = now + k / self.fps if paced else now
            capture = base + k / self.fps if paced else None
            if frames.size:
                self.last = values[k]
                self._queue(due, index, values[k], True, capture, grouping)
            else:
                self._queue(due, index, self.last, False, None, 0.0)
            self.next_frame = index + 1

    def end(self, total_frames: int, now: float) -> None:
        """The end marker: conceal the frames still missing at the end of the stream."""
        if 0 <= total_frames - self.next_frame <= MAX_JUMP_FRAMES:
            self._conceal_to(total_frames, now)

    def pop_due(self, now: float) -> _Entry | None:
        if self.queue and self.queue[0].due <= now:
            return self.queue.popleft()
        return None

    def next_due(self) -> float | None:
        return self.queue[0].due if self.queue else None


@dataclass
class SessionReport:
    """One session as the receiver saw it (``values``/``received``: per output frame)."""

    peer: str
    transport: str
    completed: bool
    reason: str
    model_bytes: int
    model_held: bool
    figures: dict
    values: np.ndarray
    received: np.ndarray
    recoveries_frames: list[int]
    fps: float
    events: list[str] = field(default_factory=list)
    max_buffered: int = 0
    cpu_render_s: float = 0.0
    """Seconds (wall) spent rendering, showing and writing frames."""
    render_cpu_s: float = 0.0
    """CPU seconds of the same (the receiving thread's)."""
    cpu_s: float = 0.0
    """CPU seconds of the whole receiving process during the session (all threads)."""
    wall_s: float = 0.0
    model_cpu_s: float = 0.0
    """CPU seconds spent rebuilding a received model."""
    wakeups: int = 0
    """Times the event loop woke up during the session (sockets, due frames, figures)."""


@dataclass
class ReceiveOptions:
    """Where the receiver listens, how, and when it stops (``sessions``: completed sessions to
    serve, 0 = until stopped; ``timeout``: seconds of silence before a peer is dropped)."""

    host: str
    port: int
    udp: bool = False
    sessions: int = 1
    timeout: float = DEFAULT_TIMEOUT_S


class _Conn:
    """One TCP connection: before its header (pending), or the session's."""

    def __init__(self, sock: socket.socket, peer: tuple, now: float):
        self.sock = sock
        self.peer = peer
        self.name = f"{peer[0]}:{peer[1]}"
        self.parser = PacketParser()
        self.control: ControlParser | None = None
        self.state = "header"
        self.last_seen = now
        self.session: _Session | None = None
        self.waiting: StreamHeader | None = None  # header held while the last session plays out


class _Session:
    """The active session's decoding state."""

    def __init__(self, conn: _Conn, header: StreamHeader, transport: str):
        self.conn = conn
        self.header = header
        self.transport = transport
        self.wire: WireModel | None = None
        self.playout: Playout | None = None
        self.tracker = SequenceTracker()
        self.figures = LiveFigures("recv", transport, float(header.frame_rate))
        self.udp_peer: tuple | None = None
        self.held: list[tuple[bytes, tuple, float]] = []
        self.model_bytes = 0
        self.model_held = False
        self.finishing = False
        self.completed = False
        self.reason = ""
        self.events: list[str] = []
        self.next_tick = time.monotonic() + FIGURES_PERIOD_S
        self.last_frame: tuple[np.ndarray, np.ndarray] | None = None
        self.render_s = 0.0
        self.render_cpu_s = 0.0
        self.model_cpu_s = 0.0
        self.wakeups = 0
        self.cpu_start = time.process_time()
        self.wall_start = time.monotonic()
        self.max_buffered = 0
        self.datagram_offset = 0

    def start(self, wire: WireModel) -> None:
        self.wire = wire
        self.playout = Playout(self.header, wire.model.neutral_pose)


@dataclass
class ReceiveReport:
    """What `Receiver.serve` did."""

    sessions: list[SessionReport]
    output_frames: int
    refused: list[str]


class Receiver:
    """The receiving end (see the module docstring). ``address`` is where it listens (after
    binding port 0 it holds the real port). ``on_frame(index, frame, received)`` is called for every
    displayed frame (index within the session); ``view`` gets every frame and the figures."""

    def __init__(self, options: ReceiveOptions, store: ModelStore, *, output: OutputSink | None = None,
                 view=None, printer: FigurePrinter | None = None,
                 on_frame: Callable[[int, np.ndarray, bool], None] | None = None):
        self.options = options
        self.store = store
        self.output = output
        self.view = view
        self.printer = printer or FigurePrinter.silent()
        self.on_frame = on_frame
        if options.udp:
            self.listener, self.udp = listen_tcp_and_udp(options.host, options.port)
        else:
            self.listener, self.udp = listen_tcp(options.host, options.port), None
        self.address = self.listener.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._stop = False
        self.conns: list[_Conn] = []
        self.session: _Session | None = None
        self.reports: list[SessionReport] = []
        self.refused: list[str] = []
        self.completed = 0
        self.transport = "udp" if options.udp else "tcp"

    # ------------------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask `serve` to return (thread-safe): queued frames are still shown, the output closed."""
        self._stop = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def serve(self) -> ReceiveReport:
        """Run until ``sessions`` sessions completed, `stop`, or Ctrl-C (KeyboardInterrupt is
        re-raised after the output is closed)."""
        sel = selectors.DefaultSelector()
        sel.register(self.listener, selectors.EVENT_READ, "listen")
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        if self.udp is not None:
            sel.register(self.udp, selectors.EVENT_READ, "udp")
        self._sel = sel
        try:
            while not self._done():
                timeout = self._timeout(time.monotonic())
                events = sel.select(timeout)
                if self.session is not None:
                    self.session.wakeups += 1
                # TCP (connections, control) before UDP: a sender's UDP_SOURCE precedes its datagrams.
                for key, _ in sorted(events, key=lambda e: e[0].data == "udp"):
                    self._ready(key)
                now = time.monotonic()
                self._expire(now)
                self._play(now)
                self._tick(now)
        finally:
            self._shutdown()
            sel.close()
        return ReceiveReport(self.reports, self.output.count if self.output else 0, self.refused)

    def _done(self) -> bool:
        if self._stop:
            return True
        return self.options.sessions > 0 and self.completed >= self.options.sessions and self.session is None

    def _timeout(self, now: float) -> float | None:
        deadlines = [c.last_seen + self.options.timeout for c in self.conns]
        s = self.session
        if s is not None:
            if s.playout is not None and s.playout.next_due() is not None:
                deadlines.append(s.playout.next_due())
            elif s.finishing:
                deadlines.append(now)
            deadlines.append(s.next_tick)
        if not deadlines:
            return None  # nothing to do until a socket is readable: block in the kernel
        return max(0.0, min(deadlines) - now)

    def _ready(self, key) -> None:
        tag = key.data
        if tag == "listen":
            self._accept()
        elif tag == "wake":
            self._wake_r.recv(64)
        elif tag == "udp":
            self._datagrams()
        else:
            self._readable(tag)

    # ------------------------------------------------------------------------------ TCP
    def _accept(self) -> None:
        try:
            sock, peer = self.listener.accept()
        except OSError:
            return
        sock.settimeout(self.options.timeout)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if len(self.conns) >= MAX_PENDING:
            self._refuse_sock(sock, f"{peer[0]}:{peer[1]}", ControlKind.BUSY, "too many connections")
            return
        conn = _Conn(sock, peer, time.monotonic())
        self.conns.append(conn)
        self._sel.register(sock, selectors.EVENT_READ, conn)

    def _refuse_sock(self, sock: socket.socket, name: str, kind: ControlKind, reason: str) -> None:
        self.refused.append(f"{name}: {reason}")
        self.printer.notice(f"refused {name}: {reason}")
        try:
            sock.settimeout(1.0)
            sock.sendall(encode_control(kind, reason))
        except OSError:
            pass
        sock.close()

    def _forget(self, conn: _Conn) -> None:
        """Stop watching a connection and close it (its session, if any, lives on)."""
        if conn in self.conns:
            self.conns.remove(conn)
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(conn.sock)
        conn.sock.close()

    def _drop(self, conn: _Conn, reason: str, *, kind: ControlKind | None = None, completed: bool = False) -> None:
        """Close a connection; if it carried the session, finish the session (frames kept)."""
        if conn in self.conns:
            self.conns.remove(conn)
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(conn.sock)
        if kind is not None:
            try:
                conn.sock.settimeout(1.0)
                conn.sock.sendall(encode_control(kind, reason))
            except OSError:
                pass
        session = conn.session
        if session is not None and session is self.session:
            session.reason = reason
            session.completed = completed or session.finishing
            self._finish(session)
        elif not completed and reason:
            self.refused.append(f"{conn.name}: {reason}")
            self.printer.notice(f"{conn.name}: {reason}")
        conn.sock.close()

    def _readable(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(RECV_BYTES)
        except (TimeoutError, BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(conn, f"connection lost ({describe_socket_error(exc)})")
            return
        now = time.monotonic()
        if not data:
            self._eof(conn)
            return
        conn.last_seen = now
        try:
            if conn.control is not None:
                for message in conn.control.feed(data):
                    self._control(conn, message)
                    if conn not in self.conns:
                        return
            else:
                items = conn.parser.feed(data)
                if conn.session is not None:
                    conn.session.max_buffered = max(conn.session.max_buffered, conn.parser.buffered)
                for item in items:
                    self._item(conn, item, now)
                    if conn not in self.conns:
                        return
        except (BitstreamError, TransportError) as exc:  # unusable header or a broken control channel
            self._drop(conn, f"garbage from the client ({exc})")

    def _eof(self, conn: _Conn) -> None:
        s = conn.session
        if s is not None and s is self.session and s.finishing:
            self._forget(conn)  # the sender is done; the frames still queued play out on time
            return
        if conn.state == "header":
            self._drop(conn, "closed the connection before a stream header" if conn.parser.buffered == 0 and
                       conn.parser.header is None else "closed the connection inside the stream header")
        else:
            for item in conn.parser.finish() if conn.control is None else []:
                if isinstance(item, Event) and conn.session is not None:
                    conn.session.events.append(str(item))
            self._drop(conn, "the sender disconnected before the end of the stream")

    def _item(self, conn: _Conn, item, now: float) -> None:
        if isinstance(item, StreamHeader):
            self._header(conn, item)
            return
        s = conn.session
        if s is None:
            return
        if isinstance(item, ModelData):
            if conn.state == "model":
                self._model(conn, s, item)
            return
        if isinstance(item, Event):
            s.events.append(str(item))
            if item.kind == EventKind.MODEL and conn.state == "model":
                self._drop(conn, f"the model sent is unusable: {item.reason}", kind=ControlKind.REFUSED)
            return
        if conn.state != "stream":
            if isinstance(item, Packet):
                self._drop(conn, "packets arrived before the model", kind=ControlKind.REFUSED)
            return
        if isinstance(item, Packet):
            self._packet(s, item, now)
        elif isinstance(item, EndMarker):
            self._end(s, item.total_frames, now)

    def _header(self, conn: _Conn, header: StreamHeader) -> None:
        name = conn.name
        if self.session is not None:
            if self.session.finishing:  # the last sender is done, its frames are playing out: wait
                conn.state, conn.waiting = "waiting", header
                return
            self._drop(conn, f"busy with another sender ({self.session.conn.name})", kind=ControlKind.BUSY)
            return
        reason = self.output.refuses(header) if self.output is not None else None
        if reason is not None:
            self._drop(conn, reason, kind=ControlKind.REFUSED)
            return
        s = _Session(conn, header, self.transport)
        conn.session = s
        self.session = s
        wire = self.store.get(header.fingerprint)
        if wire is not None:
            problem = model_misfit(wire, header)
            if problem:
                self.session = None
                conn.session = None
                self._drop(conn, problem, kind=ControlKind.REFUSED)
                return
            s.model_held = True
            s.start(wire)
            self._send(conn, ControlKind.HAVE_MODEL)
            self._streaming(conn)
            self.printer.notice(f"session from {name}: model {header.fingerprint.hex()[:12]} already held (0 bytes)")
        else:
            conn.state = "model"
            self._send(conn, ControlKind.NEED_MODEL)

    def _model(self, conn: _Conn, s: _Session, item: ModelData) -> None:
        s.model_bytes = conn.parser.account.model_bytes
        if not item.fingerprint_ok:
            self._drop(conn, "the model sent does not match the stream (fingerprint differs from the header's)",
                       kind=ControlKind.REFUSED)
            return
        cpu = time.thread_time()
        try:
            wire = WireModel.from_bytes(item.data, f"model from {conn.name}")
        except SadmError as exc:
            self._drop(conn, f"the model sent is unusable: {exc}", kind=ControlKind.REFUSED)
            return
        problem = model_misfit(wire, s.header)
        if problem:
            self._drop(conn, problem, kind=ControlKind.REFUSED)
            return
        self.store.add(wire)
        s.model_cpu_s = time.thread_time() - cpu
        s.start(wire)
        self._send(conn, ControlKind.READY)
        self._streaming(conn)
        self.printer.notice(f"session from {conn.name}: model {s.header.fingerprint.hex()[:12]} received "
                            f"({s.model_bytes} bytes)")

    def _streaming(self, conn: _Conn) -> None:
        if self.output is not None:
            self.output.start(conn.session.header)
        if self.udp is not None:
            conn.state = "udp-source"
            conn.control = ControlParser()
        else:
            conn.state = "stream"

    def _send(self, conn: _Conn, kind: ControlKind, body: bytes | str = b"") -> None:
        with contextlib.suppress(OSError):  # a failure shows up as EOF or an error on the next read
            conn.sock.sendall(encode_control(kind, body))

    def _control(self, conn: _Conn, message) -> None:
        s = conn.session
        if s is None:
            raise TransportError(f"unexpected {message.kind.name} message")
        if message.kind == ControlKind.UDP_SOURCE and conn.state == "udp-source" and len(message.body) == 2:
            s.udp_peer = (conn.peer[0], int.from_bytes(message.body, "big"))
            conn.state = "udp-stream"
            held, s.held = s.held, []
            for data, source, arrival in held:
                if source[:2] == s.udp_peer:
                    self._datagram(s, data, arrival)
        elif message.kind == ControlKind.END and conn.state == "udp-stream":
            self._datagrams()  # what is already in the socket buffer comes before the end
            got = parse_datagram(message.body, s.header) if message.body else None
            if got is not None and isinstance(got.item, EndMarker):
                self._end(s, got.item.total_frames, time.monotonic())
            else:
                self._end(s, None, time.monotonic())
        else:
            raise TransportError(f"unexpected {message.kind.name} message in state {conn.state}")

    # ------------------------------------------------------------------------------ UDP
    def _datagrams(self) -> None:
        """Read every datagram waiting in the socket buffer (never blocks)."""
        if self.udp is None:
            return
        while True:
            try:
                data, source = self.udp.recvfrom(MAX_DATAGRAM_BYTES + 1, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            s = self.session
            now = time.monotonic()
            if s is None or s.playout is None:
                continue
            if s.udp_peer is None:
                if source[0] == s.conn.peer[0] and len(s.held) < MAX_HELD_DATAGRAMS:
                    s.held.append((data, source, now))
                continue
            if source[:2] != s.udp_peer:
                continue  # a stranger's datagram (refused senders never get here)
            s.conn.last_seen = now
            self._datagram(s, data, now)

    def _datagram(self, s: _Session, data: bytes, now: float) -> None:
        got = parse_datagram(data, s.header, s.datagram_offset)
        s.datagram_offset += len(data)
        if got.item is None:
            s.events.append(f"datagram dropped: {got.reason}")
        elif isinstance(got.item, EndMarker):
            self._end(s, got.item.total_frames, now)
        else:
            self._packet(s, got.item, now)

    # ------------------------------------------------------------------------------ decoding
    def _packet(self, s: _Session, pkt: Packet, now: float) -> None:
        if s.finishing:
            return
        placed, lost = s.tracker.accept(pkt)
        s.figures.lost_packets = s.tracker.lost
        if placed is None:
            return
        s.figures.packet(len(placed.payload), placed.size)
        s.playout.packet(placed, now)

    def _end(self, s: _Session, total_frames: int | None, now: float) -> None:
        """The end of the stream: every frame is now placed; BYE tells the sender how many."""
        if s.finishing:
            return
        if total_frames is not None:
            s.playout.end(total_frames, now)
        s.finishing = True
        s.completed = True
        self._send(s.conn, ControlKind.BYE, str(len(s.playout.values)))

    def _play(self, now: float) -> None:
        """Show the frame that is due (one per loop turn, so sockets are served between renders)."""
        s = self.session
        if s is None or s.playout is None:
            return
        entry = s.playout.pop_due(now)
        if entry is not None:
            self._show(s, entry)
        if s.finishing and not s.playout.queue:
            self._drop(s.conn, "", completed=True)

    def _show(self, s: _Session, entry: _Entry) -> None:
        started, cpu = time.perf_counter(), time.thread_time()
        if s.last_frame is not None and np.array_equal(s.last_frame[0], entry.values):
            frame = s.last_frame[1]  # a held frame: same parameters, same picture
        else:
            frame = _render(s.wire.model, entry.values, s.header)
            s.last_frame = (entry.values, frame)
        if self.view is not None:
            self.view.publish(frame)
        if self.on_frame is not None:
            self.on_frame(entry.index, frame, entry.received)
        latency = _wall() - entry.capture if entry.capture is not None else None  # displayed now
        if self.output is not None:
            self.output.write(frame)
        s.render_s += time.perf_counter() - started
        s.render_cpu_s += time.thread_time() - cpu
        s.figures.frame(latency, entry.grouping, concealed=not entry.received)

    def _tick(self, now: float) -> None:
        s = self.session
        if s is None or now < s.next_tick:
            return
        s.next_tick = now + FIGURES_PERIOD_S
        d = s.figures.window(now)
        self.printer.figures(d)
        if self.view is not None:
            self.view.update_figures(d)

    def _expire(self, now: float) -> None:
        for conn in list(self.conns):
            s = conn.session
            if s is not None and s.finishing:
                continue
            if now - conn.last_seen > self.options.timeout:
                what = "sent nothing" if conn.state != "header" or conn.parser.buffered == 0 else "stalled"
                self._drop(conn, f"{what} for {self.options.timeout:g} s (read timeout)")

    def _finish(self, s: _Session) -> None:
        """Close the session: show every frame still queued (they were received), then report.

        A session refused in its handshake (before it had a model) is reported as refused."""
        self.session = None
        if s.playout is None:
            self.refused.append(f"{s.conn.name}: {s.reason}")
            self.printer.notice(f"refused {s.conn.name}: {s.reason}")
        else:
            self._report(s)
        if not self._done():
            now = time.monotonic()
            for conn in [c for c in self.conns if c.state == "waiting"]:
                conn.state, conn.last_seen = "header", now
                self._header(conn, conn.waiting)  # the first becomes the session, the others are busy

    def _report(self, s: _Session) -> None:
        while s.playout.queue:
            self._show(s, s.playout.queue.popleft())
        if s.completed:
            self.completed += 1
        playout = s.playout
        totals = s.figures.totals()
        if self.view is not None:
            self.view.update_figures({**totals, "type": "session", "side": "recv", "transport": s.transport,
                                      "t": totals["seconds"], "fps": s.figures.fps})
        report = SessionReport(
            peer=s.conn.name, transport=s.transport, completed=s.completed, reason=s.reason,
            model_bytes=s.model_bytes, model_held=s.model_held, figures=totals,
            values=np.array(playout.values) if playout and playout.values else np.zeros((0, s.header.n_components)),
            received=np.array(playout.received if playout else [], dtype=bool),
            recoveries_frames=list(playout.recoveries) if playout else [], fps=float(s.header.frame_rate),
            events=s.events, max_buffered=s.max_buffered, cpu_render_s=s.render_s, render_cpu_s=s.render_cpu_s,
            cpu_s=time.process_time() - s.cpu_start, wall_s=time.monotonic() - s.wall_start,
            model_cpu_s=s.model_cpu_s, wakeups=s.wakeups,
        )
        self.reports.append(report)
        self.printer.result(_session_text(report), {"type": "session", **_session_record(report)})

    def _shutdown(self) -> None:
        """Finish the session and close everything (also on Ctrl-C): the output stays valid."""
        try:
            if self.session is not None:
                self.session.reason = self.session.reason or "receiver stopped"
                conn = self.session.conn
                self._finish(self.session)
                conn.sock.close()
        finally:
            for conn in self.conns:
                conn.sock.close()
            self.conns = []
            for sock in (self.listener, self.udp, self._wake_r, self._wake_w):
                if sock is not None:
                    sock.close()
            self.printer.close()


def _render(model, values: np.ndarray, header: StreamHeader) -> np.ndarray:
    n_s = header.n_shape
    pose, shape_params = values[:4], values[4 : 4 + n_s]
    texture = values[4 + n_s :] if header.n_texture else None
    return model.render(pose, shape_params, texture)


def _session_record(r: SessionReport) -> dict:
    return {"peer": r.peer, "transport": r.transport, "completed": r.completed, "reason": r.reason,
            "model_bytes": r.model_bytes, "model_held": r.model_held, **r.figures,
            "recovery_ms": [1000 * f / r.fps for f in r.recoveries_frames], "events": r.events[:20],
            "cpu_s": r.cpu_s, "render_s": r.cpu_render_s, "render_cpu_s": r.render_cpu_s, "wall_s": r.wall_s,
            "model_cpu_s": r.model_cpu_s, "wakeups": r.wakeups}


def _session_text(r: SessionReport) -> str:
    f = r.figures
    over = "IP/UDP" if r.transport == "udp" else "IP/TCP"
    model = "already held, 0 bytes" if r.model_held else f"{r.model_bytes} bytes received"
    early = "" if r.completed else f"; ended early: {r.reason}"
    lines = [f"session from {r.peer} ({r.transport.upper()}): {f['frames']} frames ({f['concealed_frames']} "
             f"concealed), {f['packets']} packets ({f['lost_packets']} lost){early}",
             f"  per-frame bytes: payload {f['payload_bytes']}, packets {f['packet_bytes']}, with {over} headers "
             f"{f['wire_bytes']}; model: {model}",
             f"  rate: payload {f['kbps_payload']:.3f} kbit/s, packets {f['kbps_packets']:.3f}, +{over} "
             f"{f['kbps_wire']:.3f} kbit/s"]
    if f.get("latency_ms") is not None:
        lines.append(f"  latency capture->display: mean {f['latency_ms']:.1f} ms, max {f['latency_max_ms']:.1f} ms "
                     f"(grouping delay {f['grouping_ms']:.1f} ms + {f['beyond_grouping_ms']:.1f} ms mean, "
                     f"{f['beyond_grouping_p95_ms']:.1f} ms 95th percentile, {f['beyond_grouping_max_ms']:.1f} ms max)")
    if r.recoveries_frames:
        ms = [1000 * n / r.fps for n in r.recoveries_frames]
        lines.append(f"  recovery after loss: mean {np.mean(ms):.0f} ms, max {max(ms):.0f} ms over {len(ms)} losses")
    return "\n".join(lines)


def sender_text(report: SendReport, transport: str) -> str:
    """The sender's closing lines: model bytes apart from per-frame bytes."""
    f = report.figures
    over = "IP/UDP" if transport == "udp" else "IP/TCP"
    model = (f"{report.model_bytes} bytes sent (the receiver lacked it)" if report.model_needed
             else "0 bytes (the receiver already held it)")
    lines = [f"sent {report.frames} frames in {f['packets']} packets"
             + (f", {f['dropped_datagrams']} datagrams dropped on purpose (--drop)" if f["dropped_datagrams"] else "")
             + ("" if report.receiver_frames is None else f"; the receiver got {report.receiver_frames} frames"),
             f"  per-frame bytes: payload {f['payload_bytes']}, packets {f['packet_bytes']}, with {over} headers "
             f"{f['wire_bytes']}; header {report.header_bytes} bytes; model: {model}",
             f"  rate: payload {f['kbps_payload']:.3f} kbit/s, packets {f['kbps_packets']:.3f}, +{over} "
             f"{f['kbps_wire']:.3f} kbit/s; tracking "
             + (f"+ refinement ({report.refine_iterations} iterations) " if report.refine_iterations else "")
             + f"{report.track_ms_per_frame:.1f} ms/frame"]
    return "\n".join(lines)


def sender_record(report: SendReport, transport: str) -> dict:
    return {"type": "sent", "transport": transport, "frames": report.frames, "header_bytes": report.header_bytes,
            "model_bytes": report.model_bytes, "model_needed": report.model_needed,
            "receiver_frames": report.receiver_frames, "track_ms_per_frame": report.track_ms_per_frame,
            "interrupted": report.interrupted, **report.figures}


__all__ = [
    "CameraSource", "ClipSource", "FigurePrinter", "FrameAnalyser", "LiveEncoder", "LiveFigures", "ModelStore",
    "OutputSink", "Playout", "ReceiveOptions", "ReceiveReport", "Receiver", "SendOptions", "SendReport",
    "SessionReport", "default_intra_period", "format_figures", "run_sender", "sender_record", "sender_text",
]
