"""Uniform quantisers with per-component steps, and the closed-loop DPCM that uses them.

Units: a *step* is in the unit of its component (log-scale units, radians, pixels, or shape/texture
parameter units); a *symbol* is an integer count of steps. The encoder quantises with exactly the
steps every decoder reads back from the stream header (`bitstream.format` snaps them to its
one-byte ladder first), so reconstructions agree bit for bit.

Closed loop: an inter frame codes ``q((x - prev) / step)`` where ``prev`` is the previous
*reconstructed* frame, so quantisation error never accumulates (|x - recon| <= (1 - rounding) * step
on every frame, forever). An intra frame codes ``q((x - offset) / step)`` and depends on nothing before
it. ``q`` is ``sign(r) * floor(|r| + rounding)``, round-to-nearest at the default 0.5 and a dead zone
below (``DEFAULT_ROUNDING``): only the encoder uses it, the decoder just multiplies, so it is no part
of the format.
Reconstruction is always ``base + symbol * step`` in float64 with ``base`` the offset (intra) or the
prediction (inter); encoder, batch decoder and streaming decoder perform exactly these IEEE
operations in this order, which is what makes them agree bit for bit on any machine.

Prediction (inter frames): ``prev + a * (prev - prev2)`` from the two previous reconstructions, with a
per-component momentum ``a`` (0 = plain previous-frame DPCM; the stream header carries it on a 1/8
grid, see `bitstream.prediction`); ``prev`` alone on the first inter frame after an intra frame.
Head motion is smooth over a few frames, so part of each frame's change is the previous change
continued: carphone's pose residuals shrink by 20-35 % at a = 0.5-0.9.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import BitstreamError

MAX_SYMBOL = 1 << 30
"""Largest |symbol| (steps) the quantiser emits and the entropy coder accepts."""

N_POSE = 4
"""Pose components: log-scale, rotation (rad), tx (px), ty (px)."""

DEFAULT_POSE_STEPS = (0.016, 0.016, 0.5, 0.5)
"""Pose steps at quality 50: log-scale (1.6 % size), rotation (rad, ~0.9 deg), tx and ty (px).

At a face's RMS radius of ~20 px (carphone) the scale and rotation steps move a landmark ~0.3 px,
about as far as the translation step: finer steps were spent on tracking jitter (measured on
carphone 72:120: 0.004 cost 4.6 bits/frame more for -0.02 dB face PSNR)."""

DEFAULT_SHAPE_STEP_SIGMAS = 0.25
"""Shape step at quality 50, in units of each component's sigma = sqrt(eigenvalue)."""

DEFAULT_TEXTURE_STEP_SIGMAS = 0.25
"""Texture step at quality 50, in units of each component's sigma."""

DEFAULT_ROUNDING = 0.5
"""Rounding offset of the encoder's quantiser: 0.5 rounds to nearest; below 0.5 is a dead zone (a
residual must reach 1 - rounding of a step before it is sent), as H.264 encoders use for
coefficients. Measured on carphone (``tools/quant_sweep.py``, two held-out splits, qualities 40-65):
0.35 saves 0.5-2.5 bits/frame at a given quality but loses face PSNR about as fast as a coarser
quality would; at equal rate it won on one split and lost on the other. So the default stays at
round-to-nearest, and the offset is a setting (``EncoderSettings.rounding``)."""

QUALITY_OCTAVES = 3
"""Octaves between quality 50 and either end: steps are 8x the reference at quality 0 and 1/8 at
100, geometric in between (every 50/3 quality points halve them). The coarse end is for links of a
few hundred bits per second: at quality 0 carphone's stream takes ~20 bits/frame all-in, about half
of it header and framing on a 48-frame clip."""


def as_float32_exact(values: object, name: str = "steps") -> np.ndarray:
    """``values`` as a 1-D float64 array whose entries are exactly representable in float32."""
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):
        arr32 = arr.astype(np.float32)
    if not np.all(np.isfinite(arr32)):
        raise BitstreamError(f"{name}: values must be finite float32 numbers")
    return arr32.astype(np.float64)


def _group(values: object, name: str) -> np.ndarray:
    arr = as_float32_exact(values, name)
    if arr.size and not np.all(arr > 0):
        bad = int(np.flatnonzero(~(arr > 0))[0])
        raise BitstreamError(f"{name}[{bad}]: step must be > 0, got {arr[bad]}")
    return arr


