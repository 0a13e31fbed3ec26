"""Bjøntegaard delta tests against cases that can be worked out by hand (and one published value)."""

import math

import numpy as np
import pytest

from codec.bench.bdrate import METHODS, bd_psnr, bd_rate

# A typical four-point ladder (kbit/s, dB), deliberately not sorted.
RATE_A = np.array([32.0, 8.0, 16.0, 64.0])
PSNR_A = np.array([33.1, 27.0, 30.4, 35.2])


@pytest.mark.parametrize("method", METHODS)
def test_halved_rate_is_minus_fifty_percent(method: str) -> None:
    # Same PSNR at exactly half the rate everywhere: log10 rate shifts by log10(0.5), for any fit.
    res = bd_rate(RATE_A, PSNR_A, RATE_A / 2, PSNR_A, method=method)
    assert res.overlap and res
    assert res.value == pytest.approx(-50.0, abs=1e-9)
    assert res.unit == "%"
    assert res.interval == pytest.approx((27.0, 35.2))
    # ... and A relative to B is +100 %.
    assert bd_rate(RATE_A / 2, PSNR_A, RATE_A, PSNR_A, method=method).value == pytest.approx(100.0)


@pytest.mark.parametrize("method", METHODS)
def test_one_db_better_is_plus_one_db(method: str) -> None:
    res = bd_psnr(RATE_A, PSNR_A, RATE_A, PSNR_A + 1.0, method=method)
    assert res.value == pytest.approx(1.0, abs=1e-12)
    assert res.unit == "dB"
    assert res.interval == pytest.approx((8.0, 64.0))
    assert bd_psnr(RATE_A, PSNR_A + 1.0, RATE_A, PSNR_A, method=method).value == pytest.approx(-1.0)


@pytest.mark.parametrize("method", METHODS)
def test_straight_lines_worked_by_hand(method: str) -> None:
    # With L = log10(rate): A is PSNR = 20 + 10 L, B is PSNR = 18 + 12 L, both at rates 10..1000
    # (L = 1..3).  Both interpolants reproduce straight lines exactly.
    # BD-PSNR: mean over L in [1, 3] of (18 + 12 L) - (20 + 10 L) = -2 + 2 L  ->  -2 + 2 * 2 = 2 dB.
    # BD-rate: L_B - L_A = (D - 18)/12 - (D - 20)/10 = 0.5 - D/60; A covers D in [30, 50], B [30, 54];
    #          mean over [30, 50] (mean D = 40) is -1/6  ->  (10**(-1/6) - 1) * 100 = -31.87 %.
    L = np.array([1.0, 1.5, 2.0, 2.5, 3.0])
    rate = 10.0**L
    a, b = 20 + 10 * L, 18 + 12 * L
    r = bd_rate(rate, a, rate, b, method=method)
    assert r.value == pytest.approx((10 ** (-1 / 6) - 1) * 100, abs=1e-9)
    assert r.interval == pytest.approx((30.0, 50.0))
    assert r.range_b == pytest.approx((30.0, 54.0))
    assert r.overlap_fraction == pytest.approx(1.0)
    p = bd_psnr(rate, a, rate, b, method=method)
    assert p.value == pytest.approx(2.0, abs=1e-9)


def test_published_cubic_example() -> None:
    # x265 (A) vs x264 (B) on an 'evil' sequence, four points in Mbit/s; the VCEG-M33 cubic
    # (Anserw/Bjontegaard_metric BD_RATE, quoted at videonerd.website "how compute bd-rate")
    # gives -12.098 %.  PCHIP gives nearly the same on this well-behaved pair.
    r265, q265 = [8.914, 13.330, 17.880, 22.990], [37.02, 38.37, 39.42, 40.35]
    r264, q264 = [9.525, 14.27, 19.113, 24.393], [37.73, 39.07, 40.07, 40.95]
    cubic = bd_rate(r265, q265, r264, q264, method="cubic")
    assert cubic.method == "cubic"
    assert cubic.value == pytest.approx(-12.098, abs=5e-4)
    assert bd_rate(r265, q265, r264, q264).value == pytest.approx(-12.07, abs=0.02)


def test_default_method_is_pchip() -> None:
    assert bd_rate(RATE_A, PSNR_A, RATE_A * 1.1, PSNR_A).method == "pchip"


