"""Wire format: stream header, model chunks, packets and the end marker (built with construct).

Stream layout: ``header, [model chunk]*, packet*, end``. Multi-byte integers are big-endian unless
stated; "varint" is LEB128 with a per-field byte limit (``varint.py``).

Stream header (once; 21 + 3 D + ceil(D / 2) bytes for a common frame rate and size and an intra
period under 128; + ceil(D / 2) with momentum, + 1 with the texture layer, + 1-3 with the total
frame count, + 2 D with intra offsets)::

    0   4  magic b"SADM"
    4   1  format version (uint8); a reader refuses any other version
    5   1  flags: bit0 texture layer present, bit1 model embedded, bit2 intra offsets present,
           bit3 momentum coefficients present, bit4 total frame count present (other bits
           reserved, must be 0)
    6   1  frame-rate code (bits 0-3): 1..len(COMMON_FRAME_RATES) names one of ``COMMON_FRAME_RATES``,
           0 = explicit, followed by v5 numerator, v5 denominator (frames per second = num / den);
           frame-size code (bits 4-7): 1..len(COMMON_FRAME_SIZES) names one of ``COMMON_FRAME_SIZES``,
           0 = explicit, followed by v3 width, v3 height (pixels)
       2/3 component counts: pose, shape[, texture only with flag bit0] (uint8 each, <= MAX_COMPONENTS)
       v3  intra period (frames; 0 = only frame 0 is intra)
        1  frames per packet (uint8, 1..MAX_FRAMES_PER_PACKET): the count a packet has by default
      [v5] total frames (flag bit4): written when the whole clip is coded at once, so that a reader
           of a stream cut short (no end marker) can say how many frames are missing; absent on
           live streams, whose length nobody knows in advance
        8  model fingerprint (the first 8 bytes of the model's digest: 2**-64 chance that two
           models collide, ample for telling a receiver's cached models apart)
        D  quantiser steps, one byte each: code c (1..255) stands for 2 ** ((c - 110) / 12)
           (``STEP_CODE_VALUES``: 1/12 octave, 5.9 % per code, 0.0018 .. 4360 units); both ends use
           the ladder value, steps are snapped to it before anything is coded
     [2 D] intra offsets, float16 little-endian (flag bit2; rounded the same way)
   [D / 2] momentum coefficients (flag bit3), 4 bits each, component 0 in the high nibble of the
           first byte, a zero nibble padding an odd D: code c stands for (c - 6) / 8
           (``prediction.MOMENTUM_CODE_VALUES``); absent = 0 for every component
     D / 2 intra Laplace scales, 4 bits each in the same order (``tables.INTRA_SCALE_CODE_VALUES``,
           a half-octave ladder: intra symbols are one frame a second, a coarse scale is enough)
      2 D  inter model parameters, one byte each on the code ladder of ``tables.SCALE_CODE_VALUES``
           (1/16 step units; 0 = term off): D Laplace scales, then D Gaussian sigmas
        2  CRC-16/CCITT-FALSE of every byte above

    Pose + 5 shape components, QCIF at 29.97 fps: 53 bytes, 58 with momentum, 59 with a total
    under 128 frames as well (format v3 took 62: one-byte intra scales, an explicit frame size, a
    texture count byte always; v2 took 112).

Packet (the unit for files and sockets alike; 6 bytes of framing for a typical inter packet)::

    0   1  sync A5
    1   1  kind: high nibble 5 (packet), low nibble the flags: bit0 intra (the first frame is
           intra, the others inter), bit1 first-frame index present, bit2 capture timestamp
           present, bit3 frame count present (else the header's frames per packet). So any of
           A5 50 .. A5 5F starts a packet (format v3 spent a separate byte on these flags).
    2   1  sequence number (uint8, wraps at 256; a reader reports gaps)
      [v5] first frame index: sent on intra packets, on the first packet and after skipped frames;
           otherwise the reader infers previous first frame + count (saves 2-3 bytes on most
           packets, ~1 bit/frame at 10 frames/packet); after a loss it is unknown until the next
           intra packet, which is also where DPCM decoding can resume
      [v2] frame count (1..255)
      [v8] capture timestamp (microseconds, for streaming latency)
       v3  payload length (bytes, <= payload_bound(frames, D) <= MAX_PAYLOAD)
       ..  payload: range-coded symbols of the packet's frames (``entropy.py``)
        2  CRC-16/CCITT-FALSE over sync .. payload

Model chunk (an opaque model, split into <= MODEL_CHUNK_BYTES pieces)::

    0   2  sync A5 4D
       v3  chunk index, v3 chunk count (<= MAX_MODEL_CHUNKS)
       v4  total model length (<= MAX_MODEL_BYTES), v3 chunk length (<= MODEL_CHUNK_BYTES)
       ..  chunk bytes
        4  CRC-32 over sync .. chunk bytes

End marker::

    0   2  sync A5 45
       v5  total frames, v5 packets written
        2  CRC-16 over sync .. packets

Every length and count is checked against its bound as soon as it is parsed, before anything is
allocated or waited for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import construct as cs
import numpy as np

from .checksum import FINGERPRINT_BYTES, crc16, crc32
from .errors import BitstreamError
from .prediction import MOMENTUM_CODE_VALUES, momentum_codes
from .quant import QuantizerSteps
from .tables import INTRA_SCALE_CODE_VALUES, SCALE_CODE_VALUES, ScaleTables, intra_scale_codes, scale_codes
from .varint import BoundedVarInt

MAGIC = b"SADM"
FORMAT_VERSION = 4
"""Current format version; readers refuse any other (version 1 had float32/uint16 header fields,
version 2 float16 steps, a 16-byte fingerprint, intra Gaussians and a CRC-32: 112 bytes; version 3
one-byte intra scales, explicit frame sizes, no momentum and a packet flag byte of its own)."""

COMMON_FRAME_RATES = (Fraction(30000, 1001), Fraction(30), Fraction(25), Fraction(24000, 1001), Fraction(24),
                      Fraction(60000, 1001), Fraction(60), Fraction(50), Fraction(15), Fraction(10))
"""Frame rates the header names with a 4-bit code (code = index + 1); any other is written out."""

COMMON_FRAME_SIZES = ((176, 144), (352, 288), (128, 96), (704, 576), (160, 120), (320, 240), (640, 480),
                      (720, 576), (720, 480), (1280, 720), (1920, 1080))
"""Frame sizes (width, height) the header names with a 4-bit code (code = index + 1): QCIF, CIF,
SQCIF, 4CIF, QQVGA, QVGA, VGA, PAL, NTSC, 720p, 1080p; any other is written out."""

STEP_CODE_BIAS, STEP_CODES_PER_OCTAVE = 110, 12
STEP_CODE_VALUES = np.r_[np.nan, 2.0 ** ((np.arange(1, 256) - STEP_CODE_BIAS) / STEP_CODES_PER_OCTAVE)]
"""Value of each one-byte step code (code 0 is invalid)."""

MAX_COMPONENTS = 255
"""Most components per group (pose, shape, texture)."""
MAX_FRAMES_PER_PACKET = 255
MAX_PAYLOAD = 65535
"""Most payload bytes in one packet."""
MAX_MODEL_BYTES = 16 * 1024 * 1024
"""Largest embedded model (16 MiB)."""
MODEL_CHUNK_BYTES = 65535
"""Largest model chunk (bytes)."""
MAX_MODEL_CHUNKS = 65535
MAX_FRAME_INDEX = (1 << 32) - 1
MAX_TIMESTAMP_US = (1 << 56) - 1
MAX_INTRA_PERIOD = 65535
MAX_FRAME_RATE_TERM = (1 << 32) - 1
MAX_DIMENSION = 65535
MAX_HEADER_BYTES = 64 + 8 * 3 * MAX_COMPONENTS
"""Upper bound on the header size (bytes), for incremental readers."""

SYNC = 0xA5
PACKET_KIND = 0x50
"""High nibble of a packet's second byte; its low nibble holds the packet's flags."""
PACKET_SYNC = bytes([SYNC, PACKET_KIND])
"""The first packet kind (an inter packet with no optional field); packets use A5 50 .. A5 5F."""
MODEL_SYNC = b"\xa5\x4d"
END_SYNC = b"\xa5\x45"
ITEM_KINDS = {**{bytes([SYNC, PACKET_KIND | flags]): "packet" for flags in range(16)},
              MODEL_SYNC: "model", END_SYNC: "end"}
"""Every two-byte marker that starts an item, and the item it starts."""
ITEM_SYNCS = frozenset(ITEM_KINDS)
"""The markers a reader resynchronises on."""

_FLAG_TEXTURE, _FLAG_MODEL, _FLAG_OFFSETS, _FLAG_MOMENTUM, _FLAG_TOTAL = 1, 2, 4, 8, 16
_KNOWN_FLAGS = _FLAG_TEXTURE | _FLAG_MODEL | _FLAG_OFFSETS | _FLAG_MOMENTUM | _FLAG_TOTAL


def item_kind_of(marker: bytes) -> str | None:
    """"packet", "model" or "end" for an item's first two bytes; None if they start no item."""
    return ITEM_KINDS.get(bytes(marker[:2]))


