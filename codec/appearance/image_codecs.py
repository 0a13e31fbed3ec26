"""Still-image codecs for 8-bit YUV 4:2:0 planes, cut into a header sent once and a payload per image.

Why: an innovation (`codec.appearance.innovation`) is a small picture, the texture grid (about
60 x 82 luma pixels on carphone) with chroma at half resolution, coded at a few hundred bytes. At
that size what each file repeats matters: the AV1 sequence header (13 bytes with its temporal
delimiter), HEVC's parameter sets (about 80 bytes), JPEG's tables (about 300 bytes) are the same
for every picture of one grid and setting, so they are the ``header``, sent once per session; each
innovation carries only its ``payload``. The decoder joins them again.

Every decoder here reproduces the encoder's picture exactly the same on every machine:

* ``av1``: libsvtav1 encodes, libdav1d decodes (through PyAV). AV1 decoding is exactly specified
  (every conforming decoder outputs the same samples; dav1d's assembly matches its C code).
* ``hevc``: libx265 encodes, FFmpeg's native HEVC decoder decodes; exactly specified too.
* ``webp``: libwebp encodes a lossy WebP, FFmpeg's VP8 decoder decodes it to YUV (VP8 decoding is
  exactly specified; no colour conversion, the planes are coded as they are).
* ``jpeg``: OpenCV (libjpeg-turbo) codes the three planes as one grey picture (luma above, the two
  chroma planes side by side below: the I420 layout). Its integer IDCT gives the same samples in its
  SIMD and C code, but JPEG decoding is specified only to a tolerance, so other libraries may differ.

Before any library sees the bytes, the decoder reads the picture size the header declares and
refuses any other than the grid's (and FFmpeg's ``max_pixels`` caps what its decoders allocate), and
refuses a payload that carries headers of its own (which could declare another size).

Quality knobs are each codec's own: ``av1`` CRF 1..63 and ``hevc`` QP 0..51 (lower is better),
``webp`` and ``jpeg`` quality 1..100 (higher is better); `PlaneCodec.best` and ``worst`` say which.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

import cv2
import numpy as np

from codec.appearance.bitreader import BitReader, HeaderError

# SVT-AV1 prints its configuration banner at every encoder start unless told to log errors only.
os.environ.setdefault("SVT_LOG", "1")

#: Y (h, w), Cb (h/2, w/2), Cr (h/2, w/2), uint8.
Planes = tuple[np.ndarray, np.ndarray, np.ndarray]


class CodecError(ValueError):
    """A codec library refused the bytes, or its output was not one picture of the expected size."""


@dataclass(frozen=True)
class PlaneCodec:
    """One still-image codec: how it encodes, splits, checks and decodes (see the module docstring)."""

    name: str
    description: str
    best: int  # the quality knob's value for the best pictures
    worst: int  # ... and for the smallest
    encode: Callable[[Planes, int, dict[str, str]], bytes]  # (planes, quality, options) -> whole bitstream
    split: Callable[[bytes], tuple[bytes, bytes]]  # whole bitstream -> (header, payload)
    declared_size: Callable[[bytes, bytes], tuple[int, int]]  # (header, payload) -> (width, height)
    decode: Callable[[bytes, bytes, tuple[int, int]], Planes]  # (header, payload, (w, h)) -> planes
    #: Encoder options (PyAV's, by name), which a caller may override one by one; the quality knob
    #: is added to them by ``encode``.
    options: dict[str, str]

    def check_quality(self, quality: int) -> None:
        low, high = sorted((self.best, self.worst))
        if not low <= quality <= high:
            raise ValueError(f"{self.name} quality {quality} is outside {low}..{high}")


# ------------------------------------------------------------------------------ PyAV plumbing
def _pyav_encode(encoder: str, planes: Planes, options: dict[str, str]) -> bytes:
    """One picture through a PyAV encoder (one thread, flushed): its packets' bytes joined."""
    import av

    if encoder not in av.codecs_available:
        raise CodecError(f"this PyAV build has no {encoder} encoder")
    height, width = planes[0].shape
    ctx = av.CodecContext.create(encoder, "w")
    ctx.width, ctx.height = width, height
    ctx.pix_fmt = "yuv420p"
    ctx.time_base = Fraction(1, 30)
    ctx.framerate = Fraction(30)
    ctx.thread_count = 1
    ctx.options = dict(options)
    frame = av.VideoFrame(width, height, "yuv420p")
    for plane, values in zip(frame.planes, planes, strict=True):
        rows = np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)
        rows[: values.shape[0], : values.shape[1]] = values
    frame.pts = 0
    try:
        ctx.open()
        packets = [*ctx.encode(frame), *ctx.encode(None)]
    except av.error.FFmpegError as exc:
        raise CodecError(f"{encoder} could not encode with {options} ({exc})") from None
    return b"".join(bytes(packet) for packet in packets)


