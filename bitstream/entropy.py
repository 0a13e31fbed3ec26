"""Range coding of DPCM symbols with constriction, one coder session (one flush) per packet.

Model: each component d has two integer tables (``tables.py``, Laplace x Gaussian family), one
for intra and one for inter symbols. Symbols within [-R, R] are coded directly; others code
ESCAPE and then their value (``escape.py``).

Why two machines agree exactly: the tables are integer weights w_i with sum(w) == 2**24 - n,
passed to ``constriction.stream.model.Categorical(w, perfect=False)``. With ``perfect=False``
constriction (0.4, 0.5) builds its fixed-point CDF with ``from_floating_point_probabilities_fast``:
``scale = (2**24 - n) / sum(w)``, ``cdf[i] = floor(cumsum(w)[:i] * scale) + i``. With integer w below
2**24 every one of these float64 operations is exact (sum == free weight, so scale == 1.0 exactly),
so constriction's CDF is exactly ``cumsum(w + 1)``: the integers we computed, on any machine, in
any constriction version that keeps this documented constructor. (The "perfect" variant runs an
optimiser on floats and is avoided.) Escape classes use another such integer table; mantissas and
signs use constriction's integer ``Uniform``.

Order of a packet's symbols: for each component d, its intra symbols, then its inter symbols (one
vectorised call each, frames in time order); then all escape fields.

Flush: constriction seals with one or two whole 32-bit words. The coded bits are a binary
fraction and any fraction inside the coder's final interval decodes to the same symbols; the
decoder zero-pads the payload, so ``encode_group`` emits the shortest byte string whose padded
value lies in that interval (computed from the encoder state, then verified by one decode). This
saves ~1.8 bytes per packet (bench: 29.2 -> 27.8 bits/frame at 10 frames per packet, against an
ideal 27.5).
"""

from __future__ import annotations

import constriction
import numpy as np

from . import escape
from .errors import BitstreamError
from .quant import MAX_SYMBOL
from .tables import PRECISION, ScaleTables, half_range, table_frequencies, table_weights

MAX_GROUP_FRAMES = 65535
"""Most frames one ``encode_group``/``decode_group`` call accepts (bounds decoder allocation)."""

_PAD_WORDS = 2  # zero words the decoder appends: more than the range decoder ever reads past the end


class _Table:
    """One component/mode model: half-range R, constriction model, exact frequencies."""

    __slots__ = ("half_range", "model", "bits")

    def __init__(self, lap: int, gau: int):
        self.half_range = half_range(lap, gau)
        self.model = constriction.stream.model.Categorical(table_weights(lap, gau).astype(np.float64), perfect=False)
        self.bits = PRECISION - np.log2(table_frequencies(lap, gau).astype(np.float64))


_LAYOUT_CACHE = 64


class _Layout:
    """Coding order of a (T, D) block: per component, its intra rows then its inter rows.

    ``order`` maps coding position -> flat index t * D + d; ``segments`` are (model, start, stop)
    runs sharing one table; ``half_range``/``escape_index`` are per coding position.
    """

    __slots__ = ("order", "segments", "tables", "half_range", "escape_index")

    def __init__(self, mask: np.ndarray, intra: list[_Table], inter: list[_Table]):
        d = len(intra)
        rows = [(np.flatnonzero(mask), intra), (np.flatnonzero(~mask), inter)]
        order, tables, pos = [], [], 0
        for c in range(d):
            for sel, tabs in rows:
                if sel.size:
                    order.append(sel * d + c)
                    tables.append((tabs[c], pos, pos + sel.size))
                    pos += sel.size
        self.order = np.concatenate(order) if order else np.zeros(0, dtype=np.int64)
        self.tables = tables
        self.segments = [(tab.model, a, b) for tab, a, b in tables]
        self.half_range = np.zeros(pos, dtype=np.int64)
        for tab, a, b in tables:
            self.half_range[a:b] = tab.half_range
        self.escape_index = 2 * self.half_range + 1


