"""A whole clip coded with the conventional layer where the model cannot draw it.

`choose_frames` decides per frame (`codec.conventional.decide`) from the decoder's own render of
the coded parameters; `encode_with_conventional` writes the parameter packets as they are (the
model's frames keep their packets; the conventional ones' parameters are coded too, so the model
resumes with no gap when the face is back), the conventional layer's segments and, if asked, the
appearance layer for the model's frames, and the region layer for frames with an occluder
(`codec.conventional.regions`). Where it measures better, a run's last picture becomes the
plate the model's next frames are drawn on (`codec.conventional.plate`).

Rate control (``rate_kbps``) is one knob over every layer. Without the appearance layer it sets
the conventional codec's quality (the regions' too) by bisection, keeping the finest setting whose
whole stream (header, packets, every layer item, end marker; the model excluded) is at or under
the target. With it, it searches the one ``--quality`` that both layers share (`codec_quality_for`
gives the conventional codec's setting, `lambda_for_quality` the appearance layer's lambda), so
both layers move together as they do under ``--quality``, instead of one being fixed while the
other takes whatever rate is left; it keeps the pass closest to the target within
`JOINT_RATE_TOLERANCE`, or else the finest one under it. Either search runs at full size, or at
half or a quarter of it where even the coarsest setting at full size is over the rate (reduced
resolution where the rate demands it).
"""

from __future__ import annotations

import io
from collections import Counter
from dataclasses import dataclass, field, replace
from fractions import Fraction

import numpy as np

from bitstream.layout import APPEARANCE, BACKGROUND, CONVENTIONAL, REGION
from bitstream.pipeline import EncodedStream, encode_stream
from codec.conventional.decide import REASONS, frame_fit, reason_for, texture_residual
from codec.conventional.layer import ConventionalReport, code_conventional, runs
from codec.conventional.occlusion import Box
from codec.conventional.plate import choose_plates
from codec.conventional.region_layer import RegionReport, code_regions
from codec.conventional.video import CODEC_NAMES, DEFAULT_CODEC, QUALITY_RANGE, SegmentFormat
from codec.encoder import EncoderSettings, make_header
from codec.encoder import stream_kbps as encoded_kbps
from codec.parameters import ParameterLayout, neutral_vector
from codec.wire import WireModel

#: Down-scale factors the rate control may use, finest first.
SCALES = (1, 2, 4)
#: Model frames between two conventional runs, up to this many, go to the layer too ("bridge"):
#: a new segment's key frame costs more than coding them (measured with ``tools.scene_cut_bench``
#: on the occluded carphone clip: one model frame left inside the occluded span split the segment,
#: and its second key frame cost 0.77 dB against the codec alone at the same rate).
BRIDGE_FRAMES = 3
#: The joint search (conventional and appearance layers) stops within +-5 % of the target, as the
#: appearance layer's own search does (the bar is +-10 %), after at most `JOINT_RATE_PASSES` per size.
JOINT_RATE_TOLERANCE = 0.05
JOINT_RATE_PASSES = 10


def codec_quality_for(quality: float, codec: str = DEFAULT_CODEC) -> int:
    """The conventional codec's constant-quality knob for a ``--quality`` (0..100; 55 by default):
    VP9/AV1 crf 63 at 0 down to 23 at 100 (HEVC scaled to its 0..51), so 55 gives crf 41 (about
    50 kbit/s at 176x144 on bikes; ``--rate`` sets it from the target instead)."""
    low, high = QUALITY_RANGE[CODEC_NAMES[codec]]
    crf = 63.0 - 0.4 * float(quality)
    return int(np.clip(round(crf * high / 63.0), low, high))


@dataclass
class FrameChoice:
    """Per frame: coded conventionally or by the model, and why (`REASONS`)."""

    conventional: np.ndarray
    reasons: list[str]

    def counts(self) -> dict[str, int]:
        return dict(Counter(self.reasons))


def choose_frames(model, frames: np.ndarray, rendered: np.ndarray, values: np.ndarray, landmarks: np.ndarray,
                  found: np.ndarray) -> FrameChoice:
    """Which frames go to the conventional layer: ``rendered`` (T, H, W, 3) is what the decoder
    draws from the coded parameters ``values`` (T, D); ``landmarks`` (T, 68, 2) the tracked points."""
    layout = ParameterLayout.of(model)
    reasons = []
    for t in range(len(frames)):
        if not found[t]:
            reasons.append(reason_for(False, None))
            continue
        fit = frame_fit(frames[t], rendered[t], landmarks[t])
        residual = texture_residual(model, frames[t], values[t, layout.pose], values[t, layout.shape])
        reasons.append(reason_for(True, fit, residual))
    return bridge_gaps(reasons)


