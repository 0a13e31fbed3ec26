"""Per-frame analysis on the sender: landmarks -> model parameters (`FrameAnalyser`), or precomputed
vectors replayed (`ReplayAnalyser`, for tests and benchmarks).
"""

from __future__ import annotations

import time

import numpy as np

from codec.encoder import frame_parameters, held_parameters
from codec.refine import GAUSS_NEWTON, SEARCH, SPAN, auto_method


class FrameAnalyser:
    """Landmarks and model parameters of one frame at a time, as ``sadm encode`` computes them
    (`codec.encoder.analyse_frames`): a frame without a face repeats the previous parameters.

    ``fitter`` (`codec.refine.auto_method`): with Gauss-Newton (`codec.canonical_fit`), each frame's
    tracked landmarks are fitted to the model (the `SPAN` target, from the tracked points or the
    previous frame's fit) and the parameters refined for SADM's render (from the fit, the tracked
    values or the previous frame's, whichever the model explains best): some 10-20 ms a frame on
    one core at any frame size (``tools.speed_bench``). `SEARCH` sends the tracked parameters.
    ``refine_iterations`` > 0 then refines them further by analysis by synthesis (`codec.refine`,
    as ``sadm encode --refine N``): about 20 ms a frame per iteration at carphone size, several
    times more at 640x360 and beyond.
    """

    def __init__(self, model, fps: float, *, refine_iterations: int = 0, fitter: str = SEARCH):
        from codec.model.landmarks import LandmarkTracker, landmark_box
        from codec.synthesis import SMOOTH_LANDMARKS

        self.model = model
        self.refine_iterations = int(refine_iterations)
        self.fitter = auto_method(model, fitter)
        self._fast = None
        if self.fitter == GAUSS_NEWTON:
            from codec.canonical_fit import CanonicalFitter

            self._fast = CanonicalFitter(model)
        self._fitted: np.ndarray | None = None  # the previous frame's landmark fit (pose, b_s)
        # As codec.synthesis.track_clip(model=...): after a cut, re-detect the face that matches the model's.
        self.tracker = LandmarkTracker(smooth=SMOOTH_LANDMARKS, fps=float(fps),
                                       reference_box=landmark_box(model.neutral_landmarks))
        self.previous: np.ndarray | None = None
        self.faces = 0
        self.seconds = 0.0
        self.shot_change = False
        """Whether the last frame started a new shot (the encoder then codes it intra)."""

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        started = time.perf_counter()
        result = self.tracker.track(frame[..., 0])
        self.shot_change = bool(result.shot_change)
        if result.found:
            tracked = frame_parameters(self.model, frame, result.landmarks, texture=False)
            if self._fast is not None:
                tracked = self._fit_and_refine(frame, result.landmarks, tracked)
            self.previous = tracked
            if self.refine_iterations > 0:
                from codec.refine import refine_frame

                self.previous = refine_frame(self.model, frame, result.landmarks, self.previous,
                                             iterations=self.refine_iterations)
            self.faces += 1
        else:
            self.previous = held_parameters(self.model, self.previous, texture=False)
        self.seconds += time.perf_counter() - started
        return self.previous

    def _fit_and_refine(self, frame: np.ndarray, landmarks: np.ndarray, tracked: np.ndarray) -> np.ndarray:
        """Gauss-Newton: the landmark fit, then the refinement for SADM's render (see the class)."""
        from codec.canonical_fit import SADM

        carry = () if self.shot_change else tuple(v for v in (self._fitted,) if v is not None)
        fitted = self._fast.fit(frame, tracked, target=SPAN, starts=carry, region=landmarks).values
        self._fitted = fitted
        starts = (tracked,) + (() if self.shot_change or self.previous is None else (self.previous,))
        refined = self._fast.fit(frame, fitted, target=SADM, starts=starts, region=landmarks).values
        out = tracked.copy()
        out[: len(refined)] = refined
        return out


class ReplayAnalyser:
    """An analyser that returns precomputed parameter vectors in order, instead of tracking: for
    benchmarks and tests that stream the same parameters several times."""

    def __init__(self, values: np.ndarray):
        self.values, self.index, self.seconds = values, 0, 0.0
        self.shot_change = False

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        self.index += 1
        return self.values[self.index - 1]
