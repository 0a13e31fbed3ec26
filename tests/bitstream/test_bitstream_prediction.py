"""Momentum prediction: closed-loop exactness with prev + a (prev - prev2), and the encoder's fit."""

import numpy as np
import pytest

from bitstream import BitstreamError, DpcmDecoder, DpcmEncoder, intra_mask_for, quant
from bitstream.prediction import MIN_FIT_INTER_FRAMES, MOMENTUM_CODE_VALUES, fit_momentum, momentum_codes
from bitstream.tables import best_params, table_cost_bits

MOMENTUM = np.array([0.0, 0.5, 0.875, -0.25, 1.125])


def _smooth(t: int, d: int, seed: int = 0) -> np.ndarray:
    """Constant-velocity segments plus jitter: what a tracked head's pose looks like."""
    rng = np.random.default_rng(seed)
    velocity = np.repeat(rng.normal(0, 2.0, (t // 20 + 1, d)), 20, axis=0)[:t]
    return np.cumsum(velocity, axis=0) + rng.normal(0, 0.2, (t, d))


def _bits(symbols: np.ndarray) -> float:
    keys, counts = np.unique(symbols, return_counts=True)
    return table_cost_bits(*best_params(symbols), keys, counts.astype(np.float64))


def test_momentum_closed_loop_is_bit_exact_and_bounded_over_5000_frames():
    x = _smooth(5000, 5)
    steps = np.full(5, 0.4)
    mask = intra_mask_for(5000, 30)
    symbols, recon = quant.encode(x, steps, mask, momentum=MOMENTUM)
    assert np.all(np.abs(recon - x) <= 0.5 * steps + 1e-9)  # closed loop: no drift, whatever the prediction
    np.testing.assert_array_equal(quant.decode(symbols, steps, mask, momentum=MOMENTUM), recon)
    enc, dec = DpcmEncoder(steps, momentum=MOMENTUM), DpcmDecoder(steps, momentum=MOMENTUM)
    for t in range(200):
        q, r = enc.encode_frame(x[t], bool(mask[t]))
        np.testing.assert_array_equal(q, symbols[t])
        np.testing.assert_array_equal(r, recon[t])
        np.testing.assert_array_equal(dec.decode_frame(q, bool(mask[t])), recon[t])
    # The prediction really is used: plain DPCM gives other symbols.
    assert not np.array_equal(quant.encode(x, steps, mask)[0], symbols)


def test_first_inter_frame_after_intra_predicts_from_the_previous_frame_only():
    steps = np.ones(1)
    x = np.array([[0.0], [10.0], [20.0], [30.0], [0.0], [10.0]])
    mask = np.array([True, False, False, False, True, False])
    symbols, _ = quant.encode(x, steps, mask, momentum=[1.0])
    # frame 1: 10 - 0; frame 2: 20 - (10 + (10 - 0)) = 0; frame 3 likewise; frame 5 after the intra: 10 - 0
    assert symbols[:, 0].tolist() == [0, 10, 0, 0, 0, 10]


def test_decoder_reset_forgets_both_reference_frames():
    dec = DpcmDecoder(np.ones(2), momentum=[0.5, 0.5])
    dec.decode_frame([1, 1], True)
    dec.decode_frame([1, 1], False)
    dec.reset()
    with pytest.raises(BitstreamError, match="without a reference"):
        dec.decode_frame([0, 0], False)
    np.testing.assert_array_equal(dec.decode_frame([2, 2], True), [2.0, 2.0])
    np.testing.assert_array_equal(dec.decode_frame([1, 1], False), [3.0, 3.0])  # order 1 again after the intra


def test_fit_finds_momentum_on_smooth_motion_and_codes_fewer_bits():
    x = _smooth(600, 3, seed=1)
    steps = np.full(3, 0.25)
    mask = intra_mask_for(600, 30)
    a = fit_momentum(x, steps, mask)
    assert np.all(a >= 0.5)
    with_mom, _ = quant.encode(x, steps, mask, momentum=a)
    plain, _ = quant.encode(x, steps, mask)
    for d in range(3):
        assert _bits(with_mom[~mask, d]) < 0.8 * _bits(plain[~mask, d])


def test_fit_keeps_plain_dpcm_for_a_random_walk_and_too_few_frames():
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.laplace(0, 1.0, (3000, 2)), axis=0)
    mask = intra_mask_for(3000, 30)
    assert np.all(np.abs(fit_momentum(walk, np.full(2, 0.5), mask)) <= 0.125)  # increments are independent
    short = walk[: MIN_FIT_INTER_FRAMES]
    np.testing.assert_array_equal(fit_momentum(short, np.full(2, 0.5), intra_mask_for(len(short), 30)), 0.0)


def test_momentum_codes_cover_the_grid_and_refuse_other_values():
    assert momentum_codes(MOMENTUM_CODE_VALUES).tolist() == list(range(16))
    assert MOMENTUM_CODE_VALUES[momentum_codes([0.0])[0]] == 0.0
    for bad in ([0.3], [-1.0], [np.nan]):
        with pytest.raises(BitstreamError, match="momentum"):
            momentum_codes(bad)
