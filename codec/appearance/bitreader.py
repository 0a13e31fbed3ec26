"""A most-significant-bit-first bit reader for the few header fields the innovation decoder checks.

Why: before a codec library sees an innovation, the decoder reads the picture size the bitstream
declares (an AV1 sequence header, an HEVC sequence parameter set, a VP8 or JPEG frame header) and
refuses any size but the texture grid's, so that hostile bytes can never make the library allocate
a large picture. Those fields are fixed-width bit fields (AV1 ``f(n)``, HEVC ``u(n)``) and HEVC's
unsigned Exp-Golomb codes (``ue(v)``); reading past the end raises `HeaderError`.
"""

from __future__ import annotations


class HeaderError(ValueError):
    """A header ended early or holds a value this reader does not accept."""


class BitReader:
    """Reads bits from ``data``, first bit = the most significant bit of ``data[0]``."""

    def __init__(self, data: bytes):
        self._value = int.from_bytes(data, "big")
        self._bits = 8 * len(data)
        self.position = 0

    def bits(self, count: int) -> int:
        """The next ``count`` bits as an unsigned integer (AV1 ``f(n)``, HEVC ``u(n)``)."""
        if count == 0:
            return 0
        if self.position + count > self._bits:
            raise HeaderError(f"header ends after {self._bits} bits, {self.position + count} needed")
        shift = self._bits - self.position - count
        self.position += count
        return (self._value >> shift) & ((1 << count) - 1)

    def flag(self) -> bool:
        return self.bits(1) == 1

    def exp_golomb(self, limit: int = 31) -> int:
        """An unsigned Exp-Golomb code (HEVC ``ue(v)``), refusing more than ``limit`` leading zeros."""
        zeros = 0
        while not self.flag():
            zeros += 1
            if zeros > limit:
                raise HeaderError(f"Exp-Golomb code with more than {limit} leading zero bits")
        return (1 << zeros) - 1 + self.bits(zeros)
