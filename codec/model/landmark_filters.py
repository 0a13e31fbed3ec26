"""The landmark smoother: a One-Euro filter per coordinate, and its default coefficients (Hz, and Hz
per px/s of speed). The tracker (`codec.model.landmarks`) runs one on the shape and one on the translation."""

from __future__ import annotations

import math

import numpy as np

DEFAULT_MIN_CUTOFF = 1.0
"""One-Euro cutoff frequency at rest, Hz. Lower smooths still faces more (at 30 fps, 1 Hz is an
exponential average with weight 0.17 on the new frame)."""

DEFAULT_BETA = 0.2
"""One-Euro speed coefficient of the shape (landmarks minus their centroid): Hz of extra cutoff
per px/s of a coordinate's speed, for a face :data:`REFERENCE_FACE_PX` across (speeds are
rescaled to that face size, so the same value works for 176x144 and 720x528 frames). Higher
follows fast expression changes more closely but jitters more."""

DEFAULT_TRANSLATION_BETA = 2.0
"""One-Euro speed coefficient of the landmark centroid (the face's translation), same units. The
centroid averages 68 points, so its noise is ~8x lower than a point's and it can be given a high
coefficient: fast head motion passes with about 0.1 frame of delay."""

DEFAULT_D_CUTOFF = 2.0
"""One-Euro cutoff of the low-pass on the speed estimate, Hz."""


class OneEuroFilter:
    """One-Euro filter (Casiez, Roussel, Vogel, CHI 2012) applied independently to every element.

    Each coordinate is low-passed with cutoff ``min_cutoff + beta * |speed|`` Hz, the speed (px/s)
    itself coming from a low-pass at ``d_cutoff`` Hz of the frame-to-frame difference. Still
    coordinates are smoothed hard (jitter removed); fast ones get a high cutoff (little lag).
    ``speed_scale`` passed per call multiplies the speeds before ``beta`` is applied, which lets
    the tracker state ``beta`` for a reference face size.
    """

    def __init__(
        self, fps: float, min_cutoff: float = DEFAULT_MIN_CUTOFF, beta: float = DEFAULT_BETA,
        d_cutoff: float = DEFAULT_D_CUTOFF,
    ) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if min_cutoff <= 0 or d_cutoff <= 0 or beta < 0:
            raise ValueError("One-Euro cutoffs must be positive and beta non-negative")
        self.dt = 1.0 / fps
        self.min_cutoff = min_cutoff
        self.beta = beta
        self.d_cutoff = d_cutoff
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next sample passes through unchanged."""
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None

    def _alpha(self, cutoff: np.ndarray | float) -> np.ndarray | float:
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / self.dt)

    def __call__(self, x: np.ndarray, speed_scale: float = 1.0) -> np.ndarray:
        """Filter one sample (any shape, same every call); returns the smoothed sample."""
        x = np.asarray(x, dtype=np.float64)
        if self._x is None:
            self._x = x.copy()
            self._dx = np.zeros_like(x)
            return x.copy()
        dx = (x - self._x) / self.dt
        self._dx = self._dx + self._alpha(self.d_cutoff) * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * speed_scale * np.abs(self._dx)
        self._x = self._x + self._alpha(cutoff) * (x - self._x)
        return self._x.copy()
