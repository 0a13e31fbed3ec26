"""The learned appearance state: integer decisions, bounded growth, the same state at both ends."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from codec.appearance.layer import SLOT_ONE, AppearanceLayer, CorrectionCoder, FrameUpdate
from codec.appearance.state import AppearanceState, StateLimits

N_SHAPE, N_BASE, SIZE = 5, 6, 40


@pytest.fixture(scope="module")
def tiny_model():
    from tests.tiny_model import train_tiny_model

    return train_tiny_model()


def _state(limits: StateLimits | None = None) -> AppearanceState:
    weights = np.linspace(-1.0, 1.0, N_SHAPE * N_BASE).reshape(N_SHAPE, N_BASE)
    return AppearanceState(base_steps=np.full(N_BASE, 0.25), shape_sigmas=np.ones(N_SHAPE), texture_size=SIZE,
                           base_predict=lambda pose, b_s: np.asarray(b_s) @ weights, limits=limits)


def _run_updates(seed: int, frames: int, limits: StateLimits) -> list[str]:
    """Drive a state through a long random call (updates, innovations, plain frames): digests per frame."""
    rng = np.random.default_rng(seed)
    state = _state(limits)
    expressions = rng.normal(0.0, 1.0, (12, N_SHAPE))
    digests = []
    for frame in range(frames):
        b_s = expressions[rng.integers(len(expressions))] + rng.normal(0.0, 0.05, N_SHAPE)
        prediction = state.predict(np.zeros(4), b_s)
        kind = rng.integers(3)
        if kind == 0:
            state.touch(prediction, frame)
        else:
            codes = prediction.codes + rng.integers(-3, 4, state.width).astype(np.int32)
            if kind == 2:
                slot = state.add_slot(rng.integers(-200, 200, SIZE), 2, frame)
                codes[state.n_base + slot] = SLOT_ONE
            state.remember(b_s, codes, frame)
        digests.append(state.digest())
    return digests


def test_remembered_expression_predicts_the_next_frame_near_it():
    state = _state()
    b_s = np.array([1.0, -0.5, 0.2, 0.0, 0.3])
    codes = state.base_codes(np.zeros(4), b_s) + 7
    state.remember(b_s, codes, frame=0)
    near = state.predict(np.zeros(4), b_s + 0.05)
    far = state.predict(np.zeros(4), b_s + 3.0)
    assert near.entry == 0 and np.array_equal(near.codes[: state.n_base], codes[: state.n_base])
    assert not near.codes[state.n_base:].any()  # no slot filled yet: their codes mean nothing
    assert far.entry == -1 and np.array_equal(far.codes, state.base_codes(np.zeros(4), b_s + 3.0))


def test_growth_is_bounded_and_least_recently_used_goes_first():
    limits = StateLimits(max_slots=3, max_entries=4)
    state = _state(limits)
    for frame in range(10):
        state.add_slot(np.full(SIZE, frame), 1, frame)
        state.remember(np.full(N_SHAPE, float(frame)), np.zeros(state.width, np.int32), frame)
    assert state.n_slots == 3 and state.n_entries == 4
    assert sorted(state.slot_born.tolist()) == [7, 8, 9]
    assert sorted(state.entry_born.tolist()) == [6, 7, 8, 9]
    before = state.nbytes()
    state.add_slot(np.zeros(SIZE), 1, 10)
    assert state.nbytes() == before <= limits.budget_bytes(SIZE, N_BASE, N_SHAPE)


def test_an_entry_ignores_a_slot_refilled_after_it():
    state = _state(StateLimits(max_slots=1, max_entries=8))
    b_s = np.zeros(N_SHAPE)
    slot = state.add_slot(np.ones(SIZE), 1, frame=0)
    codes = state.base_codes(np.zeros(4), b_s)
    codes[state.n_base + slot] = SLOT_ONE
    state.remember(b_s, codes, frame=1)
    assert state.predict(np.zeros(4), b_s).codes[state.n_base + slot] == SLOT_ONE
    state.add_slot(np.full(SIZE, 5), 1, frame=2)  # the only slot now holds something else
    assert state.predict(np.zeros(4), b_s).codes[state.n_base + slot] == 0


def test_two_ends_fed_the_same_updates_agree_after_every_one_of_thousands():
    limits = StateLimits(max_slots=6, max_entries=64)
    assert _run_updates(3, 3000, limits) == _run_updates(3, 3000, limits)


@pytest.mark.parametrize("env", [{"OPENBLAS_CORETYPE": "Sandybridge", "OPENBLAS_NUM_THREADS": "1"},
                                 {"OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"}])
def test_state_is_the_same_under_another_blas_kernel_and_thread_count(env):
    code = ("import json, sys; "
            "from tests.appearance.test_state import _run_updates, StateLimits;"
            "print(json.dumps(_run_updates(5, 1500, StateLimits(max_slots=6, max_entries=64))[-1]))")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env={**os.environ, **env}, capture_output=True,
                         text=True, timeout=120, check=True)
    assert json.loads(out.stdout) == _run_updates(5, 1500, StateLimits(max_slots=6, max_entries=64))[-1]


def test_correction_round_trips_through_its_entropy_tables():
    coder = CorrectionCoder(n_base=N_BASE, max_slots=4)
    delta = np.array([0, 3, -1, 0, 0, 12, 0, -2], np.int32)
    data = coder.encode(delta)
    assert np.array_equal(coder.decode(data, len(delta)), delta)
    assert coder.bits(np.zeros(8, np.int32)) < coder.bits(delta)


def test_layer_apply_gives_the_texture_of_the_update(tiny_model):
    encoder, decoder = AppearanceLayer(tiny_model), AppearanceLayer(tiny_model)
    size = len(encoder.mean)
    pose, b_s = tiny_model.neutral_pose, np.zeros(tiny_model.shape.n_components)
    residual = np.zeros(size, np.int32)
    residual[: size // 2] = 40
    update = FrameUpdate(delta=np.ones(encoder.coded_width, np.int32), residual=residual, gain=4)
    codes = encoder.apply(0, pose, b_s, update)
    assert np.array_equal(decoder.apply(0, pose, b_s, update), codes)
    without_slots = codes.copy()
    without_slots[encoder.state.n_base:] = 0
    plain = encoder.texture(without_slots)
    np.testing.assert_allclose(encoder.texture(codes) - plain, residual / 4, atol=1e-3)
    assert encoder.state.digest() == decoder.state.digest()


class _ExactCodec:
    """A lossless stand-in for the innovation codec: residual in quarter grey levels, 2 bytes each."""

    def encode(self, residual: np.ndarray) -> bytes:
        return np.rint(residual * 4).astype("<i2").tobytes()

    def decode(self, data: bytes) -> tuple[np.ndarray, int]:
        return np.frombuffer(data, "<i2").astype(np.int32), 4


def test_decision_takes_each_option_where_it_is_cheapest(tiny_model):
    from codec.appearance.decide import Decider

    layer = AppearanceLayer(tiny_model)
    decider = Decider(layer, _ExactCodec(), lam=1e-3)
    pose, b_s = tiny_model.neutral_pose, np.zeros(tiny_model.shape.n_components)
    predicted = layer.texture(layer.start(pose, b_s, innovation=False)[0].codes)
    assert decider.choose(0, pose, b_s, predicted).kind == "none"  # nothing to add
    in_basis = predicted + 2.0 * tiny_model.texture.pca.sigmas[0] * layer.basis[:, 0]
    assert decider.choose(1, pose, b_s + 5.0, in_basis).kind == "correction"
    rng = np.random.default_rng(0)
    beyond = in_basis + rng.normal(0.0, 20.0, in_basis.shape).astype(np.float32)
    choice = decider.choose(2, pose, b_s - 5.0, beyond)
    assert choice.kind == "innovation" and choice.mse < 0.1
    costly = Decider(AppearanceLayer(tiny_model), _ExactCodec(), lam=1e6)
    assert costly.choose(0, pose, b_s, beyond).kind == "none"  # bits too dear


def test_the_decider_fits_and_prunes_as_the_whole_design_and_the_texture_say(tiny_model):
    """The fast paths of the decision are the slow ones' numbers: the codes fitted by the normal
    equations (with the Gram matrix kept between frames) are the rounded weighted least squares on
    the whole design, after the learned slots change too; each pruning trial's error, from one
    column, is the error of the texture made anew."""
    from codec.appearance.decide import Decider

    layer = AppearanceLayer(tiny_model)
    decider = Decider(layer, _ExactCodec(), lam=1e-3)
    rng = np.random.default_rng(1)
    pose = tiny_model.neutral_pose

    def reference_codes(target, prediction):
        state = layer.state
        used = list(range(state.n_slots))
        design = [layer.basis.astype(np.float64)]
        if used:
            design.append((state.slot_codes[used].astype(np.float64) / state.slot_gain[used, None]).T)
        design = np.hstack(design)
        w = np.sqrt(decider.weights.astype(np.float64))[:, None]
        solution = np.linalg.lstsq(design * w, (target - layer.mean) * w[:, 0], rcond=None)[0]
        codes = prediction.copy()
        n = state.n_base
        codes[:n] = np.rint(np.clip(solution[:n], -layer.limit, layer.limit) / state.base_steps)
        for k, s in enumerate(used):
            codes[n + s] = int(np.rint(solution[n + k] * SLOT_ONE))
        return codes

    innovations = 0
    for t in range(8):
        b_s = rng.normal(0.0, 1.0, tiny_model.shape.n_components)
        prediction = layer.start(pose, b_s, innovation=False)[0].codes
        target = (layer.texture(prediction) + rng.normal(0.0, 15.0, layer.mean.shape)).astype(np.float32)
        codes = decider._fit_codes(target, prediction, None)
        np.testing.assert_array_equal(codes, reference_codes(target, prediction))
        width = layer.coded_width
        delta = (codes - prediction)[:width]
        pruned, mse = decider._pruned(target, prediction, delta)
        rebuilt = prediction.copy()
        rebuilt[:width] += pruned
        assert mse == pytest.approx(decider._error(target, rebuilt), rel=1e-5)
        innovations += decider.choose(t, pose, b_s, target).kind == "innovation"
    assert innovations >= 2 and layer.state.n_slots >= 2  # the slots' part of the Gram matrix was used
