"""Property test: damaged streams never crash, hang or blow up memory in the reader/decoder."""

import time
import tracemalloc

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bitstream import BitstreamError, PacketParser, decode_stream
from bitstream.synthetic import example_stream
from tests.stream_mutations import MUTATION, mutate, parse_in_chunks

BASE, _, _ = example_stream(40, model=bytes(range(200)), timestamps=True)
HEADER_BYTES = 71  # the synthetic example carries intra offsets (21 + 3 D + ceil(D / 2) + 2 D bytes)
"""Size of BASE's stream header: half the inputs leave it intact so the damage reaches the packets."""
TIME_LIMIT_S = 1.0
"""Per input; a clean decode of BASE takes ~2 ms."""
PEAK_LIMIT_BYTES = 2 * 1024 * 1024
"""Peak Python allocation per input (BASE is ~600 bytes)."""


def test_header_size_constant_matches():
    assert PacketParser().feed(BASE)[0].size == HEADER_BYTES


@settings(max_examples=1000, deadline=2000, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(MUTATION, min_size=1, max_size=6), chunk=st.integers(1, 97), keep_header=st.booleans())
def test_damaged_streams_only_yield_events_or_bitstream_error(ops, chunk, keep_header):
    data = mutate(BASE, ops, HEADER_BYTES if keep_header else 0)
    tracemalloc.start()
    start = time.perf_counter()
    try:
        decoded = decode_stream(data)
        assert decoded.values.shape == (decoded.frames.size, 9)
        assert all("\n" not in e.reason for e in decoded.events)
        whole = repr(parse_in_chunks(data, len(data) + 1))
        assert repr(parse_in_chunks(data, chunk)) == whole  # sockets see what files see
    except BitstreamError as exc:
        assert "\n" not in str(exc)
    finally:
        elapsed = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert elapsed < TIME_LIMIT_S
    assert peak < PEAK_LIMIT_BYTES
