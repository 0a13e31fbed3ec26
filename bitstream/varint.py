"""Bounded LEB128 varints (7 value bits per byte, high bit = "more bytes follow").

Every varint in the format has a maximum byte count, so a run of 0xFF bytes in garbage input can
never make the parser read or build a huge integer: it fails after ``max_bytes`` bytes.
"""

from __future__ import annotations

import construct as cs

from .errors import BitstreamError


def varint_size(value: int) -> int:
    """Bytes that ``encode_varint(value)`` takes (1 for 0..127, 2 up to 16383, ...)."""
    return max(1, (int(value).bit_length() + 6) // 7)


def encode_varint(value: int, max_bytes: int = 8) -> bytes:
    """LEB128 encoding of a non-negative ``value`` in at most ``max_bytes`` bytes."""
    value = int(value)
    if value < 0 or varint_size(value) > max_bytes:
        raise BitstreamError(f"varint value {value} does not fit in {max_bytes} bytes")
    out = bytearray()
    while value > 0x7F:
        out.append(0x80 | (value & 0x7F))
        value >>= 7
    out.append(value)
    return bytes(out)


def decode_varint(data: bytes, pos: int = 0, max_bytes: int = 8) -> tuple[int, int]:
    """The LEB128 value at ``data[pos:]`` and the position after it; `BitstreamError` when the
    data end inside it or it runs past ``max_bytes`` bytes."""
    value = 0
    for i in range(max_bytes):
        if pos >= len(data):
            raise BitstreamError("varint: the data end inside it")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << (7 * i)
        if not byte & 0x80:
            return value, pos
    raise BitstreamError(f"varint longer than {max_bytes} bytes")


class BoundedVarInt(cs.Construct):
    """construct field: a LEB128 varint of at most ``max_bytes`` bytes.

    Parsing raises ``construct.StreamError`` when the data ends inside the varint (the caller can wait
    for more bytes) and ``construct.ValidationError`` when it is longer than ``max_bytes`` (garbage).
    """

    def __init__(self, max_bytes: int):
        super().__init__()
        self.max_bytes = max_bytes

    def _parse(self, stream, context, path):
        value = 0
        for i in range(self.max_bytes):
            byte = cs.stream_read(stream, 1, path)[0]
            value |= (byte & 0x7F) << (7 * i)
            if not byte & 0x80:
                return value
        raise cs.ValidationError(f"varint longer than {self.max_bytes} bytes", path=path)

    def _build(self, obj, stream, context, path):
        try:
            data = encode_varint(obj, self.max_bytes)
        except (BitstreamError, TypeError, ValueError) as exc:
            raise cs.IntegerError(str(exc), path=path) from None
        cs.stream_write(stream, data, len(data), path)
        return obj

    def _sizeof(self, context, path):
        raise cs.SizeofError("varint has no fixed size", path=path)
