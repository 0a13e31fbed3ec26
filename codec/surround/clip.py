"""The surround layer of a whole clip (``sadm encode --surround``)."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from codec.conventional.clip import codec_quality_for
from codec.conventional.video import CODEC_NAMES, DEFAULT_CODEC, QUALITY_RANGE, SegmentFormat
from codec.surround import DEFAULT_PERIOD, surround_quality, surround_scale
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


__all__ = ["SurroundLayer", "surround_layer"]
