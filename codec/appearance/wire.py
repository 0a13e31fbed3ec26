"""The appearance layer's bytes: a setup item once, then one item per frame that carries an update.

Both ride in the stream as layer items (`bitstream` layer id APPEARANCE) beside the parameter
packets. The bitstream frames, checks and counts them; this module says what their payloads mean.

Setup (frame 0, first byte ``SETUP``)::

    SETUP | step code (1) | max slots (1) | max entries (varint) | match code (1)
    | codec header length (varint) | codec header | [the frame's update, if any]

Update (one frame)::

    kind (1: bit 0 correction, bit 1 innovation) | version (varint: updates applied before it)
    | width (1: components the correction covers) | correction length (varint) | correction
    | innovation (the rest)

``version`` lets a decoder see that it missed an update (a lost or damaged item): it then stops
applying updates, shows SADM's face, and says so once (`--strict`: an error), so it never drifts
away from the encoder's state.
"""

from __future__ import annotations

from dataclasses import dataclass

from bitstream.errors import BitstreamError
from bitstream.varint import decode_varint, encode_varint
from codec.appearance.state import StateLimits
from codec.errors import SadmError

SETUP = 0x80
RESET = 0x81
"""First byte of a reset: a live sender's new state from empty (`Reset`), before its setup."""
MAX_EPOCH = (1 << 21) - 1
KIND_CORRECTION, KIND_INNOVATION = 1, 2
MAX_WIDTH = 255
STEP_UNITS = 256
"""The correction step is carried in 1/256 texture sigma (1..255)."""
MATCH_UNITS = 16
"""The memory match distance is carried in 1/16 shape sigma (1..255)."""


class AppearanceWireError(SadmError):
    """An appearance item whose bytes do not parse (the layer then stops, or `--strict` fails)."""


@dataclass(frozen=True)
class Setup:
    """What both ends need to run the same layer: correction step (texture sigmas), state limits,
    and the innovation codec's header (`codec.appearance.innovation`)."""

    step_sigmas: float
    limits: StateLimits
    codec_header: bytes = b""

    def encode(self) -> bytes:
        step = round(self.step_sigmas * STEP_UNITS)
        match = round(self.limits.match_sigmas * MATCH_UNITS)
        if not (1 <= step <= 255 and 1 <= match <= 255 and 1 <= self.limits.max_slots <= 255):
            raise ValueError(f"appearance setup out of range: step {step}, match {match}, "
                             f"slots {self.limits.max_slots}")
        return (bytes([SETUP, step, self.limits.max_slots]) + encode_varint(self.limits.max_entries, 3)
                + bytes([match]) + encode_varint(len(self.codec_header), 3) + self.codec_header)

    @classmethod
    def decode(cls, data: bytes, where: str) -> Setup:
        return cls.parse(data, where)[0]

    @classmethod
    def parse(cls, data: bytes, where: str) -> tuple[Setup, bytes]:
        """The setup at the start of ``data`` and the bytes after it (the frame's update, if any)."""
        try:
            if len(data) < 5 or data[0] != SETUP:
                raise BitstreamError("not a setup item")
            step, slots = data[1], data[2]
            entries, pos = decode_varint(data, 3, max_bytes=3)
            match = data[pos]
            length, pos = decode_varint(data, pos + 1, max_bytes=3)
            if not step or not slots or not match or not 1 <= entries <= 1 << 16 or pos + length > len(data):
                raise BitstreamError("field out of range")
            setup = cls(step / STEP_UNITS, StateLimits(max_slots=slots, max_entries=entries,
                                                      match_sigmas=match / MATCH_UNITS), bytes(data[pos:pos + length]))
            return setup, bytes(data[pos + length:])
        except (BitstreamError, IndexError) as exc:
            raise AppearanceWireError(f"{where}: appearance setup does not parse ({exc})") from None


@dataclass(frozen=True)
class Reset:
    """A live sender began a new state from empty (a receiver that lost an update asked for it):
    ``epoch`` counts the states of the call (the first, with the plain `Setup`, is 0), ``offset``
    the frame, within the item's packet, the new state starts at. A `Setup` follows; the item's
    entries before ``offset`` still belong to the state before. Only live calls send it::

        RESET | epoch (varint) | offset (varint) | Setup ...
    """

    epoch: int
    offset: int = 0

    def encode(self) -> bytes:
        if not 1 <= self.epoch <= MAX_EPOCH or not 0 <= self.offset < 1 << 14:
            raise ValueError(f"appearance reset out of range: epoch {self.epoch}, offset {self.offset}")
        return bytes([RESET]) + encode_varint(self.epoch, 3) + encode_varint(self.offset, 2)

    @classmethod
    def parse(cls, data: bytes, where: str) -> tuple[Reset, bytes]:
        """The reset at the start of ``data`` and the bytes after it (its setup, then entries)."""
        try:
            if len(data) < 3 or data[0] != RESET:
                raise BitstreamError("not a reset")
            epoch, pos = decode_varint(data, 1, max_bytes=3)
            offset, pos = decode_varint(data, pos, max_bytes=2)
            if not epoch:
                raise BitstreamError("epoch 0")
            return cls(epoch, offset), bytes(data[pos:])
        except (BitstreamError, IndexError) as exc:
            raise AppearanceWireError(f"{where}: appearance reset does not parse ({exc})") from None


@dataclass(frozen=True)
class UpdateBytes:
    """One frame's update as sent: state version before it, the correction's coded bytes and the
    width it covers (0: none), the innovation's bytes (empty: none)."""

    version: int
    width: int = 0
    correction: bytes = b""
    innovation: bytes = b""

    def encode(self) -> bytes:
        kind = (KIND_CORRECTION if self.correction else 0) | (KIND_INNOVATION if self.innovation else 0)
        if not kind:
            raise ValueError("an update carries a correction, an innovation or both")
        if not 0 <= self.width <= MAX_WIDTH:
            raise ValueError(f"correction width {self.width} outside 0..{MAX_WIDTH}")
        return (bytes([kind]) + encode_varint(self.version, 5) + bytes([self.width])
                + encode_varint(len(self.correction), 3) + self.correction + self.innovation)

    @classmethod
    def decode(cls, data: bytes, where: str) -> UpdateBytes:
        try:
            if not data or data[0] & ~(KIND_CORRECTION | KIND_INNOVATION) or not data[0]:
                raise BitstreamError("bad kind byte")
            kind = data[0]
            version, pos = decode_varint(data, 1, max_bytes=5)
            width = data[pos]
            length, pos = decode_varint(data, pos + 1, max_bytes=3)
            correction, innovation = bytes(data[pos:pos + length]), bytes(data[pos + length:])
            if len(correction) != length or bool(kind & KIND_CORRECTION) != bool(length) \
                    or bool(kind & KIND_INNOVATION) != bool(innovation):
                raise BitstreamError("lengths do not match the kind")
            return cls(version, width, correction, innovation)
        except (BitstreamError, IndexError) as exc:
            raise AppearanceWireError(f"{where}: appearance update does not parse ({exc})") from None
