"""Wire format: stream header, model chunks, packets and the end marker (built with construct).

Stream layout: ``header, [model chunk]*, (packet | layer item)*, end``. Multi-byte integers are big-endian unless
stated; "varint" is LEB128 with a per-field byte limit (``varint.py``).

Stream header (once; 21 + 3 D + ceil(D / 2) bytes for a common frame rate and size and an intra
period under 128; + ceil(D / 2) with momentum, + 1 with the texture layer, + 1-3 with the total
frame count, + 2 D with intra offsets)::

    0   4  magic b"SADM"
    4   1  format version (uint8); a reader refuses any other version
    5   1  flags: bit0 texture layer present, bit1 model embedded, bit2 intra offsets present,
           bit3 momentum coefficients present, bit4 total frame count present, bit5 layer items
           may follow (FLAG_LAYERS; other bits reserved, must be 0)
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
        8  model fingerprint (`checksum.model_fingerprint`, an 8-byte BLAKE2b digest of the model's
           bytes: 2**-64 chance that two models collide, ample for telling a receiver's cached
           models apart)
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

Layer item (one frame's bytes of one layer, only with header flag bit5; 8 bytes of framing plus
the two varints, 10-12 for most items)::

    0   2  sync A5 4C ("L")
    2   1  layer id (1..255: ``APPEARANCE`` 1, ``BACKGROUND`` 2, ``CONVENTIONAL`` 3, ``REGION`` 4,
           ``SURROUND`` 5 reserved; readers pass unknown ids on, so a new layer needs no format change;
           0 is invalid)
       v5  frame index the bytes belong to (<= MAX_FRAME_INDEX)
        1  sequence number of the layer's items (uint8, per layer, wraps at 256; a reader reports
           a jump as a gap in that layer)
       v3  payload length (bytes, <= MAX_LAYER_PAYLOAD = 256 KiB, refused before buffering)
       ..  payload, opaque to the bitstream
        4  CRC-32 over sync .. payload

    Writers put a frame's layer items right after the packet carrying the frame
    (``bitstream.layers``). A layer item in a stream whose header lacks bit5 is reported and
    skipped whole. Adding layers did not change the format version (4 then): without the flag a
    stream is unchanged, and a reader that predates layers refuses the flag as an unknown bit.

End marker::

    0   2  sync A5 45
       v5  total frames, v5 packets written
        2  CRC-16 over sync .. packets

Every length and count is checked against its bound as soon as it is parsed, before anything is
allocated or waited for.

The code: `bitstream.layout` holds the numbers, `bitstream.header` the header, `bitstream.items`
the items after it; this module re-exports all three, the one name the rest of the code imports.
"""

from __future__ import annotations

from .header import (
    IncompleteError,
    StreamHeader,
    encode_header,
    parse_header,
)
from .items import (
    EndMarker,
    InvalidItemError,
    LayerItem,
    ModelChunk,
    Packet,
    encode_end,
    encode_layer_item,
    encode_model_chunks,
    encode_packet,
    parse_item,
)
from .layout import (
    APPEARANCE,
    BACKGROUND,
    COMMON_FRAME_RATES,
    COMMON_FRAME_SIZES,
    CONVENTIONAL,
    END_SYNC,
    FLAG_LAYERS,
    FORMAT_VERSION,
    ITEM_KINDS,
    ITEM_SYNCS,
    LAYER_NAMES,
    LAYER_SYNC,
    MAGIC,
    MAX_COMPONENTS,
    MAX_DIMENSION,
    MAX_FRAME_INDEX,
    MAX_FRAME_RATE_TERM,
    MAX_FRAMES_PER_PACKET,
    MAX_HEADER_BYTES,
    MAX_INTRA_PERIOD,
    MAX_LAYER_ID,
    MAX_LAYER_PAYLOAD,
    MAX_MODEL_BYTES,
    MAX_MODEL_CHUNKS,
    MAX_PAYLOAD,
    MAX_PREFIX_BYTES,
    MAX_TIMESTAMP_US,
    MODEL_CHUNK_BYTES,
    MODEL_SYNC,
    PACKET_KIND,
    PACKET_SYNC,
    REGION,
    STEP_CODE_BIAS,
    STEP_CODE_VALUES,
    STEP_CODES_PER_OCTAVE,
    SYNC,
    item_kind_of,
    layer_name,
    payload_bound,
    snap_steps,
    step_codes,
)

__all__ = [
    "MAGIC",
    "FORMAT_VERSION",
    "COMMON_FRAME_RATES",
    "COMMON_FRAME_SIZES",
    "STEP_CODE_BIAS",
    "STEP_CODES_PER_OCTAVE",
    "STEP_CODE_VALUES",
    "MAX_COMPONENTS",
    "MAX_FRAMES_PER_PACKET",
    "MAX_PAYLOAD",
    "MAX_MODEL_BYTES",
    "MODEL_CHUNK_BYTES",
    "MAX_MODEL_CHUNKS",
    "MAX_FRAME_INDEX",
    "MAX_TIMESTAMP_US",
    "MAX_INTRA_PERIOD",
    "MAX_FRAME_RATE_TERM",
    "MAX_DIMENSION",
    "MAX_HEADER_BYTES",
    "SYNC",
    "PACKET_KIND",
    "PACKET_SYNC",
    "MODEL_SYNC",
    "END_SYNC",
    "LAYER_SYNC",
    "FLAG_LAYERS",
    "APPEARANCE",
    "BACKGROUND",
    "CONVENTIONAL",
    "REGION",
    "LAYER_NAMES",
    "MAX_LAYER_ID",
    "MAX_LAYER_PAYLOAD",
    "layer_name",
    "ITEM_KINDS",
    "ITEM_SYNCS",
    "item_kind_of",
    "MAX_PREFIX_BYTES",
    "payload_bound",
    "step_codes",
    "snap_steps",
    "StreamHeader",
    "encode_header",
    "IncompleteError",
    "parse_header",
    "Packet",
    "ModelChunk",
    "EndMarker",
    "LayerItem",
    "encode_packet",
    "encode_layer_item",
    "encode_model_chunks",
    "encode_end",
    "InvalidItemError",
    "parse_item",
]
