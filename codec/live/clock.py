"""Wall-clock time of the live path and the capture timestamps packets carry (microseconds
modulo 2**35, `bitstream.packetiser.TIMESTAMP_MODULUS_US`)."""

from __future__ import annotations

import time

from bitstream.packetiser import TIMESTAMP_MODULUS_US


def _wall() -> float:
    """Wall-clock seconds (the timestamps' clock: both ends of a one-machine call agree on it)."""
    return time.time()


def _wall_us() -> int:
    """Wall-clock microseconds modulo TIMESTAMP_MODULUS_US: what a packet's timestamp holds."""
    return (time.time_ns() // 1000) % TIMESTAMP_MODULUS_US


def unwrap_timestamp(stamp_us: int, now_us: int | None = None) -> float:
    """Wall-clock seconds of a packet timestamp: the time nearest ``now_us`` with that residue (right
    while the two ends' clocks agree within +-4.7 hours; on one machine they are the same clock)."""
    now_us = time.time_ns() // 1000 if now_us is None else now_us
    value = now_us - now_us % TIMESTAMP_MODULUS_US + int(stamp_us) % TIMESTAMP_MODULUS_US
    if value - now_us > TIMESTAMP_MODULUS_US // 2:
        value -= TIMESTAMP_MODULUS_US
    elif now_us - value > TIMESTAMP_MODULUS_US // 2:
        value += TIMESTAMP_MODULUS_US
    return value / 1e6
