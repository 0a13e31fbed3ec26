"""The conventional layer's items: segments of conventionally coded frames, packed per packet group.

Encoder (`code_conventional`): every run of frames marked conventional is one segment
(`codec.conventional.video`), key frame first. Each frame's entry is::

    flags (1 byte: bit 0 = this frame starts a segment, bit 1 = this frame's picture becomes the
    plate the model's next frames are drawn on) | frames left in the segment, this one included (varint)
    [segment start only] codec id | quality | scale (1 byte each) | coded width | coded height (varints)
    the codec's packet for the frame

and, as in the appearance layer, the entries of the frames one parameter packet carries go in one
layer item keyed by the group's first frame (offset and length varints before each entry: an item
costs 10-12 bytes of framing, too much per frame at tens of bits a frame).

Decoder (`ConventionalPictures`): ``picture(t)`` in frame order gives the conventional picture of
frame ``t``, or None where the model draws. A segment's length is in its first entry, so frames
whose entries were lost or damaged are still known to be conventional: they hold the last picture
(never the model's face), until the next segment's key frame. Every entry says how many frames its
segment has left, so when a segment's first entry is lost the frames of any later entry still
show a held picture (mid-grey if there is none yet), not the model.

The plate flag (`codec.conventional.plate`) is set by the encoder where it measured that drawing
the model's next frames over this picture (outside the head band) beats the trained plate. A
decoder that does not know the bit ignores it and draws on the trained plate; a decoder that lost
the entry, or held a picture there, keeps the plate it has (nothing is predicted from the plate,
so this costs quality for those frames, never a drift).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from bitstream.errors import BitstreamError
from bitstream.varint import decode_varint, encode_varint
from codec.appearance.coding import split_group
from codec.appearance.wire import AppearanceWireError
from codec.conventional.video import CODECS, SegmentDecoder, SegmentFormat, VideoCodecError, encode_segment

SEGMENT_START = 0x01
PLATE = 0x02
MAX_SCALE = 16
"""Largest down-scale factor a segment may declare."""


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a (T,) bool mask, half-open, in order."""
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


@dataclass
class ConventionalReport:
    """What the encoder's pass sent: segments, bytes of codec packets and of entry fields, and the
    pictures the decoder will show (frame index -> YCrCb frame)."""

    segments: list[tuple[int, int]] = field(default_factory=list)
    packet_bytes: int = 0
    field_bytes: int = 0
    pictures: dict[int, np.ndarray] = field(default_factory=dict)
    plates: set[int] = field(default_factory=set)  # frames whose picture becomes the plate


def entry_fields(fmt: SegmentFormat | None, left: int, plate: bool = False) -> bytes:
    """An entry's bytes before the codec packet: flags, frames left, and at a segment start its format."""
    flags = PLATE if plate else 0
    if fmt is None:
        return bytes([flags]) + encode_varint(left, 4)
    return (bytes([flags | SEGMENT_START]) + encode_varint(left, 4) + bytes([fmt.codec, fmt.quality, fmt.scale])
            + encode_varint(fmt.width, 3) + encode_varint(fmt.height, 3))


def framed_entry(offset: int, fmt: SegmentFormat | None, left: int, packet: bytes) -> bytes:
    """One frame's entry as it goes in its group's item: offset from the item's key frame and
    length (varints), then the entry (``fmt`` at a segment start, ``left`` frames left in the
    segment as far as the writer knows, this one included) and the codec's packet."""
    return _framed(offset, entry_fields(fmt, left) + packet)


def _framed(offset: int, body: bytes) -> bytes:
    """An entry's bytes in its item: offset from the item's key frame and length (varints), then it."""
    return encode_varint(offset, 2) + encode_varint(len(body), 3) + body


def code_conventional(frames: np.ndarray, mask: np.ndarray, fmt: SegmentFormat, fps: Fraction,
                      frames_per_item: int, choose_plates=None) -> tuple[dict[int, bytes], ConventionalReport]:
    """The layer's items (first frame of each group of ``frames_per_item`` -> payload) for the
    frames ``mask`` (T,) marks, and the report (with the decoded pictures, decoded as the decoder will).
    ``choose_plates``: given the decoded pictures (frame -> picture), the frames whose entries
    carry the plate flag (`codec.conventional.plate.choose_plates`); None: none do."""
    height, width = frames.shape[1:3]
    report = ConventionalReport()
    coded = []
    for start, stop in runs(mask):
        packets = encode_segment(frames[start:stop], fmt, fps)
        for offset, picture in enumerate(SegmentDecoder(fmt, width, height).decode(packets)):
            report.pictures[start + offset] = picture
        report.segments.append((start, stop))
        coded.append((start, stop, packets))
    report.plates = set(choose_plates(report.pictures)) if choose_plates is not None else set()
    entries: dict[int, bytes] = {}
    for start, stop, packets in coded:
        for offset, packet in enumerate(packets):
            t = start + offset
            entries[t] = entry_fields(fmt if offset == 0 else None, stop - t, t in report.plates) + packet
            report.packet_bytes += len(packet)
    items, framed = group_entries(entries, frames_per_item)
    report.field_bytes = framed - report.packet_bytes
    return items, report