def test_no_overlap_returns_flagged_result() -> None:
    res = bd_rate([1, 2, 4, 8], [20, 22, 24, 26], [1, 2, 4, 8], [30, 32, 34, 36])
    assert not res
    assert res.overlap is False and res.value is None and res.interval is None
    assert res.range_a == (20.0, 26.0) and res.range_b == (30.0, 36.0)
    assert "do not overlap" in " ".join(res.notes)
    assert "no overlap" in str(res)
    # Disjoint rate ranges: no BD-PSNR either (but the PSNR ranges may well overlap).
    p = bd_psnr([1, 2, 4, 8], [20, 22, 24, 26], [100, 200, 400, 800], [21, 23, 25, 27])
    assert p.overlap is False and p.value is None
    assert p.range_a == pytest.approx((1.0, 8.0)) and p.range_b == pytest.approx((100.0, 800.0))
    # Ranges that only touch do not overlap either.
    assert bd_rate([1, 2], [20, 25], [1, 2], [25, 30]).overlap is False


@pytest.mark.parametrize("method", METHODS)
def test_unsorted_input_same_as_sorted(method: str) -> None:
    rate_b = np.array([7.0, 15.0, 29.0, 60.0])
    psnr_b = np.array([27.5, 30.9, 33.0, 35.9])
    order_a, order_b = np.argsort(RATE_A), np.array([2, 0, 3, 1])
    ref = bd_rate(RATE_A[order_a], PSNR_A[order_a], rate_b, psnr_b, method=method)
    shuffled = bd_rate(RATE_A, PSNR_A, rate_b[order_b], psnr_b[order_b], method=method)
    assert shuffled.value == pytest.approx(ref.value, abs=1e-12)
    ref_p = bd_psnr(RATE_A[order_a], PSNR_A[order_a], rate_b, psnr_b, method=method)
    assert bd_psnr(list(RATE_A), list(PSNR_A), rate_b[order_b], psnr_b[order_b], method=method).value == (
        pytest.approx(ref_p.value, abs=1e-12)
    )


def test_partial_overlap_uses_shared_interval_only() -> None:
    # B is A shifted by -2 dB plus one extra low point: the shared PSNR interval is A's low end to
    # B's top.  On that interval B is A shifted along the PSNR axis by 2 dB on straight lines.
    L = np.array([1.0, 2.0, 3.0])
    res = bd_psnr(10**L, 20 + 10 * L, 10 ** (L + 0.5), 20 + 10 * L)
    # B: PSNR = 20 + 10 (L - 0.5) = 15 + 10 L, on L in [1.5, 3.5]; shared [1.5, 3]: -5 dB exactly.
    assert res.value == pytest.approx(-5.0)
    assert res.interval == pytest.approx((10**1.5, 1000.0))
    assert res.overlap_fraction == pytest.approx(0.75)


def test_few_points_fall_back_and_say_so() -> None:
    three = bd_rate([10, 100, 1000], [30, 40, 50], [5, 50, 500], [30, 40, 50], method="cubic")
    assert three.method == "pchip"
    assert three.value == pytest.approx(-50.0)
    assert any("pchip" in n for n in three.notes)
    two = bd_rate([10, 1000], [30, 50], [5, 500], [30, 50], method="cubic")
    assert two.method == "linear" and two.value == pytest.approx(-50.0)
    assert any("straight line" in n for n in two.notes)
    mixed = bd_rate([10, 100, 1000, 3000], [30, 40, 50, 55], [5, 500], [30, 50], method="cubic")
    assert mixed.method == "cubic/linear"
    assert bd_rate([10, 1000], [30, 50], [5, 500], [30, 50]).method == "linear"


def test_duplicate_points_merged_and_non_monotonic_flagged() -> None:
    res = bd_rate([8, 8, 16, 32], [27.0, 27.0, 30.0, 33.0], [4, 8, 16], [27.0, 30.0, 33.0])
    assert res.value == pytest.approx(-50.0)
    assert any("merged" in n for n in res.notes)
    bumpy = bd_rate([8, 12, 16, 32], [27.0, 29.5, 29.0, 33.0], [4, 8, 16], [27.0, 30.0, 33.0])
    assert any("monotonic" in n for n in bumpy.notes)
    assert math.isfinite(bumpy.value)


def test_bad_input_rejected() -> None:
    with pytest.raises(ValueError, match="rates must be > 0"):
        bd_rate([0, 1, 2, 3], [30, 31, 32, 33], [1, 2, 3, 4], [30, 31, 32, 33])
    with pytest.raises(ValueError, match="rates but"):
        bd_rate([1, 2, 3], [30, 31], [1, 2, 3], [30, 31, 32])
    with pytest.raises(ValueError, match="at least 2"):
        bd_psnr([1], [30], [1, 2], [30, 31])
    with pytest.raises(ValueError, match="method"):
        bd_rate(RATE_A, PSNR_A, RATE_A, PSNR_A, method="akima")
    with pytest.raises(ValueError, match="finite"):
        bd_rate([1, 2, np.nan], [30, 31, 32], [1, 2, 3], [30, 31, 32])