def _shortest_in_interval(full: bytes, n_words: int, state: tuple[int, int]) -> bytes | None:
    """Shortest byte string whose value, zero-padded, lies in the coder's final interval.

    The range coder's output is a binary fraction; every fraction in the final interval
    [low, low + range) decodes to the same symbols, and the decoder pads with zero bytes. From the
    encoder state (``pos()``: words before the 64-bit state window, and (lower, range) in it) and
    the sealed words we get that interval exactly, then take the shortest byte-aligned point in it.
    constriction's seal writes the top word of lower + 2**32 - 1 at index ``n_words`` (a carry, if
    that addition wrapped, went into the words before it); undoing that gives the interval.
    The caller still verifies the result by decoding it once.
    """
    lower, rng = state
    window = n_words + 2
    if len(full) > 4 * window:
        return None
    padded = full + bytes(4 * window - len(full))
    value = int.from_bytes(padded, "big")
    point = lower + (1 << 32) - 1
    carry = point >> 64
    low = value - (((point & ((1 << 64) - 1)) >> 32) << 32) + lower - (carry << 64)
    high = low + rng
    total = len(padded)

    def point(m: int) -> int | None:  # smallest m-byte value whose zero-padded fraction is >= low
        shift = 8 * (total - m)
        v = (low + (1 << shift) - 1) >> shift
        return v if (v << shift) < high and v < (1 << (8 * m)) else None

    if low < 0 or point(total) is None:
        return None
    lo, hi = 0, total  # a point that works for m bytes works for m + 1: binary search
    while lo < hi:
        mid = (lo + hi) // 2
        if point(mid) is None:
            lo = mid + 1
        else:
            hi = mid
    return point(hi).to_bytes(hi, "big")


def _to_words(data: bytes) -> np.ndarray:
    pad = (-len(data)) % 4
    buf = bytes(data) + b"\0" * (pad + 4 * _PAD_WORDS)
    return np.frombuffer(buf, dtype=">u4").astype(np.uint32)