def group_entries(bodies: dict[int, bytes], frames_per_item: int) -> tuple[dict[int, bytes], int]:
    """Per-frame entries packed in one item per group of ``frames_per_item`` frames (keyed by the
    group's first frame; each entry prefixed by its offset in the group and its length, varints),
    and the items' total bytes (`split_payloads` reads them back; the region and surround layers
    pack theirs the same way)."""
    groups: dict[int, bytearray] = {}
    for t, body in sorted(bodies.items()):
        key = t - t % frames_per_item
        groups.setdefault(key, bytearray()).extend(_framed(t - key, body))
    return {key: bytes(data) for key, data in groups.items()}, sum(map(len, groups.values()))


@dataclass(frozen=True)
class Entry:
    starts: SegmentFormat | None  # the segment's format when this frame starts one
    length: int  # frames left in the segment, this one included
    packet: bytes
    plate: bool = False  # this frame's picture becomes the plate (`PLATE`)


def parse_entry(body: bytes, where: str) -> Entry:
    if not body:
        raise BitstreamError(f"{where}: empty conventional entry")
    left, pos = decode_varint(body, 1, 4)
    if not left:
        raise BitstreamError(f"{where}: conventional entry with no frames left in its segment")
    plate = bool(body[0] & PLATE)
    if not body[0] & SEGMENT_START:
        return Entry(None, left, body[pos:], plate)
    if len(body) < pos + 3:
        raise BitstreamError(f"{where}: conventional segment header cut short")
    codec, quality, scale = body[pos], body[pos + 1], body[pos + 2]
    width, pos = decode_varint(body, pos + 3, 3)
    height, pos = decode_varint(body, pos, 3)
    if codec not in CODECS or scale < 1 or not width or not height:
        raise BitstreamError(f"{where}: conventional segment header names codec {codec}, scale {scale}, "
                             f"{width}x{height}")
    return Entry(SegmentFormat(codec, quality, scale, width, height), left, body[pos:], plate)


def declares_stream_size(fmt: SegmentFormat, width: int, height: int) -> bool:
    """Whether a segment's declared format is the one its scale gives at a ``width`` x ``height``
    stream (so a damaged or hostile header cannot make the codec allocate more)."""
    return fmt.scale <= MAX_SCALE and fmt == SegmentFormat.for_frame(fmt.codec, fmt.quality, fmt.scale, width, height)


def continuation(body: bytes | None, parse: Callable[[bytes, str], Any], where: str) -> Any | None:
    """The entry ``body`` holds if it goes on with the current segment: present, parsed by
    ``parse`` (this layer's, the region's or the surround's `parse_entry`; ``where`` names it in a
    refusal), and not a segment start; None where a segment's walk must stop (lost, damaged, or a
    new segment)."""
    try:
        entry = None if body is None else parse(body, where)
    except BitstreamError:
        return None
    return entry if entry is not None and entry.starts is None else None


def entry_parts(payloads: dict[int, bytes], what: str, parse: Callable[[bytes, str], Any],
                start_extra: int = 0) -> dict[str, int]:
    """Bytes of a layer packed with `group_entries` by part, read without decoding (`sadm info`):
    entries ("frames"), segments, codec packets (less ``start_extra`` bytes of fields a segment
    start carries inside its packet), fields, and the bytes of items that do not parse."""
    entries, damaged = split_payloads(payloads, "info", what=what)
    parts = {"frames": len(entries), "segments": 0, "packets": 0, "fields": 0,
             "damaged": sum(len(p) for p in payloads.values()) if damaged else 0}
    for t, body in entries.items():
        try:
            entry = parse(body, f"frame {t}")
        except BitstreamError:
            continue
        parts["segments"] += entry.starts is not None
        parts["packets"] += len(entry.packet) - start_extra * (entry.starts is not None)
    parts["fields"] = sum(len(p) for p in payloads.values()) - parts["packets"]
    return parts