_HEADER_BODY = cs.Struct(
    "flags" / cs.Int8ub,
    "codes" / cs.BitStruct("size_code" / cs.BitsInteger(4), "rate_code" / cs.BitsInteger(4)),
    "fps_num" / cs.If(cs.this.codes.rate_code == 0, BoundedVarInt(5)),
    "fps_den" / cs.If(cs.this.codes.rate_code == 0, BoundedVarInt(5)),
    "width" / cs.If(cs.this.codes.size_code == 0, BoundedVarInt(3)),
    "height" / cs.If(cs.this.codes.size_code == 0, BoundedVarInt(3)),
    "n_pose" / cs.Int8ub,
    "n_shape" / cs.Int8ub,
    "n_texture" / cs.If(cs.this.flags & _FLAG_TEXTURE != 0, cs.Int8ub),
    "intra_period" / BoundedVarInt(3),
    "frames_per_packet" / cs.Int8ub,
    "total_frames" / cs.If(cs.this.flags & _FLAG_TOTAL != 0, BoundedVarInt(5)),
    "fingerprint" / cs.Bytes(FINGERPRINT_BYTES),
    "end" / cs.Tell,
)

_PACKET_PREFIX = cs.Struct(
    "sync" / cs.Const(bytes([SYNC])),
    "info"
    / cs.BitStruct(
        "kind" / cs.Const(PACKET_KIND >> 4, cs.BitsInteger(4)),
        "has_count" / cs.Flag,
        "has_timestamp" / cs.Flag,
        "has_index" / cs.Flag,
        "intra" / cs.Flag,
    ),
    "seq" / cs.Int8ub,
    "first_frame" / cs.If(cs.this.info.has_index, BoundedVarInt(5)),
    "n_frames" / cs.If(cs.this.info.has_count, BoundedVarInt(2)),
    "timestamp_us" / cs.If(cs.this.info.has_timestamp, BoundedVarInt(8)),
    "length" / BoundedVarInt(3),
    "end" / cs.Tell,
)

