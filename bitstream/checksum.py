"""Checksums and the model fingerprint (all C-speed stdlib, identical on every machine)."""

from __future__ import annotations

import binascii
import hashlib
import zlib

FINGERPRINT_BYTES = 8
"""Length of a model fingerprint (bytes): 2**-64 chance that two models collide."""


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xor-out) of ``data``.

    Used for packets and end markers: 2 bytes per packet is the cheapest check that still catches all
    1-2 bit errors and all bursts up to 16 bits. ``binascii.crc_hqx`` is exactly this CRC when
    seeded with 0xFFFF (check value of b"123456789" is 0x29B1).
    """
    return binascii.crc_hqx(data, 0xFFFF)


def crc32(data: bytes | bytearray | memoryview) -> int:
    """CRC-32 (IEEE 802.3, as zlib) of ``data``; used where a corrupt item is expensive (header, model)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def model_fingerprint(model_bytes: bytes | bytearray | memoryview) -> bytes:
    """8-byte BLAKE2b digest of the serialised model, as stored in the stream header.

    A receiver holding a cached model file compares this with the header's fingerprint to know the
    stream was coded against the same model; an embedded model is checked against it on arrival.
    """
    return hashlib.blake2b(bytes(model_bytes), digest_size=FINGERPRINT_BYTES).digest()
