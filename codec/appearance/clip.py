"""A whole clip coded with the appearance layer, at a given lambda or to a target rate.

The parameter packets do not depend on the layer, so the clip's pose and b_s are coded once; the
layer's pass then runs on what the decoder will reconstruct, and its payloads are interleaved as
layer items (`bitstream.pipeline.encode_stream(layers=...)`). Rate control (`--rate`) searches
lambda by bisection on its logarithm until the whole stream (header, packets, layer items, end
marker; the model excluded) is within `RATE_TOLERANCE` of the target, keeping the closest pass.

Why a second knob: the rate moves with lambda in steps, and an innovation is a big one (on
carphone's 48 held-out frames one costs about 270 bytes, 1.4 kbit/s), so at some targets no
lambda lands within `RATE_BAR` of it (carphone at 2 kbit/s: one innovation makes 2.86, none 1.07;
at 4: two make 4.41). When the first search misses the bar, it is run again with cheaper
innovations (the innovation codec's quality stepped towards its worst, `FALLBACK_STEPS`), then
with corrections only, and the first stream within the bar is kept (none: the closest rate). Why
the first and not the best: the defaults were chosen by measured rate-distortion, so the smallest
departure from them that meets the rate is the one to keep; and the encoder's own texture error
did not rank them as face PSNR does (carphone at 4 kbit/s: AV1 CRF 63 left less texture error
than CRF 58 yet gave 27.08 dB face against 27.64). A target the first search meets costs no more
passes than before.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np
from threadpoolctl import threadpool_limits

from bitstream.layout import APPEARANCE
from bitstream.pipeline import EncodedStream, encode_stream
from codec.appearance.coding import NOT_WITH_TEXTURE, AppearanceReport, AppearanceSettings, code_appearance
from codec.encoder import EncoderSettings, make_header
from codec.encoder import stream_kbps as encoded_kbps
from codec.errors import SadmError
from codec.parameters import neutral_vector
from codec.wire import WireModel

RATE_TOLERANCE = 0.05
"""Rate control stops within +-5 % of the target (the bar is +-10 %)."""
MAX_RATE_PASSES = 12
RATE_BAR = 0.10
"""A stream further than this from the target (+-10 %, the issue's bar) sends the search on to the
fallbacks."""
FALLBACK_BRACKET = 16.0
"""A fallback's search spans the first search's lambda divided and multiplied by this (their
lambdas were within 4x of it on carphone and single_face)."""
FALLBACK_STEPS = (0.25, 0.5, 1.0)
"""The fallbacks' innovation quality: this share of the way from the settings' quality to the
codec's worst (AV1 CRF 56 -> 58, 60, 63)."""
LAMBDA_RANGE = (1.0, 1e6)
"""Lambdas the search may use (squared grey levels per bit)."""
LAMBDA_RESOLUTION = 1.05
"""The search stops once its bracket spans less than this ratio of lambdas."""


@dataclass
class LayeredStream:
    """A coded clip with its appearance layer: bytes, the parameter account and reconstruction,
    the header, the layer's report and the lambda it ran at."""

    data: bytes
    encoded: EncodedStream
    report: AppearanceReport
    lam: float
    passes: int = 1
    settings: AppearanceSettings | None = None
    """The settings it was coded with (under ``--rate``, maybe a fallback's: `fallbacks`)."""
    fallback: bool = False
    """Under ``--rate``: kept from a fallback search (the first missed `RATE_BAR`)."""


def encode_with_appearance(wire: WireModel, values: np.ndarray, settings: EncoderSettings, fps: Fraction | float,
                           frames: np.ndarray, found: np.ndarray, appearance: AppearanceSettings, *,
                           shot_changes: np.ndarray | None = None, rate_kbps: float | None = None,
                           progress=None, digests: bool = False,
                           extra_layers: dict[int, dict[int, bytes]] | None = None) -> LayeredStream:
    """Code ``values`` (T, D) with the appearance layer at ``appearance.lam``, or, with
    ``rate_kbps``, at the lambda that meets that rate (kbit/s, all framing in, model excluded).
    ``digests``: keep the encoder's state digest after every frame in the report (tests).
    ``extra_layers``: other layers' items to carry too (the camera motion, `codec.motion`)."""
    if settings.texture:
        raise SadmError(NOT_WITH_TEXTURE)
    values = np.asarray(values, np.float64)
    header = replace(make_header(wire, settings, fps, clip=values, extra_intra=shot_changes), layers=True)
    origin = neutral_vector(wire.model, header.n_texture)
    model_bytes = wire.data if settings.embed_model else None

    def write(layers: dict[int, dict[int, bytes]] | None) -> tuple[bytes, EncodedStream]:
        buffer = io.BytesIO()
        encoded = encode_stream(buffer, header, values - origin, model=model_bytes, extra_intra=shot_changes,
                                rounding=settings.rounding, layers=layers)
        return buffer.getvalue(), replace(encoded, reconstruction=encoded.reconstruction + origin)

    _, base = write(None)
    reconstruction = base.reconstruction

    def runner(chosen: AppearanceSettings):
        def run(lam: float) -> LayeredStream:
            payloads, report = code_appearance(wire.model, frames, reconstruction, found, replace(chosen, lam=lam),
                                               header.frames_per_packet, digests=digests)
            data, encoded = write({**(extra_layers or {}), APPEARANCE: payloads})
            return LayeredStream(data, encoded, report, lam, settings=chosen)
        return run

    # One BLAS thread: the decisions' least squares are small, and OpenBLAS's spinning workers made
    # them 8x slower on a loaded 2-core machine (see `codec.cli.main`).
    with threadpool_limits(limits=1, user_api="blas"):
        if rate_kbps is None:
            return runner(appearance)(appearance.lam)
        fps_f, n = float(fps), len(values)
        first = _meet_rate(runner(appearance), rate_kbps, fps_f, n, progress)
        if abs(stream_kbps(first, fps_f, n) - rate_kbps) <= RATE_BAR * rate_kbps:
            return first
        tried = [first]
        near = (max(first.lam / FALLBACK_BRACKET, LAMBDA_RANGE[0]), min(first.lam * FALLBACK_BRACKET, LAMBDA_RANGE[1]))
        for fallback in fallbacks(appearance):
            if progress is not None:
                progress(f"rate control: {stream_kbps(tried[-1], fps_f, n):.2f} kbit/s is over {RATE_BAR:.0%} off the "
                         f"target; trying {describe(fallback)}")
            tried.append(_meet_rate(runner(fallback), rate_kbps, fps_f, n, progress, RATE_BAR, near))
            if abs(stream_kbps(tried[-1], fps_f, n) - rate_kbps) <= RATE_BAR * rate_kbps:
                break
        best = min(tried, key=lambda s: abs(stream_kbps(s, fps_f, n) - rate_kbps))
        best.passes = sum(s.passes for s in tried)
        best.fallback = best is not first
        return best


def stream_kbps(stream: LayeredStream, fps: float, n_frames: int) -> float:
    """The stream's rate without the embedded model (kbit/s)."""
    return encoded_kbps(stream.data, stream.encoded, fps, n_frames)


def fallbacks(appearance: AppearanceSettings) -> list[AppearanceSettings]:
    """The settings the rate search tries after ``appearance`` misses its target: cheaper
    innovations (`FALLBACK_STEPS`), then corrections only."""
    from codec.appearance.image_codecs import codec_named

    worst = codec_named(appearance.codec).worst
    qualities = []
    for step in FALLBACK_STEPS:
        quality = int(round(appearance.quality + step * (worst - appearance.quality)))
        if quality != appearance.quality and quality not in qualities:
            qualities.append(quality)
    return [replace(appearance, quality=q) for q in qualities] + [replace(appearance, innovations=False)]


def describe(appearance: AppearanceSettings) -> str:
    """How a fallback differs, for the progress line."""
    if not appearance.innovations:
        return "corrections only"
    return f"innovations at {appearance.codec} quality {appearance.quality}"


def _meet_rate(run, target: float, fps: float, n_frames: int, progress,
               tolerance: float = RATE_TOLERANCE, bracket: tuple[float, float] = LAMBDA_RANGE) -> LayeredStream:
    """Bisection on log(lambda): rate falls as lambda grows. Stops within ``tolerance`` of the
    target, after `MAX_RATE_PASSES`, or once the bracket is narrower than `LAMBDA_RESOLUTION`
    (the rate jumps across the target there: no lambda between meets it). ``bracket``: the
    lambdas searched."""
    low, high = math.log(bracket[0]), math.log(bracket[1])
    best: LayeredStream | None = None
    for passes in range(1, MAX_RATE_PASSES + 1):
        mid = 0.5 * (low + high)
        trial = run(math.exp(mid))
        rate = stream_kbps(trial, fps, n_frames)
        if progress is not None:
            progress(f"rate control pass {passes}: lambda {trial.lam:.3g} -> {rate:.2f} kbit/s (target {target:.2f})")
        trial.passes = passes
        if best is None or abs(rate - target) < abs(stream_kbps(best, fps, n_frames) - target):
            best = trial
        if abs(rate - target) <= tolerance * target:
            break
        if rate > target:
            low = mid
        else:
            high = mid
        if high - low < math.log(LAMBDA_RESOLUTION):
            break
    best.passes = passes
    return best