_MODEL_PREFIX = cs.Struct(
    "sync" / cs.Const(MODEL_SYNC),
    "index" / BoundedVarInt(3),
    "count" / BoundedVarInt(3),
    "total" / BoundedVarInt(4),
    "length" / BoundedVarInt(3),
    "end" / cs.Tell,
)

_END_PREFIX = cs.Struct(
    "sync" / cs.Const(END_SYNC),
    "total_frames" / BoundedVarInt(5),
    "n_packets" / BoundedVarInt(5),
    "end" / cs.Tell,
)

MAX_PREFIX_BYTES = 2 + 1 + 5 + 2 + 8 + 3
"""Longest item prefix (the packet's) before its payload."""


def payload_bound(n_frames: int, n_components: int) -> int:
    """Largest payload (bytes) the entropy coder can produce for a packet; readers refuse more.

    Worst case per symbol: escape (<= 16 bits) + class (<= 24) + mantissa (30) + sign (1) < 9 bytes,
    plus <= 16 bytes of flush.
    """
    return min(MAX_PAYLOAD, 9 * int(n_frames) * int(n_components) + 16)


def step_codes(steps: object) -> np.ndarray:
    """One-byte codes (uint8) of the ladder value nearest (in log terms) to each step; refuses steps
    off the ladder's ends (BitstreamError)."""
    v = np.asarray(steps, dtype=np.float64).reshape(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        codes = np.rint(np.log2(v) * STEP_CODES_PER_OCTAVE) + STEP_CODE_BIAS
    bad = ~((codes >= 1) & (codes <= 255))
    if bad.any():
        d = int(np.flatnonzero(bad)[0])
        raise BitstreamError(f"step {v[d]!r} of component {d} is outside "
                             f"{STEP_CODE_VALUES[1]:.4g}..{STEP_CODE_VALUES[255]:.4g}")
    return codes.astype(np.uint8)


def snap_steps(steps: object) -> np.ndarray:
    """Steps rounded to what the header carries (see ``step_codes``)."""
    return STEP_CODE_VALUES[step_codes(steps)]


def _rate_code(rate: Fraction) -> int:
    return COMMON_FRAME_RATES.index(rate) + 1 if rate in COMMON_FRAME_RATES else 0


def _size_code(width: int, height: int) -> int:
    size = (int(width), int(height))
    return COMMON_FRAME_SIZES.index(size) + 1 if size in COMMON_FRAME_SIZES else 0


def _pack_nibbles(codes: np.ndarray) -> bytes:
    """4-bit codes, two per byte, the first in the high nibble; a zero nibble pads an odd count."""
    c = np.asarray(codes, dtype=np.uint8)
    if c.size % 2:
        c = np.append(c, np.uint8(0))
    return ((c[0::2] << 4) | c[1::2]).astype(np.uint8).tobytes()


def _unpack_nibbles(raw: bytes, count: int) -> np.ndarray:
    b = np.frombuffer(raw, dtype=np.uint8)
    return np.stack([b >> 4, b & 0x0F], axis=1).reshape(-1)[:count]


def _nibble_bytes(count: int) -> int:
    return (count + 1) // 2


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


# ---------------------------------------------------------------------------------------- header
@dataclass(frozen=True, eq=False)
class StreamHeader:
    """Everything a decoder needs before the first packet (see the module docstring for layout).

    Equality compares the coded fields (not ``offset``/``size``, which say where it was read).
    """

    fps_num: int
    fps_den: int
    width: int
    height: int
    n_pose: int
    n_shape: int
    n_texture: int
    steps: np.ndarray
    scales: ScaleTables
    intra_period: int = 30
    frames_per_packet: int = 10
    fingerprint: bytes = bytes(FINGERPRINT_BYTES)
    intra_offsets: np.ndarray | None = None
    model_embedded: bool = False
    momentum: np.ndarray | None = None
    total_frames: int | None = None
    version: int = FORMAT_VERSION
    offset: int = field(default=0, compare=False)
    size: int = field(default=0, compare=False)

    def __post_init__(self) -> None:
        steps = np.asarray(self.steps, dtype=np.float64).reshape(-1)
        if np.all(np.isfinite(steps)) and np.all(steps > 0):
            steps = snap_steps(steps)
        object.__setattr__(self, "steps", steps)
        if self.intra_offsets is not None:
            off = np.asarray(self.intra_offsets, dtype=np.float16).reshape(-1).astype(np.float64)
            object.__setattr__(self, "intra_offsets", off)
        if self.momentum is not None:
            mom = np.asarray(self.momentum, dtype=np.float64).reshape(-1)
            object.__setattr__(self, "momentum", None if mom.size and not mom.any() else mom)
        if not isinstance(self.scales, ScaleTables):
            object.__setattr__(self, "scales", ScaleTables.from_array(self.scales))
        object.__setattr__(self, "scales", self.scales.snapped())
        self.validate()

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StreamHeader):
            return NotImplemented
        return encode_header(self) == encode_header(other) and self.version == other.version

    def __hash__(self) -> int:
        return hash(encode_header(self))

    def validate(self) -> None:
        """Raise BitstreamError if any field is outside its documented bound."""
        checks = [
            (1 <= self.fps_num <= MAX_FRAME_RATE_TERM, f"frame rate numerator {self.fps_num}"),
            (1 <= self.fps_den <= MAX_FRAME_RATE_TERM, f"frame rate denominator {self.fps_den}"),
            (0 <= self.width <= MAX_DIMENSION and 0 <= self.height <= MAX_DIMENSION,
             f"frame size {self.width}x{self.height}"),
            (all(0 <= n <= MAX_COMPONENTS for n in self.counts), f"component counts {self.counts}"),
            (self.n_components >= 1, "no components"),
            (0 <= self.intra_period <= MAX_INTRA_PERIOD, f"intra period {self.intra_period}"),
            (1 <= self.frames_per_packet <= MAX_FRAMES_PER_PACKET, f"frames per packet {self.frames_per_packet}"),
            (self.total_frames is None or 0 <= self.total_frames <= MAX_FRAME_INDEX,
             f"total frame count {self.total_frames}"),
            (len(self.fingerprint) == FINGERPRINT_BYTES, f"fingerprint of {len(self.fingerprint)} bytes"),
            (self.steps.size == self.n_components, f"{self.steps.size} steps for {self.n_components} components"),
            (bool(np.all(np.isfinite(self.steps)) and np.all(self.steps > 0)), "steps must be finite and > 0"),
            (self.scales.n_components == self.n_components,
             f"{self.scales.n_components} scale columns for {self.n_components} components"),
            (self.intra_offsets is None or (self.intra_offsets.size == self.n_components
                                            and bool(np.all(np.isfinite(self.intra_offsets)))),
             "intra offsets must be D finite values"),
            (self.momentum is None or (self.momentum.size == self.n_components
                                       and bool(np.all(np.isin(self.momentum, MOMENTUM_CODE_VALUES)))),
             "momentum must be D coefficients in eighths from -0.75 to 1.125"),
            (1 <= self.version <= FORMAT_VERSION, f"version {self.version}"),
        ]
        for ok, what in checks:
            if not ok:
                raise BitstreamError(f"stream header: invalid {what}")

    @property
    def counts(self) -> tuple[int, int, int]:
        """Component counts (pose, shape, texture)."""
        return (self.n_pose, self.n_shape, self.n_texture)

    @property
    def n_components(self) -> int:
        """D = pose + shape + texture components per frame."""
        return self.n_pose + self.n_shape + self.n_texture

    @property
    def texture_present(self) -> bool:
        """Whether frames carry a texture group."""
        return self.n_texture > 0

    @property
    def prediction(self) -> np.ndarray:
        """Momentum coefficients (D,) of the DPCM prediction (zeros when the header has none)."""
        return np.zeros(self.n_components) if self.momentum is None else self.momentum

    def quantizer_steps(self) -> QuantizerSteps:
        """The steps split into groups (pose, shape, texture)."""
        return QuantizerSteps.from_vector(self.steps, self.counts)

    @property
    def frame_rate(self) -> Fraction:
        """Frames per second, exact."""
        return Fraction(self.fps_num, self.fps_den)


