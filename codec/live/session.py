"""The receiver's per-connection and per-session state (`_Conn`, `_Session`) and its options."""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass

import numpy as np

from bitstream.format import (
    MAX_LAYER_PAYLOAD,
    MAX_PREFIX_BYTES,
    LayerItem,
    StreamHeader,
)
from bitstream.layout import APPEARANCE, BACKGROUND, CONVENTIONAL
from bitstream.stream import PacketParser
from bitstream.transport import (
    DEFAULT_TIMEOUT_S,
    FRAGMENT_SYNC,
    MAX_DATAGRAM_BYTES,
    ControlParser,
    Reassembler,
    SequenceTracker,
)
from codec.live.budget import DEFAULT_MAX_FRAMES
from codec.live.deadlines import MAX_PENDING, PhaseClock
from codec.live.figures import FIGURES_PERIOD_S, LiveFigures
from codec.live.keyed import KeyedInbound
from codec.live.keys import CallKey
from codec.live.playout import Playout
from codec.live.report import SessionReport
from codec.live.sealing import TAG_BYTES, UdpOpener
from codec.parameters import neutral_vector
from codec.wire import WireModel


@dataclass
class ReceiveOptions:
    """Where the receiver listens, how, and when it stops (``sessions``: completed sessions to
    serve, 0 = until stopped; ``timeout``: seconds of silence before a peer is dropped)."""

    host: str
    port: int
    udp: bool = False
    sessions: int = 1
    timeout: float = DEFAULT_TIMEOUT_S
    #: Seconds from connecting to a complete stream header (None: ``timeout``).
    header_s: float | None = None
    #: Most frames one session may give (``--max-frames``).
    max_frames: int = DEFAULT_MAX_FRAMES
    #: Most connections held at once (`codec.live.deadlines.MAX_PENDING`).
    max_pending: int = MAX_PENDING
    #: Pre-shared key (``--key``): only sealed calls with it get through; None: calls in the clear.
    key: CallKey | None = None
    #: Keep the appearance state's digest after every frame (tests: both ends' must match).
    record_appearance: bool = False

    @property
    def header_deadline_s(self) -> float:
        return self.timeout if self.header_s is None else self.header_s


