"""The region layer's items: a box of the frame (an occluder over the face) coded conventionally
and composited over the model's picture.

Why: when the model misses one compact region of the face (`codec.conventional.occlusion`), only
that region needs real pixels. Every run of such frames is one *segment*: one box for the run (the
union of its frames' boxes), cut from each source frame and coded by the conventional layer's own
low-delay codec (`codec.conventional.video`, at the same quality and scale), key frame first.

Each frame's entry, packed per packet group as the conventional layer's (`layer.group_entries`)::

    flags (1 byte: bit 0 = this frame starts a segment) | frames left in the segment, this one
    included (varint)
    [segment start only] version (1 byte, `REGION_VERSION`) | codec id | quality | scale (1 byte
    each) | box x0 | y0 | width | height (pixels, varints) | feather (pixels, 1 byte)
    the codec's packet for the box

Decoder (`RegionPictures`): ``patch(t)`` in frame order gives the box and its decoded pixels,
composited over the model's render with `composite` (a linear ramp of ``feather`` pixels inside
the box's edges, none along the frame's own edges). Loss follows the conventional layer's policy:
the frames of a segment whose entry is lost or damaged hold the segment's last decoded pixels;
when a segment's first entry is lost (its box unknown) or its header is refused, its frames are
marked ``frozen`` (the decoder holds the last picture it showed), so the model's mouth never
shows where the occluder was. A header naming another version, a box outside the frame, a scale
over `MAX_SCALE` or a coded size that is not the one its box gives is refused (a notice), so a
damaged or hostile header cannot make the codec allocate more than the frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from bitstream.errors import BitstreamError
from bitstream.varint import decode_varint, encode_varint
from codec.conventional.layer import (
    MAX_SCALE,
    SEGMENT_START,
    continuation,
    entry_parts,
    group_entries,
    runs,
    split_payloads,
)
from codec.conventional.occlusion import Box
from codec.conventional.video import CODECS, SegmentDecoder, SegmentFormat, VideoCodecError, encode_segment

REGION_VERSION = 1
#: Width of the blend between the region's pixels and the model's render (pixels, inside the box).
FEATHER_PX = 3
MAX_FEATHER_PX = 32


@dataclass(frozen=True)
class RegionSegment:
    """What a segment's first entry declares: its codec format (coded size), box and feather."""

    fmt: SegmentFormat
    box: Box
    feather: int


@dataclass
class RegionReport:
    """What the encoder's pass sent: segments (start, stop, box), bytes of codec packets and of
    entry fields, and the patches the decoder will composite (frame index -> box pixels, YCrCb)."""

    segments: list[tuple[int, int, Box]] = field(default_factory=list)
    packet_bytes: int = 0
    field_bytes: int = 0
    patches: dict[int, np.ndarray] = field(default_factory=dict)


def segment_boxes(boxes: dict[int, Box]) -> list[tuple[int, int, Box]]:
    """(start, stop, box) of each run of consecutive frames in ``boxes``: the union of their boxes."""
    frames = np.zeros(max(boxes, default=-1) + 1, bool)
    frames[list(boxes)] = True
    out = []
    for start, stop in runs(frames):
        union = boxes[start]
        for t in range(start + 1, stop):
            union = union.union(boxes[t])
        out.append((start, stop, union))
    return out


def _start_fields(segment: RegionSegment) -> bytes:
    fmt, box = segment.fmt, segment.box
    return (bytes([REGION_VERSION, fmt.codec, fmt.quality, fmt.scale]) + encode_varint(box.x0, 3)
            + encode_varint(box.y0, 3) + encode_varint(box.width, 3) + encode_varint(box.height, 3)
            + bytes([segment.feather]))


