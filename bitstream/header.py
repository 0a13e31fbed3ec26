"""The stream header (`StreamHeader`): what a decoder must know before the first packet, written and
parsed with every field checked against its bound (the layout is in `bitstream.format`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import construct as cs
import numpy as np

from .checksum import FINGERPRINT_BYTES, crc16
from .errors import BitstreamError
from .layout import (
    COMMON_FRAME_RATES,
    COMMON_FRAME_SIZES,
    FLAG_LAYERS,
    FLAG_MODEL,
    FLAG_MOMENTUM,
    FLAG_OFFSETS,
    FLAG_TEXTURE,
    FLAG_TOTAL,
    FORMAT_VERSION,
    HEADER_BODY,
    KNOWN_FLAGS,
    MAGIC,
    MAX_COMPONENTS,
    MAX_DIMENSION,
    MAX_FRAME_INDEX,
    MAX_FRAME_RATE_TERM,
    MAX_FRAMES_PER_PACKET,
    MAX_INTRA_PERIOD,
    STEP_CODE_VALUES,
    frame_rate_code,
    frame_size_code,
    nibble_bytes,
    one_line,
    pack_nibbles,
    snap_steps,
    step_codes,
    unpack_nibbles,
)
from .prediction import MOMENTUM_CODE_VALUES, momentum_codes
from .quant import QuantizerSteps
from .tables import INTRA_SCALE_CODE_VALUES, SCALE_CODE_VALUES, ScaleTables, intra_scale_codes, scale_codes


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
    layers: bool = False
    """The stream may carry layer items (FLAG_LAYERS); without it a reader skips any it meets."""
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
    flags = (FLAG_TEXTURE if h.texture_present else 0) | (FLAG_MODEL if h.model_embedded else 0)
    flags |= FLAG_OFFSETS if h.intra_offsets is not None else 0
    flags |= FLAG_MOMENTUM if h.momentum is not None else 0
    flags |= FLAG_TOTAL if h.total_frames is not None else 0
    flags |= FLAG_LAYERS if h.layers else 0
    rate_code = frame_rate_code(h.frame_rate)
    size_code = frame_size_code(h.width, h.height)
    body = HEADER_BODY.build(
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
        parts.append(pack_nibbles(momentum_codes(h.momentum)))
    parts.append(pack_nibbles(intra_scale_codes(h.scales.intra[0])))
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
        body = HEADER_BODY.parse(bytes(buf[5 : 5 + _HEADER_BODY_MAX]))
    except cs.StreamError:
        raise IncompleteError(len(buf) + 1) from None
    except cs.ConstructError as exc:
        raise BitstreamError(f"stream header at byte {offset}: {one_line(exc)}") from None
    if body.flags & ~KNOWN_FLAGS:
        raise BitstreamError(f"stream header at byte {offset + 5}: unknown flag bits 0x{body.flags & ~KNOWN_FLAGS:02x} "
                             "(written by a newer sadm?)")
    if body.codes.rate_code > len(COMMON_FRAME_RATES):
        raise BitstreamError(f"stream header at byte {offset + 6}: unknown frame-rate code {body.codes.rate_code}")
    if body.codes.size_code > len(COMMON_FRAME_SIZES):
        raise BitstreamError(f"stream header at byte {offset + 6}: unknown frame-size code {body.codes.size_code}")
    body_len = body.end
    n_texture = body.n_texture if body.flags & FLAG_TEXTURE else 0
    d = body.n_pose + body.n_shape + n_texture
    has_off = bool(body.flags & FLAG_OFFSETS)
    has_mom = bool(body.flags & FLAG_MOMENTUM)
    pos = 5 + body_len
    size = pos + d + (2 * d if has_off else 0) + (nibble_bytes(d) if has_mom else 0) + nibble_bytes(d) + 2 * d + 2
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
        momentum = MOMENTUM_CODE_VALUES[unpack_nibbles(raw[pos : pos + nibble_bytes(d)], d)]
        pos += nibble_bytes(d)
    intra_codes = unpack_nibbles(raw[pos : pos + nibble_bytes(d)], d)
    if not intra_codes.all():
        raise BitstreamError(f"stream header at byte {offset + pos}: intra scale code 0 is invalid")
    pos += nibble_bytes(d)
    stored = SCALE_CODE_VALUES[np.frombuffer(raw, dtype=np.uint8, count=2 * d, offset=pos)].reshape(2, d)
    scales = np.concatenate([INTRA_SCALE_CODE_VALUES[intra_codes][None], np.zeros((1, d), dtype=np.int64),
                             stored])
    if body.codes.rate_code:
        rate = COMMON_FRAME_RATES[body.codes.rate_code - 1]
        body.fps_num, body.fps_den = rate.numerator, rate.denominator
    if body.codes.size_code:
        body.width, body.height = COMMON_FRAME_SIZES[body.codes.size_code - 1]
    if bool(body.flags & FLAG_TEXTURE) != (n_texture > 0):
        raise BitstreamError(f"stream header at byte {offset}: texture flag disagrees with {n_texture} components")
    try:
        return StreamHeader(
            fps_num=body.fps_num, fps_den=body.fps_den, width=body.width, height=body.height,
            n_pose=body.n_pose, n_shape=body.n_shape, n_texture=n_texture, steps=steps,
            scales=ScaleTables.from_array(scales), intra_period=body.intra_period,
            frames_per_packet=body.frames_per_packet, fingerprint=bytes(body.fingerprint),
            intra_offsets=offsets, model_embedded=bool(body.flags & FLAG_MODEL), momentum=momentum,
            total_frames=body.total_frames, layers=bool(body.flags & FLAG_LAYERS), version=version,
            offset=offset, size=size,
        )
    except BitstreamError as exc:
        raise BitstreamError(f"{exc} (at byte {offset})") from None


_HEADER_BODY_MAX = 1 + 1 + 5 + 5 + 3 + 3 + 3 + 3 + 1 + 5 + FINGERPRINT_BYTES