def encode_header(h: StreamHeader) -> bytes:
    """Serialise a stream header (magic .. CRC-16)."""
    flags = (_FLAG_TEXTURE if h.texture_present else 0) | (_FLAG_MODEL if h.model_embedded else 0)
    flags |= _FLAG_OFFSETS if h.intra_offsets is not None else 0
    flags |= _FLAG_MOMENTUM if h.momentum is not None else 0
    flags |= _FLAG_TOTAL if h.total_frames is not None else 0
    rate_code = _rate_code(h.frame_rate)
    size_code = _size_code(h.width, h.height)
    body = _HEADER_BODY.build(
        dict(flags=flags, codes=dict(size_code=size_code, rate_code=rate_code),
             fps_num=h.fps_num if rate_code == 0 else None, fps_den=h.fps_den if rate_code == 0 else None,
             width=h.width if size_code == 0 else None, height=h.height if size_code == 0 else None,
             n_pose=h.n_pose, n_shape=h.n_shape, n_texture=h.n_texture if h.texture_present else None,
             intra_period=h.intra_period, frames_per_packet=h.frames_per_packet, total_frames=h.total_frames,
             fingerprint=bytes(h.fingerprint))
    )
    parts = [MAGIC, bytes([FORMAT_VERSION]), body, step_codes(h.steps).tobytes()]
    if h.intra_offsets is not None:
        parts.append(h.intra_offsets.astype("<f2").tobytes())
    if h.momentum is not None:
        parts.append(_pack_nibbles(momentum_codes(h.momentum)))
    parts.append(_pack_nibbles(intra_scale_codes(h.scales.intra[0])))
    parts.append(scale_codes(h.scales.inter).tobytes())
    data = b"".join(parts)
    return data + crc16(data).to_bytes(2, "big")


