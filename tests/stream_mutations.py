"""Shared by the bitstream fuzz tests: random damage to a stream (hypothesis strategy and its
application) and the incremental parse that a socket reader does."""

from __future__ import annotations

from hypothesis import strategies as st

from bitstream import PacketParser

MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(0, 7)),
    st.tuples(st.just("set"), st.integers(0, 10**6), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.binary(min_size=1, max_size=24)),
    st.tuples(st.just("delete"), st.integers(0, 10**6), st.integers(1, 40)),
    st.tuples(st.just("dup"), st.integers(0, 10**6), st.integers(1, 60)),
    st.tuples(st.just("truncate"), st.integers(0, 10**6), st.just(0)),
)
"""One damage: (kind, where, argument); ``where`` is reduced modulo the stream length."""


def mutate(data: bytes, ops, keep: int = 0) -> bytes:
    """``data`` with the damages ``ops`` applied in turn, the first ``keep`` bytes left alone."""
    buf = bytearray(data)
    for kind, where, arg in ops:
        pos = keep + where % (len(buf) - keep + 1) if len(buf) >= keep else where % (len(buf) + 1)
        if kind == "flip" and pos < len(buf):
            buf[pos] ^= 1 << arg
        elif kind == "set" and pos < len(buf):
            buf[pos] = arg
        elif kind == "insert":
            buf[pos:pos] = arg
        elif kind == "delete":
            del buf[pos : pos + arg]
        elif kind == "dup":
            buf[pos:pos] = buf[pos : pos + arg]
        elif kind == "truncate":
            del buf[pos:]
    return bytes(buf)


def parse_in_chunks(data: bytes, chunk: int) -> list:
    """Every item a PacketParser yields for ``data`` fed ``chunk`` bytes at a time."""
    parser = PacketParser()
    items = []
    for i in range(0, len(data), chunk):
        items += parser.feed(data[i : i + chunk])
    return items + parser.finish()
