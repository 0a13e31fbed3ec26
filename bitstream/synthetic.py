"""Synthetic parameter tracks for tests and the bench (seeded, no faces involved).

``talking_head_track`` imitates the codec's pose + shape vectors: slow head motion (AR(2) smooth
processes) plus white landmark jitter, with magnitudes chosen so that at quality 50 the DPCM symbols
cost about what the prototype measured on carphone (~28-29 bits/frame for pose + 5 shape). The
jitter dominates frame-to-frame residuals, as it does with real landmark tracking.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .format import StreamHeader
    from .pipeline import EncodedStream

DEFAULT_SHAPE_SIGMAS = (1.0, 0.62, 0.45, 0.36, 0.3)
"""sqrt(eigenvalue) of 5 shape components (arbitrary units; only ratios to steps matter)."""

# per pose component: (slow-motion std, jitter std) in its unit: log-scale, rad, px, px
_POSE_MOTION = ((0.03, 0.006), (0.04, 0.006), (6.0, 0.75), (4.0, 0.75))
_SHAPE_MOTION = 0.9  # stationary std of the smooth part, in sigmas
_SHAPE_JITTER = 0.30  # jitter std, in sigmas


def _smooth(rng: np.random.Generator, n: int, d: int, std: np.ndarray) -> np.ndarray:
    """AR(2) processes (critically damped, ~1 s time constant at 30 fps) with stationary ``std``."""
    a1, a2 = 1.9, -0.9025  # double pole at 0.95
    e = rng.standard_normal((n + 200, d))
    y = np.zeros_like(e)
    for t in range(2, y.shape[0]):
        y[t] = a1 * y[t - 1] + a2 * y[t - 2] + e[t]
    y = y[200:]
    return y / np.maximum(y.std(axis=0), 1e-12) * std


def talking_head_track(
    n_frames: int, shape_sigmas: object = DEFAULT_SHAPE_SIGMAS, seed: int = 0
) -> np.ndarray:
    """(T, 4 + N_s) pose + shape parameters: smooth motion plus landmark jitter."""
    rng = np.random.default_rng(seed)
    sig = np.asarray(shape_sigmas, dtype=np.float64)
    motion = np.r_[[m for m, _ in _POSE_MOTION], _SHAPE_MOTION * sig]
    jitter = np.r_[[j for _, j in _POSE_MOTION], _SHAPE_JITTER * sig]
    centre = np.r_[0.0, 0.0, 88.0, 72.0, np.zeros(sig.size)]
    return centre + _smooth(rng, n_frames, motion.size, motion) + rng.standard_normal((n_frames, motion.size)) * jitter


def laplace_symbols(n_frames: int, scales_steps: object, seed: int = 0) -> np.ndarray:
    """(T, D) int32 rounded Laplace samples with per-component scale (in steps)."""
    rng = np.random.default_rng(seed)
    b = np.asarray(scales_steps, dtype=np.float64)
    return np.rint(rng.laplace(0.0, b, (n_frames, b.size))).astype(np.int32)


def example_header(
    n_frames: int = 600,
    quality: int = 50,
    frames_per_packet: int = 10,
    intra_period: int = 30,
    seed: int = 1,
    model: bytes | None = None,
) -> StreamHeader:
    """A StreamHeader with scales trained on a synthetic track (a different seed than the data)."""
    from . import quant
    from .checksum import FINGERPRINT_BYTES, model_fingerprint
    from .format import StreamHeader, snap_steps
    from .packetiser import intra_mask_for
    from .tables import fit_scales_from

    steps = snap_steps(quant.steps_for_quality(quality, DEFAULT_SHAPE_SIGMAS).vector())  # as the header carries them
    offsets = np.r_[0.0, 0.0, 88.0, 72.0, np.zeros(len(DEFAULT_SHAPE_SIGMAS))]
    train = talking_head_track(max(n_frames, 300), seed=seed + 1000)
    mask = intra_mask_for(train.shape[0], intra_period)
    sym, _ = quant.encode(train, steps, mask, offsets)
    tables = fit_scales_from(quant.intra_symbols(train, steps, offsets), sym[~mask])
    return StreamHeader(
        fps_num=30000, fps_den=1001, width=176, height=144, n_pose=4, n_shape=len(DEFAULT_SHAPE_SIGMAS),
        n_texture=0, steps=steps, scales=tables, intra_period=intra_period,
        frames_per_packet=frames_per_packet, intra_offsets=offsets,
        fingerprint=model_fingerprint(model) if model else bytes(FINGERPRINT_BYTES), model_embedded=model is not None,
    )


def example_stream(
    n_frames: int = 60,
    quality: int = 50,
    frames_per_packet: int = 10,
    intra_period: int = 30,
    seed: int = 1,
    model: bytes | None = None,
    timestamps: bool = False,
) -> tuple[bytes, EncodedStream, np.ndarray]:
    """(stream bytes, EncodedStream, values) of a synthetic pose + 5 shape track."""
    import io

    from .pipeline import encode_stream

    header = example_header(n_frames, quality, frames_per_packet, intra_period, seed, model)
    values = talking_head_track(n_frames, seed=seed)
    stamps = np.arange(n_frames, dtype=np.int64) * 33367 if timestamps else None
    buf = io.BytesIO()
    encoded = encode_stream(buf, header, values, model=model, timestamps_us=stamps)
    return buf.getvalue(), encoded, values