class IncompleteError(Exception):
    """Internal: the buffer ends inside an item; ``needed`` is a lower bound on its total size."""

    def __init__(self, needed: int):
        super().__init__(needed)
        self.needed = needed


def parse_header(buf: bytes | bytearray | memoryview, offset: int = 0) -> StreamHeader:
    """Parse a stream header at the start of ``buf``; raises BitstreamError or IncompleteError.

    ``offset`` is the absolute byte position of ``buf[0]``, used in messages.
    """
    buf = memoryview(buf)
    if len(buf) < 4:
        if bytes(buf) != MAGIC[: len(buf)]:
            raise BitstreamError(f"byte {offset}: bad magic {bytes(buf)!r}, not a sadm stream")
        raise IncompleteError(6)
    if bytes(buf[:4]) != MAGIC:
        raise BitstreamError(f"byte {offset}: bad magic {bytes(buf[:4])!r}, not a sadm stream")
    if len(buf) < 5:
        raise IncompleteError(6)
    version = buf[4]
    if version > FORMAT_VERSION:
        raise BitstreamError(
            f"byte {offset + 4}: format version {version} is newer than this reader's {FORMAT_VERSION}; "
            "upgrade sadm to read it"
        )
    if version != FORMAT_VERSION:
        raise BitstreamError(
            f"byte {offset + 4}: format version {version} is older than this reader's {FORMAT_VERSION}; "
            "re-encode the clip with this sadm"
        )
    try:
        body = _HEADER_BODY.parse(bytes(buf[5 : 5 + _HEADER_BODY_MAX]))
    except cs.StreamError:
        raise IncompleteError(len(buf) + 1) from None
    except cs.ConstructError as exc:
        raise BitstreamError(f"stream header at byte {offset}: {_one_line(exc)}") from None
    if body.flags & ~_KNOWN_FLAGS:
        raise BitstreamError(f"stream header at byte {offset + 5}: unknown flag bits 0x{body.flags:02x}")
    if body.codes.rate_code > len(COMMON_FRAME_RATES):
        raise BitstreamError(f"stream header at byte {offset + 6}: unknown frame-rate code {body.codes.rate_code}")
    if body.codes.size_code > len(COMMON_FRAME_SIZES):
        raise BitstreamError(f"stream header at byte {offset + 6}: unknown frame-size code {body.codes.size_code}")
    body_len = body.end
    n_texture = body.n_texture if body.flags & _FLAG_TEXTURE else 0
    d = body.n_pose + body.n_shape + n_texture
    has_off = bool(body.flags & _FLAG_OFFSETS)
    has_mom = bool(body.flags & _FLAG_MOMENTUM)
    pos = 5 + body_len
    size = pos + d + (2 * d if has_off else 0) + (_nibble_bytes(d) if has_mom else 0) + _nibble_bytes(d) + 2 * d + 2
    if len(buf) < size:
        raise IncompleteError(size)
    raw = bytes(buf[:size])
    if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "big"):
        raise BitstreamError(f"stream header at byte {offset}: CRC mismatch")
    codes = np.frombuffer(raw, dtype=np.uint8, count=d, offset=pos)
    if not codes.all():
        raise BitstreamError(f"stream header at byte {offset + pos}: step code 0 is invalid")
    steps = STEP_CODE_VALUES[codes]
    pos += d
    offsets = None
    if has_off:
        offsets = np.frombuffer(raw, dtype="<f2", count=d, offset=pos)
        pos += 2 * d
    momentum = None
    if has_mom:  # all 16 codes are valid coefficients
        momentum = MOMENTUM_CODE_VALUES[_unpack_nibbles(raw[pos : pos + _nibble_bytes(d)], d)]
        pos += _nibble_bytes(d)
    intra_codes = _unpack_nibbles(raw[pos : pos + _nibble_bytes(d)], d)
    if not intra_codes.all():
        raise BitstreamError(f"stream header at byte {offset + pos}: intra scale code 0 is invalid")
    pos += _nibble_bytes(d)
    stored = SCALE_CODE_VALUES[np.frombuffer(raw, dtype=np.uint8, count=2 * d, offset=pos)].reshape(2, d)
    scales = np.concatenate([INTRA_SCALE_CODE_VALUES[intra_codes][None], np.zeros((1, d), dtype=np.int64),
                             stored])
    if body.codes.rate_code:
        rate = COMMON_FRAME_RATES[body.codes.rate_code - 1]
        body.fps_num, body.fps_den = rate.numerator, rate.denominator
    if body.codes.size_code:
        body.width, body.height = COMMON_FRAME_SIZES[body.codes.size_code - 1]
    if bool(body.flags & _FLAG_TEXTURE) != (n_texture > 0):
        raise BitstreamError(f"stream header at byte {offset}: texture flag disagrees with {n_texture} components")
    try:
        return StreamHeader(
            fps_num=body.fps_num, fps_den=body.fps_den, width=body.width, height=body.height,
            n_pose=body.n_pose, n_shape=body.n_shape, n_texture=n_texture, steps=steps,
            scales=ScaleTables.from_array(scales), intra_period=body.intra_period,
            frames_per_packet=body.frames_per_packet, fingerprint=bytes(body.fingerprint),
            intra_offsets=offsets, model_embedded=bool(body.flags & _FLAG_MODEL), momentum=momentum,
            total_frames=body.total_frames, version=version,
            offset=offset, size=size,
        )
    except BitstreamError as exc:
        raise BitstreamError(f"{exc} (at byte {offset})") from None