class _Conn:
    """One TCP connection: before its header (pending), or the session's."""

    def __init__(self, sock: socket.socket, peer: tuple, now: float, clock: PhaseClock):
        self.sock = sock
        self.clock = clock
        self.inbound: KeyedInbound | None = None  # a keyed receiver's hello check and opener
        self.accepted = now
        self.peer = peer
        self.name = f"{peer[0]}:{peer[1]}"
        self.parser = PacketParser()
        self.control: ControlParser | None = None
        self.state = "header"
        self.session: _Session | None = None
        self.waiting: StreamHeader | None = None  # header held while the last session plays out
        self.enrolment = None  # `codec.live.enrol_receiver.Enrolment`, when the connection began with ENROL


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
        self.udp_opener: UdpOpener | None = None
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
        self.made_ahead = 0  # frames rendered before they fell due (`Receiver._prepare`)
        self.cpu_start = time.process_time()
        self.wall_start = time.monotonic()
        self.max_buffered = 0
        self.datagram_offset = 0
        self.conventional = None  # `codec.live.conventional.ConventionalReceiver`, when the header has layers
        self.appearance = None  # `codec.live.appearance.AppearanceReceiver`, when the header has layers
        self.motion = None  # `codec.live.motion.MotionReceiver`, from the first BACKGROUND item
        self.record_appearance = False  # keep the appearance state's digest after every frame (tests)
        self.reassembler = Reassembler()  # layer items split over several datagrams
        self.enrolment = None  # `codec.live.enrol_receiver.Enrolment`: the pictures before the model, if any
        self.index_offset = 0  # frames the call showed before the stream's frame 0 (enrolment)

    def enrolled(self, enrolment) -> None:
        """The session goes on from an enrolment: its frames follow the enrolment's pictures."""
        self.enrolment = enrolment
        self.index_offset = enrolment.frames
        self.model_bytes = enrolment.model_size or 0
        self.model_held = False

    def start(self, wire: WireModel, max_frames: int) -> None:
        self.wire = wire
        self.playout = Playout(self.header, neutral_vector(wire.model, self.header.n_texture), max_frames=max_frames)
        self.resyncs_told = 0
        if self.header.layers:  # the sender may send the conventional layer (`codec.live.conventional`)
            from codec.live.conventional import ConventionalReceiver

            self.conventional = ConventionalReceiver(self.header.width, self.header.height, self.conn.name)
            if not self.header.texture_present:  # the sender may run the appearance layer (`codec.live.appearance`)
                from codec.live.appearance import AppearanceReceiver

                self.appearance = AppearanceReceiver(wire.model, every_packet=self.transport == "udp",
                                                     where=self.conn.name, digests=self.record_appearance)

    def reassemble(self, data: bytes) -> tuple[bytes | None, int]:
        """A datagram's item and the most bytes it may hold: a fragment (a piece of a layer item too
        long for one datagram, `bitstream.transport.fragment_datagrams`) gives None until the item's
        last piece is in, then the whole item."""
        if data[:2] != FRAGMENT_SYNC:
            return data, MAX_DATAGRAM_BYTES
        if not self.header.layers:
            self.events.append("datagram dropped: a fragment in a stream whose header declares no layers")
            return None, 0
        return self.reassembler.add(data), MAX_LAYER_PAYLOAD + MAX_PREFIX_BYTES + TAG_BYTES + 8

    def layer(self, item: LayerItem) -> None:
        """A layer item: counted; the conventional, appearance and camera-motion layers' go to their
        receivers (other layers are not shown in live calls)."""
        if not self.header.layers:
            return
        self.figures.layer(item.stats)
        if self.conventional is not None and item.layer == CONVENTIONAL:
            self.conventional.item(item)
        elif self.appearance is not None and item.layer == APPEARANCE:
            self.appearance.item(item)
        elif item.layer == BACKGROUND and self.wire is not None:
            if self.motion is None:
                from codec.live.motion import MotionReceiver

                self.motion = MotionReceiver(self.wire.model, self.header.frames_per_packet, self.header.intra_period)
            self.motion.item(item.frame, item.payload)
            for problem in self.motion.new_problems():
                self.events.append(f"background layer: {problem}; the plate holds the last motion decoded "
                                   "until the next intra item")

    def show_due(self) -> float | None:
        """When the next queued frame is to be shown (monotonic seconds): its due time, or a little
        later while its conventional layer item may still be on its way (`LAYER_GRACE_S`)."""
        if self.playout is None or not self.playout.queue:
            return None
        head = self.playout.queue[0]
        if self.conventional is not None and not self.conventional.resolved(head.index):
            from codec.live.conventional import LAYER_GRACE_S

            return head.due + LAYER_GRACE_S
        return head.due

    def render(self, values: np.ndarray, texture_vector: np.ndarray | None = None,
               index: int | None = None) -> np.ndarray:
        """The frame (H, W, 3 YCrCb) of one parameter vector, as the sender's model renders it
        (``texture_vector``: the appearance layer's shape-normalised texture, drawn instead of SADM's;
        ``index``: the stream's frame, whose camera motion moves the plate when the call has it)."""
        n_s = self.header.n_shape
        moved = None if self.motion is None or index is None else self.motion.plate_motion(index)
        if texture_vector is not None:
            return self.wire.model.render(values[:4], values[4 : 4 + n_s], texture_vector=texture_vector,
                                          plate_motion=moved)
        texture = values[4 + n_s :] if self.header.n_texture else None
        return self.wire.model.render(values[:4], values[4 : 4 + n_s], texture, plate_motion=moved)

    def report(self) -> SessionReport:
        """What the session did (see `SessionReport`), with the figures over the whole session."""
        playout = self.playout
        return SessionReport(
            peer=self.conn.name, transport=self.transport, completed=self.completed, reason=self.reason,
            model_bytes=self.model_bytes, model_held=self.model_held, figures=self.figures.totals(),
            values=np.array(playout.values) if playout.values else np.zeros((0, self.header.n_components)),
            received=np.array(playout.received, dtype=bool), recoveries_frames=list(playout.recoveries),
            fps=float(self.header.frame_rate), events=self.events, max_buffered=self.max_buffered,
            cpu_render_s=self.render_s, render_cpu_s=self.render_cpu_s, cpu_s=time.process_time() - self.cpu_start,
            wall_s=time.monotonic() - self.wall_start, model_cpu_s=self.model_cpu_s, wakeups=self.wakeups,
            made_ahead=self.made_ahead,
            conventional=None if self.conventional is None else self.conventional.counts,
            appearance=None if self.appearance is None or not self.appearance.active else self.appearance,
            motion=self.motion,
            enrolment=None if self.enrolment is None else self.enrolment.summary(),
        )