@dataclass(frozen=True)
class QuantizerSteps:
    """Quantisation steps per group (float32-exact float64 arrays, units of each component).

    ``pose`` has 4 steps (log-scale, rad, px, px); ``shape`` one per shape component; ``texture`` one
    per texture component (empty when there is no texture layer). ``vector()`` concatenates them in
    the order the codec concatenates its parameter vectors: pose, shape, texture.
    """

    pose: np.ndarray
    shape: np.ndarray
    texture: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose", _group(self.pose, "pose steps"))
        object.__setattr__(self, "shape", _group(self.shape, "shape steps"))
        object.__setattr__(self, "texture", _group(self.texture, "texture steps"))
        if self.pose.size != N_POSE:
            raise BitstreamError(f"pose steps: need {N_POSE} values, got {self.pose.size}")

    @property
    def counts(self) -> tuple[int, int, int]:
        """Component counts (pose, shape, texture)."""
        return (self.pose.size, self.shape.size, self.texture.size)

    def vector(self) -> np.ndarray:
        """All steps as one (D,) float64 array: pose, shape, texture."""
        return np.concatenate([self.pose, self.shape, self.texture])

    @classmethod
    def from_vector(cls, steps: object, counts: Sequence[int]) -> QuantizerSteps:
        """Split a (D,) step vector back into groups of ``counts`` = (pose, shape, texture)."""
        vec = np.asarray(steps, dtype=np.float64).reshape(-1)
        n_pose, n_shape, n_tex = (int(c) for c in counts)
        if vec.size != n_pose + n_shape + n_tex:
            raise BitstreamError(f"steps: {vec.size} values do not match counts {tuple(counts)}")
        return cls(vec[:n_pose], vec[n_pose : n_pose + n_shape], vec[n_pose + n_shape :])


def quality_factor(quality: int) -> float:
    """Step multiplier for ``quality`` (0..100): 8 ** ((50 - quality) / 50), i.e. 8 .. 1 .. 1/8."""
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)) or not 0 <= quality <= 100:
        raise BitstreamError(f"quality must be an integer in 0..100, got {quality!r}")
    return float(2.0 ** (QUALITY_OCTAVES * (50 - int(quality)) / 50))


def steps_for_quality(
    quality: int,
    shape_sigmas: object,
    texture_sigmas: object | None = None,
    *,
    shape_min_step: float = 0.0,
) -> QuantizerSteps:
    """Quantiser steps for a quality level 0 (coarsest) .. 100 (finest).

    Mapping (geometric: f = 8 ** ((50 - q) / 50), every step halves each 50/3 quality points; the
    reference steps are those of quality 50):

    ========  ==========  ============  =========  ==============  ================
    quality   f           log-scale     rotation   tx, ty          shape, texture
    ========  ==========  ============  =========  ==============  ================
    0         8           0.128         0.128 rad  4.0 px          2.0 sigma
    25        2.83        0.045         0.045 rad  1.41 px         0.71 sigma
    50        1           0.016         0.016 rad  0.5 px          0.25 sigma
    75        0.35        0.0057        0.0057 rad 0.18 px         0.088 sigma
    100       1/8         0.002         0.002 rad  0.0625 px       0.031 sigma
    ========  ==========  ============  =========  ==============  ================

    A stream header carries each step as one byte on a 1/12-octave ladder (``format.snap_steps``):
    the coded steps are these rounded to within 3 %, so neighbouring quality values (16.7 per
    octave) can share a ladder rung.

    ``shape_sigmas`` / ``texture_sigmas`` are each component's standard deviation sqrt(eigenvalue)
    in parameter units. Halving every step costs about one bit per component per frame once the
    residuals are several steps wide, and much less while most residuals are 0.

    ``shape_min_step`` (parameter units, at quality 50; scaled by f like the rest) is a floor under the
    shape steps: the smallest shape components are mostly measurement jitter, and a step of a
    quarter of their sigma spends bits on it (carphone: a floor worth 0.25 px of RMS landmark motion
    saved 6.7 bits/frame at an unchanged face PSNR).
    """
    f = quality_factor(quality)
    shape = np.maximum(np.asarray(shape_sigmas, dtype=np.float64).reshape(-1) * DEFAULT_SHAPE_STEP_SIGMAS,
                       float(shape_min_step)) / DEFAULT_SHAPE_STEP_SIGMAS
    tex = np.zeros(0) if texture_sigmas is None else np.asarray(texture_sigmas, dtype=np.float64).reshape(-1)
    return QuantizerSteps(
        pose=np.asarray(DEFAULT_POSE_STEPS) * f,
        shape=shape * (DEFAULT_SHAPE_STEP_SIGMAS * f),
        texture=tex * (DEFAULT_TEXTURE_STEP_SIGMAS * f),
    )


def _steps_vector(steps: object) -> np.ndarray:
    vec = steps.vector() if isinstance(steps, QuantizerSteps) else _group(steps, "steps")
    if vec.size == 0:
        raise BitstreamError("steps: need at least one component")
    return vec


