"""Integer tables, range coder round trips, escapes, efficiency and robustness to garbage."""

import zlib

import numpy as np
import pytest

from bitstream import BitstreamError, EntropyCoder, ScaleTables, fit_scales, fit_scales_from, intra_mask_for
from bitstream.quant import MAX_SYMBOL
from bitstream.synthetic import laplace_symbols
from bitstream.tables import PRECISION, half_range, table_frequencies, table_weights

SCALES_STEPS = np.array([0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 0.05, 8.0, 40.0])


def _coder(t: int = 20_000, seed: int = 0) -> tuple[EntropyCoder, np.ndarray, np.ndarray]:
    mask = intra_mask_for(t, 30)
    sym = laplace_symbols(t, SCALES_STEPS, seed)
    sym[mask] = laplace_symbols(int(mask.sum()), SCALES_STEPS * 8, seed + 1)
    return EntropyCoder(fit_scales(sym, mask)), sym, mask


PAIRS = (
    [(lap, 0) for lap in range(1, 1025)]
    + [(0, gau) for gau in range(1, 1025)]
    + [(lap, gau) for lap in range(1, 400, 7) for gau in range(1, 400, 11)]
    + [(65535, 0), (0, 65535), (65535, 65535)]
)


def test_tables_are_exactly_normalised_for_every_parameter_pair():
    for lap, gau in PAIRS[::5] + PAIRS[-3:]:
        f = table_frequencies(lap, gau)
        r = half_range(lap, gau)
        assert f.size == 2 * r + 2 and f.sum() == 1 << PRECISION and f.min() >= 1
        assert np.array_equal(f[: r + 1], f[r:-1][::-1])  # symmetric around k = 0
        assert np.all(np.diff(f[r:-1]) <= 0)  # decreasing away from 0


def test_table_derivation_is_pinned():
    """Integer-only derivation: this checksum is the same on every machine and Python version."""
    crc = 0
    for pair in PAIRS:
        crc = zlib.crc32(table_weights(*pair).astype("<i8").tobytes(), crc)
    assert crc == 0x828456C9
    assert table_frequencies(16)[:5].tolist() == [48, 130, 352, 957, 2601]
    assert table_frequencies(0, 16)[:6].tolist() == [1, 25, 2246, 74353, 905804, 4059530]


def test_invalid_parameter_pairs_are_refused():
    for pair in [(0, 0), (-1, 5), (65536, 0)]:
        with pytest.raises(BitstreamError):
            table_weights(*pair)


def test_constriction_codes_with_exactly_our_frequencies():
    """Many copies of a rare symbol: the coded size matches -log2((w + 1) / 2**24) per symbol.

    If constriction rescaled or rounded the table differently, the rare symbol's cost would be off
    by far more than the 64-bit flush allowance.
    """
    tables = ScaleTables(np.array([16], dtype=np.uint16), np.array([16], dtype=np.uint16))
    coder = EntropyCoder(tables)
    freqs = table_frequencies(16)
    n = 20_000
    for k in (12, 11, 0):
        block = np.full((n, 1), k, dtype=np.int32)
        mask = np.zeros(n, dtype=bool)
        predicted = n * (PRECISION - np.log2(freqs[k + 12]))
        assert coder.information_bits(block, mask) == pytest.approx(predicted)
        data = coder.encode_group(block, mask)
        # with w instead of w + 1 the k = 12 cost would differ by 600 bits, k = 11 by 220
        assert -40 < 8 * len(data) - predicted < 64
        assert np.array_equal(coder.decode_group(data, n, 1, mask), block)


def test_round_trip_one_session():
    coder, sym, mask = _coder(3000)
    data = coder.encode_group(sym, mask)
    assert np.array_equal(coder.decode_group(data, *sym.shape, mask), sym)


def test_round_trip_packets_of_every_size():
    coder, sym, mask = _coder(400, seed=5)
    for f in (1, 2, 3, 7, 10, 30, 255):
        for s in range(0, 400, f):
            block, m = sym[s : s + f], mask[s : s + f]
            data = coder.encode_group(block, m)
            assert np.array_equal(coder.decode_group(data, *block.shape, m), block)


