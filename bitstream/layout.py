"""The stream format's numbers (`bitstream.format` describes the format): magic and version, the
codes for frame rates, sizes and steps, every bound, the item sync words and their fixed prefixes."""

from __future__ import annotations

from fractions import Fraction

import construct as cs
import numpy as np

from .checksum import FINGERPRINT_BYTES
from .errors import BitstreamError
from .varint import BoundedVarInt

MAGIC = b"SADM"
FORMAT_VERSION = 5
"""Current format version; readers refuse any other (version 1 had float32/uint16 header fields,
version 2 float16 steps, a 16-byte fingerprint, intra Gaussians and a CRC-32: 112 bytes; version 3
one-byte intra scales, explicit frame sizes, no momentum and a packet flag byte of its own; version
4 the body's motion in the background layer as a translation, two numbers a control where version
5 codes its affine as six, which a version-4 decoder would misread).

Layer items (FLAG_LAYERS) did not change it: a stream without the flag is byte for byte what it
was, and a version-4 reader that predates layers refuses a stream with the flag (it refuses every
flag bit it does not know, "unknown flag bits"), so no reader misreads a layered stream. The
version is for changes that an older reader would misread without noticing; a new optional item
announced by a header flag is not one."""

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
LAYER_SYNC = b"\xa5\x4c"
"""Starts a layer item ("L"): one frame's bytes of one layer, beside the parameter packets."""
ITEM_KINDS = {**{bytes([SYNC, PACKET_KIND | flags]): "packet" for flags in range(16)},
              MODEL_SYNC: "model", END_SYNC: "end", LAYER_SYNC: "layer"}
"""Every two-byte marker that starts an item, and the item it starts."""
ITEM_SYNCS = frozenset(ITEM_KINDS)
"""The markers a reader resynchronises on."""

FLAG_TEXTURE, FLAG_MODEL, FLAG_OFFSETS, FLAG_MOMENTUM, FLAG_TOTAL, FLAG_LAYERS = 1, 2, 4, 8, 16, 32
"""Header flag bits; FLAG_LAYERS: the stream may carry layer items."""
KNOWN_FLAGS = FLAG_TEXTURE | FLAG_MODEL | FLAG_OFFSETS | FLAG_MOMENTUM | FLAG_TOTAL | FLAG_LAYERS

APPEARANCE, BACKGROUND, CONVENTIONAL, REGION, SURROUND, REFRESH = 1, 2, 3, 4, 5, 6
"""Reserved layer ids: the appearance layer (issue 15), the background layer, a conventional
video layer and its regions (a box of the frame coded conventionally over the model's picture,
`codec.conventional.region_layer`), the surround layer (the scene around the face as low-rate
video, `codec.surround`) and the background refresh (boxes of the scenery the camera motion does
not explain, `codec.motion.refresh`). Ids 7..255 are free for later layers (0 is invalid): readers pass every
id on, and a decoder ignores the layers it does not know, so a new layer needs no format change."""
LAYER_NAMES = {APPEARANCE: "appearance", BACKGROUND: "background", CONVENTIONAL: "conventional", REGION: "region",
               SURROUND: "surround", REFRESH: "refresh"}
MAX_LAYER_ID = 255
MAX_LAYER_PAYLOAD = 256 * 1024
"""Most payload bytes in one layer item (256 KiB: room for a frame of a conventional video layer);
readers refuse a larger length field before they wait for or buffer the payload."""


def layer_name(layer: int) -> str:
    """"appearance", "background", "conventional", "region", "surround", "refresh", or "layer N" for an
    id without a name."""
    return LAYER_NAMES.get(int(layer), f"layer {int(layer)}")


def item_kind_of(marker: bytes) -> str | None:
    """"packet", "model", "end" or "layer" for an item's first two bytes; None if they start no item."""
    return ITEM_KINDS.get(bytes(marker[:2]))


HEADER_BODY = cs.Struct(
    "flags" / cs.Int8ub,
    "codes" / cs.BitStruct("size_code" / cs.BitsInteger(4), "rate_code" / cs.BitsInteger(4)),
    "fps_num" / cs.If(cs.this.codes.rate_code == 0, BoundedVarInt(5)),
    "fps_den" / cs.If(cs.this.codes.rate_code == 0, BoundedVarInt(5)),
    "width" / cs.If(cs.this.codes.size_code == 0, BoundedVarInt(3)),
    "height" / cs.If(cs.this.codes.size_code == 0, BoundedVarInt(3)),
    "n_pose" / cs.Int8ub,
    "n_shape" / cs.Int8ub,
    "n_texture" / cs.If(cs.this.flags & FLAG_TEXTURE != 0, cs.Int8ub),
    "intra_period" / BoundedVarInt(3),
    "frames_per_packet" / cs.Int8ub,
    "total_frames" / cs.If(cs.this.flags & FLAG_TOTAL != 0, BoundedVarInt(5)),
    "fingerprint" / cs.Bytes(FINGERPRINT_BYTES),
    "end" / cs.Tell,
)

PACKET_PREFIX = cs.Struct(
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

MODEL_PREFIX = cs.Struct(
    "sync" / cs.Const(MODEL_SYNC),
    "index" / BoundedVarInt(3),
    "count" / BoundedVarInt(3),
    "total" / BoundedVarInt(4),
    "length" / BoundedVarInt(3),
    "end" / cs.Tell,
)

END_PREFIX = cs.Struct(
    "sync" / cs.Const(END_SYNC),
    "total_frames" / BoundedVarInt(5),
    "n_packets" / BoundedVarInt(5),
    "end" / cs.Tell,
)

LAYER_PREFIX = cs.Struct(
    "sync" / cs.Const(LAYER_SYNC),
    "layer" / cs.Int8ub,
    "frame" / BoundedVarInt(5),
    "seq" / cs.Int8ub,
    "length" / BoundedVarInt(3),
    "end" / cs.Tell,
)

MAX_PREFIX_BYTES = 2 + 1 + 5 + 2 + 8 + 3
"""Longest item prefix (the packet's) before its payload (a layer item's is at most 12 bytes)."""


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


def frame_rate_code(rate: Fraction) -> int:
    return COMMON_FRAME_RATES.index(rate) + 1 if rate in COMMON_FRAME_RATES else 0


def frame_size_code(width: int, height: int) -> int:
    size = (int(width), int(height))
    return COMMON_FRAME_SIZES.index(size) + 1 if size in COMMON_FRAME_SIZES else 0


def pack_nibbles(codes: np.ndarray) -> bytes:
    """4-bit codes, two per byte, the first in the high nibble; a zero nibble pads an odd count."""
    c = np.asarray(codes, dtype=np.uint8)
    if c.size % 2:
        c = np.append(c, np.uint8(0))
    return ((c[0::2] << 4) | c[1::2]).astype(np.uint8).tobytes()


def unpack_nibbles(raw: bytes, count: int) -> np.ndarray:
    b = np.frombuffer(raw, dtype=np.uint8)
    return np.stack([b >> 4, b & 0x0F], axis=1).reshape(-1)[:count]


def nibble_bytes(count: int) -> int:
    return (count + 1) // 2


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__