def _pyav_decode(decoder: str, data: bytes, size: tuple[int, int]) -> Planes:
    """The one picture of ``data`` (width, height = ``size``) as yuv420p planes, or `CodecError`."""
    import av

    if decoder not in av.codecs_available:
        raise CodecError(f"this PyAV build has no {decoder} decoder")
    width, height = size
    ctx = av.CodecContext.create(decoder, "r")
    ctx.thread_count = 1
    # The coded picture may be padded up to whole 64-pixel blocks (HEVC's largest coding tree block).
    ctx.options = {"max_pixels": str(-(-width // 64) * 64 * -(-height // 64) * 64)}
    try:
        frames = [*ctx.decode(av.Packet(data)), *ctx.decode(None)]
    except (av.error.FFmpegError, ValueError) as exc:
        raise CodecError(f"{decoder} refused the bytes ({exc})") from None
    if len(frames) != 1:
        raise CodecError(f"{decoder} gave {len(frames)} pictures, not one")
    frame = frames[0]
    if (frame.width, frame.height) != (width, height) or frame.format.name != "yuv420p":
        raise CodecError(f"{decoder} gave a {frame.width}x{frame.height} {frame.format.name} picture, "
                           f"not {width}x{height} yuv420p")
    shapes = ((height, width), (height // 2, width // 2), (height // 2, width // 2))
    return tuple(np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)[: h, : w].copy()
                 for plane, (h, w) in zip(frame.planes, shapes, strict=True))


# ------------------------------------------------------------------------------ AV1
#: SVT-AV1 options, chosen by BD-rate (payload bytes at equal texture PSNR) on the held-out residuals
#: of carphone and single_face (``python3 -m tools.innovation_study --settings``): preset 2 with the
#: low-delay structure (``pred-struct=1``). Against it preset 4 in random-access mode needs 3.4% and
#: 6.7% more bytes, preset 4 low-delay 3.3% and 3.6%, preset 6 7-8%, at a half to a quarter of the
#: encoding time; preset 1 saves 2.7% and 4.5% at 2.7 and 3 times the time (126 and 260 ms an
#: innovation on a loaded 2-core AMD EPYC). AQ mode and CDEF moved the bytes by under 1%. One thread
#: (``lp=1``), constant rate factor (``rc=0``); ``encode`` appends ``crf=<quality>``.
AV1_OPTIONS = {"preset": "2", "svtav1-params": "lp=1:rc=0:pred-struct=1"}
_OBU_SEQUENCE_HEADER, _OBU_TEMPORAL_DELIMITER, _OBU_FRAME_HEADER, _OBU_TILE_GROUP, _OBU_FRAME = 1, 2, 3, 4, 6
_OBU_PADDING = 15
#: What an innovation's payload may hold: frames (or a frame header and its tile groups), padding.
_AV1_PAYLOAD_OBUS = {_OBU_FRAME_HEADER, _OBU_TILE_GROUP, _OBU_FRAME, _OBU_PADDING}


def _av1_obus(data: bytes) -> list[tuple[int, int, int]]:
    """(type, start, end) of each OBU of a low-overhead AV1 bitstream; each must carry its size."""
    obus, pos = [], 0
    while pos < len(data):
        header = data[pos]
        if header & 0x80 or not header & 0x02:
            raise HeaderError(f"OBU at byte {pos}: forbidden bit set or no size field")
        start = pos + 1 + (1 if header & 0x04 else 0)
        size, shift, cursor = 0, 0, start
        while True:
            if cursor >= len(data) or shift > 28:
                raise HeaderError(f"OBU at byte {pos}: size field ends early or is too long")
            byte = data[cursor]
            size |= (byte & 0x7F) << shift
            cursor, shift = cursor + 1, shift + 7
            if not byte & 0x80:
                break
        end = cursor + size
        if end > len(data):
            raise HeaderError(f"OBU at byte {pos}: {size} bytes declared, {len(data) - cursor} left")
        obus.append(((header >> 3) & 0x0F, pos, end))
        pos = end
    return obus


def _av1_encode(planes: Planes, quality: int, options: dict[str, str]) -> bytes:
    params = options.get("svtav1-params", "")
    return _pyav_encode("libsvtav1", planes, {**options, "svtav1-params": f"{params}:crf={quality}".lstrip(":")})


def _av1_split(data: bytes) -> tuple[bytes, bytes]:
    """Header: the temporal delimiter and sequence header before the first frame; payload: the rest."""
    obus = _av1_obus(data)
    first = next((start for kind, start, _ in obus if kind in _AV1_PAYLOAD_OBUS), len(data))
    return data[:first], data[first:]


def _av1_declared_size(header: bytes, payload: bytes) -> tuple[int, int]:
    """The maximum frame size of the header's one sequence header (AV1 spec 5.5), after checking that
    the header holds only a temporal delimiter and that sequence header, and the payload only frames."""
    kinds = [(kind, start, end) for kind, start, end in _av1_obus(header)]
    if [k for k, _, _ in kinds if k != _OBU_TEMPORAL_DELIMITER] != [_OBU_SEQUENCE_HEADER]:
        raise HeaderError("the AV1 header must hold one sequence header (and a temporal delimiter)")
    if any(kind not in _AV1_PAYLOAD_OBUS for kind, _, _ in _av1_obus(payload)):
        raise HeaderError("the AV1 payload holds an OBU other than frames and padding")
    _, start, end = next(o for o in kinds if o[0] == _OBU_SEQUENCE_HEADER)
    body = header[start:end]
    offset = 1 + (1 if body[0] & 0x04 else 0)
    while body[offset] & 0x80:  # skip the size field
        offset += 1
    bits = BitReader(body[offset + 1 :])
    bits.bits(3)  # seq_profile
    bits.bits(1)  # still_picture
    if bits.flag():  # reduced_still_picture_header
        bits.bits(5)
    else:
        if bits.flag():  # timing_info_present_flag
            raise HeaderError("AV1 sequence header with timing info: not what the innovation encoder writes")
        initial_display_delay = bits.flag()
        for _ in range(bits.bits(5) + 1):  # operating points
            bits.bits(12)  # operating_point_idc
            if bits.bits(5) > 7:  # seq_level_idx
                bits.bits(1)  # seq_tier
            if initial_display_delay and bits.flag():
                bits.bits(4)
    width_bits, height_bits = bits.bits(4) + 1, bits.bits(4) + 1
    return bits.bits(width_bits) + 1, bits.bits(height_bits) + 1


def _av1_decode(header: bytes, payload: bytes, size: tuple[int, int]) -> Planes:
    return _pyav_decode("libdav1d", header + payload, size)


# ------------------------------------------------------------------------------ HEVC
#: libx265 options: slowest preset, PSNR tuning, one intra picture, no encoder-information SEI.
HEVC_OPTIONS = {"preset": "veryslow", "tune": "psnr",
                "x265-params": "info=0:log-level=error:keyint=1:pools=1:frame-threads=1"}
_HEVC_VPS, _HEVC_SPS, _HEVC_PPS = 32, 33, 34


def _annexb_units(data: bytes) -> list[tuple[int, int, int]]:
    """(NAL type, start of its start code, end) of each NAL unit of an Annex-B HEVC bitstream."""
    marks, pos = [], data.find(b"\x00\x00\x01")
    while pos >= 0:
        marks.append(pos - 1 if pos > 0 and data[pos - 1] == 0 else pos)
        pos = data.find(b"\x00\x00\x01", pos + 3)
    units = []
    for index, mark in enumerate(marks):
        body = data.find(b"\x00\x00\x01", mark) + 3
        end = marks[index + 1] if index + 1 < len(marks) else len(data)
        if body >= end:
            raise HeaderError(f"empty NAL unit at byte {mark}")
        units.append(((data[body] >> 1) & 0x3F, mark, end))
    if not units or units[0][1] != 0:
        raise HeaderError("the HEVC bytes do not start with a start code")
    return units


def _hevc_encode(planes: Planes, quality: int, options: dict[str, str]) -> bytes:
    params = options.get("x265-params", "")
    return _pyav_encode("libx265", planes, {**options, "x265-params": f"{params}:qp={quality}".lstrip(":")})


def _hevc_split(data: bytes) -> tuple[bytes, bytes]:
    """Header: the NAL units before the first picture slice; payload: the slices."""
    first = next((start for kind, start, _ in _annexb_units(data) if kind < 32), len(data))
    return data[:first], data[first:]


def _hevc_declared_size(header: bytes, payload: bytes) -> tuple[int, int]:
    """The output picture size of the header's one SPS (H.265 7.3.2.2: coded size less the conformance
    window), after checking that the payload holds picture slices only."""
    if any(kind >= 32 for kind, _, _ in _annexb_units(payload)):
        raise HeaderError("the HEVC payload holds a NAL unit other than picture slices")
    sps = [(start, end) for kind, start, end in _annexb_units(header) if kind == _HEVC_SPS]
    if len(sps) != 1:
        raise HeaderError(f"the HEVC header holds {len(sps)} sequence parameter sets, not one")
    start, end = sps[0]
    nal = header[header.find(b"\x00\x00\x01", start) + 5 : end]  # after the 2-byte NAL header
    rbsp = nal.replace(b"\x00\x00\x03", b"\x00\x00")  # emulation prevention bytes out
    bits = BitReader(rbsp)
    bits.bits(4)  # sps_video_parameter_set_id
    sub_layers = bits.bits(3)
    bits.bits(1)
    bits.bits(88)  # general profile
    bits.bits(8)  # general_level_idc
    present = [(bits.flag(), bits.flag()) for _ in range(sub_layers)]
    if sub_layers:
        bits.bits(2 * (8 - sub_layers))
    for profile, level in present:
        bits.bits(88 if profile else 0)
        bits.bits(8 if level else 0)
    bits.exp_golomb()  # sps_seq_parameter_set_id
    if bits.exp_golomb() != 1:  # chroma_format_idc
        raise HeaderError("the HEVC sequence parameter set is not 4:2:0")
    width, height = bits.exp_golomb(), bits.exp_golomb()
    if bits.flag():  # conformance window: the output is cropped by offsets in chroma samples
        left, right, top, bottom = (bits.exp_golomb() for _ in range(4))
        width, height = width - 2 * (left + right), height - 2 * (top + bottom)
    return width, height


def _hevc_decode(header: bytes, payload: bytes, size: tuple[int, int]) -> Planes:
    return _pyav_decode("hevc", header + payload, size)


# ------------------------------------------------------------------------------ WebP
_RIFF_BYTES = 20


#: libwebp options: its slowest, best method.
WEBP_OPTIONS = {"compression_level": "6"}


def _webp_encode(planes: Planes, quality: int, options: dict[str, str]) -> bytes:
    return _pyav_encode("libwebp", planes, {**options, "quality": str(quality)})


def _webp_split(data: bytes) -> tuple[bytes, bytes]:
    """No header: the 20-byte RIFF wrapper is rebuilt from the payload's length; payload: the VP8 frame."""
    if data[:4] != b"RIFF" or data[8:16] != b"WEBPVP8 ":
        raise HeaderError("not a simple lossy WebP file")
    size = int.from_bytes(data[16:20], "little")
    return b"", data[_RIFF_BYTES : _RIFF_BYTES + size]


def _webp_declared_size(header: bytes, payload: bytes) -> tuple[int, int]:
    """The size in the VP8 key frame header (RFC 6386 9.1)."""
    if header or len(payload) < 10 or payload[0] & 1 or payload[3:6] != b"\x9d\x01\x2a":
        raise HeaderError("not a VP8 key frame")
    return (int.from_bytes(payload[6:8], "little") & 0x3FFF, int.from_bytes(payload[8:10], "little") & 0x3FFF)


def _webp_decode(header: bytes, payload: bytes, size: tuple[int, int]) -> Planes:
    chunk = b"VP8 " + len(payload).to_bytes(4, "little") + payload + b"\x00" * (len(payload) & 1)
    return _pyav_decode("webp", b"RIFF" + (4 + len(chunk)).to_bytes(4, "little") + b"WEBP" + chunk, size)


# ------------------------------------------------------------------------------ JPEG
_SOS, _EOI = b"\xff\xda", b"\xff\xd9"
_SOF_MARKERS = {0xC0, 0xC1, 0xC2}


def _mosaic(planes: Planes) -> np.ndarray:
    """The I420 layout as one grey picture: Y above, Cb | Cr below."""
    return np.vstack([planes[0], np.hstack([planes[1], planes[2]])])


def _jpeg_encode(planes: Planes, quality: int, options: dict[str, str]) -> bytes:
    # The standard Huffman tables (not optimised per picture), so that the header is the same for all.
    ok, data = cv2.imencode(".jpg", _mosaic(planes), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CodecError(f"OpenCV could not write a JPEG at quality {quality}")
    return data.tobytes()


def _jpeg_segments(data: bytes) -> list[tuple[int, int, int]]:
    """(marker, start, end) of each marker segment up to and including the start of scan."""
    segments, pos = [], 2
    if data[:2] != b"\xff\xd8":
        raise HeaderError("not a JPEG file")
    while True:
        if pos + 4 > len(data) or data[pos] != 0xFF:
            raise HeaderError(f"JPEG marker expected at byte {pos}")
        marker, end = data[pos + 1], pos + 2 + int.from_bytes(data[pos + 2 : pos + 4], "big")
        segments.append((marker, pos, end))
        if marker == _SOS[1]:
            return segments
        pos = end


def _jpeg_split(data: bytes) -> tuple[bytes, bytes]:
    """Header: everything up to the scan data (tables, frame and scan headers); payload: the scan."""
    end = _jpeg_segments(data)[-1][2]
    if not data.endswith(_EOI):
        raise HeaderError("the JPEG file does not end with its end-of-image marker")
    return data[:end], data[end : -len(_EOI)]


def _jpeg_declared_size(header: bytes, payload: bytes) -> tuple[int, int]:
    """The frame header's size, as the luma size of the I420 mosaic; the payload must hold no marker
    other than byte stuffing and restart markers."""
    frames = [(start, end) for marker, start, end in _jpeg_segments(header) if marker in _SOF_MARKERS]
    if len(frames) != 1 or frames[0][1] - frames[0][0] < 9:
        raise HeaderError("the JPEG header holds no single frame header")
    start = frames[0][0]
    height = int.from_bytes(header[start + 5 : start + 7], "big")
    width = int.from_bytes(header[start + 7 : start + 9], "big")
    scan = np.frombuffer(payload, np.uint8)
    follows = scan[1:][scan[:-1] == 0xFF]
    if np.any((follows != 0) & ((follows < 0xD0) | (follows > 0xD7))) or (scan.size and scan[-1] == 0xFF):
        raise HeaderError("the JPEG payload holds a marker")
    return width, height * 2 // 3


def _jpeg_decode(header: bytes, payload: bytes, size: tuple[int, int]) -> Planes:
    width, height = size
    picture = cv2.imdecode(np.frombuffer(header + payload + _EOI, np.uint8), cv2.IMREAD_UNCHANGED)
    if picture is None or picture.shape != (height * 3 // 2, width) or picture.dtype != np.uint8:
        raise CodecError("libjpeg could not decode the picture, or it is not the grey I420 mosaic")
    half = width // 2
    return picture[:height].copy(), picture[height:, :half].copy(), picture[height:, half:].copy()


CODECS: dict[str, PlaneCodec] = {
    "av1": PlaneCodec("av1", "AV1 intra (libsvtav1 -> libdav1d)", 1, 63, _av1_encode, _av1_split,
                      _av1_declared_size, _av1_decode, AV1_OPTIONS),
    "hevc": PlaneCodec("hevc", "HEVC intra (libx265 -> FFmpeg hevc)", 0, 51, _hevc_encode, _hevc_split,
                       _hevc_declared_size, _hevc_decode, HEVC_OPTIONS),
    "webp": PlaneCodec("webp", "lossy WebP (libwebp -> FFmpeg VP8)", 100, 0, _webp_encode, _webp_split,
                       _webp_declared_size, _webp_decode, WEBP_OPTIONS),
    "jpeg": PlaneCodec("jpeg", "grey JPEG of the I420 mosaic (libjpeg-turbo via OpenCV)", 100, 1, _jpeg_encode,
                       _jpeg_split, _jpeg_declared_size, _jpeg_decode, {}),
}


def codec_named(name: str) -> PlaneCodec:
    if name not in CODECS:
        raise ValueError(f"image codec {name!r}: choose one of {', '.join(CODECS)}")
    return CODECS[name]
