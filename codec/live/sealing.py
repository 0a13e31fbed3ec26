"""Sealed items: every packet, model chunk, layer item, header, end marker and control message of
a keyed call encrypted and authenticated with ChaCha20-Poly1305 (`cryptography`), 16 bytes more
per item.

A sealed item is the plain item with its payload (packet payload, model chunk bytes, layer
payload, control body) encrypted, its CRC recomputed over the encrypted bytes (so the framing
still parses), and the 16-byte Poly1305 tag after it. The fields in front of the payload (sync, sequence number, frame
index, frame count, timestamp, length) stay in the clear as associated data: authenticated, not
hidden, as RTP headers are in SRTP. The header (authenticated, in the clear: it holds no picture)
and the end marker have no payload; only their tag is added.

Nonces (96 bits) are never sent, so a packet costs exactly the tag, 16 bytes:

- TCP, each direction: the item's position in the connection (0, 1, 2, ...): TCP delivers in
  order, so both ends count the same; a replayed, dropped or reordered item fails its tag.
- UDP: the packet's first frame index, which every datagram carries (``index_every_packet``)
  and which never repeats within a session; the end marker has a nonce of its own, and a layer
  item its layer id and frame index (a live sender writes at most one item per layer and frame).
  `ReplayWindow` refuses a frame index seen before or older than the window (per layer for layer
  items), before any decryption. A layer item too long for a datagram is sealed whole, then split
  (`bitstream.transport.fragment_datagrams`), and opened once reassembled.

Every session has fresh keys (`codec.live.keys.session_keys`), one per direction and channel, so
a counter or frame index never meets the same key twice. A receiver drops anything whose tag
fails without a reply and before any decoding: the cost of a forged item is one parse and one
Poly1305 check.
"""

from __future__ import annotations

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from bitstream.checksum import crc16, crc32
from bitstream.errors import BitstreamError
from bitstream.format import (
    MAGIC,
    EndMarker,
    IncompleteError,
    InvalidItemError,
    LayerItem,
    ModelChunk,
    Packet,
    StreamHeader,
    parse_header,
    parse_item,
)
from bitstream.transport import CONTROL_SYNC, ControlMessage, ControlParser, TransportError, control_body_limit
from codec.live.keys import AuthError

TAG_BYTES = 16
"""What sealing adds to every item (bytes): the Poly1305 tag; the nonce is implicit."""
REPLAY_WINDOW_FRAMES = 4096
"""How far behind the newest frame index a datagram may be (frames) and still be accepted once."""
_UDP_PACKET, _UDP_END, _UDP_LAYER = b"\x01", b"\x02", b"\x03"


def _span(data: bytes | bytearray | memoryview, header: StreamHeader | None) -> tuple[int, int, int]:
    """(end of the clear fields, end of the payload, size) of the item at the start of ``data``;
    between the payload and the size lies its CRC. Raises IncompleteError, or AuthError for bytes
    that are no item."""
    if len(data) < 2:
        raise IncompleteError(2)
    if bytes(data[:2]) == CONTROL_SYNC:
        if len(data) < 5:
            raise IncompleteError(5)
        n = int.from_bytes(data[3:5], "big")
        if n > control_body_limit(data[2]):
            raise AuthError("control body too long")
        if len(data) < 7 + n:
            raise IncompleteError(7 + n)
        return 5, 5 + n, 7 + n
    try:
        if header is None:
            if len(data) < 4:
                raise IncompleteError(4)
            if bytes(data[:4]) != MAGIC:
                raise AuthError("expected a stream header")
            size = parse_header(data).size
            return size, size, size
        item = parse_item(memoryview(data), 0, header, 0)
    except InvalidItemError as bad:
        raise AuthError(bad.reason) from None
    except BitstreamError as exc:
        raise AuthError(str(exc)) from None
    if isinstance(item, Packet):
        return item.size - 2 - len(item.payload), item.size - 2, item.size
    if isinstance(item, ModelChunk):
        return item.size - 4 - len(item.data), item.size - 4, item.size
    if isinstance(item, LayerItem):
        return item.size - 4 - len(item.payload), item.size - 4, item.size
    return item.size - 2, item.size - 2, item.size


def _with_crc(body: bytes, crc_bytes: int) -> bytes:
    if crc_bytes == 0:
        return body
    value = crc16(body) if crc_bytes == 2 else crc32(body)
    return body + value.to_bytes(crc_bytes, "big")


def seal_item(aead: ChaCha20Poly1305, nonce: bytes, data: bytes, span: tuple[int, int, int]) -> bytes:
    """The sealed form of the plain item ``data`` (see the module docstring)."""
    clear, end, size = span
    sealed = aead.encrypt(nonce, bytes(data[clear:end]), bytes(data[:clear]))
    body = bytes(data[:clear]) + sealed[:-TAG_BYTES]
    return _with_crc(body, size - end) + sealed[-TAG_BYTES:]


def open_item(aead: ChaCha20Poly1305, nonce: bytes, sealed: bytes, span: tuple[int, int, int]) -> bytes:
    """The plain item of ``sealed`` (the item's ``span``, then its tag); AuthError if it does not
    authenticate."""
    clear, end, size = span
    try:
        plain = aead.decrypt(nonce, bytes(sealed[clear:end]) + bytes(sealed[size:]), bytes(sealed[:clear]))
    except InvalidTag:
        raise AuthError("item not authenticated") from None
    return _with_crc(bytes(sealed[:clear]) + plain, size - end)


def _counter_nonce(n: int) -> bytes:
    return n.to_bytes(12, "big")


