"""The receiving end of a live call (``sadm stream receive``): one ``selectors`` loop over the
listening socket, the connections, the UDP socket and a wake-up socket (see `codec.live`).
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import time
from collections.abc import Callable

import numpy as np

from bitstream.errors import BitstreamError
from bitstream.format import (
    EndMarker,
    LayerItem,
    Packet,
    StreamHeader,
)
from bitstream.stream import Event, EventKind, ModelData
from bitstream.transport import (
    CONTROL_SYNC,
    MAX_DATAGRAM_BYTES,
    RECV_BYTES,
    ControlKind,
    ControlParser,
    TransportError,
    describe_socket_error,
    encode_control,
    listen_tcp,
    listen_tcp_and_udp,
    parse_datagram,
)
from codec.errors import SadmError
from codec.live.clock import _wall
from codec.live.deadlines import LISTEN_BACKLOG, PhaseClock
from codec.live.enrol_receiver import Enrolment
from codec.live.enrol_wire import parse_done, parse_start
from codec.live.figures import FIGURES_PERIOD_S, FigurePrinter
from codec.live.keyed import KeyedInbound
from codec.live.keys import HELLO_MAGIC, AuthError
from codec.live.model_store import ModelStore
from codec.live.output import OutputSink
from codec.live.playout import _Entry
from codec.live.report import ReceiveReport, SessionReport, _session_record, _session_text
from codec.live.sealing import TAG_BYTES, UdpOpener
from codec.live.session import ReceiveOptions, _Conn, _Session
from codec.wire import WireModel, model_misfit

MAX_HELD_DATAGRAMS = 64
"""Datagrams kept while the sender's UDP_SOURCE message is still on its way."""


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
            self.listener, self.udp = listen_tcp_and_udp(options.host, options.port, backlog=LISTEN_BACKLOG)
        else:
            self.listener, self.udp = listen_tcp(options.host, options.port, LISTEN_BACKLOG), None
        self.listener.setblocking(False)  # accepted in a loop until the kernel's queue is empty
        self.address = self.listener.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._stop = False
        self.conns: list[_Conn] = []
        self.session: _Session | None = None
        self.reports: list[SessionReport] = []
        self.refused: list[str] = []
        self.completed = 0
        self.unauthenticated = 0
        """Connections and datagrams dropped because they did not authenticate (with a key)."""
        self.transport = "udp" if options.udp else "tcp"
        self.enrolling: Enrolment | None = None
        """The enrolment in progress (a sender with no model yet), before its session starts."""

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
                self._prepare(time.monotonic())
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
        deadlines = [c.clock.deadline for c in self.conns if c.session is None or not c.session.finishing]
        s = self.session
        e = self._enrolment()
        if e is not None and e.queue:
            deadlines.append(e.queue[0][0])  # its pictures go first
        elif s is not None:
            if s.show_due() is not None:
                deadlines.append(s.show_due())
            elif s.finishing:
                deadlines.append(now)
        if s is not None:
            deadlines.append(s.next_tick)
        elif e is not None:
            deadlines.append(e.next_tick)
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
        """Accept every connection the kernel has queued. When ``max_pending`` connections are held,
        the oldest one still without a valid header makes room (junk cannot lock a sender out); only
        when every one has a header is the newcomer refused."""
        for _ in range(LISTEN_BACKLOG):
            try:
                sock, peer = self.listener.accept()
            except OSError:  # BlockingIOError: the queue is empty
                return
            sock.settimeout(self.options.timeout)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            now = time.monotonic()
            if len(self.conns) >= max(self.options.max_pending, 1):
                pending = [c for c in self.conns if c.state == "header"]
                if not pending:
                    self._refuse_sock(sock, f"{peer[0]}:{peer[1]}", ControlKind.BUSY, "too many connections")
                    continue
                oldest = min(pending, key=lambda c: c.accepted)
                self._drop(oldest, f"dropped without a stream header after {now - oldest.accepted:.1f} s "
                                   f"to make room for a new connection")
            conn = _Conn(sock, peer, now, PhaseClock(self.options.header_deadline_s, self.options.timeout, now))
            conn.inbound = KeyedInbound(self.options.key) if self.options.key is not None else None
            self.conns.append(conn)
            self._sel.register(sock, selectors.EVENT_READ, conn)

    def _refuse_sock(self, sock: socket.socket, name: str, kind: ControlKind, reason: str) -> None:
        self.refused.append(f"{name}: {reason}")
        self.printer.notice(f"refused {name}: {reason}")
        if self.options.key is None:  # a keyed receiver says nothing to a peer it cannot authenticate
            _send_nowait(sock, encode_control(kind, reason))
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
            message = self._answer(conn, kind, reason)
            if message is not None:
                _send_nowait(conn.sock, message)
        enrolment = getattr(conn, "enrolment", None)
        if enrolment is not None and enrolment is self.enrolling:
            self._end_enrolment(enrolment, reason)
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
        if conn.inbound is not None:
            try:
                data = conn.inbound.feed(data)
            except AuthError:
                self._unauthenticated(conn)
                return
            if conn.inbound.reply is not None:
                reply, conn.inbound.reply = conn.inbound.reply, None
                with contextlib.suppress(OSError):
                    conn.sock.sendall(reply)
            if not data:
                if conn.inbound.failed:
                    self._unauthenticated(conn)
                return
        elif conn.state == "header" and conn.parser.buffered == 0 and data.startswith(HELLO_MAGIC):
            self._drop(conn, "the sender seals its call (--key) and this receiver has no key: start it with "
                             "the same --key", kind=ControlKind.REFUSED)
            return
        if (conn.state == "header" and conn.control is None and conn.parser.buffered == 0
                and conn.parser.header is None and data[:1] == CONTROL_SYNC[:1]):
            # a control message instead of a stream header: a sender with no model yet (ENROL)
            conn.state = "enrol-start"
            conn.control = ControlParser(stop_at=frozenset({ControlKind.ENROL_DONE}))
        try:
            if conn.control is not None:
                for message in conn.control.feed(data):
                    self._control(conn, message)
                    if conn not in self.conns:
                        return
                data = b""
                if conn.control is not None and conn.control.stopped:  # ENROL_DONE: the stream header follows
                    data, conn.control = conn.control.rest(), None
            if conn.control is None and data:
                items = conn.parser.feed(data)
                if conn.session is not None:
                    conn.session.max_buffered = max(conn.session.max_buffered, conn.parser.buffered)
                for item in items:
                    self._item(conn, item, now)
                    if conn not in self.conns:
                        return
                if conn.state == "model":
                    conn.clock.progress(now, conn.parser.account.model_bytes)
        except (BitstreamError, TransportError) as exc:  # unusable header or a broken control channel
            self._drop(conn, f"garbage from the client ({exc})")
            return
        if conn.inbound is not None and conn.inbound.failed and conn in self.conns:
            self._unauthenticated(conn)  # after the items that did authenticate

    def _unauthenticated(self, conn: _Conn) -> None:
        """Bytes that do not authenticate: close without a word (no decoding was done). A session
        on that connection ends with the frames it had; only the first such peer is told on stderr."""
        self.unauthenticated += 1
        if conn.session is not None and conn.session is self.session:
            self._drop(conn, "bytes that do not authenticate (--key)")
            return
        if self.unauthenticated == 1:
            self.printer.notice(f"dropped {conn.name}: not authenticated (--key); further ones are only counted")
        self._forget(conn)

    def _eof(self, conn: _Conn) -> None:
        s = conn.session
        if s is not None and s is self.session and s.finishing:
            self._forget(conn)  # the sender is done; the frames still queued play out on time
            return
        if conn.state in ("enrol", "enrol-done"):
            self._drop(conn, "the sender disconnected during enrolment")
            return
        if conn.state in ("header", "enrol-start"):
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
        conn.clock.progress(now)
        if isinstance(item, Packet):
            self._packet(s, item, now)
        elif isinstance(item, LayerItem):
            self._layer(s, item)
        elif isinstance(item, EndMarker):
            self._end(s, item.total_frames, now, item.n_packets)

    def _header(self, conn: _Conn, header: StreamHeader) -> None:
        name = conn.name
        enrolled = getattr(conn, "enrolment", None)
        if self.enrolling is not None and self.enrolling is not enrolled:
            self._drop(conn, f"busy with another sender ({self.enrolling.peer}, enrolling)", kind=ControlKind.BUSY)
            return
        if enrolled is not None:
            start = enrolled.start
            if (header.fingerprint != enrolled.fingerprint or (header.width, header.height) != (start.width,
                                                                                                start.height)
                    or header.frame_rate != start.fps):
                self._drop(conn, "the stream after enrolment names another model, frame size or rate than "
                                 "the enrolment's", kind=ControlKind.REFUSED)
                return
        if self.session is not None:
            if self.session.finishing:  # the last sender is done, its frames are playing out: wait
                conn.state, conn.waiting = "waiting", header
                conn.clock.enter("waiting", time.monotonic())
                return
            self._drop(conn, f"busy with another sender ({self.session.conn.name})", kind=ControlKind.BUSY)
            return
        reason = self.output.refuses(header) if self.output is not None else None
        if reason is not None:
            self._drop(conn, reason, kind=ControlKind.REFUSED)
            return
        s = _Session(conn, header, self.transport)
        s.record_appearance = self.options.record_appearance
        if conn.inbound is not None:
            s.udp_opener = UdpOpener(conn.inbound.keys.sender_udp, header)
            s.figures.seal_bytes = TAG_BYTES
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
            s.start(wire, self.options.max_frames)
            self._send(conn, ControlKind.HAVE_MODEL)
            self._streaming(conn)
            if enrolled is not None:
                s.enrolled(enrolled)
                self.enrolling = None
                self.printer.notice(f"session from {name}: switched to the model {header.fingerprint.hex()[:12]} "
                                    f"after {enrolled.frames} enrolment frames")
            else:
                self.printer.notice(f"session from {name}: model {header.fingerprint.hex()[:12]} already held "
                                    "(0 bytes)")
        else:
            conn.state = "model"
            conn.clock.enter("model", time.monotonic())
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
        s.start(wire, self.options.max_frames)
        self._send(conn, ControlKind.READY)
        self._streaming(conn)
        self.printer.notice(f"session from {conn.name}: model {s.header.fingerprint.hex()[:12]} received "
                            f"({s.model_bytes} bytes)")

    def _streaming(self, conn: _Conn) -> None:
        if self.output is not None:
            self.output.start(conn.session.header)
        if self.udp is not None:
            conn.state = "udp-source"
            conn.clock.enter("stream", time.monotonic())
            conn.control = ControlParser()
        else:
            conn.state = "stream"
            conn.clock.enter("stream", time.monotonic())

    def _answer(self, conn: _Conn, kind: ControlKind, body: bytes | str = b"") -> bytes | None:
        """A control message for ``conn``: sealed in a keyed call, None (say nothing) to a peer
        that has not authenticated."""
        message = encode_control(kind, body)
        if conn.inbound is None:
            return message
        return conn.inbound.sealer.seal(message) if conn.inbound.authenticated else None

    def _send(self, conn: _Conn, kind: ControlKind, body: bytes | str = b"") -> None:
        message = self._answer(conn, kind, body)
        if message is not None:
            with contextlib.suppress(OSError):  # a failure shows up as EOF or an error on the next read
                conn.sock.sendall(message)

    def _control(self, conn: _Conn, message) -> None:
        if conn.state in ("enrol-start", "enrol"):
            self._enrol(conn, message)
            return
        s = conn.session
        if s is None:
            raise TransportError(f"unexpected {message.kind.name} message")
        conn.clock.progress(time.monotonic())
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
                self._end(s, got.item.total_frames, time.monotonic(), got.item.n_packets)
            else:
                self._end(s, None, time.monotonic())
        else:
            raise TransportError(f"unexpected {message.kind.name} message in state {conn.state}")

    # ------------------------------------------------------------------------------ enrolment
    def _enrolment(self) -> Enrolment | None:
        """The enrolment whose pictures are (or were last) being shown: in progress, or the session's."""
        if self.enrolling is not None:
            return self.enrolling
        return None if self.session is None else self.session.enrolment

    def _enrol(self, conn: _Conn, message) -> None:
        """A message of the enrolment phase (`codec.live.enrol_wire`); TransportError drops the sender."""
        now = time.monotonic()
        kind = message.kind
        if conn.state == "enrol-start":
            if kind != ControlKind.ENROL:
                raise TransportError(f"expected a stream header or ENROL, got a {kind.name} message")
            start = parse_start(message.body)
            if self.session is not None or self.enrolling is not None:
                other = self.session.conn.name if self.session is not None else self.enrolling.peer
                self._drop(conn, f"busy with another sender ({other})", kind=ControlKind.BUSY)
                return
            reason = self.output.refuses_format(start.width, start.height, start.fps) if self.output else None
            if reason is not None:
                self._drop(conn, reason, kind=ControlKind.REFUSED)
                return
            conn.enrolment = self.enrolling = Enrolment(conn.name, start, now)
            conn.state = "enrol"
            conn.clock.enter("stream", now)
            if self.output is not None:
                self.output.start_format(start.width, start.height, start.fps)
            self._send(conn, ControlKind.READY)
            self.printer.notice(f"session from {conn.name}: enrolling, {start.frames} frames "
                                f"({start.frames / float(start.fps):.1f} s) to train on; conventional pictures until "
                                "the model arrives")
            return
        e = conn.enrolment
        e.wire_bytes += len(message.body) + 7
        conn.clock.progress(now)
        if kind == ControlKind.ENROL_PICTURE:
            e.picture(message.body, now)
        elif kind == ControlKind.ENROL_STATUS:
            e.status = message.text[:80]
        elif kind == ControlKind.MODEL_OFFER:
            e.offer(message.body, now)
        elif kind == ControlKind.MODEL_PART:
            wire = e.part(message.body, now)
            if wire is not None:
                self.store.add(wire)
                self.printer.notice(f"session from {conn.name}: enrolment model {wire.fingerprint.hex()[:12]} "
                                    f"received ({e.model_size} bytes in {e.model_s:.1f} s)")
        elif kind == ControlKind.ENROL_DONE:
            frames = parse_done(message.body)
            if e.wire is None or frames != e.frames:
                raise TransportError(f"ENROL_DONE after {e.frames} pictures saying {frames}"
                                     + ("" if e.wire is not None else ", before the model"))
            e.done_at = now
            conn.state = "header"  # the stream header follows, on the parser
            conn.clock.enter("header", now)
        elif kind == ControlKind.ENROL_FAILED:
            self._drop(conn, f"enrolment failed at the sender: {message.text}")
        else:
            raise TransportError(f"unexpected {kind.name} message during enrolment")

    def _show_picture(self, e: Enrolment) -> None:
        """Show the enrolment's next picture: the call's frame ``index``, counted as received."""
        _, index, picture = e.queue.popleft()
        e.shown_now(time.monotonic())
        if self.view is not None:
            self.view.publish(picture)
        if self.on_frame is not None:
            self.on_frame(index, picture, True)
        if self.output is not None and not self.output.write(picture) and not self._stop:
            self.printer.notice(f"the output reached its limit of {self.output.max_bytes} bytes "
                                "(--max-output-bytes): stopping")
            self._stop = True

    def _end_enrolment(self, e: Enrolment, reason: str) -> None:
        """An enrolment that ends without its session (the sender stopped, failed or broke the
        protocol): its pictures are shown, the last one stays in the view, and the reason is said."""
        while e.queue:
            self._show_picture(e)
        if self.enrolling is e:
            self.enrolling = None
        if self.view is not None:
            self.view.update_figures({**e.figures(time.monotonic()), "enrolment": f"ended: {reason} "
                                      "(the last picture stays)"})
        self.printer.notice(f"{e.peer}: enrolment ended after {e.frames} pictures ({reason}); the last picture "
                            "stays shown")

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
            self._datagram(s, data, now)

    def _datagram(self, s: _Session, data: bytes, now: float) -> None:
        data, whole = s.reassemble(data)
        if data is None:
            return  # a piece of a layer item: the rest is still on its way
        if s.udp_opener is not None:
            data = s.udp_opener.open(data)
            if data is None:
                self.unauthenticated += 1
                return  # forged, replayed or damaged: dropped before any decoding
        got = parse_datagram(data, s.header, s.datagram_offset, max_bytes=whole)
        s.datagram_offset += len(data)
        if got.item is None:
            s.events.append(f"datagram dropped: {got.reason}")
            return
        s.conn.clock.progress(now)
        if isinstance(got.item, EndMarker):
            self._end(s, got.item.total_frames, now, got.item.n_packets)
        elif isinstance(got.item, LayerItem):
            self._layer(s, got.item)
        else:
            self._packet(s, got.item, now)

    def _layer(self, s: _Session, item: LayerItem) -> None:
        if not s.finishing:
            s.layer(item)

    # ------------------------------------------------------------------------------ decoding
    def _packet(self, s: _Session, pkt: Packet, now: float) -> None:
        if s.finishing:
            return
        placed, lost = s.tracker.accept(pkt)
        s.figures.lost_packets = s.tracker.lost
        if placed is None:
            return
        s.figures.packet(placed.stats)
        s.playout.packet(placed, now)
        if s.conventional is not None:
            s.conventional.packet(placed.first_frame, placed.n_frames)
        if s.appearance is not None:
            s.appearance.packet(placed.first_frame, placed.n_frames)
        self._bounds(s)

    def _end(self, s: _Session, total_frames: int | None, now: float, n_packets: int | None = None) -> None:
        """The end of the stream: every frame is now placed; BYE tells the sender how many.

        Lost packets, once the end marker says how many were written: written - placed (the
        sender counts the same: the packets it wrote that never left, with ``--drop``); without
        it, the gaps in the sequence numbers."""
        if s.finishing:
            return
        if s.conventional is not None:
            s.conventional.end()
        if n_packets is not None:
            s.figures.lost_packets = max(int(n_packets) - s.figures.account.n_packets, 0)
        if total_frames is not None:
            s.playout.end(total_frames, now)
            if self._bounds(s):
                return
        s.finishing = True
        s.completed = True
        self._send(s.conn, ControlKind.BYE, str(len(s.playout.values) + s.index_offset))

    def _bounds(self, s: _Session) -> bool:
        """Tell about resynchronisations (a jump beyond the concealment budget, `codec.live.budget`)
        and end the session at ``max_frames``; True when the session was ended."""
        budget = s.playout.budget
        if budget.resyncs > s.resyncs_told:
            s.resyncs_told = budget.resyncs
            text = (f"frame index jumped further than {s.playout.received_frames} received frames and "
                    f"{time.monotonic() - budget.started:.1f} s allow: resynchronised ({budget.skipped} frames "
                    f"skipped in all, not concealed)")
            s.events.append(text)
            if budget.resyncs == 1:
                self.printer.notice(f"{s.conn.name}: {text}")
        if s.playout.full:
            self._drop(s.conn, f"reached the limit of {self.options.max_frames} frames per session (--max-frames)",
                       kind=ControlKind.REFUSED)
            return True
        return False

    def _play(self, now: float) -> None:
        """Show the frame that is due (one per loop turn, so sockets are served between renders)."""
        e = self._enrolment()
        if e is not None and e.queue:  # enrolment pictures first: the session's frames come after them
            if e.queue[0][0] <= now:
                self._show_picture(e)
            return
        s = self.session
        if s is None or s.playout is None:
            return
        due = s.show_due()
        entry = s.playout.queue.popleft() if due is not None and due <= now else None
        if entry is not None:
            self._show(s, entry)
            if s.conventional is not None and not s.finishing and s.conventional.wants_key(now):
                self._send(s.conn, ControlKind.KEY_PICTURE)
            epoch = None if s.appearance is None or s.finishing else s.appearance.wants_reset(now)
            if epoch is not None:
                self._send(s.conn, ControlKind.APPEARANCE_RESET, str(epoch))
        if s.finishing and not s.playout.queue:
            self._drop(s.conn, "", completed=True)

    def _show(self, s: _Session, entry: _Entry) -> None:
        if s.enrolment is not None:
            s.enrolment.first_model_frame(time.monotonic())
        frame = entry.frame if entry.frame is not None else self._make(s, entry)  # `_make` counts its time
        entry.frame = None
        started, cpu = time.perf_counter(), time.thread_time()
        if self.view is not None:
            self.view.publish(frame)
        if self.on_frame is not None:
            self.on_frame(entry.index + s.index_offset, frame, entry.received)
        latency = _wall() - entry.capture if entry.capture is not None else None  # displayed now
        if self.output is not None and not self.output.write(frame) and not self._stop:
            self.printer.notice(f"the output reached its limit of {self.output.max_bytes} bytes "
                                "(--max-output-bytes): stopping")
            self._stop = True
        s.render_s += time.perf_counter() - started
        s.render_cpu_s += time.thread_time() - cpu
        s.figures.frame(latency, entry.grouping, concealed=not entry.received)

    def _make(self, s: _Session, entry: _Entry) -> np.ndarray:
        """Frame ``entry``'s picture: the conventional layer's, the learned texture's or the model's
        render (frames are made in playout order, each once)."""
        started, cpu = time.perf_counter(), time.thread_time()
        texture = None
        if s.appearance is not None:  # the learned state walks every frame, shown by the model or not
            texture = s.appearance.texture(entry.index, entry.values, entry.received)
        picture = None if s.conventional is None else s.conventional.picture(entry.index)
        if picture is not None:
            frame = picture  # drawn by the conventional layer (or its last picture held): not the model
        elif texture is not None:
            frame = s.render(entry.values, texture, entry.index)  # the learned texture
            s.last_frame = None
        elif s.motion is None and s.last_frame is not None and np.array_equal(s.last_frame[0], entry.values):
            frame = s.last_frame[1]  # a held frame: same parameters, same picture (the plate does not move)
        else:
            frame = s.render(entry.values, index=entry.index)
            s.last_frame = (entry.values, frame)
        s.render_s += time.perf_counter() - started
        s.render_cpu_s += time.thread_time() - cpu
        return frame

    def _prepare(self, now: float) -> None:
        """Render the next queued frame ahead of its time, while the loop would only wait for it.

        Why: a packet's frames fall due one frame period apart from its arrival, and each was
        rendered when due, so every frame was shown a render late (at 1280x720 about 20 ms, a third
        of the latency beyond grouping, `tools.live_bench`); made in the wait before, it is shown
        on time. Only the next frame, and only once what it shows is settled: its conventional
        layer status known (`ConventionalReceiver.resolved`) and no appearance layer (whose state
        walks at display, and whose reset requests follow it)."""
        e = self._enrolment()
        if e is not None and e.queue:
            return
        s = self.session
        if s is None or s.playout is None or not s.playout.queue or s.appearance is not None:
            return
        head = s.playout.queue[0]
        if head.frame is not None or head.due <= now:
            return  # made, or due: `_play` shows it
        if s.conventional is not None and not s.conventional.resolved(head.index):
            return
        head.frame = self._make(s, head)
        s.made_ahead += 1

    def _tick(self, now: float) -> None:
        s = self.session
        e = self.enrolling
        if s is None and e is not None and now >= e.next_tick:
            e.next_tick = now + FIGURES_PERIOD_S
            d = e.figures(now)
            self.printer.progress(e.progress(), d)
            if self.view is not None:
                self.view.update_figures(d)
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
            if conn.clock.expired(now):
                self._drop(conn, conn.clock.reason(now))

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
            for conn in [c for c in self.conns if c.state == "waiting"]:
                conn.state = "header"
                self._header(conn, conn.waiting)  # the first becomes the session, the others are busy

    def _report(self, s: _Session) -> None:
        while s.enrolment is not None and s.enrolment.queue:
            self._show_picture(s.enrolment)
        while s.playout.queue:
            self._show(s, s.playout.queue.popleft())
        if s.completed:
            self.completed += 1
        report = s.report()
        if self.view is not None:
            self.view.update_figures({**report.figures, "type": "session", "side": "recv", "transport": s.transport,
                                      "t": report.figures["seconds"], "fps": s.figures.fps})
        self.reports.append(report)
        self.printer.result(_session_text(report), {"type": "session", **_session_record(report)})

    def _shutdown(self) -> None:
        """Finish the session and close everything (also on Ctrl-C): the output stays valid."""
        try:
            if self.enrolling is not None:
                self._end_enrolment(self.enrolling, "receiver stopped")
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


def _send_nowait(sock: socket.socket, data: bytes) -> None:
    """Send a short message if the kernel takes it at once (a peer that reads nothing cannot stall
    the loop); any failure is ignored, the connection is being closed anyway."""
    with contextlib.suppress(OSError):
        sock.setblocking(False)
        sock.send(data)