_HEADER_BODY_MAX = 1 + 1 + 5 + 5 + 3 + 3 + 3 + 3 + 1 + 5 + FINGERPRINT_BYTES


# ---------------------------------------------------------------------------------------- items
@dataclass(frozen=True)
class Packet:
    """A parsed packet: ``n_frames`` frames starting at ``first_frame`` (None if unknown after a loss)."""

    seq: int
    n_frames: int
    intra: bool
    payload: bytes
    first_frame: int | None = None
    timestamp_us: int | None = None
    offset: int = 0
    size: int = 0
    has_index: bool = False

    @property
    def intra_mask(self) -> np.ndarray:
        """(n_frames,) bool: only the first frame of an intra packet is intra."""
        mask = np.zeros(self.n_frames, dtype=bool)
        mask[0] = self.intra
        return mask

    @property
    def framing_bytes(self) -> int:
        """Bytes of the packet that are not payload (sync, fields, CRC)."""
        return self.size - len(self.payload)


@dataclass(frozen=True)
class ModelChunk:
    """One piece of an embedded model."""

    index: int
    count: int
    total: int
    data: bytes
    offset: int = 0
    size: int = 0


@dataclass(frozen=True)
class EndMarker:
    """End of stream: what the writer says it wrote."""

    total_frames: int
    n_packets: int
    offset: int = 0
    size: int = 0