def _offsets_vector(offsets: object | None, d: int) -> np.ndarray:
    if offsets is None:
        return np.zeros(d)
    vec = as_float32_exact(offsets, "intra offsets")
    if vec.size != d:
        raise BitstreamError(f"intra offsets: {vec.size} values for {d} components")
    return vec


def _momentum_vector(momentum: object | None, d: int) -> np.ndarray:
    if momentum is None:
        return np.zeros(d)
    vec = np.asarray(momentum, dtype=np.float64).reshape(-1)
    if vec.size != d or not np.all(np.isfinite(vec)):
        raise BitstreamError(f"momentum: need {d} finite values, got {vec.size}")
    return vec


def _check_rounding(rounding: float) -> float:
    rounding = float(rounding)
    if not 0.0 <= rounding <= 0.5:
        raise BitstreamError(f"rounding offset {rounding} outside 0..0.5")
    return rounding


def _quantise(delta: np.ndarray, steps: np.ndarray, where: str, rounding: float = DEFAULT_ROUNDING) -> np.ndarray:
    """sign(r) * floor(|r| + rounding) of r = delta / steps as int32 (0.5: round half away from 0),
    refusing non-finite or out-of-range results."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        r = delta / steps
        q = np.sign(r) * np.floor(np.abs(r) + rounding)
    bad = ~(np.abs(q) <= MAX_SYMBOL)
    if bad.any():
        d = int(np.flatnonzero(bad)[0])
        raise BitstreamError(f"{where} component {d}: value {delta[d]!r} is non-finite or beyond {MAX_SYMBOL} steps")
    return q.astype(np.int32)


class _DpcmState:
    """What encoder and decoder both track: steps, intra offsets, momentum and the last two
    reconstructions, and the prediction made from them (the same IEEE operations on both ends)."""

    def __init__(self, steps: object, offsets: object | None, momentum: object | None):
        self.steps = _steps_vector(steps)
        self.offsets = _offsets_vector(offsets, self.steps.size)
        self.momentum = _momentum_vector(momentum, self.steps.size)
        self.has_momentum = bool(self.momentum.any())
        self.prev: np.ndarray | None = None
        self.prev2: np.ndarray | None = None
        self.frame = 0

    def _prediction(self, intra: bool) -> np.ndarray:
        """The base a frame is coded against: the offsets (intra), the previous reconstruction (the
        first inter frame of a run) or prev + momentum * (prev - prev2)."""
        if intra:
            return self.offsets
        if self.prev2 is None or not self.has_momentum:
            return self.prev
        return self.prev + self.momentum * (self.prev - self.prev2)

    def _advance(self, recon: np.ndarray, intra: bool) -> None:
        self.prev2 = None if intra else self.prev
        self.prev = recon
        self.frame += 1


class DpcmEncoder(_DpcmState):
    """Streaming closed-loop DPCM encoder: one frame at a time (live use).

    ``encode_frame(x, intra)`` returns the frame's symbols and its reconstruction, identical to row t
    of the batch ``encode``. The first frame must be intra (there is nothing to predict from).
    """

    def __init__(self, steps: object, offsets: object | None = None, rounding: float = DEFAULT_ROUNDING,
                 momentum: object | None = None):
        super().__init__(steps, offsets, momentum)
        self.rounding = _check_rounding(rounding)

    def encode_frame(self, values: object, intra: bool) -> tuple[np.ndarray, np.ndarray]:
        """Quantise one (D,) frame; returns (symbols (D,) int32, reconstruction (D,) float64)."""
        x = np.asarray(values, dtype=np.float64).reshape(-1)
        if x.size != self.steps.size:
            raise BitstreamError(f"frame {self.frame}: {x.size} values for {self.steps.size} components")
        if not intra and self.prev is None:
            raise BitstreamError(f"frame {self.frame}: first frame must be intra")
        base = self._prediction(intra)
        q = _quantise(x - base, self.steps, f"frame {self.frame}", self.rounding)
        recon = base + q.astype(np.float64) * self.steps
        self._advance(recon, intra)
        return q, recon


class DpcmDecoder(_DpcmState):
    """Streaming DPCM decoder: ``decode_frame(symbols, intra)`` gives the encoder's reconstruction.

    After a lost packet call ``reset()``; inter frames are then refused until the next intra frame
    (decoding them against a wrong reference would silently drift).
    """

    def __init__(self, steps: object, offsets: object | None = None, momentum: object | None = None):
        super().__init__(steps, offsets, momentum)

    def reset(self) -> None:
        """Forget the reference frames (after a gap); the next frame must be intra."""
        self.prev = self.prev2 = None

    def decode_frame(self, symbols: object, intra: bool) -> np.ndarray:
        """Reconstruct one (D,) frame from its symbols (float64)."""
        q = np.asarray(symbols).reshape(-1)
        if q.size != self.steps.size:
            raise BitstreamError(f"frame {self.frame}: {q.size} symbols for {self.steps.size} components")
        if not intra and self.prev is None:
            raise BitstreamError(f"frame {self.frame}: inter frame without a reference (need an intra frame)")
        recon = self._prediction(intra) + q.astype(np.float64) * self.steps
        self._advance(recon, intra)
        return recon


def _check_batch(values: np.ndarray, steps: np.ndarray, intra_mask: object, what: str) -> np.ndarray:
    if values.ndim != 2 or values.shape[1] != steps.size:
        raise BitstreamError(f"{what}: need shape (T, {steps.size}), got {values.shape}")
    mask = np.asarray(intra_mask, dtype=bool).reshape(-1)
    if mask.size != values.shape[0]:
        raise BitstreamError(f"intra_mask: {mask.size} flags for {values.shape[0]} frames")
    if mask.size and not mask[0]:
        raise BitstreamError("frame 0: first frame must be intra")
    return mask


def encode(
    values: object, steps: object, intra_mask: object, offsets: object | None = None,
    rounding: float = DEFAULT_ROUNDING, momentum: object | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop DPCM of (T, D) ``values``: returns (symbols (T, D) int32, reconstruction (T, D)).

    Intra frames (``intra_mask[t]``) code q((x - offsets) / steps); inter frames code
    q((x - prediction) / steps), the prediction of the module docstring (``momentum`` (D,), default
    0: the previous reconstruction), q the rounding of the module docstring. Frame 0 must be intra.
    The recursion through the reconstruction is inherently sequential over frames, so this loops
    over T with vector operations over D.
    """
    x = np.asarray(values, dtype=np.float64)
    enc = DpcmEncoder(steps, offsets, rounding, momentum)
    mask = _check_batch(x, enc.steps, intra_mask, "values")
    symbols = np.empty(x.shape, dtype=np.int32)
    recon = np.empty(x.shape, dtype=np.float64)
    for t in range(x.shape[0]):
        symbols[t], recon[t] = enc.encode_frame(x[t], bool(mask[t]))
    return symbols, recon


