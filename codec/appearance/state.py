"""What both ends of a call learn about the face: extra texture directions and remembered expressions.

The appearance layer (issue 15) sends, for some frames, a correction of SADM's texture parameters
and, rarely, an innovation: a coded image of what the texture basis cannot represent. Both ends
apply every such update to an `AppearanceState`, so the next time the expression comes back it is
predicted from memory and costs only b_s again.

Why the ends agree exactly, on any CPU: every decision the state makes (which memory entry
predicts a frame, which entry or slot is replaced) is taken on integers only, and everything it
stores is integer codes:

* a frame's *key* is its decoded b_s in units of ``KEY_STEP`` shape sigmas, rounded (the decoded
  b_s comes from DPCM with elementwise float arithmetic, identical everywhere);
* a frame's texture coefficients are integer *codes*: b_g in units of ``step * sigma_g`` and the
  learned slots in units of ``slot_step`` (a slot's coefficient is 1 on the frame that sent it);
* a slot holds the innovation's decoded integer residual (`codec.appearance.innovation`);
* a frame that memory cannot predict takes SADM's b_g and the previous frame's slot coefficients
  (so an innovation keeps showing until the face changes away from it);
* SADM's own prediction enters the state only through ``round(SADM(b_s) / step)``. That is the one
  float-to-integer step: BLAS kernels can differ in the last bit, so a prediction lying within
  ~1e-16 of a rounding boundary could round apart on two machines (about once in 1e13 values).

Growth is bounded: at most ``max_slots`` slots and ``max_entries`` memory entries; when full, the
least recently used one is replaced (use counted in frame indices, integers). A slot that is
replaced is worth nothing to entries made before it: their coefficient on it is ignored.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

KEY_STEP = 1.0 / 16
"""Memory key resolution, in shape sigmas."""
DEFAULT_MATCH_SIGMAS = 0.5
"""Largest RMS distance (shape sigmas per component) at which a remembered expression predicts a frame."""
DEFAULT_MAX_SLOTS = 24
DEFAULT_MAX_ENTRIES = 512
SLOT_STEP = 1.0 / 32
"""Resolution of a learned slot's coefficient (its own frame has coefficient 1 = 32 codes)."""


@dataclass(frozen=True)
class StateLimits:
    """The state's memory budget: learned slots (each a texture-sized int16 vector) and entries."""

    max_slots: int = DEFAULT_MAX_SLOTS
    max_entries: int = DEFAULT_MAX_ENTRIES
    match_sigmas: float = DEFAULT_MATCH_SIGMAS

    def budget_bytes(self, texture_size: int, n_base: int, n_shape: int) -> int:
        """Most bytes the state can hold (slots + entries), for ``texture_size`` texture values."""
        entry = 4 * (n_shape + n_base + self.max_slots) + 16  # key, codes, born, last used
        return self.max_slots * (2 * texture_size + 20) + self.max_entries * entry  # codes, gain, born, used


@dataclass(frozen=True)
class Prediction:
    """What the state predicts for one frame: the codes (n_base + max_slots,) and where they came from
    (``entry``: the memory entry's index, -1: SADM)."""

    codes: np.ndarray
    entry: int