def encode_packet(
    seq: int,
    payload: bytes,
    n_frames: int,
    intra: bool,
    *,
    first_frame: int | None = None,
    timestamp_us: int | None = None,
    default_frames: int | None = None,
    n_components: int | None = None,
) -> bytes:
    """Serialise one packet. The frame count is omitted when it equals ``default_frames``.

    ``n_components`` (D), when given, enforces the reader's payload bound.
    """
    if not 0 <= seq <= 255:
        raise BitstreamError(f"packet: sequence number {seq} outside 0..255")
    if not 1 <= n_frames <= MAX_FRAMES_PER_PACKET:
        raise BitstreamError(f"packet: frame count {n_frames} outside 1..{MAX_FRAMES_PER_PACKET}")
    bound = payload_bound(n_frames, n_components) if n_components else MAX_PAYLOAD
    if len(payload) > bound:
        raise BitstreamError(f"packet: payload of {len(payload)} bytes exceeds bound {bound}")
    if first_frame is not None and not 0 <= first_frame <= MAX_FRAME_INDEX:
        raise BitstreamError(f"packet: first frame index {first_frame} outside 0..{MAX_FRAME_INDEX}")
    if timestamp_us is not None and not 0 <= timestamp_us <= MAX_TIMESTAMP_US:
        raise BitstreamError(f"packet: timestamp {timestamp_us} us outside 0..{MAX_TIMESTAMP_US}")
    has_count = n_frames != default_frames
    prefix = _PACKET_PREFIX.build(
        dict(
            seq=seq,
            info=dict(has_count=has_count, has_timestamp=timestamp_us is not None,
                      has_index=first_frame is not None, intra=bool(intra)),
            first_frame=first_frame,
            n_frames=n_frames if has_count else None,
            timestamp_us=timestamp_us,
            length=len(payload),
        )
    )
    data = prefix + bytes(payload)
    return data + crc16(data).to_bytes(2, "big")


def encode_model_chunks(model: bytes, chunk_bytes: int = MODEL_CHUNK_BYTES) -> list[bytes]:
    """Serialise a model as chunks of at most ``chunk_bytes`` bytes each."""
    if not 1 <= chunk_bytes <= MODEL_CHUNK_BYTES:
        raise BitstreamError(f"model chunk size {chunk_bytes} outside 1..{MODEL_CHUNK_BYTES}")
    if not 1 <= len(model) <= MAX_MODEL_BYTES:
        raise BitstreamError(f"model of {len(model)} bytes outside 1..{MAX_MODEL_BYTES}")
    pieces = [model[i : i + chunk_bytes] for i in range(0, len(model), chunk_bytes)]
    if len(pieces) > MAX_MODEL_CHUNKS:
        raise BitstreamError(f"model needs {len(pieces)} chunks, more than {MAX_MODEL_CHUNKS}")
    out = []
    for i, piece in enumerate(pieces):
        data = _MODEL_PREFIX.build(dict(index=i, count=len(pieces), total=len(model), length=len(piece))) + piece
        out.append(data + crc32(data).to_bytes(4, "big"))
    return out


def encode_end(total_frames: int, n_packets: int) -> bytes:
    """Serialise the end marker."""
    data = _END_PREFIX.build(dict(total_frames=total_frames, n_packets=n_packets))
    return data + crc16(data).to_bytes(2, "big")