def test_escapes_and_extreme_values_round_trip():
    coder, _, _ = _coder(2000)
    d = coder.n_components
    r_inter = np.array([half_range(*p) for p in coder.tables.pairs(False)])
    values = [0, 1, -1, MAX_SYMBOL, -MAX_SYMBOL, MAX_SYMBOL - 1, 65535, -65536, 1 << 16, 1 << 17, 12345678]
    rows = [np.full(d, v) for v in values]
    rows += [r_inter, -r_inter, r_inter + 1, -r_inter - 1, r_inter + 2, r_inter + (1 << 16) + 5]
    block = np.array(rows, dtype=np.int64).astype(np.int32)
    for mask in (np.zeros(len(rows), bool), np.ones(len(rows), bool), np.arange(len(rows)) % 3 == 0):
        data = coder.encode_group(block, mask)
        assert np.array_equal(coder.decode_group(data, *block.shape, mask), block)


def test_values_beyond_max_symbol_are_refused():
    coder, _, _ = _coder(100)
    block = np.zeros((1, coder.n_components), dtype=np.int64)
    block[0, 3] = MAX_SYMBOL + 1
    with pytest.raises(BitstreamError, match="MAX|above"):
        coder.encode_group(block, [True])


def test_bits_close_to_empirical_entropy():
    """Inter symbols from a Laplace source: ideal code length within 2 % of the empirical entropy
    (the empirical entropy of a histogram is itself slightly optimistic), and the coded size within
    the flush of the ideal length."""
    t = 50_000
    sym = laplace_symbols(t, SCALES_STEPS[:6], seed=11)
    mask = np.zeros(t, dtype=bool)
    coder = EntropyCoder(fit_scales_from(sym[:0], sym))
    entropy = 0.0
    for d in range(sym.shape[1]):
        _, counts = np.unique(sym[:, d], return_counts=True)
        p = counts / t
        entropy -= float((counts * np.log2(p)).sum())
    ideal = coder.information_bits(sym, mask)
    assert entropy <= ideal <= 1.02 * entropy
    data = coder.encode_group(sym, mask)
    assert ideal <= 8 * len(data) <= ideal + 64


def test_flush_overhead_per_packet_is_small():
    coder, sym, mask = _coder(6000, seed=2)
    overhead = []
    for s in range(0, 6000, 10):
        block, m = sym[s : s + 10], mask[s : s + 10]
        overhead.append(8 * len(coder.encode_group(block, m)) - coder.information_bits(block, m))
    # negative when the block ends in low-CDF symbols: the decoder's implicit zero padding codes them
    assert min(overhead) > -40
    assert np.mean(overhead) < 10  # < 1.25 bytes per packet, against 32-64 bits for whole words


def test_trimmed_payload_decodes_with_any_zero_padding():
    coder, sym, mask = _coder(300, seed=3)
    data = coder.encode_group(sym[:10], mask[:10])
    for pad in (b"\0", b"\0" * 3, b"\0" * 16):
        assert np.array_equal(coder.decode_group(data + pad, 10, coder.n_components, mask[:10]), sym[:10])


def test_all_zero_block_can_cost_nothing():
    tables = ScaleTables(np.full(9, 1, np.uint16), np.full(9, 1, np.uint16))
    coder = EntropyCoder(tables)
    block = np.zeros((10, 9), dtype=np.int32)
    data = coder.encode_group(block, np.zeros(10, bool))
    assert len(data) <= 1
    assert np.array_equal(coder.decode_group(data, 10, 9, np.zeros(10, bool)), block)


def test_empty_block():
    coder, _, _ = _coder(100)
    assert coder.encode_group(np.zeros((0, 9), np.int32), np.zeros(0, bool)) == b""
    assert coder.decode_group(b"", 0, 9, np.zeros(0, bool)).shape == (0, 9)


@pytest.mark.parametrize("kind", ["laplace", "gauss"])
@pytest.mark.parametrize("width", [0.3, 2.0, 6.0])
def test_fitted_tables_cost_close_to_the_empirical_entropy(kind, width):
    rng = np.random.default_rng(7)
    if kind == "laplace":
        sym = laplace_symbols(40_000, [width], seed=7)
    else:
        sym = np.rint(rng.normal(0.0, width, (40_000, 1))).astype(np.int32)
    tables = fit_scales(sym, np.zeros(40_000, dtype=bool))
    _, counts = np.unique(sym, return_counts=True)
    entropy = -float((counts * np.log2(counts / sym.size)).sum())
    cost = EntropyCoder(tables).information_bits(sym, np.zeros(40_000, dtype=bool))
    assert entropy <= cost <= 1.005 * entropy + 20
    if kind == "gauss" and width >= 2:
        assert tables.inter[0, 0] == 0 or tables.inter[0, 0] > 16 * 4 * width  # Gaussian term dominates


