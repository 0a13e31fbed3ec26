"""Packets on sockets: a TCP byte stream, UDP datagrams, and the control messages of a session.

This module is bytes-level (it knows the stream format, not faces): ``codec.live`` builds the
sender and receiver sessions on it.

Session, over TCP (one connection, receiver on HOST:PORT)::

    [enrolment, only when the sender has no model yet (`codec.live.enrol_wire`):
    sender -> receiver   ENROL (frame size, rate, seconds)  (instead of a stream header)
    receiver -> sender   READY | BUSY | REFUSED
    sender -> receiver   ENROL_PICTURE* interleaved with ENROL_STATUS*, MODEL_OFFER, MODEL_PART*
    sender -> receiver   ENROL_DONE (frames so far) | ENROL_FAILED (why)]
    sender -> receiver   stream header                      (exactly the first bytes of a .sadm file)
    receiver -> sender   HAVE_MODEL | NEED_MODEL | BUSY | REFUSED
    sender -> receiver   model chunks                       (only after NEED_MODEL)
    receiver -> sender   READY | REFUSED                    (only after NEED_MODEL)
    sender -> receiver   packet* end-marker                 (as in a file: TCP carries the packets as they are)
    receiver -> sender   BYE "<frames the session gives>"   (as soon as the end marker arrives)

So the sender-to-receiver bytes of a TCP session are a valid stream file (with or without the
embedded model), and ``nc HOST PORT < clip.sadm`` is a valid, if deaf, sender. A keyed call
(``--key``) starts with a 37-byte hello each way (``codec.live.keys``) and seals every item and
control message, datagrams included, with a 16-byte tag (``codec.live.sealing``, via the sinks'
``seal``); this module only carries the bytes.

Over UDP the same handshake runs on a short TCP side channel to the same HOST:PORT (reliable, so
the model - ~37 kB in its compact wire form - needs no chunk carousel or retransmission scheme of
its own, and is sent only when the receiver lacks it); then the sender announces its UDP
source port (UDP_SOURCE) and sends one packet per datagram to HOST:PORT. The end marker goes as a
datagram and, because a datagram may be lost, also inside an END control message on the side
channel. Datagrams are at most MAX_DATAGRAM_BYTES, under the IPv6 minimum MTU (1280) minus the
IPv6 and UDP headers, so they are never fragmented on any path. Layer items (the conventional
layer's pictures, `codec.live.conventional`) go one per datagram too, and one longer than that as
fragment datagrams (`fragment_datagrams`) that the receiver reassembles (`Reassembler`); the
receiver asks for a new key picture (KEY_PICTURE on the side channel) when one is lost.

Control message (both directions)::

    0   2  sync A5 43
    2   1  kind (ControlKind)
    3   2  body length n (uint16 big-endian, <= MAX_CONTROL_BODY)
    5   n  body (UTF-8 text, or as the kind says)
        2  CRC-16/CCITT-FALSE over sync .. body

Transport overhead: every packet also costs the IP header (20 B, IPv4 without options) and the
UDP (8 B) or TCP (20 B, without options) header. At 10 frames per packet and 30 frames/s that is
3 packets/s: 0.67 kbit/s over UDP, 0.96 kbit/s over TCP - comparable to the ~1 kbit/s payload;
at one packet per frame (6.7 / 9.6 kbit/s) it outweighs the payload several times over.
"""

from __future__ import annotations

import dataclasses
import enum
import errno
import random
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from .checksum import crc16
from .errors import BitstreamError
from .format import (
    MAGIC,
    EndMarker,
    IncompleteError,
    InvalidItemError,
    LayerItem,
    ModelChunk,
    Packet,
    StreamHeader,
    item_kind_of,
    parse_item,
)

IP_HEADER_BYTES = 20
"""IPv4 header without options (bytes), counted once per packet."""
UDP_HEADER_BYTES = 8
TCP_HEADER_BYTES = 20
"""TCP header without options (bytes); one segment per packet (the sockets use TCP_NODELAY)."""
MAX_DATAGRAM_BYTES = 1280 - 40 - 8
"""Largest datagram sent or accepted (bytes): IPv6 minimum MTU minus IPv6 and UDP headers."""
MAX_CONTROL_BODY = 1024
"""Largest control message body (bytes)."""
CONTROL_SYNC = b"\xa5\x43"
DEFAULT_TIMEOUT_S = 10.0
"""Default socket read timeout (seconds): a peer silent for longer is dropped."""
RECV_BYTES = 64 * 1024
"""Bytes asked of the kernel per recv (bounded: the parser consumes them in slices)."""


