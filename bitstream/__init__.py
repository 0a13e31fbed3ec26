"""Quantisation, entropy coding and framing of parameter vectors.

This package knows vectors and bytes, never faces: it must not import anything from `codec`.

Modules: ``quant`` (steps, quality mapping, closed-loop DPCM), ``prediction`` (momentum
coefficients of the DPCM prediction: header codes and the encoder's fit), ``tables`` (integer scale tables and
the probability tables derived from them), ``entropy`` (range coder), ``escape`` (out-of-range
values), ``format`` (wire format), ``stream`` (writer, reader, incremental parser),
``accounting`` (bits per frame, per layer too), ``layers`` (where layer items go: after the
packet of their frame), ``output_bound`` (how many frames a decoder may output for what
it received), ``packetiser`` (frames -> packets, one at a time: the intra and grouping rule),
``pipeline`` (values <-> stream end to end).
"""

from .accounting import LayerStats, PacketStats, StreamAccount
from .checksum import crc16, crc32, model_fingerprint
from .entropy import EntropyCoder
from .errors import BitstreamError
from .format import (
    APPEARANCE,
    BACKGROUND,
    CONVENTIONAL,
    FORMAT_VERSION,
    MAX_COMPONENTS,
    MAX_FRAMES_PER_PACKET,
    MAX_LAYER_PAYLOAD,
    MAX_MODEL_BYTES,
    MAX_PAYLOAD,
    EndMarker,
    LayerItem,
    ModelChunk,
    Packet,
    StreamHeader,
    encode_end,
    encode_header,
    encode_layer_item,
    encode_model_chunks,
    encode_packet,
    parse_header,
)
from .layers import LayerInterleaver
from .output_bound import FrameTimeline, OutputLimits, concealable_gap
from .packetiser import PacketGrouping, Packetiser, PacketPlan, intra_mask_for, plan_packets
from .pipeline import (
    DecodedStream,
    EncodedStream,
    PacketDecoder,
    PayloadTally,
    Playout,
    decode_stream,
    encode_stream,
)
from .prediction import fit_momentum
from .quant import DpcmDecoder, DpcmEncoder, QuantizerSteps, steps_for_quality
from .stream import Event, EventKind, ModelData, PacketParser, StreamReader, StreamWriter
from .tables import ScaleTables, fit_scales, fit_scales_from

__all__ = [
    "APPEARANCE",
    "BACKGROUND",
    "CONVENTIONAL",
    "FORMAT_VERSION",
    "MAX_COMPONENTS",
    "MAX_FRAMES_PER_PACKET",
    "MAX_LAYER_PAYLOAD",
    "MAX_MODEL_BYTES",
    "MAX_PAYLOAD",
    "BitstreamError",
    "DecodedStream",
    "DpcmDecoder",
    "DpcmEncoder",
    "EncodedStream",
    "EndMarker",
    "EntropyCoder",
    "Event",
    "EventKind",
    "FrameTimeline",
    "LayerInterleaver",
    "LayerItem",
    "LayerStats",
    "ModelChunk",
    "ModelData",
    "OutputLimits",
    "Packet",
    "PacketDecoder",
    "PacketGrouping",
    "PacketParser",
    "PacketPlan",
    "PayloadTally",
    "Playout",
    "PacketStats",
    "Packetiser",
    "QuantizerSteps",
    "ScaleTables",
    "StreamAccount",
    "StreamHeader",
    "StreamReader",
    "StreamWriter",
    "concealable_gap",
    "crc16",
    "crc32",
    "decode_stream",
    "encode_end",
    "encode_header",
    "encode_layer_item",
    "encode_model_chunks",
    "encode_packet",
    "encode_stream",
    "fit_momentum",
    "fit_scales",
    "fit_scales_from",
    "intra_mask_for",
    "model_fingerprint",
    "parse_header",
    "plan_packets",
    "steps_for_quality",
]
