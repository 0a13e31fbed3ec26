"""The surround layer's items: every ``period``-th model frame as a low-delay video picture.

Encoder (`code_surround`): every run of frames the model draws is one segment
(`codec.conventional.video`) of its frames ``start, start + period, ...``, key frame first. Each
coded frame's entry is the conventional layer's (`codec.conventional.layer.entry_fields`: flags,
coded frames left in the segment, and at a segment start its format), and at a segment start one
more byte, the period, before the codec's packet. Entries are packed per packet group
(`codec.conventional.layer.group_entries`).

Decoder (`SurroundPictures`): ``picture(t)`` in frame order gives frame ``t``'s decoded picture,
or None where it carries none (between samples, or lost). A segment is decoded up to its first
missing or damaged entry; the frames after it keep the last backdrop (`codec.surround.backdrop`),
until the next segment's key frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from bitstream.errors import BitstreamError
from codec.conventional.layer import (
    continuation,
    declares_stream_size,
    entry_fields,
    entry_parts,
    group_entries,
    parse_entry,
    runs,
    split_payloads,
)
from codec.conventional.video import SegmentDecoder, SegmentFormat, VideoCodecError, encode_segment
from codec.surround import MAX_PERIOD


@dataclass
class SurroundReport:
    """What the encoder's pass sent: segments (first frame, stop, period), bytes of codec packets
    and of entry fields, and the pictures the decoder will decode (frame index -> YCrCb frame)."""

    segments: list[tuple[int, int, int]] = field(default_factory=list)
    packet_bytes: int = 0
    field_bytes: int = 0
    pictures: dict[int, np.ndarray] = field(default_factory=dict)


def code_surround(frames: np.ndarray, drawn: np.ndarray, fmt: SegmentFormat, period: int, fps: Fraction,
                  frames_per_item: int) -> tuple[dict[int, bytes], SurroundReport]:
    """The layer's items (first frame of each packet group -> payload) for the frames ``drawn``
    (T,) marks as the model's, one picture every ``period`` of them, and the report (with the
    pictures decoded as the decoder will decode them)."""
    if not 1 <= period <= MAX_PERIOD:
        raise ValueError(f"surround period {period}: from 1 to {MAX_PERIOD} frames")
    height, width = frames.shape[1:3]
    report = SurroundReport()
    entries: dict[int, bytes] = {}
    sample_fps = Fraction(fps) / period
    for start, stop in runs(drawn):
        sampled = list(range(start, stop, period))
        packets = encode_segment(frames[sampled], fmt, sample_fps)
        for t, picture in zip(sampled, SegmentDecoder(fmt, width, height).decode(packets), strict=True):
            report.pictures[t] = picture
        report.segments.append((start, stop, period))
        for index, (t, packet) in enumerate(zip(sampled, packets, strict=True)):
            head = entry_fields(fmt, len(sampled)) + bytes([period]) if index == 0 else \
                entry_fields(None, len(sampled) - index)
            entries[t] = head + packet
            report.packet_bytes += len(packet)
    items, framed = group_entries(entries, frames_per_item)
    report.field_bytes = framed - report.packet_bytes
    return items, report


def payload_bytes(payloads: dict[int, bytes]) -> dict[str, int]:
    """Bytes of the layer by part (codec packets, entry fields) and its pictures and segments, read
    without decoding (`sadm info`)."""
    parts = entry_parts(payloads, "surround", parse_entry, start_extra=1)  # the period byte is a field
    return {"pictures": parts.pop("frames"), **parts}


class SurroundPictures:
    """The decoder's walk over the layer: `picture(t)` for t = 0, 1, ... in order."""

    def __init__(self, payloads: dict[int, bytes], width: int, height: int, where: str = "stream"):
        self.width, self.height, self.where = width, height, where
        self.entries, self.notices = split_payloads(payloads, where, what="surround")
        self.decoded = 0  # pictures decoded
        self._pictures: dict[int, np.ndarray] = {}

    def picture(self, t: int) -> np.ndarray | None:
        """Frame ``t``'s surround picture, or None where it has none."""
        body = self.entries.get(t)
        if body is not None:
            try:
                entry = parse_entry(body, f"{self.where}: surround frame {t}")
            except BitstreamError as exc:
                self.notices.append(str(exc))
                entry = None
            if entry is not None and entry.starts is not None:
                self._start(t, entry)
        picture = self._pictures.pop(t, None)
        self.decoded += picture is not None
        return picture

    def _start(self, t: int, first) -> None:
        """Decode the segment starting at ``t`` up to its first missing entry. Its coded size must be
        the one its scale gives at the stream's frame size, and its period in range, else it is
        skipped (the backdrop stays as it was)."""
        self._pictures = {}
        fmt = first.starts
        period = first.packet[0] if first.packet else 0
        if not 1 <= period <= MAX_PERIOD or not declares_stream_size(fmt, self.width, self.height):
            self.notices.append(f"{self.where}: surround segment at frame {t} declares {fmt.width}x{fmt.height} at "
                                f"1/{fmt.scale} size every {period} frames, not what a {self.width}x{self.height} "
                                "stream has; it is skipped")
            return
        frames, packets = [t], [first.packet[1:]]
        for k in range(1, first.length):
            u = t + k * period
            entry = continuation(self.entries.get(u), parse_entry, f"{self.where}: surround frame {u}")
            if entry is None:
                self.notices.append(f"{self.where}: surround frame {u} is missing or damaged; the backdrop is "
                                    "held until the next key frame")
                break
            frames.append(u)
            packets.append(entry.packet)
        try:
            pictures = SegmentDecoder(fmt, self.width, self.height).decode(packets)
        except VideoCodecError as exc:
            self.notices.append(f"{self.where}: surround segment at frame {t}: {exc}; the backdrop is held")
            return
        self._pictures = dict(zip(frames, pictures, strict=False))


__all__ = ["SurroundPictures", "SurroundReport", "code_surround", "payload_bytes"]
