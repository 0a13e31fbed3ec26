"""The surround layer of a whole clip (``sadm encode --surround``)."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from codec.conventional.video import CODEC_NAMES, DEFAULT_CODEC, QUALITY_RANGE, SegmentFormat
from codec.surround import RATE_SHARE, RUNGS, Rung, rung_for_quality, surround_scale
from codec.surround.layer import SurroundReport, code_surround


@dataclass
class SurroundLayer:
    """The layer's items (first frame of each packet group -> payload), its report and format."""

    items: dict[int, bytes]
    report: SurroundReport
    fmt: SegmentFormat
    period: int


def surround_layer(frames: np.ndarray, drawn: np.ndarray, quality: float, fps: Fraction, frames_per_item: int, *,
                   period: int | None = None, rung: Rung | None = None, codec: str = DEFAULT_CODEC) -> SurroundLayer:
    """The surround layer for ``frames`` (T, H, W, 3) YCrCb, on the frames ``drawn`` (T,) marks as
    the model's, at the setting ``rung`` (None: ``--quality`` ``quality``'s,
    `codec.surround.rung_for_quality`): its picture size (`codec.surround.surround_scale`), codec
    quality and period, the period replaced by ``period`` when given."""
    rung = rung or rung_for_quality(quality)
    codec_id = CODEC_NAMES[codec]
    height, width = frames.shape[1:3]
    knob = rung.knob(QUALITY_RANGE[codec_id][1])
    fmt = SegmentFormat.for_frame(codec_id, knob, surround_scale(width, rung.finer), width, height)
    period = rung.period if period is None else period
    items, report = code_surround(frames, np.asarray(drawn, bool), fmt, period, fps, frames_per_item)
    return SurroundLayer(items, report, fmt, period)


class SurroundPlan:
    """The surround layer of one clip at any ``--quality`` (`at`) or rate (`for_rate`): its setting
    follows the quality (`codec.surround.rung_for_quality`) or the rate, with the period replaced
    by ``period`` when given; each distinct coding is done once."""

    def __init__(self, frames: np.ndarray, drawn: np.ndarray, fps: Fraction, frames_per_item: int, *,
                 period: int | None = None, codec: str = DEFAULT_CODEC):
        self.frames, self.drawn, self.fps, self.frames_per_item = frames, np.asarray(drawn, bool), fps, frames_per_item
        self.period, self.codec = period, codec
        self._coded: dict[tuple[bool, int, int], SurroundLayer] = {}

    def at(self, quality: float, rung: Rung | None = None) -> SurroundLayer:
        """The layer at ``rung`` (None: ``quality``'s), with the plan's period if it has one."""
        rung = rung or rung_for_quality(quality)
        key = (rung.finer, rung.coarser_by, self.period if self.period is not None else rung.period)
        if key not in self._coded:
            self._coded[key] = surround_layer(self.frames, self.drawn, quality, self.fps, self.frames_per_item,
                                              period=self.period, rung=rung, codec=self.codec)
        return self._coded[key]

    def below(self, layer: SurroundLayer) -> list[SurroundLayer]:
        """The plan's codings on the rungs under ``layer``'s (a coding of this plan; fewer bits),
        highest first; none with a fixed period (the period is then not the rate control's)."""
        if self.period is not None:
            return []
        keys = [(r.finer, r.coarser_by, r.period) for r in RUNGS]
        key = next((k for k, coded in self._coded.items() if coded is layer), None)
        if key not in keys:
            return []
        return [self.at(0.0, rung) for rung in reversed(RUNGS[:keys.index(key)])]

    def for_rate(self, quality: float, target_kbps: float, base_kbps: float,
                 share: float = RATE_SHARE) -> SurroundLayer:
        """The layer on the highest rung (`codec.surround.RUNGS`) whose bits and the parameter
        stream's (``base_kbps``) take at most ``share`` of ``target_kbps`` (by default
        `RATE_SHARE`, the rest left to the face), else the lowest; with a fixed period, the
        layer at ``quality``."""
        if self.period is not None:
            return self.at(quality)
        n_seconds = len(self.frames) / float(self.fps)
        layer = None
        for rung in reversed(RUNGS):
            layer = self.at(quality, rung)
            kbps = 8.0 * sum(len(item) for item in layer.items.values()) / n_seconds / 1000.0
            if base_kbps + kbps <= share * target_kbps:
                return layer
        return layer


__all__ = ["SurroundLayer", "SurroundPlan", "surround_layer"]