def code_regions(frames: np.ndarray, boxes: dict[int, Box], codec: int, quality: int, scale: int, fps: Fraction,
                 frames_per_item: int) -> tuple[dict[int, bytes], RegionReport]:
    """The layer's items (first frame of each group -> payload) for the frames ``boxes`` names
    (frame -> its region's box), one segment per run, and the report (patches decoded as the decoder will)."""
    bodies: dict[int, bytes] = {}
    report = RegionReport()
    for start, stop, box in segment_boxes(boxes):
        fmt = SegmentFormat.for_frame(codec, quality, scale, box.width, box.height)
        crops = np.ascontiguousarray(frames[start:stop][:, box.slices[0], box.slices[1]])
        packets = encode_segment(crops, fmt, fps)
        for offset, patch in enumerate(SegmentDecoder(fmt, box.width, box.height).decode(packets)):
            report.patches[start + offset] = patch
        report.segments.append((start, stop, box))
        header = _start_fields(RegionSegment(fmt, box, FEATHER_PX))
        for offset, packet in enumerate(packets):
            t = start + offset
            flags = bytes([SEGMENT_START if offset == 0 else 0]) + encode_varint(stop - t, 4)
            bodies[t] = flags + (header if offset == 0 else b"") + packet
            report.packet_bytes += len(packet)
    items, framed = group_entries(bodies, frames_per_item)
    report.field_bytes = framed - report.packet_bytes
    return items, report


@dataclass(frozen=True)
class _Entry:
    starts: RegionSegment | None  # the segment's declaration when this frame starts one
    length: int  # frames left in the segment, this one included
    packet: bytes


def parse_entry(body: bytes, where: str, width: int, height: int) -> _Entry:
    """One frame's entry, its segment header checked against a ``width`` x ``height`` frame
    (`BitstreamError` with one line saying what is wrong)."""
    if not body:
        raise BitstreamError(f"{where}: empty region entry")
    left, pos = decode_varint(body, 1, 4)
    if not left:
        raise BitstreamError(f"{where}: region entry with no frames left in its segment")
    if not body[0] & SEGMENT_START:
        return _Entry(None, left, body[pos:])
    if len(body) < pos + 4:
        raise BitstreamError(f"{where}: region segment header cut short")
    version, codec, quality, scale = body[pos:pos + 4]
    if version != REGION_VERSION:
        raise BitstreamError(f"{where}: region segment version {version} (this decoder reads {REGION_VERSION})")
    pos += 4
    numbers = []
    for _ in range(4):
        value, pos = decode_varint(body, pos, 3)
        numbers.append(value)
    if pos >= len(body):
        raise BitstreamError(f"{where}: region segment header cut short")
    feather, pos = body[pos], pos + 1
    x0, y0, box_w, box_h = numbers
    if codec not in CODECS or not 1 <= scale <= MAX_SCALE or feather > MAX_FEATHER_PX:
        raise BitstreamError(f"{where}: region segment header names codec {codec}, scale {scale}, feather {feather}")
    if not box_w or not box_h or x0 + box_w > width or y0 + box_h > height:
        raise BitstreamError(f"{where}: region box {box_w}x{box_h} at ({x0}, {y0}) is not inside the "
                             f"{width}x{height} frame")
    box = Box(x0, y0, x0 + box_w, y0 + box_h)
    return _Entry(RegionSegment(SegmentFormat.for_frame(codec, quality, scale, box_w, box_h), box, feather), left,
                  body[pos:])


def feather_weights(box: Box, feather: int, width: int, height: int) -> np.ndarray:
    """(box height, box width) float32 weights of the region's pixels: 1 inside, a linear ramp
    over ``feather`` pixels at each box edge that is not the frame's own edge."""
    def ramp(size: int, at_low_edge: bool, at_high_edge: bool) -> np.ndarray:
        index = np.arange(size, dtype=np.float32)
        low = np.ones(size, np.float32) if at_low_edge else (index + 1) / (feather + 1)
        high = np.ones(size, np.float32) if at_high_edge else (size - index) / (feather + 1)
        return np.clip(np.minimum(low, high), 0.0, 1.0)

    rows = ramp(box.height, box.y0 == 0, box.y1 == height)
    cols = ramp(box.width, box.x0 == 0, box.x1 == width)
    return np.minimum(rows[:, None], cols[None, :])


