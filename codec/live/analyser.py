"""Per-frame analysis on the sender: landmarks -> model parameters (`FrameAnalyser`), or precomputed
vectors replayed (`ReplayAnalyser`, for tests and benchmarks).
"""

from __future__ import annotations

import time

import numpy as np

from codec.encoder import frame_parameters, held_parameters
from codec.refine import GAUSS_NEWTON, SEARCH, auto_method


class FrameAnalyser:
    """Landmarks and model parameters of one frame at a time, as ``sadm encode`` computes them
    (`codec.encoder.analyse_frames`): a frame without a face repeats the previous parameters.

    ``fitter`` (`codec.refine.auto_method`): with Gauss-Newton (`codec.canonical_fit`), each frame's
    parameters are fitted to the frame for SADM's render (the encoder's refinement, a model fit of
    pose and b_s to the frame), from the tracked values or the previous frame's, whichever the model
    explains better: 9-13 CPU ms a frame at any frame size (`tools.speed_bench`), dlib's tracking
    about as much again. A landmark fit (the span
    target) before it changed the held-out face PSNR by under 0.01 dB on carphone and single_face
    at 640x360 and 1280x720, for 1.6 times the time, so it is not run. `SEARCH` sends the tracked
    parameters. ``refine_iterations`` > 0 then refines them further by analysis by synthesis
    (`codec.refine`, as ``sadm encode --refine N``): about 20 ms a frame per iteration at carphone
    size, several times more at 640x360 and beyond.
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
        # As codec.synthesis.track_clip(model=...): after a cut, re-detect the face that matches the model's.
        self.tracker = LandmarkTracker(smooth=SMOOTH_LANDMARKS, fps=float(fps),
                                       reference_box=landmark_box(model.neutral_landmarks))
        self.previous: np.ndarray | None = None
        self.faces = 0
        self.seconds = 0.0
        self.shot_change = False
        """Whether the last frame started a new shot (the encoder then codes it intra)."""
        self.found = False
        """Whether the tracker found a face in the last frame."""
        self.landmarks: np.ndarray | None = None
        """The last frame's tracked points (68, 2), None without a face."""

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        started = time.perf_counter()
        result = self.tracker.track(frame[..., 0])
        self.shot_change = bool(result.shot_change)
        self.found = bool(result.found)
        self.landmarks = result.landmarks if result.found else None
        if result.found:
            tracked = frame_parameters(self.model, frame, result.landmarks, texture=False)
            if self._fast is not None:
                from codec.canonical_fit import SADM

                carry = () if self.shot_change or self.previous is None else (self.previous,)
                fitted = self._fast.fit(frame, tracked, target=SADM, starts=carry, region=result.landmarks).values
                tracked[: len(fitted)] = fitted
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


class ReplayAnalyser:
    """An analyser that returns precomputed parameter vectors in order, instead of tracking: for
    benchmarks and tests that stream the same parameters several times."""

    def __init__(self, values: np.ndarray, found: np.ndarray | None = None, landmarks: np.ndarray | None = None):
        """``found`` (T,) bool: which frames had a face (all, when None); ``landmarks`` (T, 68, 2):
        their tracked points (None: the conventional layer judges by ``found`` alone)."""
        self.values, self.index, self.seconds = values, 0, 0.0
        self.shot_change = False
        self._found, self._landmarks = found, landmarks
        self.found = True
        self.landmarks: np.ndarray | None = None

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        self.index += 1
        t = self.index - 1
        self.found = True if self._found is None else bool(self._found[t])
        self.landmarks = None if self._landmarks is None or not self.found else self._landmarks[t]
        return self.values[t]
