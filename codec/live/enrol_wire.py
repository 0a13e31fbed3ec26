"""The enrolment phase's messages on the wire (issue 16 part 3): what a sender with no model yet
sends before its stream header, as control messages on the call's TCP connection
(`bitstream.transport.ControlKind` ENROL ... ENROL_FAILED; sealed like every other item in a keyed
call). Bodies, all integers big-endian::

    ENROL          u16 width, u16 height, u32 rate numerator, u32 rate denominator (frames/s),
                   u32 enrolment frames (the training window), u8 frames per packet of the stream
                   that follows, u8 flags (bit 0: frames are paced in real time)
    ENROL_PICTURE  u32 frame index, u8 flags (bit 0: the frame's last piece), the piece: the frame's
                   conventional entry (`codec.conventional.layer.framed_entry`: the first frame's
                   declares the segment) split into pieces of at most PICTURE_PIECE_BYTES
    MODEL_OFFER    u32 model bytes, then the 8-byte fingerprint the stream header will name
    MODEL_PART     u32 offset, then the model's bytes from there (parts come in order)
    ENROL_DONE     u32 frames sent during enrolment: the stream's frame 0 is the call's frame n
    ENROL_STATUS   text (what the sender is doing: "training"); ENROL_FAILED: text (why)

Every value is checked on arrival (`parse_*` raise TransportError with one line): the receiver
drops a sender whose messages do not parse, as it does for a bad stream header.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from bitstream.layout import MAX_MODEL_BYTES
from bitstream.transport import MAX_ENROL_BODY, ControlKind, TransportError, encode_control

PICTURE_PIECE_BYTES = MAX_ENROL_BODY - 5
"""Most bytes of a picture entry per ENROL_PICTURE message (the rest of the body is its head)."""
MAX_ENROL_FRAMES = 100_000
"""Most frames an enrolment may declare or send (an hour at 30 frames/s is far beyond any use)."""
MAX_PICTURE_BYTES = 4 * 1024 * 1024
"""Largest conventional picture accepted during enrolment (bytes, all its pieces)."""
FINGERPRINT_BYTES = 8


@dataclass(frozen=True)
class EnrolStart:
    """What an ENROL message says: the frames that will come and how."""

    width: int
    height: int
    fps: Fraction
    frames: int
    frames_per_packet: int
    paced: bool

    def encode(self) -> bytes:
        body = (self.width.to_bytes(2, "big") + self.height.to_bytes(2, "big")
                + self.fps.numerator.to_bytes(4, "big") + self.fps.denominator.to_bytes(4, "big")
                + self.frames.to_bytes(4, "big") + bytes([self.frames_per_packet, int(self.paced)]))
        return encode_control(ControlKind.ENROL, body)


def parse_start(body: bytes) -> EnrolStart:
    if len(body) != 18:
        raise TransportError(f"ENROL message of {len(body)} bytes, expected 18")
    width, height = int.from_bytes(body[0:2], "big"), int.from_bytes(body[2:4], "big")
    num, den = int.from_bytes(body[4:8], "big"), int.from_bytes(body[8:12], "big")
    frames, fpp, flags = int.from_bytes(body[12:16], "big"), body[16], body[17]
    if not (16 <= width <= 8192 and 16 <= height <= 8192 and width % 2 == 0 and height % 2 == 0):
        raise TransportError(f"ENROL: frame size {width}x{height} outside 16..8192 (even)")
    if num == 0 or den == 0 or not 1 <= num / den <= 240:
        raise TransportError(f"ENROL: frame rate {num}/{den} outside 1..240 frames/s")
    if not 1 <= frames <= MAX_ENROL_FRAMES or fpp == 0 or flags > 1:
        raise TransportError(f"ENROL: {frames} frames, {fpp} frames per packet, flags {flags}: out of range")
    return EnrolStart(width, height, Fraction(num, den), frames, fpp, bool(flags))


def picture_messages(index: int, entry: bytes) -> list[bytes]:
    """One frame's conventional entry as ENROL_PICTURE messages (one unless it is very large)."""
    pieces = [entry[k:k + PICTURE_PIECE_BYTES] for k in range(0, max(len(entry), 1), PICTURE_PIECE_BYTES)]
    return [encode_control(ControlKind.ENROL_PICTURE, index.to_bytes(4, "big") + bytes([k == len(pieces) - 1])
                           + piece) for k, piece in enumerate(pieces)]


def parse_picture(body: bytes) -> tuple[int, bool, bytes]:
    """(frame index, last piece, piece bytes) of an ENROL_PICTURE body."""
    if len(body) < 5 or body[4] > 1:
        raise TransportError("ENROL_PICTURE: malformed")
    return int.from_bytes(body[:4], "big"), bool(body[4]), bytes(body[5:])


def offer_message(size: int, fingerprint: bytes) -> bytes:
    return encode_control(ControlKind.MODEL_OFFER, size.to_bytes(4, "big") + fingerprint)


def parse_offer(body: bytes) -> tuple[int, bytes]:
    """(model bytes, fingerprint) of a MODEL_OFFER body."""
    if len(body) != 4 + FINGERPRINT_BYTES:
        raise TransportError(f"MODEL_OFFER of {len(body)} bytes, expected {4 + FINGERPRINT_BYTES}")
    size = int.from_bytes(body[:4], "big")
    if not 1 <= size <= MAX_MODEL_BYTES:
        raise TransportError(f"MODEL_OFFER: a model of {size} bytes (at most {MAX_MODEL_BYTES})")
    return size, bytes(body[4:])


def part_message(offset: int, data: bytes) -> bytes:
    return encode_control(ControlKind.MODEL_PART, offset.to_bytes(4, "big") + data)


def parse_part(body: bytes) -> tuple[int, bytes]:
    if len(body) < 5:
        raise TransportError("MODEL_PART: empty")
    return int.from_bytes(body[:4], "big"), bytes(body[4:])


def done_message(frames: int) -> bytes:
    return encode_control(ControlKind.ENROL_DONE, frames.to_bytes(4, "big"))


def parse_done(body: bytes) -> int:
    if len(body) != 4:
        raise TransportError("ENROL_DONE: malformed")
    return int.from_bytes(body, "big")
