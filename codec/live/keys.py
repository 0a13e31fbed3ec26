"""Pre-shared call keys and the keyed handshake: who may join a call, and the keys of one session.

A call key is 32 random bytes in a text file (``sadm stream keygen -o call.key``, mode 0600)::

    sadm-call-key 1 <64 hex digits>

Handshake of a keyed call, in the clear, before the stream header (each hello is 37 bytes)::

    sender -> receiver   "SADK" version(1) sender salt(16)   tag = HMAC-SHA256(hello key, ...)[:16]
    receiver -> sender   "SADK" version(1) receiver salt(16) tag = HMAC-SHA256(hello key, "r" sender
                         hello, receiver salt)[:16]

The receiver checks the sender's tag (one HMAC: cheap) before anything else and closes the
connection without a word if it fails; the sender checks the receiver's. Both salts are fresh
random per connection, so every session has its own keys (HKDF-SHA256 over the key, salt = both
salts): one per direction and channel (sender -> receiver on TCP, sender -> receiver on UDP,
receiver -> sender on TCP). A recorded session replayed to the receiver meets a new receiver
salt, so none of its sealed bytes authenticate (`codec.live.sealing`).
"""

from __future__ import annotations

import hashlib
import hmac
import os
from dataclasses import dataclass

from codec.errors import SadmError

KEY_BYTES = 32
KEY_LABEL = "sadm-call-key"
KEY_VERSION = 1
HELLO_MAGIC = b"SADK"
HELLO_VERSION = 1
SALT_BYTES = 16
HELLO_TAG_BYTES = 16
HELLO_BYTES = len(HELLO_MAGIC) + 1 + SALT_BYTES + HELLO_TAG_BYTES
"""Bytes of each hello (37)."""


class AuthError(Exception):
    """Bytes that do not authenticate: the receiver drops the peer without a reply."""


@dataclass(frozen=True)
class CallKey:
    """A pre-shared key (32 bytes) and where it came from (for messages)."""

    secret: bytes
    source: str = "key"

    @classmethod
    def generate(cls) -> CallKey:
        return cls(os.urandom(KEY_BYTES), "new key")

    def text(self) -> str:
        """The key file's contents."""
        return f"{KEY_LABEL} {KEY_VERSION} {self.secret.hex()}\n"

    @classmethod
    def load(cls, path: str) -> CallKey:
        """Read a key file; SadmError (one line) when it is missing or not a call key."""
        hint = f"make one with 'sadm stream keygen -o {path}'"
        try:
            with open(path, "rb") as handle:
                raw = handle.read(1024)
        except OSError as exc:
            raise SadmError(f"--key {path}: cannot read the key file ({exc.strerror}); {hint}") from None
        words = raw.decode("ascii", "replace").split()
        if len(words) != 3 or words[0] != KEY_LABEL or words[1] != str(KEY_VERSION) or len(words[2]) != 2 * KEY_BYTES:
            raise SadmError(f"--key {path}: not a sadm call key; {hint}")
        try:
            secret = bytes.fromhex(words[2])
        except ValueError:
            raise SadmError(f"--key {path}: not a sadm call key (bad hex digits); {hint}") from None
        return cls(secret, path)

    def save(self, path: str) -> None:
        """Write the key file, readable by its owner only (0600); never over an existing file."""
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            raise SadmError(f"{path}: the file exists; remove it first (a key is never overwritten)") from None
        except OSError as exc:
            raise SadmError(f"{path}: cannot write the key ({exc.strerror})") from None
        with os.fdopen(fd, "w") as handle:
            os.fchmod(handle.fileno(), 0o600)
            handle.write(self.text())

    def _hkdf(self, salt: bytes, info: bytes, length: int) -> bytes:
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.kdf.hkdf import HKDF

        return HKDF(algorithm=hashes.SHA256(), length=length, salt=salt, info=info).derive(self.secret)

    @property
    def hello_key(self) -> bytes:
        return self._hkdf(b"", b"sadm call v1 hello", 32)


@dataclass(frozen=True)
class SessionKeys:
    """The ChaCha20-Poly1305 keys of one session, by direction and channel (32 bytes each)."""

    sender_tcp: bytes
    sender_udp: bytes
    receiver_tcp: bytes


def _tag(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()[:HELLO_TAG_BYTES]


def _body(salt: bytes) -> bytes:
    return HELLO_MAGIC + bytes([HELLO_VERSION]) + salt


def sender_hello(key: CallKey, salt: bytes | None = None) -> bytes:
    """The sender's hello (a fresh salt unless given)."""
    body = _body(os.urandom(SALT_BYTES) if salt is None else salt)
    return body + _tag(key.hello_key, body)


def check_sender_hello(key: CallKey, hello: bytes) -> bytes:
    """The sender's salt, or AuthError."""
    if len(hello) != HELLO_BYTES or hello[:5] != HELLO_MAGIC + bytes([HELLO_VERSION]):
        raise AuthError("not a keyed hello")
    body, tag = hello[:-HELLO_TAG_BYTES], hello[-HELLO_TAG_BYTES:]
    if not hmac.compare_digest(tag, _tag(key.hello_key, body)):
        raise AuthError("hello not authenticated")
    return body[5:]


def receiver_hello(key: CallKey, sender: bytes, salt: bytes | None = None) -> bytes:
    """The receiver's answer to the sender's hello ``sender`` (already checked)."""
    body = _body(os.urandom(SALT_BYTES) if salt is None else salt)
    return body + _tag(key.hello_key, b"r" + sender + body)


def check_receiver_hello(key: CallKey, sender: bytes, hello: bytes) -> bytes:
    """The receiver's salt, or AuthError."""
    if len(hello) != HELLO_BYTES or hello[:5] != HELLO_MAGIC + bytes([HELLO_VERSION]):
        raise AuthError("not a keyed hello")
    body, tag = hello[:-HELLO_TAG_BYTES], hello[-HELLO_TAG_BYTES:]
    if not hmac.compare_digest(tag, _tag(key.hello_key, b"r" + sender + body)):
        raise AuthError("hello not authenticated")
    return body[5:]


def session_keys(key: CallKey, sender_salt: bytes, receiver_salt: bytes) -> SessionKeys:
    """Direction- and channel-separated keys of the session (HKDF-SHA256, both salts)."""
    raw = key._hkdf(sender_salt + receiver_salt, b"sadm call v1 session keys", 96)
    return SessionKeys(raw[:32], raw[32:64], raw[64:])
