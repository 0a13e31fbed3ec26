"""A bounded fuzz run of the live receiver in the suite: 1,000 mutated streams over real TCP and UDP
sockets on 127.0.0.1 (`tools.live_fuzz`; ``python3 -m tools.live_fuzz --inputs 10000`` runs more
by hand). No crash, no hang, a valid session still completes on both receivers every 200
inputs, and memory stays bounded."""

from __future__ import annotations

import pytest

from tools.live_fuzz import corpora_of, fuzz, max_rss_mb


@pytest.mark.e2e
def test_a_thousand_mutated_streams_neither_crash_nor_hang_the_receiver(wire, values, carphone):
    before = max_rss_mb()
    figures = fuzz(wire, corpora_of(wire, values, carphone.fps), 1000, seed=19)
    assert figures["inputs"] == 1000 and figures["tcp_inputs"] > 300 and figures["udp_inputs"] > 300
    assert figures["crashes"] == 0 and figures["hangs"] == 0
    assert figures["health_checks"] == 10 and figures["health_failures"] == 0
    assert figures["max_rss_mb"] - before < 300  # the receivers' memory does not grow with the inputs
