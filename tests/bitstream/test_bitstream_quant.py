"""Quantiser steps, quality mapping and closed-loop DPCM exactness."""

import numpy as np
import pytest

from bitstream import BitstreamError, DpcmDecoder, DpcmEncoder, QuantizerSteps, intra_mask_for, quant, steps_for_quality

SIGMAS = np.array([1.0, 0.62, 0.45, 0.36, 0.3])


def _track(t: int, d: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.laplace(0.0, 1.0, (t, d)), axis=0) * rng.uniform(0.1, 3.0, d) + rng.normal(0, 50, d)


def test_quality_50_gives_the_reference_steps():
    s = steps_for_quality(50, SIGMAS)
    np.testing.assert_allclose(s.pose, [0.016, 0.016, 0.5, 0.5], rtol=1e-6)
    np.testing.assert_allclose(s.shape, 0.25 * SIGMAS, rtol=1e-6)
    assert s.texture.size == 0 and s.counts == (4, 5, 0)


def test_quality_mapping_is_geometric_and_monotone():
    coarse, fine = steps_for_quality(0, SIGMAS), steps_for_quality(100, SIGMAS)
    np.testing.assert_allclose(coarse.vector() / steps_for_quality(50, SIGMAS).vector(), 8.0, rtol=1e-6)
    np.testing.assert_allclose(fine.vector() / steps_for_quality(50, SIGMAS).vector(), 0.125, rtol=1e-6)
    np.testing.assert_allclose(coarse.pose[2], 4.0, rtol=1e-6)
    np.testing.assert_allclose(coarse.shape, 2 * SIGMAS, rtol=1e-6)
    # 50/3 quality points per octave
    np.testing.assert_allclose(steps_for_quality(0, SIGMAS).pose / steps_for_quality(50, SIGMAS).pose, 2.0 ** 3)
    prev = np.inf
    for q in range(101):
        v = steps_for_quality(q, SIGMAS, texture_sigmas=[2.0, 1.0]).vector()
        assert v.size == 11 and np.all(v < prev)
        prev = v


@pytest.mark.parametrize("q", [-1, 101, 50.5, "50", True])
def test_quality_out_of_range_is_refused(q):
    with pytest.raises(BitstreamError, match="quality"):
        steps_for_quality(q, SIGMAS)


def test_steps_are_float32_exact_and_split_back():
    s = QuantizerSteps([0.1, 0.2, 0.3, 0.4], [1 / 3, 0.7], [0.01])
    v = s.vector()
    assert np.array_equal(v, v.astype(np.float32).astype(np.float64))
    back = QuantizerSteps.from_vector(v, s.counts)
    assert np.array_equal(back.vector(), v)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf, 1e300])
def test_invalid_steps_are_refused(bad):
    with pytest.raises(BitstreamError):
        QuantizerSteps([0.1, bad, 0.3, 0.4], [0.5])


def test_pose_needs_four_steps():
    with pytest.raises(BitstreamError, match="pose"):
        QuantizerSteps([0.1, 0.2, 0.3], [0.5])


def test_closed_loop_is_bit_exact_and_does_not_drift_over_10000_frames():
    t, d = 10_000, 9
    x = _track(t, d)
    steps = steps_for_quality(50, SIGMAS)
    offsets = x[0] + 0.123
    mask = intra_mask_for(t, 30)
    symbols, recon = quant.encode(x, steps, mask, offsets)
    decoded = quant.decode(symbols, steps, mask, offsets)
    assert decoded.tobytes() == recon.tobytes()  # bit for bit, not just allclose
    err = np.abs(x - recon)
    assert np.all(err <= steps.vector() / 2 * (1 + 1e-9) + 1e-9 * np.abs(x))
    # the error at the end is no larger than at the start: no accumulation
    assert err[-1000:].max() <= steps.vector().max()


def test_closed_loop_without_intra_refresh_still_exact():
    t = 10_000
    x = _track(t, 9, seed=3)
    steps = steps_for_quality(100, SIGMAS).vector()
    mask = intra_mask_for(t, 0)
    assert mask.sum() == 1
    symbols, recon = quant.encode(x, steps, mask)
    assert quant.decode(symbols, steps, mask).tobytes() == recon.tobytes()
    assert np.all(np.abs(x - recon) <= steps / 2 * (1 + 1e-9) + 1e-9 * np.abs(x))


