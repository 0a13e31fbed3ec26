"""The encoder's choice for each frame: nothing, a correction, or an innovation (rate-distortion).

cost = distortion + lambda * bits, with distortion the squared error (grey levels^2) of the
shape-normalised texture the decoder will draw against the frame's own (luma, plus chroma at a
quarter weight: the 6:1:1 weighting of video coding, per chroma sample at half resolution), and
bits what the option costs in the stream (the correction's ideal code length, the innovation's
bytes, and ``ITEM_BITS`` of framing for any update). An innovation keeps paying after its frame
(``INNOVATION_HORIZON``), so its saving over the best other option counts that many times. The
options are evaluated on the state as it is, exactly as the decoder will see it (closed loop),
then the chosen one is applied to it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from codec.appearance.layer import SLOT_ONE, AppearanceLayer, FrameUpdate
from codec.appearance.state import SLOT_STEP

INNOVATION_HORIZON = 4
"""Frames an innovation is expected to serve: its slot carries over to the next frames (and comes
back through memory), so its distortion saving counts this many times against its bits."""
MIN_INNOVATION_BYTES = 16
"""Fewer bytes than any innovation payload takes (an AV1 frame of the smallest grid is larger): with
it, an innovation that cannot win at this lambda is never encoded."""
ITEM_BITS = 8 * 9
"""Framing of one appearance item (sync, fields, CRC), bits: counted in every update's cost."""
CHROMA_WEIGHT = 0.25


class ResidualCodec(Protocol):
    """An image codec for innovations (`codec.appearance.innovation`)."""

    def encode(self, residual: np.ndarray) -> bytes: ...

    def decode(self, data: bytes) -> tuple[np.ndarray, int]: ...


@dataclass(frozen=True)
class Choice:
    """The option taken for one frame: ``kind`` (none / correction / innovation), the update as the
    decoder will decode it, the bytes to send (correction payload, innovation payload), the bits
    counted, and the texture error (grey levels^2 per weighted sample) it leaves."""

    kind: str
    update: FrameUpdate | None
    correction: bytes
    innovation: bytes
    bits: float
    mse: float
    codes: np.ndarray | None = None
    """The frame's codes after the update (set once it is applied)."""