def split_payloads(payloads: dict[int, bytes], where: str,
                   what: str = "conventional") -> tuple[dict[int, bytes], list[str]]:
    """Every frame's entry by frame index, and one line per item that does not parse (skipped);
    ``what`` names the layer in those lines (the region and surround layers pack theirs the same way)."""
    entries: dict[int, bytes] = {}
    damaged: list[str] = []
    for key, payload in sorted(payloads.items()):
        try:
            entries.update(split_group(payload, key, f"{where}: frame {key}", what=what))
        except AppearanceWireError as exc:
            damaged.append(str(exc))
    return entries, damaged


def payload_bytes(payloads: dict[int, bytes]) -> dict[str, int]:
    """Bytes of the layer by part (codec packets, entry fields), read without decoding (`sadm info`),
    and the frames and segments it codes."""
    return entry_parts(payloads, "conventional", parse_entry)


class ConventionalPictures:
    """The decoder's walk over the layer: `picture(t)` for t = 0, 1, ... in order."""

    def __init__(self, payloads: dict[int, bytes], width: int, height: int, where: str = "stream"):
        self.width, self.height, self.where = width, height, where
        self.entries, self.notices = split_payloads(payloads, where)
        self.shown = 0  # conventional pictures returned (held ones included)
        self.held = 0  # of them, the last picture repeated (an entry lost or damaged)
        self._segment_end = -1  # frames below this belong to the current segment
        self._pictures: dict[int, np.ndarray] = {}
        self._last: np.ndarray | None = None
        self.plate: np.ndarray | None = None
        """The picture the model's frames are drawn on from now (`PLATE`), once one has been shown."""
        self.plate_frame: int | None = None  # the frame whose picture that is

    @property
    def frames(self) -> list[int]:
        """Frame indices that carry a conventional entry."""
        return sorted(self.entries)

    def picture(self, t: int) -> np.ndarray | None:
        """Frame ``t``'s conventional picture, or None where the model draws it."""
        body = self.entries.get(t)
        entry = None
        if body is not None:
            try:
                entry = parse_entry(body, f"{self.where}: frame {t}")
            except BitstreamError as exc:
                self.notices.append(str(exc))
            if entry is not None and entry.starts is not None:
                self._start(t, entry)
            elif entry is not None and t >= self._segment_end:  # its segment's start was lost
                self.notices.append(f"{self.where}: conventional frame {t}: the start of its segment is missing; "
                                    "a held picture is shown until the next key frame")
                self._segment_end, self._pictures = t + entry.length, {}
        if t >= self._segment_end:
            return None
        picture = self._pictures.pop(t, None)
        self.shown += 1
        if picture is None:  # lost, damaged or undecodable: hold the last picture
            self.held += 1
            picture = self._last if self._last is not None else np.full((self.height, self.width, 3), 128, np.uint8)
        elif entry is not None and entry.plate:  # only a picture decoded for this very frame
            self.plate, self.plate_frame = picture, t
        self._last = picture
        return picture

    def _continues(self, u: int) -> bool:
        """Whether frame ``u``, just past the segment's declared end, carries an entry that goes on
        with it (not a segment start): a live sender cannot know a segment's length when it starts
        it, so its entries count only the frames it knew (`codec.live.conventional`); a file's
        segments are separated by model frames, so this never holds in a file."""
        body = self.entries.get(u)
        return body is not None and len(body) > 0 and not body[0] & SEGMENT_START

    def _start(self, t: int, first: Entry) -> None:
        """Decode the segment starting at ``t`` up to its first missing entry. Its coded size must be
        the one its scale gives at the stream's frame size (so a damaged or hostile header cannot
        make the codec allocate more), else its frames hold the last picture."""
        self._segment_end = t + first.length
        self._pictures = {}
        fmt = first.starts
        if not declares_stream_size(fmt, self.width, self.height):
            self.notices.append(f"{self.where}: conventional segment at frame {t} declares {fmt.width}x{fmt.height} "
                                f"at 1/{fmt.scale} size, not what a {self.width}x{self.height} stream has; "
                                "the last picture is held")
            return
        packets = [first.packet]
        u = t + 1
        while u < self._segment_end or self._continues(u):
            entry = continuation(self.entries.get(u), parse_entry, f"{self.where}: frame {u}")
            if entry is None:
                self.notices.append(f"{self.where}: conventional frame {u} is missing or damaged; "
                                    "the last picture is held until the next key frame")
                break
            self._segment_end = max(self._segment_end, u + entry.length)
            packets.append(entry.packet)
            u += 1
        try:
            pictures = SegmentDecoder(first.starts, self.width, self.height).decode(packets)
        except VideoCodecError as exc:
            self.notices.append(f"{self.where}: conventional segment at frame {t}: {exc}; the last picture is held")
            return
        self._pictures = {t + i: p for i, p in enumerate(pictures)}
