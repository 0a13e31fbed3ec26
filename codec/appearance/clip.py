"""A whole clip coded with the appearance layer, at a given lambda or to a target rate.

The parameter packets do not depend on the layer, so the clip's pose and b_s are coded once; the
layer's pass then runs on what the decoder will reconstruct, and its payloads are interleaved as
layer items (`bitstream.pipeline.encode_stream(layers=...)`). Rate control (`--rate`) searches
lambda by bisection on its logarithm until the whole stream (header, packets, layer items, end
marker; the model excluded) is within `RATE_TOLERANCE` of the target, keeping the closest pass.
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
LAMBDA_RANGE = (1.0, 1e6)
"""Lambdas the search may use (squared grey levels per bit)."""


@dataclass
class LayeredStream:
    """A coded clip with its appearance layer: bytes, the parameter account and reconstruction,
    the header, the layer's report and the lambda it ran at."""

    data: bytes
    encoded: EncodedStream
    report: AppearanceReport
    lam: float
    passes: int = 1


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

    def run(lam: float) -> LayeredStream:
        payloads, report = code_appearance(wire.model, frames, reconstruction, found, replace(appearance, lam=lam),
                                           header.frames_per_packet, digests=digests)
        data, encoded = write({**(extra_layers or {}), APPEARANCE: payloads})
        return LayeredStream(data, encoded, report, lam)

    # One BLAS thread: the decisions' least squares are small, and OpenBLAS's spinning workers made
    # them 8x slower on a loaded 2-core machine (see `codec.cli.main`).
    with threadpool_limits(limits=1, user_api="blas"):
        if rate_kbps is None:
            return run(appearance.lam)
        return _meet_rate(run, rate_kbps, float(fps), len(values), progress)


def stream_kbps(stream: LayeredStream, fps: float, n_frames: int) -> float:
    """The stream's rate without the embedded model (kbit/s)."""
    return encoded_kbps(stream.data, stream.encoded, fps, n_frames)


def _meet_rate(run, target: float, fps: float, n_frames: int, progress) -> LayeredStream:
    """Bisection on log(lambda): rate falls as lambda grows."""
    low, high = math.log(LAMBDA_RANGE[0]), math.log(LAMBDA_RANGE[1])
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
        if abs(rate - target) <= RATE_TOLERANCE * target:
            break
        if rate > target:
            low = mid
        else:
            high = mid
    best.passes = passes
    return best