class Decider:
    """Chooses and applies each frame's update on an encoder-side `AppearanceLayer`."""

    def __init__(self, layer: AppearanceLayer, codec: ResidualCodec | None, lam: float,
                 *, allow_innovation: bool = True, horizon: int = INNOVATION_HORIZON):
        self.layer = layer
        self.codec = codec
        self.lam = float(lam)
        self.horizon = horizon
        self.allow_innovation = allow_innovation and codec is not None
        space = layer.model.texture.space
        n = len(layer.mean)
        weights = np.full(n, CHROMA_WEIGHT, np.float32)
        weights[: space.n_luma] = 1.0
        self.weights = weights
        self.samples = float(weights.sum())
        self._w64 = weights.astype(np.float64)
        self._basis64 = layer.basis.astype(np.float64)
        self._gram_basis = self._basis64.T @ (self._w64[:, None] * self._basis64)  # basis' W basis
        self._slots: dict[int, tuple] = {}  # slot -> `_slot`'s tuple
        self._pairs: dict[tuple, float] = {}  # (slot, key, slot, key) -> weighted inner product

    def _error(self, target: np.ndarray, codes: np.ndarray) -> float:
        diff = target - self.layer.texture(codes)
        return float(np.dot(self.weights, diff * diff)) / self.samples

    def _fit_codes(self, target: np.ndarray, prediction: np.ndarray, skip_slot: int | None) -> np.ndarray:
        """Codes nearest the target texture: weighted least squares on the model's basis and the
        learned slots in use (``skip_slot`` left out), rounded to the code grid.

        By the normal equations, with the Gram matrix's parts kept between frames (the basis's
        once; a slot's while its content stays): the least squares on the whole design (texture
        samples x components, 58 000 x 54 at 640x360) took 40 ms a call, this 2-3 ms. Only the
        encoder fits codes; the decoder reads them, so this need not be bit-exact anywhere."""
        layer, state = self.layer, self.layer.state
        used = [s for s in range(state.n_slots) if s != skip_slot]
        residual = (target - layer.mean).astype(np.float64)
        weighted = self._w64 * residual
        n_base, k = state.n_base, len(used)
        gram = np.empty((n_base + k, n_base + k))
        gram[:n_base, :n_base] = self._gram_basis
        rhs = np.empty(n_base + k)
        rhs[:n_base] = self._basis64.T @ weighted
        slots = [self._slot(s) for s in used]
        for i, (key_i, vector_i, weighted_i, cross_i) in enumerate(slots):
            gram[:n_base, n_base + i] = gram[n_base + i, :n_base] = cross_i
            rhs[n_base + i] = float(vector_i @ weighted)
            for j in range(i, k):
                pair = (used[i], key_i, used[j], slots[j][0])
                if pair not in self._pairs:
                    self._pairs[pair] = float(weighted_i @ slots[j][1])
                gram[n_base + i, n_base + j] = gram[n_base + j, n_base + i] = self._pairs[pair]
        solution = np.linalg.lstsq(gram, rhs, rcond=None)[0]
        codes = prediction.copy()
        base = np.clip(solution[:n_base], -layer.limit, layer.limit)
        codes[:n_base] = np.rint(base / state.base_steps)
        for i, s in enumerate(used):
            codes[n_base + s] = int(np.rint(solution[n_base + i] / (1.0 / SLOT_ONE)))
        return codes

    def _slot(self, s: int) -> tuple[tuple[int, int], np.ndarray, np.ndarray, np.ndarray]:
        """Slot ``s``'s (key, vector, weighted vector, its products with the basis) for the normal
        equations, made again when the slot's content changes (the key: the frame that filled it
        and its gain)."""
        state = self.layer.state
        key = (int(state.slot_born[s]), int(state.slot_gain[s]))
        kept = self._slots.get(s)
        if kept is None or kept[0] != key:
            vector = state.slot_codes[s].astype(np.float64) / float(state.slot_gain[s])
            weighted = self._w64 * vector
            kept = (key, vector, weighted, self._basis64.T @ weighted)
            self._slots[s] = kept
            self._pairs = {pair: value for pair, value in self._pairs.items() if s not in (pair[0], pair[2])}
        return kept

    def _pruned(self, target: np.ndarray, prediction: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, float]:
        """Rate-distortion thresholding of a correction: each nonzero delta, smallest first, is
        dropped where that lowers distortion + lambda * bits. Returns the delta and its error.

        Dropping one delta changes the texture along one component (`_column`), so each trial's
        error comes from the current difference less that column, not from a texture made anew
        (a render of the whole texture per trial took most of a decision's time at 640x360)."""
        delta = delta.copy()
        codes = prediction.copy()
        codes[: len(delta)] += delta
        diff = target.astype(np.float64) - self.layer.texture(codes)

        def cost(d: np.ndarray, mse: float) -> float:
            bits = self.layer.corrections.bits(d) + ITEM_BITS if np.any(d) else 0.0
            return mse * self.samples + self.lam * bits

        mse = float(np.dot(self._w64, diff * diff)) / self.samples
        best = cost(delta, mse)
        for k in np.argsort(np.abs(delta), kind="stable"):
            if delta[k] == 0:
                continue
            trial = delta.copy()
            trial[k] = 0
            change = self._column(int(k), codes[k], codes[k] - delta[k])
            trial_diff = diff - change
            m = float(np.dot(self._w64, trial_diff * trial_diff)) / self.samples
            c = cost(trial, m)
            if c < best:
                codes[k] -= delta[k]
                delta, best, mse, diff = trial, c, m, trial_diff
        return delta, mse

    def _column(self, k: int, old: float, new: float) -> np.ndarray:
        """What the texture changes by (grey levels, float64) when code ``k`` goes from ``old`` to
        ``new``: a model component (clipped as `AppearanceLayer.texture` clips it) or a slot."""
        layer, state = self.layer, self.layer.state
        if k < state.n_base:
            step, limit = float(state.base_steps[k]), float(layer.limit[k])
            amount = float(np.clip(new * step, -limit, limit) - np.clip(old * step, -limit, limit))
            return amount * self._basis64[:, k]
        s = k - state.n_base
        return ((new - old) * SLOT_STEP) * self._slot(s)[1]  # the slot's vector: its codes / its gain

    def choose(self, frame: int, pose: np.ndarray, shape_params: np.ndarray, target: np.ndarray) -> Choice:
        """Evaluate the options for a frame whose own texture is ``target`` (texture space, grey
        levels), apply the cheapest to the layer's state, and return it."""
        layer = self.layer
        width = layer.coded_width
        plain, _ = layer.start(pose, shape_params, innovation=False)
        options = [Choice("none", None, b"", b"", 0.0, self._error(target, plain.codes))]
        codes = self._fit_codes(target, plain.codes, None)
        delta = (codes - plain.codes)[:width]
        delta, mse = self._pruned(target, plain.codes, delta)
        if np.any(delta):
            bits = layer.corrections.bits(delta) + ITEM_BITS
            options.append(Choice("correction", FrameUpdate(delta=delta.astype(np.int32)), b"", b"", bits, mse))
        reference = min(c.mse for c in options)
        best_other = min(c.mse * self.samples + self.lam * c.bits for c in options)
        # An innovation costs at least its smallest payload and saves at most `horizon` x the error left.
        bound = self.lam * (8 * MIN_INNOVATION_BYTES + ITEM_BITS) - (self.horizon - 1) * reference * self.samples
        if self.allow_innovation and bound < best_other:
            options.append(self._innovation(pose, shape_params, target))

        def cost(c: Choice) -> float:
            saving = (self.horizon - 1) * max(reference - c.mse, 0.0) if c.kind == "innovation" else 0.0
            return (c.mse - saving) * self.samples + self.lam * c.bits

        best = min(options, key=cost)
        if best.kind == "correction":
            best = Choice(best.kind, best.update, layer.corrections.encode(best.update.delta), b"", best.bits,
                          best.mse)
        codes = layer.apply(frame, pose, shape_params, best.update)
        return replace(best, codes=codes)

    def _innovation(self, pose: np.ndarray, shape_params: np.ndarray, target: np.ndarray) -> Choice:
        layer = self.layer
        width = layer.coded_width
        base, slot = layer.start(pose, shape_params, innovation=True)
        codes = self._fit_codes(target, base.codes, slot)
        codes[layer.state.n_base + slot] = 0
        delta = (codes - base.codes)[:width]
        residual = target - layer.texture(codes)
        data = self.codec.encode(residual)
        decoded, gain = self.codec.decode(data)
        final = codes.copy()
        final[layer.state.n_base + slot] = SLOT_ONE
        texture = layer.texture(codes) + decoded.astype(np.float32) / gain
        diff = target - texture
        mse = float(np.dot(self.weights, diff * diff)) / self.samples
        correction = layer.corrections.encode(delta) if np.any(delta) else b""
        bits = 8 * (len(data) + len(correction)) + ITEM_BITS
        update = FrameUpdate(delta=delta.astype(np.int32) if np.any(delta) else None, residual=decoded, gain=gain)
        return Choice("innovation", update, correction, data, bits, mse)