def composite(picture: np.ndarray, patch: np.ndarray, box: Box, feather: int = FEATHER_PX) -> np.ndarray:
    """``picture`` (H, W, 3) uint8 with ``patch`` (the box's pixels) blended in over ``box``."""
    height, width = picture.shape[:2]
    weights = feather_weights(box, feather, width, height)[..., None]
    out = picture.copy()
    under = out[box.slices].astype(np.float32)
    out[box.slices] = np.clip(np.rint(weights * patch.astype(np.float32) + (1.0 - weights) * under), 0, 255)
    return out


def payload_bytes(payloads: dict[int, bytes], width: int, height: int) -> dict[str, int]:
    """Bytes of the layer by part (codec packets, entry fields), read without decoding (`sadm info`),
    and the frames and segments it codes."""
    return entry_parts(payloads, "region", lambda body, where: parse_entry(body, where, width, height))


@dataclass(frozen=True)
class Patch:
    """A frame's region: its box, the decoded pixels and the feather; ``frozen``: the region is
    known to be there but its pixels are not (the decoder holds its last picture)."""

    box: Box | None
    pixels: np.ndarray | None
    feather: int = FEATHER_PX

    @property
    def frozen(self) -> bool:
        return self.pixels is None

    def over(self, picture: np.ndarray) -> np.ndarray:
        """``picture`` with this region composited in (`composite`)."""
        return composite(picture, self.pixels, self.box, self.feather)


class RegionPictures:
    """The decoder's walk over the layer: `patch(t)` for t = 0, 1, ... in order."""

    def __init__(self, payloads: dict[int, bytes], width: int, height: int, where: str = "stream"):
        self.width, self.height, self.where = width, height, where
        self.entries, self.notices = split_payloads(payloads, where, what="region")
        self.shown = 0  # region patches composited (held ones included)
        self.frozen = 0  # frames whose region could not be shown (the last picture held)
        self._segment_end = -1
        self._segment: RegionSegment | None = None
        self._patches: dict[int, np.ndarray] = {}
        self._last: np.ndarray | None = None

    def patch(self, t: int) -> Patch | None:
        """Frame ``t``'s region, or None where the model's picture is shown as it is."""
        body = self.entries.get(t)
        if body is not None:
            try:
                entry = parse_entry(body, f"{self.where}: frame {t}", self.width, self.height)
            except BitstreamError as exc:
                self.notices.append(f"{exc}; the last picture is held")
                entry = None
                if t >= self._segment_end:  # a refused segment start: freeze this frame at least
                    self._segment_end, self._segment, self._patches = t + 1, None, {}
            if entry is not None and entry.starts is not None:
                self._start(t, entry)
            elif entry is not None and t >= self._segment_end:  # its segment's start was lost
                self.notices.append(f"{self.where}: region frame {t}: the start of its segment is missing; "
                                    "the last picture is held until the next key frame")
                self._segment_end, self._segment, self._patches = t + entry.length, None, {}
        if t >= self._segment_end:
            return None
        if self._segment is None:
            self.frozen += 1
            return Patch(None, None)
        pixels = self._patches.pop(t, None)
        if pixels is None:
            pixels = self._last
        if pixels is None:
            self.frozen += 1
            return Patch(None, None)
        self.shown += 1
        self._last = pixels
        return Patch(self._segment.box, pixels, self._segment.feather)

    def _start(self, t: int, first: _Entry) -> None:
        """Decode the segment starting at ``t`` up to its first missing or damaged entry."""
        self._segment_end, self._segment, self._patches, self._last = t + first.length, first.starts, {}, None
        packets = [first.packet]

        def parse(body: bytes, where: str) -> _Entry:
            return parse_entry(body, where, self.width, self.height)

        for u in range(t + 1, t + first.length):
            entry = continuation(self.entries.get(u), parse, f"{self.where}: frame {u}")
            if entry is None:
                self.notices.append(f"{self.where}: region frame {u} is missing or damaged; "
                                    "the segment's last pixels are held until the next key frame")
                break
            packets.append(entry.packet)
        box = first.starts.box
        try:
            patches = SegmentDecoder(first.starts.fmt, box.width, box.height).decode(packets)
        except VideoCodecError as exc:
            self.notices.append(f"{self.where}: region segment at frame {t}: {exc}; the last picture is held")
            self._segment = None
            return
        self._patches = {t + i: p for i, p in enumerate(patches)}