def bridge_gaps(reasons: list[str]) -> FrameChoice:
    """The choice from per-frame reasons, with runs of at most `BRIDGE_FRAMES` model frames between
    two conventional runs given to the layer too (reason "bridge"); "occluded" frames (a region
    over the model's picture, `codec.conventional.regions`) are the model's and never bridged."""
    reasons = list(reasons)
    conventional = np.array([r not in ("model", "occluded") for r in reasons], bool)
    for start, stop in runs(~conventional):
        if start > 0 and stop < len(reasons) and stop - start <= BRIDGE_FRAMES and \
                "occluded" not in reasons[start:stop]:
            conventional[start:stop] = True
            reasons[start:stop] = ["bridge"] * (stop - start)
    return FrameChoice(conventional, reasons)


@dataclass
class ConventionalStream:
    """A coded clip with its conventional layer: bytes, the parameter account, the choice, the
    layer's report, the format its segments used and the rate control's passes."""

    data: bytes
    encoded: EncodedStream
    choice: FrameChoice
    report: ConventionalReport
    fmt: SegmentFormat
    appearance: object | None = None  # the appearance layer's report, when it ran
    regions: RegionReport | None = None  # the region layer's report, when frames carry a region
    passes: int = 1
    tried: list[tuple[int, int, float]] = field(default_factory=list)  # (scale, quality, kbit/s) per pass
    shared_quality: float | None = None  # the joint rate control's ``--quality`` (both layers), when it ran


def encode_with_conventional(wire: WireModel, values: np.ndarray, settings: EncoderSettings, fps: Fraction,
                             frames: np.ndarray, choice: FrameChoice, *, codec: str = DEFAULT_CODEC,
                             codec_quality: int | None = None, scale: int = 1,
                             shot_changes: np.ndarray | None = None, appearance=None, found: np.ndarray | None = None,
                             rate_kbps: float | None = None, progress=None,
                             extra_layers: dict[int, dict[int, bytes]] | None = None,
                             regions: dict[int, Box] | None = None) -> ConventionalStream:
    """Code ``values`` (T, D) with the conventional layer on the frames ``choice`` marks (at
    ``codec_quality``, default `codec_quality_for(settings.quality)`, and 1/``scale`` size, or at
    the size and quality that meet ``rate_kbps``: see the module docstring), plus the appearance
    layer on the model's frames when ``appearance`` (`AppearanceSettings`) is given and the model
    has frames (``found``: frames with a tracked face). ``extra_layers``: other layers' items to carry
    too (the camera motion, `codec.motion`). ``regions`` (frame -> box, `codec.conventional.regions`):
    those frames' boxes go in the region layer, at the conventional layer's quality and size, and
    the appearance layer leaves them alone (the occluder is not the face's appearance)."""
    values = np.asarray(values, np.float64)
    header = replace(make_header(wire, settings, fps, clip=values, extra_intra=shot_changes), layers=True)
    origin = neutral_vector(wire.model, header.n_texture)
    model_bytes = wire.data if settings.embed_model else None
    codec_id = CODEC_NAMES[codec]
    height, width = frames.shape[1:3]

    def write(layers) -> tuple[bytes, EncodedStream]:
        buffer = io.BytesIO()
        encoded = encode_stream(buffer, header, values - origin, model=model_bytes, extra_intra=shot_changes,
                                rounding=settings.rounding, layers=layers)
        return buffer.getvalue(), replace(encoded, reconstruction=encoded.reconstruction + origin)

    layers: dict[int, dict[int, bytes]] = dict(extra_layers or {})
    found = np.ones(len(values), bool) if found is None else np.asarray(found, bool)
    model_found = found & ~choice.conventional
    model_found[list(regions or {})] = False
    with_appearance = appearance is not None and model_found.any()
    reconstruction = write(None)[1].reconstruction
    with_plates = BACKGROUND not in layers  # see codec.conventional.plate

    def plates_for(pictures: dict[int, np.ndarray]) -> set[int]:
        return choose_plates(wire.model, frames, reconstruction, choice.conventional, found, pictures)
    appearance_items: dict[float, tuple[dict[int, bytes], object]] = {}

    def appearance_at(lam: float) -> tuple[dict[int, bytes], object]:
        """The appearance layer's items and report at ``lam`` (each lambda coded once)."""
        if lam not in appearance_items:
            from codec.appearance.coding import code_appearance

            appearance_items[lam] = code_appearance(wire.model, frames, reconstruction, model_found,
                                                    replace(appearance, lam=lam), header.frames_per_packet)
        return appearance_items[lam]

    def run(step_scale: int, quality: int, lam: float | None = None) -> ConventionalStream:
        fmt = SegmentFormat.for_frame(codec_id, quality, step_scale, width, height)
        payloads, report = code_conventional(frames, choice.conventional, fmt, fps, header.frames_per_packet,
                                             plates_for if with_plates else None)
        coded = {**layers, CONVENTIONAL: payloads}
        appearance_report = region_report = None
        if with_appearance:
            coded[APPEARANCE], appearance_report = appearance_at(appearance.lam if lam is None else lam)
        if regions:
            coded[REGION], region_report = code_regions(frames, regions, codec_id, quality, step_scale, fps,
                                                        header.frames_per_packet)
        data, encoded = write(coded)
        return ConventionalStream(data, encoded, choice, report, fmt, appearance_report, region_report)

    if rate_kbps is None:
        return run(scale, codec_quality if codec_quality is not None else codec_quality_for(settings.quality, codec))
    if with_appearance:
        return _meet_rate_jointly(run, codec, rate_kbps, float(fps), len(values), progress)
    low_q, high_q = QUALITY_RANGE[codec_id]
    tried: list[tuple[int, int, float]] = []

    def attempt(step_scale: int, quality: int) -> tuple[ConventionalStream, bool]:
        trial = run(step_scale, quality)
        kbps = stream_kbps(trial, float(fps), len(values))
        tried.append((step_scale, quality, kbps))
        if progress is not None:
            progress(f"rate control pass {len(tried)}: conventional at 1/{step_scale} size, quality {quality} -> "
                     f"{kbps:.2f} kbit/s (target {rate_kbps:.2f})")
        return trial, kbps <= rate_kbps

    chosen = None
    for step_scale in SCALES:  # the first size whose coarsest setting meets the rate
        coarsest, fits = attempt(step_scale, high_q)
        chosen = coarsest
        if not fits:
            continue
        low, high = low_q, high_q - 1  # the finest quality meeting the rate is in [low, high + 1]
        while low <= high:
            mid = (low + high) // 2
            trial, fits = attempt(step_scale, mid)
            if fits:
                chosen, high = trial, mid - 1
            else:
                low = mid + 1
        break
    chosen.passes, chosen.tried = len(tried), tried
    return chosen


