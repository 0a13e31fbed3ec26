"""The surround layer of a whole clip (``sadm encode --surround``)."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from codec.conventional.clip import codec_quality_for
from codec.conventional.video import CODEC_NAMES, DEFAULT_CODEC, QUALITY_RANGE, SegmentFormat
from codec.surround import (
    DEFAULT_PERIOD,
    RATE_PERIODS,
    RATE_SHARE,
    period_for_quality,
    surround_quality,
    surround_scale,
)
from codec.surround.layer import SurroundReport, code_surround


@dataclass
class SurroundLayer:
    """The layer's items (first frame of each packet group -> payload), its report and format."""

    items: dict[int, bytes]
    report: SurroundReport
    fmt: SegmentFormat
    period: int


def surround_layer(frames: np.ndarray, drawn: np.ndarray, quality: float, fps: Fraction, frames_per_item: int, *,
                   period: int = DEFAULT_PERIOD, codec: str = DEFAULT_CODEC) -> SurroundLayer:
    """The surround layer for ``frames`` (T, H, W, 3) YCrCb, on the frames ``drawn`` (T,) marks as
    the model's, at ``--quality`` ``quality`` (`codec.surround.surround_quality`), one picture
    every ``period`` frames, at the size `codec.surround.surround_scale` picks."""
    codec_id = CODEC_NAMES[codec]
    height, width = frames.shape[1:3]
    knob = surround_quality(codec_quality_for(quality, codec), QUALITY_RANGE[codec_id][1])
    fmt = SegmentFormat.for_frame(codec_id, knob, surround_scale(width), width, height)
    items, report = code_surround(frames, np.asarray(drawn, bool), fmt, period, fps, frames_per_item)
    return SurroundLayer(items, report, fmt, period)


class SurroundPlan:
    """The surround layer of one clip at any ``--quality`` (`at`) or rate (`for_rate`): with
    ``period`` None the period follows the quality (`codec.surround.period_for_quality`) or the
    rate, else it is fixed; each distinct coding is done once."""

    def __init__(self, frames: np.ndarray, drawn: np.ndarray, fps: Fraction, frames_per_item: int, *,
                 period: int | None = None, codec: str = DEFAULT_CODEC):
        self.frames, self.drawn, self.fps, self.frames_per_item = frames, np.asarray(drawn, bool), fps, frames_per_item
        self.period, self.codec = period, codec
        self._coded: dict[tuple[int, int], SurroundLayer] = {}

    def at(self, quality: float, period: int | None = None) -> SurroundLayer:
        """The layer at ``quality`` (and ``period``, when given; else the plan's own rule)."""
        if period is None:
            period = self.period if self.period is not None else period_for_quality(quality)
        knob = surround_quality(codec_quality_for(quality, self.codec), QUALITY_RANGE[CODEC_NAMES[self.codec]][1])
        if (knob, period) not in self._coded:
            self._coded[knob, period] = surround_layer(self.frames, self.drawn, quality, self.fps,
                                                       self.frames_per_item, period=period, codec=self.codec)
        return self._coded[knob, period]

    def for_rate(self, quality: float, target_kbps: float, base_kbps: float,
                 share: float = RATE_SHARE) -> SurroundLayer:
        """The layer at ``quality`` with the densest period (`RATE_PERIODS`) whose bits and the
        parameter stream's (``base_kbps``) take at most ``share`` of ``target_kbps`` (by default
        `RATE_SHARE`, the rest left to the face), else the sparsest; a fixed ``period`` stays."""
        if self.period is not None:
            return self.at(quality)
        n_seconds = len(self.frames) / float(self.fps)
        layer = None
        for period in RATE_PERIODS:
            layer = self.at(quality, period)
            kbps = 8.0 * sum(len(item) for item in layer.items.values()) / n_seconds / 1000.0
            if base_kbps + kbps <= share * target_kbps:
                return layer
        return layer


__all__ = ["SurroundLayer", "SurroundPlan", "surround_layer"]