class EntropyCoder:
    """Encoder/decoder of (T, D) symbol blocks for fixed scale tables.

    ``tables`` fixes D; building the coder derives all 2D constriction models once.
    """

    def __init__(self, tables: ScaleTables):
        if not isinstance(tables, ScaleTables):
            tables = ScaleTables.from_array(tables)
        self.tables = tables
        cache: dict[tuple[int, int], _Table] = {}

        def table(pair: tuple[int, int]) -> _Table:
            if pair not in cache:
                cache[pair] = _Table(*pair)
            return cache[pair]

        self._intra = [table(p) for p in tables.pairs(True)]
        self._inter = [table(p) for p in tables.pairs(False)]
        self._layouts: dict[bytes, _Layout] = {}

    @property
    def n_components(self) -> int:
        """D."""
        return self.tables.n_components

    # ------------------------------------------------------------------ helpers
    def _check(self, t: int, d: int, intra_mask: object) -> np.ndarray:
        if d != self.n_components:
            raise BitstreamError(f"symbol block has {d} components, tables have {self.n_components}")
        if not 0 <= t <= MAX_GROUP_FRAMES:
            raise BitstreamError(f"frame count {t} outside 0..{MAX_GROUP_FRAMES}")
        mask = np.asarray(intra_mask, dtype=bool).reshape(-1)
        if mask.size != t:
            raise BitstreamError(f"intra_mask has {mask.size} flags for {t} frames")
        return mask

    def _layout(self, mask: np.ndarray) -> _Layout:
        """Coding order for a block with this intra mask (cached: packets repeat a few masks)."""
        key = mask.tobytes()
        lay = self._layouts.get(key)
        if lay is None:
            if len(self._layouts) >= _LAYOUT_CACHE:
                self._layouts.clear()
            lay = self._layouts[key] = _Layout(mask, self._intra, self._inter)
        return lay

    # ------------------------------------------------------------------ encode
    def _encode(self, symbols: np.ndarray, mask: np.ndarray) -> constriction.stream.queue.RangeEncoder:
        lay = self._layout(mask)
        flat = symbols.reshape(-1)[lay.order]
        out = np.abs(flat) > lay.half_range
        idx = np.where(out, lay.escape_index, flat + lay.half_range).astype(np.int32)
        enc = constriction.stream.queue.RangeEncoder()
        for model, a, b in lay.segments:
            enc.encode(idx[a:b], model)
        if out.any():
            escape.encode(enc, flat[out], lay.half_range[out])
        return enc

    def encode_group(self, symbols: object, intra_mask: object, *, trim: bool = True) -> bytes:
        """Range-code a (T, D) int block in one session; returns the payload bytes (may be empty).

        ``intra_mask[t]`` selects the intra tables for frame t. |symbol| must be <= quant.MAX_SYMBOL.
        ``trim=False`` keeps constriction's whole-word flush (only for measuring what trimming saves).
        """
        s = np.asarray(symbols)
        if s.ndim != 2 or not np.issubdtype(s.dtype, np.integer):
            raise BitstreamError(f"symbols: need a 2-D integer array, got {s.dtype} {s.shape}")
        mask = self._check(s.shape[0], s.shape[1], intra_mask)
        if s.size and np.abs(s.astype(np.int64)).max() > MAX_SYMBOL:
            raise BitstreamError(f"symbols: |value| above {MAX_SYMBOL}")
        s = s.astype(np.int64)
        if s.size == 0:
            return b""
        enc = self._encode(s, mask)
        full = enc.get_compressed().astype(">u4").tobytes()
        if not trim:
            return full
        short = _shortest_in_interval(full, *enc.pos())
        if short is not None and self._decodes_to(short, s, mask):
            return short
        return self._trim_by_search(full, s, mask)  # not expected; kept so output is always valid

    def _decodes_to(self, data: bytes, symbols: np.ndarray, mask: np.ndarray) -> bool:
        try:
            return bool(np.array_equal(self._decode(data, symbols.shape[0], mask), symbols))
        except BitstreamError:
            return False

    def _trim_by_search(self, full: bytes, symbols: np.ndarray, mask: np.ndarray) -> bytes:
        """Fallback: shortest rounded-up prefix of ``full`` that decodes, by binary search.

        Rounding a cut prefix *up* gives a fraction >= the sealed one, and shorter prefixes only
        move it further up, so "decodes correctly" is monotone in the length.
        """
        n = len(full)

        def candidate(length: int) -> bytes | None:
            head = full[:length]
            if not any(full[length:]):
                return head
            if all(b == 0xFF for b in head):  # rounding up would carry out (or head is empty)
                return None
            return (int.from_bytes(head, "big") + 1).to_bytes(length, "big")

        def ok(length: int) -> bool:
            cand = candidate(length)
            return cand is not None and self._decodes_to(cand, symbols, mask)

        lo, hi = max(0, n - 9), n
        while lo < hi:
            mid = (lo + hi) // 2
            if ok(mid):
                hi = mid
            else:
                lo = mid + 1
        result = candidate(hi)
        if result is None or not self._decodes_to(result, symbols, mask):
            raise BitstreamError("internal: range coder output does not decode to its input")
        return result

    # ------------------------------------------------------------------ decode
    def _decode(self, data: bytes, t: int, mask: np.ndarray) -> np.ndarray:
        out = np.zeros((t, self.n_components), dtype=np.int64)
        if t == 0:
            return out
        lay = self._layout(mask)
        idx = np.empty(lay.order.size, dtype=np.int64)
        try:
            dec = constriction.stream.queue.RangeDecoder(_to_words(data))
            for model, a, b in lay.segments:
                idx[a:b] = dec.decode(model, b - a)
            vals = idx - lay.half_range
            hit = idx == lay.escape_index
            if hit.any():
                vals[hit] = escape.decode(dec, lay.half_range[hit])
        except BitstreamError:
            raise
        except Exception as exc:  # constriction reports bad data as ValueError/KeyError/RuntimeError
            raise BitstreamError(f"range decoder failed: {type(exc).__name__}: {exc}".splitlines()[0]) from None
        out.reshape(-1)[lay.order] = vals
        return out

    def decode_group(self, data: bytes, T: int, D: int, intra_mask: object) -> np.ndarray:
        """Decode T frames x D components (int32) from ``data`` as written by ``encode_group``.

        Any bytes decode to *some* symbols or raise BitstreamError; work is bounded by T * D.
        """
        mask = self._check(int(T), int(D), intra_mask)
        return self._decode(bytes(data), int(T), mask).astype(np.int32)

    # ------------------------------------------------------------------ accounting
    def information_bits(self, symbols: object, intra_mask: object) -> float:
        """Ideal code length (bits) of the block under these tables, without the coder's flush.

        ``8 * len(encode_group(...)) - information_bits(...)`` is the flush/termination overhead.
        """
        return float(self.component_bits(symbols, intra_mask).sum())

    def component_bits(self, symbols: object, intra_mask: object) -> np.ndarray:
        """Ideal code length (bits) of each component's symbols in the block, (D,): where the bits
        go (pose, shape, texture) for the accounting."""
        s = np.asarray(symbols, dtype=np.int64)
        mask = self._check(s.shape[0], s.shape[1] if s.ndim == 2 else -1, intra_mask)
        d = s.shape[1]
        lay = self._layout(mask)
        flat = s.reshape(-1)[lay.order]
        component = (np.arange(s.size) % d)[lay.order]
        out = np.abs(flat) > lay.half_range
        idx = np.where(out, lay.escape_index, flat + lay.half_range)
        element_bits = np.zeros(flat.size)
        for tab, a, b in lay.tables:
            element_bits[a:b] = tab.bits[idx[a:b]]
        for i in np.flatnonzero(out):
            element_bits[i] += escape.escape_value_bits(abs(int(flat[i])) - int(lay.half_range[i]) - 1)
        return np.bincount(component, weights=element_bits, minlength=d)
