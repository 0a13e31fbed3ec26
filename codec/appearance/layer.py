"""The appearance layer of one end: what a frame's update does to the learned state, and its texture.

Both ends run `AppearanceLayer.apply` on the same decoded data (pose, b_s, the frame's update or
none) in the same order, so they hold the same `AppearanceState` after every frame. The encoder
also runs `codec.appearance.decide` to choose each frame's update.

A frame's texture coefficients are integer codes (`codec.appearance.state`): its prediction (a
remembered expression, else SADM), plus the update's *correction* (integer deltas, entropy-coded
with their own tables), plus, for an *innovation*, a new learned slot with coefficient 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bitstream.entropy import EntropyCoder
from bitstream.tables import ScaleTables
from codec.appearance.state import SLOT_STEP, AppearanceState, Prediction, StateLimits

DEFAULT_STEP_SIGMAS = 0.125
"""Correction resolution for the model's own components, in texture sigmas."""
BASE_DELTA_SCALE = 2.0
"""Laplace scale (codes) of a correction to one of the model's components."""
SLOT_DELTA_SCALE = 3.0
"""Laplace scale (codes, 1/32 of a slot) of a correction to a learned slot's coefficient."""
SLOT_ONE = round(1.0 / SLOT_STEP)


@dataclass(frozen=True)
class FrameUpdate:
    """One frame's appearance update as decoded: ``delta`` (n_base + slots in use before it, int) or
    None; ``residual`` the innovation's decoded residual (int codes, texture size) and its ``gain``
    (codes per grey level), or None."""

    delta: np.ndarray | None = None
    residual: np.ndarray | None = None
    gain: int = 1

    @property
    def is_innovation(self) -> bool:
        return self.residual is not None


class CorrectionCoder:
    """Entropy coding of correction deltas: one Laplace table per component (the model's components
    and each learned slot), over the components in use (the model's and the slots filled so far)."""

    def __init__(self, n_base: int, max_slots: int):
        self.n_base = n_base
        self.max_slots = max_slots
        self._coders: dict[int, EntropyCoder] = {}

    def coder(self, width: int) -> EntropyCoder:
        if width not in self._coders:
            lap = np.r_[np.full(self.n_base, BASE_DELTA_SCALE), np.full(width - self.n_base, SLOT_DELTA_SCALE)]
            units = np.round(lap * 16).astype(np.int64)
            tables = ScaleTables(intra=units, inter=units)
            self._coders[width] = EntropyCoder(tables)
        return self._coders[width]

    def encode(self, delta: np.ndarray) -> bytes:
        return self.coder(len(delta)).encode_group(np.asarray(delta, np.int64)[None], np.ones(1, bool))

    def bits(self, delta: np.ndarray) -> float:
        """Ideal code length (bits) of a delta, for rate-distortion decisions."""
        return float(self.coder(len(delta)).information_bits(np.asarray(delta, np.int64)[None], np.ones(1, bool)))

    def decode(self, data: bytes, width: int) -> np.ndarray:
        return self.coder(width).decode_group(data, 1, width, np.ones(1, bool))[0].astype(np.int32)


class AppearanceLayer:
    """The learned texture of one end: `apply` each frame's update, `texture` its coefficients.

    ``model``: the `FaceModel` (its texture PCA and SADM); ``step_sigmas``: correction resolution.
    """

    def __init__(self, model, step_sigmas: float = DEFAULT_STEP_SIGMAS, limits: StateLimits | None = None):
        self.model = model
        pca = model.texture.pca
        self.mean = pca.mean.astype(np.float32)
        self.basis = pca.basis.astype(np.float32)
        self.limit = 3.0 * pca.sigmas
        self.step_sigmas = float(step_sigmas)
        self.state = AppearanceState(
            base_steps=pca.sigmas * self.step_sigmas, shape_sigmas=model.shape.pca.sigmas,
            texture_size=len(pca.mean), base_predict=lambda pose, b_s: model.texture_params(b_s, pose),
            limits=limits)
        self.corrections = CorrectionCoder(self.state.n_base, self.state.limits.max_slots)

    @property
    def coded_width(self) -> int:
        """Components a correction covers now: the model's and the slots filled so far."""
        return self.state.n_base + self.state.n_slots

    def start(self, pose: np.ndarray, shape_params: np.ndarray, innovation: bool) -> tuple[Prediction, int | None]:
        """The frame's prediction, and the slot an innovation would fill (its prediction's
        coefficient on that slot is dropped: the slot's old content goes)."""
        prediction = self.state.predict(pose, shape_params)
        if not innovation:
            return prediction, None
        slot = self.state.free_slot()
        codes = prediction.codes.copy()
        codes[self.state.n_base + slot] = 0
        return Prediction(codes, prediction.entry), slot

    def apply(self, frame: int, pose: np.ndarray, shape_params: np.ndarray, update: FrameUpdate | None) -> np.ndarray:
        """Apply one frame's update (None: nothing sent) and return the frame's codes."""
        innovation = update is not None and update.is_innovation
        prediction, slot = self.start(pose, shape_params, innovation)
        if update is None:
            self.state.touch(prediction, frame)
            self.state.shown(prediction.codes, frame)
            return prediction.codes
        codes = prediction.codes.copy()
        if update.delta is not None:
            codes[: len(update.delta)] += update.delta
        if slot is not None:
            self.state.add_slot(update.residual, update.gain, frame)
            codes[self.state.n_base + slot] = SLOT_ONE
        self.state.remember(shape_params, codes, frame)
        self.state.shown(codes, frame)
        return codes

    def texture(self, codes: np.ndarray) -> np.ndarray:
        """The shape-normalised texture (float32, grey levels) of a frame's codes."""
        b_g, slots = self.state.coefficients(codes)
        g = self.mean + np.clip(b_g, -self.limit, self.limit).astype(np.float32) @ self.basis.T
        extra = self.state.slot_texture(slots)
        return g if extra is None else g + extra