def decode(symbols: object, steps: object, intra_mask: object, offsets: object | None = None,
           momentum: object | None = None) -> np.ndarray:
    """Reconstruction (T, D) float64 from DPCM ``symbols``, bit-identical to ``encode``'s.

    Without momentum, vectorised per run of frames between intra frames: the run starts at
    offsets + q * step, and ``np.add.accumulate`` adds q * step sequentially, the same
    multiply-then-add in the same order as the encoder's ``prev + q * step`` (accumulate is a
    left-to-right loop, never pairwise). With momentum, frame by frame as the streaming decoder.
    """
    step_vec = _steps_vector(steps)
    off = _offsets_vector(offsets, step_vec.size)
    mom = _momentum_vector(momentum, step_vec.size)
    q = np.asarray(symbols)
    if q.ndim != 2 or not np.issubdtype(q.dtype, np.integer):
        raise BitstreamError(f"symbols: need a 2-D integer array, got {q.dtype} {q.shape}")
    mask = _check_batch(q, step_vec, intra_mask, "symbols")
    if mom.any():
        dec = DpcmDecoder(step_vec, off, mom)
        return np.stack([dec.decode_frame(q[t], bool(mask[t])) for t in range(q.shape[0])]) if q.shape[0] \
            else np.zeros(q.shape)
    inc = q.astype(np.float64) * step_vec
    recon = np.empty_like(inc)
    starts = np.flatnonzero(mask)
    ends = np.append(starts[1:], q.shape[0])
    for s, e in zip(starts, ends, strict=True):
        inc[s] = off + inc[s]
        np.add.accumulate(inc[s:e], axis=0, out=recon[s:e])
    return recon


def intra_symbols(values: object, steps: object, offsets: object | None = None,
                  rounding: float = DEFAULT_ROUNDING) -> np.ndarray:
    """q((x - offsets) / steps) for every frame: the symbols each frame would get if intra.

    For training intra scales on all frames rather than on the few intra frames of a short clip.
    """
    x = np.asarray(values, dtype=np.float64)
    step_vec = _steps_vector(steps)
    off = _offsets_vector(offsets, step_vec.size)
    if x.ndim != 2 or x.shape[1] != step_vec.size:
        raise BitstreamError(f"values: need shape (T, {step_vec.size}), got {x.shape}")
    rounding = _check_rounding(rounding)
    out = np.empty(x.shape, dtype=np.int32)
    for t in range(x.shape[0]):
        out[t] = _quantise(x[t] - off, step_vec, f"frame {t}", rounding)
    return out