def test_fit_ignores_outliers_when_choosing_the_width():
    sym = np.zeros((51, 1), dtype=np.int64)
    sym[7, 0] = MAX_SYMBOL
    tables = fit_scales(sym, np.zeros(51, dtype=bool))
    coder = EntropyCoder(tables)
    assert coder.information_bits(sym, np.zeros(51, bool)) < 100  # zeros ~free, one escape ~ 80 bits


def test_garbage_decodes_to_symbols_or_bitstream_error():
    coder, _, _ = _coder(300)
    rng = np.random.default_rng(9)
    outcomes = set()
    for i in range(300):
        data = rng.integers(0, 256, int(rng.integers(0, 80)), dtype=np.uint8).tobytes()
        t = int(rng.integers(1, 40))
        mask = np.zeros(t, dtype=bool)
        mask[0] = bool(i % 2)
        try:
            out = coder.decode_group(data, t, coder.n_components, mask)
            assert out.shape == (t, coder.n_components) and np.abs(out.astype(np.int64)).max() <= MAX_SYMBOL
            outcomes.add("symbols")
        except BitstreamError as exc:
            assert "\n" not in str(exc)
            outcomes.add("error")
    assert "symbols" in outcomes


@pytest.mark.parametrize(
    "call",
    [
        lambda c: c.encode_group(np.zeros((3, 8), np.int32), np.zeros(3, bool)),
        lambda c: c.encode_group(np.zeros((3, 9), np.float64), np.zeros(3, bool)),
        lambda c: c.encode_group(np.zeros((3, 9), np.int32), np.zeros(2, bool)),
        lambda c: c.decode_group(b"", 3, 8, np.zeros(3, bool)),
        lambda c: c.decode_group(b"", 70000, 9, np.zeros(70000, bool)),
    ],
)
def test_bad_arguments_raise_bitstream_error(call):
    coder, _, _ = _coder(100)
    with pytest.raises(BitstreamError):
        call(coder)


def test_scale_tables_validation():
    with pytest.raises(BitstreamError):
        ScaleTables(np.array([0]), np.array([1]))
    with pytest.raises(BitstreamError):
        ScaleTables(np.array([1, 2]), np.array([1]))
    with pytest.raises(BitstreamError):
        ScaleTables(np.zeros((3, 2), np.uint16), np.ones((3, 2), np.uint16))
    t = ScaleTables.constant(4)
    assert ScaleTables.from_array(t.as_array()) == t and t.as_array().shape == (4, 4)
    assert ScaleTables.constant(4, inter=(17, 0)) != t
    assert ScaleTables(np.array([3, 4]), np.array([5, 6])).pairs(True) == [(3, 0), (4, 0)]


def test_exact_flush_trimming_needs_no_fallback(monkeypatch):
    """The interval computed from constriction's state gives the shortest payload directly (each
    result is still verified by one decode); the slower search is only a safety net."""
    coder, sym, mask = _coder(3000, seed=8)
    searched = {}

    def no_search(self, full, symbols, m):
        raise AssertionError("fallback search used")

    original = EntropyCoder._trim_by_search
    for f in (1, 4, 10, 30):
        for s in range(0, 600, f):
            block, m = sym[s : s + f].astype(np.int64), mask[s : s + f]
            full = coder._encode(block, m).get_compressed().astype(">u4").tobytes()
            searched[(f, s)] = original(coder, full, block, m)
    monkeypatch.setattr(EntropyCoder, "_trim_by_search", no_search)
    for (f, s), ref in searched.items():
        data = coder.encode_group(sym[s : s + f], mask[s : s + f])
        assert len(data) <= len(ref)
        assert np.array_equal(coder.decode_group(data, *sym[s : s + f].shape, mask[s : s + f]), sym[s : s + f])