def test_streaming_matches_batch_bit_for_bit():
    t = 500
    x = _track(t, 9, seed=1)
    steps = steps_for_quality(30, SIGMAS)
    mask = intra_mask_for(t, 25)
    offsets = np.linspace(-5, 5, 9)
    symbols, recon = quant.encode(x, steps, mask, offsets)
    enc, dec = DpcmEncoder(steps, offsets), DpcmDecoder(steps, offsets)
    for i in range(t):
        q, r = enc.encode_frame(x[i], bool(mask[i]))
        assert np.array_equal(q, symbols[i]) and r.tobytes() == recon[i].tobytes()
        assert dec.decode_frame(q, bool(mask[i])).tobytes() == recon[i].tobytes()


def test_intra_frame_restarts_decoding():
    t = 120
    x = _track(t, 9, seed=2)
    steps = steps_for_quality(50, SIGMAS)
    mask = intra_mask_for(t, 30)
    symbols, recon = quant.encode(x, steps, mask)
    part = quant.decode(symbols[60:], steps, mask[60:])
    assert part.tobytes() == recon[60:].tobytes()


def test_decoder_refuses_inter_without_reference():
    dec = DpcmDecoder(np.ones(3))
    with pytest.raises(BitstreamError, match="reference"):
        dec.decode_frame([1, 2, 3], intra=False)
    dec.decode_frame([1, 2, 3], intra=True)
    dec.reset()
    with pytest.raises(BitstreamError):
        dec.decode_frame([0, 0, 0], intra=False)


def test_first_frame_must_be_intra():
    with pytest.raises(BitstreamError, match="intra"):
        quant.encode(np.zeros((3, 2)), [1.0, 1.0], [False, True, False])


@pytest.mark.parametrize("value", [np.nan, np.inf, 1e12])
def test_unquantisable_values_are_refused(value):
    x = np.zeros((2, 3))
    x[1, 2] = value
    with pytest.raises(BitstreamError, match="frame 1 component 2"):
        quant.encode(x, [0.5, 0.5, 0.5], [True, False])


def test_shape_errors_are_bitstream_errors():
    with pytest.raises(BitstreamError):
        quant.encode(np.zeros((3, 2)), [1.0, 1.0, 1.0], [True, False, False])
    with pytest.raises(BitstreamError):
        quant.encode(np.zeros((3, 3)), [1.0, 1.0, 1.0], [True, False])
    with pytest.raises(BitstreamError):
        quant.decode(np.zeros((3, 3)), [1.0, 1.0, 1.0], [True, False, False])  # float symbols


def test_intra_symbols_match_intra_coding():
    x = _track(50, 9, seed=4)
    steps = steps_for_quality(50, SIGMAS)
    off = x.mean(axis=0)
    s_all = quant.intra_symbols(x, steps, off)
    s, _ = quant.encode(x, steps, np.ones(50, dtype=bool), off)
    assert np.array_equal(s_all, s)


@pytest.mark.parametrize("rounding", [0.5, 0.35, 0.0])
def test_dead_zone_rounding_bounds_the_error_and_needs_no_decoder_change(rounding):
    x = _track(500, 6, seed=3)
    steps = np.full(6, 0.7)
    mask = intra_mask_for(500, 30)
    symbols, recon = quant.encode(x, steps, mask, rounding=rounding)
    # Closed loop: the error never exceeds (1 - rounding) steps and never accumulates.
    assert np.all(np.abs(recon - x) <= (1.0 - rounding) * steps + 1e-9)
    # The decoder knows nothing of the rounding: plain multiply-and-add gives the same values.
    np.testing.assert_array_equal(quant.decode(symbols, steps, mask), recon)
    # A residual under 1 - rounding steps is sent as 0.
    one, _ = quant.encode(np.array([[0.0], [0.6 * 0.7]]), [0.7], [True, False], rounding=rounding)
    assert one[1, 0] == (1 if rounding > 0.4 else 0)


def test_dead_zone_sends_fewer_nonzero_symbols_than_rounding_to_nearest():
    x = _track(300, 5, seed=4)
    mask = intra_mask_for(300, 30)
    nearest, _ = quant.encode(x, np.full(5, 2.0), mask)
    dead, _ = quant.encode(x, np.full(5, 2.0), mask, rounding=0.3)
    assert np.count_nonzero(dead) < np.count_nonzero(nearest)


@pytest.mark.parametrize("rounding", [-0.1, 0.6, float("nan")])
def test_rounding_outside_0_to_half_is_refused(rounding):
    with pytest.raises(BitstreamError, match="rounding"):
        quant.DpcmEncoder([1.0], rounding=rounding)
