"""The keyed handshake on sockets: the sender's side (`sender_handshake`) and the receiver's
per-connection state (`KeyedInbound`); the messages and keys are `codec.live.keys`, the sealed
items `codec.live.sealing`."""

from __future__ import annotations

import socket
import time

from bitstream.transport import CONTROL_SYNC, ControlParser, TransportError, describe_socket_error
from codec.errors import SadmError
from codec.live.keys import (
    HELLO_BYTES,
    HELLO_MAGIC,
    HELLO_VERSION,
    AuthError,
    CallKey,
    SessionKeys,
    check_receiver_hello,
    check_sender_hello,
    receiver_hello,
    sender_hello,
    session_keys,
)
from codec.live.sealing import TcpOpener, TcpSealer


def _read_exactly(sock: socket.socket, n: int, deadline: float, what: str) -> bytes:
    data = b""
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TransportError(f"{what} sent no answer in time")
        sock.settimeout(left)
        try:
            chunk = sock.recv(n - len(data))
        except TimeoutError:
            raise TransportError(f"{what} sent no answer in time") from None
        except OSError as exc:
            raise TransportError(f"{what}: {describe_socket_error(exc)}") from None
        if not chunk:
            raise SadmError(f"{what} closed the connection at the keyed handshake: it does not hold this key")
        data += chunk
    return data


def sender_handshake(sock: socket.socket, key: CallKey, timeout: float, what: str) -> SessionKeys:
    """Send the sender's hello, check the receiver's, return the session keys. SadmError (one
    line) when the receiver does not hold the key or has none."""
    hello = sender_hello(key)
    try:
        sock.sendall(hello)
    except OSError as exc:
        raise TransportError(f"{what}: {describe_socket_error(exc)}") from None
    deadline = time.monotonic() + timeout
    head = _read_exactly(sock, 5, deadline, what)
    if head[:2] == CONTROL_SYNC:  # a receiver without --key answers in the clear
        rest = _read_exactly(sock, int.from_bytes(head[3:5], "big") + 2, deadline, what)
        messages = ControlParser().feed(head + rest)
        text = messages[0].text if messages else "an unexpected answer"
        raise SadmError(f"{what} refused the session: {text}")
    reply = head + _read_exactly(sock, HELLO_BYTES - 5, deadline, what)
    try:
        salt = check_receiver_hello(key, hello, reply)
    except AuthError:
        raise SadmError(f"{what} answered the keyed handshake without this key (not authenticated)") from None
    return session_keys(key, hello[5:5 + 16], salt)


class KeyedInbound:
    """What a keyed receiver reads on one connection: the sender's hello, then sealed items.

    ``feed(bytes) -> plain bytes``: AuthError when the hello is wrong (a plain stream, a wrong
    key); a forged or replayed item sets ``failed`` (the items before it are returned, then the
    caller drops the connection). ``reply`` holds the receiver's hello once the sender's is checked
    (the caller sends it); ``sealer`` seals the receiver's answers.
    """

    def __init__(self, key: CallKey):
        self.key = key
        self.keys: SessionKeys | None = None
        self.reply: bytes | None = None
        self.sealer: TcpSealer | None = None
        self._hello = bytearray()
        self._opener: TcpOpener | None = None

    @property
    def authenticated(self) -> bool:
        return self.keys is not None

    @property
    def failed(self) -> bool:
        return self._opener is not None and self._opener.failed

    def feed(self, data: bytes) -> bytes:
        if self.keys is None:
            take = HELLO_BYTES - len(self._hello)
            self._hello += data[:take]
            data = data[take:]
            expected = HELLO_MAGIC + bytes([HELLO_VERSION])
            if bytes(self._hello[:5]) != expected[: len(self._hello[:5])]:
                raise AuthError("not a keyed hello")
            if len(self._hello) < HELLO_BYTES:
                return b""
            hello = bytes(self._hello)
            sender_salt = check_sender_hello(self.key, hello)
            self.reply = receiver_hello(self.key, hello)
            self.keys = session_keys(self.key, sender_salt, self.reply[5:21])
            self._opener = TcpOpener(self.keys.sender_tcp)
            self.sealer = TcpSealer(self.keys.receiver_tcp)
        return self._opener.feed(data) if data else b""

    @property
    def buffered(self) -> int:
        return len(self._hello) if self._opener is None else self._opener.buffered
