"""Checksums and the model fingerprint (all C-speed stdlib, identical on every machine)."""

from __future__ import annotations

import binascii
import hashlib
import zlib
from collections.abc import Iterable, Iterator, Mapping

import numpy as np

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


def model_fingerprint(model_bytes: bytes | bytearray | memoryview | Iterable[bytes]) -> bytes:
    """8-byte BLAKE2b digest of the serialised model, as stored in the stream header: the one
    scheme that names a model, whichever form of it a stream was coded against.

    The serialised model is its compact bytes (`codec.model.compact`: what ``--embed-model`` and a live
    session send, and what a receiver caches), or, for the exact model file, the
    `canonical_array_bytes` of its decoder arrays. Given as an iterable of chunks, the digest is
    that of their concatenation (hashed one chunk at a time). A receiver compares it with the
    header's fingerprint to know the stream was coded against the same model; an embedded model is
    checked against it on arrival.
    """
    digest = hashlib.blake2b(digest_size=FINGERPRINT_BYTES)
    for chunk in [model_bytes] if isinstance(model_bytes, (bytes, bytearray, memoryview)) else model_bytes:
        digest.update(chunk)
    return digest.digest()


def canonical_array_bytes(arrays: Mapping[str, np.ndarray]) -> Iterator[bytes]:
    """A canonical byte serialisation of named arrays (what `model_fingerprint` digests for the
    exact model file): for each array, sorted by name, the line ``name|dtype|shape\n`` (numpy's
    little-endian ``dtype.str``, e.g. ``<f4``, and the shape as a Python tuple, e.g. ``(68, 2)``),
    then its values, little-endian in C order. The line gives the byte count that follows, so the
    concatenation is unambiguous, and it is the same on every machine."""
    for name in sorted(arrays):
        value = np.asarray(arrays[name])
        value = value.astype(value.dtype.newbyteorder("<"), order="C", copy=False)
        yield f"{name}|{value.dtype.str}|{value.shape}\n".encode()
        yield value.tobytes()