class TransportError(BitstreamError):
    """A network failure or a protocol violation, as one line."""


def overhead_bytes(transport: str) -> int:
    """IP + transport header bytes that each packet costs on the wire (``"udp"`` or ``"tcp"``)."""
    if transport == "udp":
        return IP_HEADER_BYTES + UDP_HEADER_BYTES
    if transport == "tcp":
        return IP_HEADER_BYTES + TCP_HEADER_BYTES
    raise ValueError(f"transport {transport!r}: expected 'udp' or 'tcp'")


def parse_address(text: str, what: str = "address") -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); the port may be 0 (the system picks one) for listening."""
    host, sep, port_text = str(text).rpartition(":")
    host = host.strip("[]")
    if not sep or not host:
        raise TransportError(f"{what} {text!r}: expected HOST:PORT, e.g. 127.0.0.1:5000")
    try:
        port = int(port_text)
    except ValueError:
        raise TransportError(f"{what} {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise TransportError(f"{what} {text!r}: port {port} outside 0..65535")
    return host, port


# ---------------------------------------------------------------------------------------- control
class ControlKind(enum.IntEnum):
    """What a control message says."""

    HAVE_MODEL = 1  # receiver holds the header's model: packets may follow at once
    NEED_MODEL = 2  # receiver lacks it: send the model chunks, then wait for READY
    READY = 3  # the model arrived and matches: packets may follow
    BUSY = 4  # another sender is active: this one is refused (body: text)
    REFUSED = 5  # the session cannot go on (body: text, e.g. the model does not match)
    UDP_SOURCE = 6  # sender -> receiver: datagrams will come from this port (body: uint16)
    END = 7  # sender -> receiver over the UDP side channel: the end marker's bytes
    BYE = 8  # receiver -> sender: end marker received (body: frames the session gives, as text)
    KEY_PICTURE = 9  # receiver -> sender: a conventional picture was lost; start a new key frame
    # Enrolment (a sender with no model yet: `codec.live.enrol_wire`), before the stream header:
    ENROL = 10  # sender -> receiver, instead of a stream header: frame size and rate, enrolment length
    ENROL_PICTURE = 11  # sender -> receiver: (a piece of) one frame's conventional picture
    MODEL_OFFER = 12  # sender -> receiver: the trained model's fingerprint and size; MODEL_PART follow
    MODEL_PART = 13  # sender -> receiver: the model's bytes from an offset
    ENROL_DONE = 14  # sender -> receiver: the model is sent; the stream header follows (body: frames so far)
    ENROL_STATUS = 15  # sender -> receiver: what enrolment is doing (text: "training"), also a keep-alive
    ENROL_FAILED = 16  # sender -> receiver: enrolment cannot finish (text: why); the connection closes
    APPEARANCE_RESET = 17  # receiver -> sender: the appearance state was lost; restart it (body: epoch held, text)


ENROL_KINDS = frozenset({ControlKind.ENROL_PICTURE, ControlKind.MODEL_PART})
"""Kinds whose body may be longer than MAX_CONTROL_BODY (up to MAX_ENROL_BODY): pictures and model
bytes in the enrolment phase."""
MAX_ENROL_BODY = 65535
"""Largest body of an ENROL_KINDS message (bytes: the length field's limit)."""


def control_body_limit(kind: int) -> int:
    """Largest body a control message of ``kind`` may have (bytes)."""
    return MAX_ENROL_BODY if kind in ENROL_KINDS else MAX_CONTROL_BODY


@dataclass(frozen=True)
class ControlMessage:
    """One control message; ``text`` is the body decoded as UTF-8."""

    kind: ControlKind
    body: bytes = b""

    @property
    def text(self) -> str:
        return self.body.decode("utf-8", "replace")


def encode_control(kind: ControlKind, body: bytes | str = b"") -> bytes:
    """Serialise a control message (see the module docstring)."""
    if isinstance(body, str):
        body = body.encode("utf-8")[:MAX_CONTROL_BODY]
    if len(body) > control_body_limit(kind):
        raise TransportError(f"control message body of {len(body)} bytes exceeds {control_body_limit(kind)}")
    data = CONTROL_SYNC + bytes([int(kind)]) + len(body).to_bytes(2, "big") + bytes(body)
    return data + crc16(data).to_bytes(2, "big")


class ControlParser:
    """Incremental parser of a control channel: ``feed(bytes) -> [ControlMessage]``.

    Strict: a control channel carries nothing else, so a bad sync, kind, length or CRC raises
    TransportError (the peer is confused or hostile; the session is dropped). The buffer never
    holds more than one message (<= MAX_ENROL_BODY + 7 bytes) plus what one feed brought.

    ``stop_at``: kinds after which the channel carries something else (ENROL_DONE: the stream
    header follows); parsing stops there and `rest` gives the bytes after it.
    """

    def __init__(self, stop_at: frozenset[ControlKind] = frozenset()) -> None:
        self._buf = bytearray()
        self.queue: list[ControlMessage] = []
        """Messages parsed but not yet taken by ``recv_control``."""
        self.stop_at = stop_at
        self.stopped = False

    def rest(self) -> bytes:
        """The bytes after a ``stop_at`` message (what the channel carries next); empties the buffer."""
        rest, self._buf = bytes(self._buf), bytearray()
        return rest

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[ControlMessage]:
        """Add received bytes; returns the messages they completed, in order."""
        self._buf += data
        out = []
        while len(self._buf) >= 5 and not self.stopped:
            if bytes(self._buf[:2]) != CONTROL_SYNC:
                got = bytes(self._buf[:4]).hex()
                raise TransportError(f"control channel: expected a control message, got bytes {got}")
            kind = self._buf[2]
            if kind not in ControlKind._value2member_map_:
                raise TransportError(f"control channel: unknown message kind {kind}")
            n = int.from_bytes(self._buf[3:5], "big")
            if n > control_body_limit(kind):
                raise TransportError(f"control channel: body length {n} exceeds {control_body_limit(kind)}")
            if len(self._buf) < 5 + n + 2:
                break
            data = bytes(self._buf[: 5 + n])
            if crc16(data) != int.from_bytes(self._buf[5 + n : 7 + n], "big"):
                raise TransportError("control channel: CRC mismatch")
            out.append(ControlMessage(ControlKind(kind), data[5:]))
            del self._buf[: 7 + n]
            self.stopped = out[-1].kind in self.stop_at
        return out


def recv_control(sock: socket.socket, parser: ControlParser, timeout: float, what: str = "peer") -> ControlMessage:
    """Block (at most ``timeout`` seconds in all) until one control message arrives; returns it.

    Messages beyond the first stay in ``parser.queue`` for the next call.
    """
    deadline = time.monotonic() + timeout
    pending = parser.queue
    while not pending:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TransportError(f"{what} sent no answer within {timeout:g} s")
        sock.settimeout(left)
        try:
            data = sock.recv(MAX_CONTROL_BODY + 7)
        except TimeoutError:
            raise TransportError(f"{what} sent no answer within {timeout:g} s") from None
        except OSError as exc:
            raise TransportError(f"{what}: {describe_socket_error(exc)}") from None
        if not data:
            raise TransportError(f"{what} closed the connection")
        pending += parser.feed(data)
    return pending.pop(0)


def describe_socket_error(exc: OSError) -> str:
    """One line for a socket error, without the errno noise."""
    names = {
        errno.ECONNREFUSED: "connection refused (nothing listens there)",
        errno.ECONNRESET: "connection reset by the peer",
        errno.EPIPE: "the peer closed the connection",
        errno.EADDRINUSE: "address already in use",
        errno.EADDRNOTAVAIL: "address not available on this machine",
        errno.EACCES: "permission denied",
        errno.EHOSTUNREACH: "host unreachable",
        errno.ENETUNREACH: "network unreachable",
    }
    if isinstance(exc, socket.timeout):
        return "timed out"
    if isinstance(exc, socket.gaierror):
        return f"unknown host ({exc.strerror})"
    return names.get(exc.errno or -1, exc.strerror or type(exc).__name__)


# ------------------------------------------------------------------------------------------ sockets
def listen_tcp(host: str, port: int, backlog: int = 8) -> socket.socket:
    """A listening TCP socket on (host, port); port 0 picks a free one (see ``getsockname``)."""
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        sock = socket.socket(family, socket.SOCK_STREAM)
    except OSError as exc:
        raise TransportError(f"cannot listen on {host}:{port}: {describe_socket_error(exc)}") from None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(backlog)
    except OSError as exc:
        sock.close()
        raise TransportError(f"cannot listen on {host}:{port}: {describe_socket_error(exc)}") from None
    return sock


def _udp_socket(host: str, port: int, *, bind: bool) -> socket.socket:
    """A UDP socket for (host, port): bound to it (receiving) or connected to it (sending); any OS
    error becomes one TransportError line and the half-made socket is closed."""
    sock = None
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        (sock.bind if bind else sock.connect)((host, port))
    except OSError as exc:
        if sock is not None:
            sock.close()
        what = "receive UDP on" if bind else "send UDP to"
        raise TransportError(f"cannot {what} {host}:{port}: {describe_socket_error(exc)}") from None
    return sock


def bind_udp(host: str, port: int) -> socket.socket:
    """A UDP socket bound to (host, port), for receiving datagrams."""
    return _udp_socket(host, port, bind=True)


def listen_tcp_and_udp(host: str, port: int, attempts: int = 20, *,
                       backlog: int = 8) -> tuple[socket.socket, socket.socket]:
    """A listening TCP socket and a UDP socket on the same port (port 0: a free pair is found)."""
    last: TransportError | None = None
    for _ in range(attempts if port == 0 else 1):
        tcp = listen_tcp(host, port, backlog)
        try:
            return tcp, bind_udp(host, tcp.getsockname()[1])
        except TransportError as exc:
            tcp.close()
            last = exc
    raise last  # type: ignore[misc]


def connect_tcp(host: str, port: int, timeout: float) -> socket.socket:
    """Connect (within ``timeout`` seconds); TCP_NODELAY so each packet leaves at once."""
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise TransportError(f"cannot connect to {host}:{port}: {describe_socket_error(exc)}") from None
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def connect_udp(host: str, port: int) -> socket.socket:
    """A UDP socket connected to (host, port): ``send`` needs no address, and an ICMP "port
    unreachable" surfaces as ConnectionRefusedError on a later send."""
    return _udp_socket(host, port, bind=False)


# ------------------------------------------------------------------------------------------- sinks
def item_kind(data: bytes) -> str:
    """Which stream item a StreamWriter write is: "header", "model", "packet", "layer", "end" or "?"."""
    head = bytes(data[:4])
    if head == MAGIC:
        return "header"
    return item_kind_of(head[:2]) or "?"


class TcpSink:
    """File-like sink for ``StreamWriter`` over a connected TCP socket: every write is sent whole
    at once (the writer writes one item per call). Counts packets and bytes for the figures.

    ``seal`` (item bytes -> bytes on the wire), when set, transforms every item first (a keyed
    call: ``codec.live.sealing``); ``bytes_sent`` counts what went on the wire."""

    def __init__(self, sock: socket.socket, timeout: float = DEFAULT_TIMEOUT_S):
        self.sock = sock
        self.timeout = timeout
        self.bytes_sent = 0
        self.packets_sent = 0
        self.seal: Callable[[bytes], bytes] | None = None

    def write(self, data: bytes) -> int:
        self.sock.settimeout(self.timeout)
        wire = self.seal(data) if self.seal is not None else data
        try:
            self.sock.sendall(wire)
        except TimeoutError:
            raise TransportError(f"receiver accepted no data for {self.timeout:g} s") from None
        except OSError as exc:
            raise TransportError(f"receiver: {describe_socket_error(exc)}") from None
        self.bytes_sent += len(wire)
        self.packets_sent += item_kind(data) == "packet"
        return len(data)

    def flush(self) -> None:
        """Nothing is buffered: ``write`` already sent it."""


FRAGMENT_SYNC = b"\xa5\x46"
"""Starts a fragment datagram ("F"): a piece of a layer item too long for one datagram (UDP only,
never in a file)."""
FRAGMENT_HEAD_BYTES = 2 + 2 + 1 + 1
FRAGMENT_BYTES = MAX_DATAGRAM_BYTES - FRAGMENT_HEAD_BYTES - 2
"""Item bytes per fragment datagram."""
MAX_FRAGMENTS = 255
"""Most fragments of one item (255 x 1226 bytes: room for the largest layer item, 256 KiB)."""
MAX_REASSEMBLING = 4
"""Items a receiver reassembles at once; a fifth drops the oldest (its pieces were lost)."""


def fragment_datagrams(data: bytes, message: int) -> list[bytes]:
    """A (sealed) layer item longer than a datagram as fragment datagrams::

        0   2  sync A5 46
        2   2  message number (uint16 big-endian: the sender's count of fragmented items, wrapping)
        4   1  fragment index (0..count - 1)
        5   1  fragment count (2..MAX_FRAGMENTS)
        6   n  the item's bytes from index * FRAGMENT_BYTES on (n <= FRAGMENT_BYTES)
            2  CRC-16/CCITT-FALSE over sync .. bytes

    The item inside keeps its own CRC (and, in a keyed call, its tag): a fragment's CRC only
    keeps stray bytes out of the reassembly."""
    count = -(-len(data) // FRAGMENT_BYTES)
    if count > MAX_FRAGMENTS:
        raise TransportError(f"item of {len(data)} bytes needs more than {MAX_FRAGMENTS} datagrams")
    out = []
    for index in range(count):
        body = (FRAGMENT_SYNC + (message % 65536).to_bytes(2, "big") + bytes([index, count])
                + data[index * FRAGMENT_BYTES:(index + 1) * FRAGMENT_BYTES])
        out.append(body + crc16(body).to_bytes(2, "big"))
    return out


class Reassembler:
    """Fragment datagrams -> the items they carry: ``add(datagram)`` returns the item's bytes once
    its last fragment arrived, else None; ``damaged`` counts fragments refused (bad CRC, fields or
    size) and ``abandoned`` the items dropped unfinished (at most MAX_REASSEMBLING are held, so
    memory stays under MAX_REASSEMBLING x MAX_FRAGMENTS x FRAGMENT_BYTES)."""

    def __init__(self) -> None:
        self._parts: dict[int, dict[int, bytes]] = {}
        self._counts: dict[int, int] = {}
        self.damaged = 0
        self.abandoned = 0

    def add(self, data: bytes) -> bytes | None:
        n = len(data)
        if (n < FRAGMENT_HEAD_BYTES + 3 or n > MAX_DATAGRAM_BYTES or bytes(data[:2]) != FRAGMENT_SYNC
                or crc16(bytes(data[:-2])) != int.from_bytes(data[-2:], "big")):
            self.damaged += 1
            return None
        message, index, count = int.from_bytes(data[2:4], "big"), data[4], data[5]
        if not 2 <= count <= MAX_FRAGMENTS or index >= count or self._counts.get(message, count) != count:
            self.damaged += 1
            return None
        if message not in self._parts:
            if len(self._parts) >= MAX_REASSEMBLING:
                oldest = next(iter(self._parts))
                del self._parts[oldest], self._counts[oldest]
                self.abandoned += 1
            self._parts[message], self._counts[message] = {}, count
        parts = self._parts[message]
        parts[index] = bytes(data[FRAGMENT_HEAD_BYTES:-2])
        if len(parts) < count:
            return None
        del self._parts[message], self._counts[message]
        return b"".join(parts[i] for i in range(count))


class DatagramSink:
    """File-like sink for ``StreamWriter`` in a UDP session: header and model chunks go over the
    TCP side channel, each packet and the end marker as one datagram.

    ``drop`` (0..1) drops that fraction of datagrams at random, from a ``random.Random(seed)``, to
    measure loss concealment reproducibly. Datagrams longer than MAX_DATAGRAM_BYTES are refused
    (the live encoder splits packets before that), except layer items: one longer than a
    datagram goes as fragment datagrams (`fragment_datagrams`), each dropped or sent on its own.
    ``seal``, when set, transforms every item (a keyed call; a layer item is sealed whole, then
    split). ``packets_dropped`` counts the dropped datagrams that held a packet (the end
    marker's datagram is also sent inside an END control message, so it is never lost);
    ``layer_datagrams_dropped`` the dropped ones that held a layer item or a piece of one.
    """

    def __init__(self, udp: socket.socket, side: TcpSink, *, drop: float = 0.0, seed: int = 0):
        if not 0.0 <= drop < 1.0:
            raise TransportError(f"drop fraction {drop} outside [0, 1)")
        self.udp = udp
        self.side = side
        self.drop = float(drop)
        self._rng = random.Random(seed)
        self.datagrams_sent = 0
        self.datagrams_dropped = 0
        self.packets_dropped = 0
        self.bytes_sent = 0
        self.end_marker: bytes | None = None
        self.seal: Callable[[bytes], bytes] | None = None
        self.layer_datagrams_dropped = 0
        self.items_fragmented = 0
        """Layer items sent as fragment datagrams (too long for one)."""

    def write(self, data: bytes) -> int:
        kind = item_kind(data)
        if kind in ("header", "model"):
            return self.side.write(data)
        wire = self.seal(data) if self.seal is not None else data
        if kind == "layer" and len(wire) > MAX_DATAGRAM_BYTES:
            self.items_fragmented += 1
            for piece in fragment_datagrams(wire, self.items_fragmented - 1):
                self._send(piece, kind)
            return len(data)
        if len(wire) > MAX_DATAGRAM_BYTES:
            raise TransportError(f"{kind} of {len(wire)} bytes does not fit a {MAX_DATAGRAM_BYTES}-byte datagram")
        if kind == "end":
            self.end_marker = bytes(data)
        self._send(wire, kind)
        return len(data)

    def _send(self, wire: bytes, kind: str) -> None:
        if self.drop and self._rng.random() < self.drop:
            self.datagrams_dropped += 1
            self.packets_dropped += kind == "packet"
            self.layer_datagrams_dropped += kind == "layer"
            return
        try:
            self.udp.send(wire)
        except OSError as exc:
            raise TransportError(f"receiver: {describe_socket_error(exc)}") from None
        self.datagrams_sent += 1
        self.bytes_sent += len(wire)

    def flush(self) -> None:
        """Nothing is buffered."""


# ------------------------------------------------------------------------------------ datagrams in
@dataclass(frozen=True)
class Datagram:
    """What one received datagram held: a Packet or EndMarker, or ``None`` with a ``reason``."""

    item: Packet | EndMarker | LayerItem | None
    size: int
    reason: str = ""


def parse_datagram(data: bytes, header: StreamHeader, offset: int = 0, *,
                   max_bytes: int = MAX_DATAGRAM_BYTES) -> Datagram:
    """Parse one datagram as exactly one packet, layer item or end marker (anything else is
    rejected); ``max_bytes``: a layer item reassembled from fragments may be longer than a datagram.

    Never raises on bad input: oversize, truncated, garbage, bad CRC, trailing bytes and model
    chunks (which belong on the side channel) all come back as ``item=None`` with a reason.
    """
    n = len(data)
    if n > max_bytes:
        return Datagram(None, n, f"datagram of {n} bytes exceeds {max_bytes}")
    view = memoryview(bytes(data))
    try:
        item = parse_item(view, 0, header, offset)
    except IncompleteError:
        return Datagram(None, n, "truncated datagram")
    except InvalidItemError as bad:
        return Datagram(None, n, bad.reason)
    if isinstance(item, ModelChunk):
        return Datagram(None, n, "model chunk in a datagram (models go over the side channel)")
    if n > MAX_DATAGRAM_BYTES and not isinstance(item, LayerItem):
        return Datagram(None, n, f"datagram of {n} bytes exceeds {MAX_DATAGRAM_BYTES}")
    if item.size != n:
        return Datagram(None, n, f"{n - item.size} bytes after the item in the datagram")
    return Datagram(item, n)


class SequenceTracker:
    """Orders datagram packets: detects losses by sequence number, drops late and duplicate ones,
    and fills in a packet's first frame index when the sender left it out.

    ``accept(packet) -> (packet or None, lost)``: ``lost`` is how many packets the sequence
    numbers say went missing just before this one; ``None`` means late or duplicate (dropped).
    Sequence numbers are 8-bit: a jump of 1..127 ahead is a loss, anything else counts as late.
    Frame indices, when present, decide: a packet that starts before frames already placed is late.
    """

    def __init__(self) -> None:
        self.expected: int | None = None
        self.next_frame: int | None = None
        self.lost = 0
        self.late = 0

    def accept(self, pkt: Packet) -> tuple[Packet | None, int]:
        lost = 0
        if self.expected is not None:
            ahead = (pkt.seq - self.expected) % 256
            if ahead >= 128 or (pkt.has_index and self.next_frame is not None and pkt.first_frame < self.next_frame):
                self.late += 1
                return None, 0
            lost = ahead
        first = pkt.first_frame if pkt.has_index else (self.next_frame if lost == 0 else None)
        self.expected = (pkt.seq + 1) % 256
        self.next_frame = None if first is None else first + pkt.n_frames
        self.lost += lost
        return dataclasses.replace(pkt, first_frame=first), lost