class InvalidItemError(Exception):
    """Internal: the bytes at this position are not a valid item; ``reason`` is one line."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _prefix(struct: cs.Struct, buf: memoryview, pos: int, name: str):
    try:
        return struct.parse(bytes(buf[pos : pos + MAX_PREFIX_BYTES]))
    except cs.StreamError:
        raise IncompleteError(len(buf) - pos + 1) from None
    except cs.ConstructError as exc:
        raise InvalidItemError(f"bad {name} field: {_one_line(exc)}") from None


def parse_item(buf: memoryview, pos: int, header: StreamHeader, offset: int) -> Packet | ModelChunk | EndMarker:
    """Parse the item starting at ``buf[pos]`` (``offset`` is its absolute byte position).

    Raises IncompleteError if the buffer ends inside the item, InvalidItemError if the bytes are not
    a valid item.
    """
    if len(buf) - pos < 2:
        raise IncompleteError(2)
    marker = bytes(buf[pos : pos + 2])
    kind = item_kind_of(marker)
    if kind == "packet":
        return _parse_packet(buf, pos, header, offset)
    if kind == "model":
        return _parse_model(buf, pos, offset)
    if kind == "end":
        return _parse_end(buf, pos, offset)
    raise InvalidItemError(f"no sync marker (found {marker.hex()})")


def _check_crc(buf: memoryview, start: int, end: int, n_crc: int, what: str) -> None:
    fn = crc16 if n_crc == 2 else crc32
    if fn(buf[start:end]) != int.from_bytes(buf[end : end + n_crc], "big"):
        raise InvalidItemError(f"{what} CRC mismatch")


def _parse_packet(buf: memoryview, pos: int, header: StreamHeader, offset: int) -> Packet:
    p = _prefix(_PACKET_PREFIX, buf, pos, "packet")
    n_frames = p.n_frames if p.info.has_count else header.frames_per_packet
    if not 1 <= n_frames <= MAX_FRAMES_PER_PACKET:
        raise InvalidItemError(f"packet frame count {n_frames} outside 1..{MAX_FRAMES_PER_PACKET}")
    if p.first_frame is not None and p.first_frame > MAX_FRAME_INDEX:
        raise InvalidItemError(f"packet first frame {p.first_frame} above {MAX_FRAME_INDEX}")
    if p.timestamp_us is not None and p.timestamp_us > MAX_TIMESTAMP_US:
        raise InvalidItemError(f"packet timestamp {p.timestamp_us} above {MAX_TIMESTAMP_US}")
    bound = payload_bound(n_frames, header.n_components)
    if p.length > bound:
        raise InvalidItemError(f"packet payload length {p.length} exceeds bound {bound} for {n_frames} frames")
    head = p.end
    end = pos + head + p.length
    if len(buf) < end + 2:
        raise IncompleteError(end + 2 - pos)
    _check_crc(buf, pos, end, 2, "packet")
    return Packet(
        seq=p.seq, n_frames=n_frames, intra=bool(p.info.intra), payload=bytes(buf[pos + head : end]),
        first_frame=p.first_frame, timestamp_us=p.timestamp_us, offset=offset, size=end + 2 - pos,
        has_index=p.first_frame is not None,
    )


def _parse_model(buf: memoryview, pos: int, offset: int) -> ModelChunk:
    p = _prefix(_MODEL_PREFIX, buf, pos, "model chunk")
    if not (1 <= p.count <= MAX_MODEL_CHUNKS and p.index < p.count):
        raise InvalidItemError(f"model chunk index {p.index} of {p.count} out of range")
    if not 1 <= p.total <= MAX_MODEL_BYTES:
        raise InvalidItemError(f"model length {p.total} outside 1..{MAX_MODEL_BYTES}")
    if not 1 <= p.length <= min(MODEL_CHUNK_BYTES, p.total):
        raise InvalidItemError(f"model chunk length {p.length} out of range")
    head = p.end
    end = pos + head + p.length
    if len(buf) < end + 4:
        raise IncompleteError(end + 4 - pos)
    _check_crc(buf, pos, end, 4, "model chunk")
    return ModelChunk(p.index, p.count, p.total, bytes(buf[pos + head : end]), offset, end + 4 - pos)


def _parse_end(buf: memoryview, pos: int, offset: int) -> EndMarker:
    p = _prefix(_END_PREFIX, buf, pos, "end marker")
    end = pos + p.end
    if len(buf) < end + 2:
        raise IncompleteError(end + 2 - pos)
    _check_crc(buf, pos, end, 2, "end marker")
    return EndMarker(p.total_frames, p.n_packets, offset, end + 2 - pos)