class TcpSealer:
    """Seals what one end writes on a TCP connection, item by item (nonce: the item's position)."""

    def __init__(self, key: bytes):
        self.key = key
        self.aead = ChaCha20Poly1305(key)
        self.count = 0
        self.header: StreamHeader | None = None

    def seal(self, data: bytes) -> bytes:
        span = _span(data, self.header)
        if self.header is None and bytes(data[:4]) == MAGIC:
            self.header = parse_header(data)
        out = seal_item(self.aead, _counter_nonce(self.count), data, span)
        self.count += 1
        return out


class TcpOpener:
    """Opens what the other end sealed with `TcpSealer`: ``feed(bytes) -> plain bytes`` (whole
    items only). At the first item that does not authenticate ``failed`` is set and the items
    before it are returned; a failed opener raises AuthError on any further feed."""

    def __init__(self, key: bytes):
        self.aead = ChaCha20Poly1305(key)
        self.count = 0
        self.header: StreamHeader | None = None
        self.failed = False
        self._buf = bytearray()

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> bytes:
        if self.failed:
            raise AuthError("the connection already failed to authenticate")
        self._buf += data
        buf, pos = bytes(self._buf), 0
        out = bytearray()
        while pos < len(buf):
            view = memoryview(buf)[pos:]
            try:
                span = _span(view, self.header)
                size = span[2]
                if len(view) < size + TAG_BYTES:
                    break
                plain = open_item(self.aead, _counter_nonce(self.count), view[: size + TAG_BYTES], span)
            except IncompleteError:
                break
            except AuthError:
                self.failed = True
                pos = len(buf)
                break
            self.count += 1
            pos += size + TAG_BYTES
            if self.header is None and plain[:4] == MAGIC:
                self.header = parse_header(plain)
            out += plain
        del self._buf[:pos]
        return bytes(out)


class SealedControlParser:
    """`ControlParser` for a sealed control channel (the receiver's answers in a keyed call)."""

    def __init__(self, key: bytes):
        self.opener = TcpOpener(key)
        self.inner = ControlParser()
        self.queue: list[ControlMessage] = []

    def feed(self, data: bytes | bytearray | memoryview) -> list[ControlMessage]:
        try:
            messages = self.inner.feed(self.opener.feed(data))
        except AuthError:
            messages = []
        if self.opener.failed and not messages:
            raise TransportError("the answer is not authenticated (the receiver does not hold this key)")
        return messages


class ReplayWindow:
    """Accepts each frame index once, and none older than REPLAY_WINDOW_FRAMES behind the newest."""

    def __init__(self, frames: int = REPLAY_WINDOW_FRAMES):
        self.frames = frames
        self.newest = -1
        self.seen: set[int] = set()

    def fresh(self, index: int) -> bool:
        if index > self.newest:
            return True
        return self.newest - index < self.frames and index not in self.seen

    def mark(self, index: int) -> None:
        self.seen.add(index)
        if index > self.newest:
            self.newest = index
        if len(self.seen) > 2 * self.frames:
            self.seen = {i for i in self.seen if self.newest - i < self.frames}


def _udp_nonce(item: Packet | EndMarker | LayerItem) -> bytes:
    if isinstance(item, EndMarker):
        return _UDP_END + bytes(11)
    if isinstance(item, LayerItem):
        return _UDP_LAYER + bytes([item.layer]) + bytes(2) + int(item.frame).to_bytes(8, "big")
    return _UDP_PACKET + bytes(3) + int(item.first_frame).to_bytes(8, "big")


class UdpSealer:
    """Seals the sender's datagrams (nonce: the packet's first frame index)."""

    def __init__(self, key: bytes, header: StreamHeader):
        self.aead = ChaCha20Poly1305(key)
        self.header = header

    def seal(self, data: bytes) -> bytes:
        item = parse_item(memoryview(data), 0, self.header, 0)
        if isinstance(item, ModelChunk) or (isinstance(item, Packet) and item.first_frame is None):
            raise TransportError("a keyed datagram must be a packet with its frame index, a layer item or the "
                                 "end marker")
        return seal_item(self.aead, _udp_nonce(item), data, _span(data, self.header))


class UdpOpener:
    """Opens the sender's datagrams: ``open(datagram) -> plain item bytes or None`` (forged,
    replayed, too old, or not one item: dropped without decryption where the framing tells)."""

    def __init__(self, key: bytes, header: StreamHeader):
        self.aead = ChaCha20Poly1305(key)
        self.header = header
        self.window = ReplayWindow()
        self.layer_windows: dict[int, ReplayWindow] = {}
        self.end_seen = False
        self.dropped = 0

    def _window_of(self, item: Packet | LayerItem) -> tuple[ReplayWindow, int]:
        if isinstance(item, LayerItem):
            return self.layer_windows.setdefault(item.layer, ReplayWindow()), item.frame
        return self.window, item.first_frame

    def _fresh(self, item: Packet | LayerItem) -> bool:
        window, index = self._window_of(item)
        return window.fresh(index)

    def open(self, data: bytes) -> bytes | None:
        body = data[:-TAG_BYTES]
        try:
            item = parse_item(memoryview(body), 0, self.header, 0)
        except (IncompleteError, InvalidItemError):
            item = None
        if (not isinstance(item, (Packet, EndMarker, LayerItem)) or item.size != len(body) or len(data) < TAG_BYTES
                or (isinstance(item, Packet) and item.first_frame is None)
                or (isinstance(item, (Packet, LayerItem)) and not self._fresh(item))
                or (isinstance(item, EndMarker) and self.end_seen)):
            self.dropped += 1
            return None
        try:
            plain = open_item(self.aead, _udp_nonce(item), data, _span(body, self.header))
        except AuthError:
            self.dropped += 1
            return None
        if isinstance(item, EndMarker):
            self.end_seen = True
        else:
            window, index = self._window_of(item)
            window.mark(index)
        return plain