class AppearanceState:
    """The learned texture state of one end of a call (see the module docstring).

    ``base_steps`` (n_base,): b_g units per code (``step * sigma_g``); ``shape_sigmas`` (n_shape,);
    ``base_predict(pose, b_s) -> b_g``: SADM; ``texture_size``: values per texture vector.
    """

    def __init__(self, base_steps: np.ndarray, shape_sigmas: np.ndarray, texture_size: int,
                 base_predict: Callable[[np.ndarray, np.ndarray], np.ndarray], limits: StateLimits | None = None):
        self.limits = limits or StateLimits()
        self.base_steps = np.asarray(base_steps, np.float64)
        self.shape_sigmas = np.asarray(shape_sigmas, np.float64)
        self.texture_size = int(texture_size)
        self.base_predict = base_predict
        n_base, n_slots = len(self.base_steps), self.limits.max_slots
        self.n_base = n_base
        self.width = n_base + n_slots
        self.slot_codes = np.zeros((n_slots, self.texture_size), np.int16)
        self.slot_gain = np.ones(n_slots, np.int32)  # code units per grey level, per slot
        self.slot_born = np.full(n_slots, -1, np.int64)  # frame that filled the slot (-1: empty)
        self.slot_used = np.full(n_slots, -1, np.int64)
        self.keys = np.zeros((self.limits.max_entries, len(self.shape_sigmas)), np.int32)
        self.codes = np.zeros((self.limits.max_entries, self.width), np.int32)
        self.entry_born = np.full(self.limits.max_entries, -1, np.int64)
        self.entry_used = np.full(self.limits.max_entries, -1, np.int64)
        self.last_codes = np.zeros(self.width, np.int32)
        """The previous frame's codes: its learned slots carry over to a frame memory cannot predict."""
        self.last_frame = -1
        self.updates = 0
        """Updates applied so far (entries stored + slots filled): the state's version."""
        match = self.limits.match_sigmas / KEY_STEP
        self._match_sq = int(np.floor(match * match * len(self.shape_sigmas)))

    # ------------------------------------------------------------------ integers from floats
    def key(self, shape_params: np.ndarray) -> np.ndarray:
        """Integer memory key of a decoded b_s."""
        return np.rint(np.asarray(shape_params, np.float64) / (self.shape_sigmas * KEY_STEP)).astype(np.int32)

    def base_codes(self, pose: np.ndarray, shape_params: np.ndarray) -> np.ndarray:
        """SADM's prediction as codes (slots: 0)."""
        out = np.zeros(self.width, np.int32)
        out[: self.n_base] = np.rint(self.base_predict(pose, shape_params) / self.base_steps).astype(np.int32)
        return out

    # ------------------------------------------------------------------ prediction
    def _valid_slots(self, born: int) -> np.ndarray:
        """(max_slots,) bool: slots whose content an entry made at frame ``born`` refers to."""
        return (self.slot_born >= 0) & (self.slot_born <= born)

    def predict(self, pose: np.ndarray, shape_params: np.ndarray) -> Prediction:
        """The codes both ends start a frame from: the nearest remembered expression within
        ``match_sigmas``, else SADM's."""
        key = self.key(shape_params)
        live = np.flatnonzero(self.entry_born >= 0)
        if live.size:
            diff = self.keys[live].astype(np.int64) - key.astype(np.int64)
            dist = np.einsum("ij,ij->i", diff, diff)  # integers: exact
            best = int(np.argmin(dist))  # first of equals: deterministic
            if int(dist[best]) <= self._match_sq:
                index = int(live[best])
                codes = self.codes[index].copy()
                codes[self.n_base:][~self._valid_slots(int(self.entry_born[index]))] = 0
                return Prediction(codes, index)
        codes = self.base_codes(pose, shape_params)
        carried = self.last_codes[self.n_base:].copy()
        carried[~self._valid_slots(self.last_frame)] = 0
        codes[self.n_base:] = carried
        return Prediction(codes, -1)

    def shown(self, codes: np.ndarray, frame: int) -> None:
        """The codes a frame was shown with (the next frame carries its slots over)."""
        self.last_codes = np.asarray(codes, np.int32).copy()
        self.last_frame = frame

    # ------------------------------------------------------------------ updates
    def touch(self, prediction: Prediction, frame: int) -> None:
        """A frame was shown from ``prediction`` without an update: keep its entry and slots in use."""
        if prediction.entry >= 0:
            self.entry_used[prediction.entry] = frame
        self._touch_slots(prediction.codes, frame)

    def _touch_slots(self, codes: np.ndarray, frame: int) -> None:
        used = codes[self.n_base:] != 0
        self.slot_used[used] = frame

    def add_slot(self, residual_codes: np.ndarray, gain: int, frame: int) -> int:
        """Store an innovation's decoded residual (int, texture_size; ``gain`` codes per grey level)
        in the least recently used slot (an empty one first); returns the slot."""
        residual_codes = np.asarray(residual_codes)
        if residual_codes.shape != (self.texture_size,):
            raise ValueError(f"innovation of {residual_codes.shape} values for a texture of {self.texture_size}")
        slot = self.free_slot()
        self.slot_codes[slot] = np.clip(residual_codes, -32768, 32767).astype(np.int16)
        self.slot_gain[slot] = int(gain)
        self.slot_born[slot] = frame
        self.slot_used[slot] = frame
        self.updates += 1
        return slot

    def free_slot(self) -> int:
        """The slot the next innovation goes to: the first empty one, else the least recently used."""
        return int(np.argmin(self.slot_used)) if (self.slot_born >= 0).all() else int(np.argmin(self.slot_born))

    def remember(self, shape_params: np.ndarray, codes: np.ndarray, frame: int) -> int:
        """Store a frame's decoded codes under its b_s key (in the least recently used entry when
        full); returns the entry."""
        free = np.flatnonzero(self.entry_born < 0)
        index = int(free[0]) if free.size else int(np.argmin(self.entry_used))
        self.keys[index] = self.key(shape_params)
        self.codes[index] = codes
        self.entry_born[index] = frame
        self.entry_used[index] = frame
        self._touch_slots(codes, frame)
        self.updates += 1
        return index

    # ------------------------------------------------------------------ pixels
    def coefficients(self, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(b_g in texture-basis units (n_base,), slot coefficients (max_slots,)) of codes."""
        codes = np.asarray(codes, np.float64)
        return codes[: self.n_base] * self.base_steps, codes[self.n_base:] * SLOT_STEP

    def slot_texture(self, slot_coefficients: np.ndarray) -> np.ndarray | None:
        """Grey levels (texture_size,) the learned slots add (None when none is used)."""
        used = np.flatnonzero(slot_coefficients != 0)
        if not used.size:
            return None
        weights = slot_coefficients[used] / self.slot_gain[used]
        return (weights[:, None] * self.slot_codes[used].astype(np.float64)).sum(axis=0).astype(np.float32)

    @property
    def n_slots(self) -> int:
        """Slots that hold an innovation."""
        return int((self.slot_born >= 0).sum())

    @property
    def n_entries(self) -> int:
        return int((self.entry_born >= 0).sum())

    def digest(self) -> str:
        """SHA-256 of every integer the state holds: equal on both ends after every frame."""
        h = hashlib.sha256()
        for array in (self.slot_codes, self.slot_gain, self.slot_born, self.slot_used, self.keys, self.codes,
                      self.entry_born, self.entry_used, self.last_codes, np.array([self.updates, self.last_frame])):
            h.update(np.ascontiguousarray(array).tobytes())
        return h.hexdigest()

    def nbytes(self) -> int:
        """Bytes the state holds now (its arrays are allocated at their budget from the start)."""
        return sum(a.nbytes for a in (self.slot_codes, self.slot_gain, self.slot_born, self.slot_used,
                                      self.keys, self.codes, self.entry_born, self.entry_used))