def _meet_rate_jointly(run, codec: str, target: float, fps: float, n_frames: int, progress) -> ConventionalStream:
    """`encode_with_conventional`'s rate control with the appearance layer too: bisection on the
    shared quality (0..100, continuous; the rate grows with it) at the first size whose coarsest
    quality meets ``target`` (kbit/s); see the module docstring."""
    from codec.appearance.coding import lambda_for_quality

    tried: list[tuple[int, int, float]] = []

    def attempt(step_scale: int, quality: float) -> tuple[ConventionalStream, float]:
        trial = run(step_scale, codec_quality_for(quality, codec), lambda_for_quality(quality))
        trial.shared_quality = quality
        kbps = stream_kbps(trial, fps, n_frames)
        tried.append((step_scale, trial.fmt.quality, kbps))
        if progress is not None:
            progress(f"rate control pass {len(tried)}: quality {quality:.1f} (conventional at 1/{step_scale} size, "
                     f"codec quality {trial.fmt.quality}; appearance lambda {lambda_for_quality(quality):.3g}) -> "
                     f"{kbps:.2f} kbit/s (target {target:.2f})")
        return trial, kbps

    chosen = None
    for step_scale in SCALES:
        coarsest, kbps = attempt(step_scale, 0.0)
        chosen = coarsest
        if kbps > target:
            continue
        best, best_kbps = coarsest, kbps
        low, high = 0.0, 100.0
        for _ in range(JOINT_RATE_PASSES):
            if abs(best_kbps - target) <= JOINT_RATE_TOLERANCE * target:
                break
            mid = 0.5 * (low + high)
            trial, kbps = attempt(step_scale, mid)
            within = abs(kbps - target) <= JOINT_RATE_TOLERANCE * target
            if within or (kbps <= target and best_kbps < kbps):  # closer from below, or within the band
                best, best_kbps = trial, kbps
            if kbps > target:
                high = mid
            else:
                low = mid
        chosen = best
        break
    chosen.passes, chosen.tried = len(tried), tried
    return chosen


def stream_kbps(stream: ConventionalStream, fps: float, n_frames: int) -> float:
    """The stream's rate without the embedded model (kbit/s)."""
    return encoded_kbps(stream.data, stream.encoded, fps, n_frames)


__all__ = ["REASONS", "ConventionalStream", "FrameChoice", "choose_frames", "codec_quality_for",
           "encode_with_conventional", "stream_kbps"]
