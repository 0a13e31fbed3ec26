"""The appearance layer's item payloads: round trips, and one clear error for any damaged payload."""

from __future__ import annotations

import numpy as np
import pytest

from codec.appearance.state import StateLimits
from codec.appearance.wire import AppearanceWireError, Setup, UpdateBytes


def test_setup_round_trips():
    setup = Setup(0.125, StateLimits(max_slots=24, max_entries=512, match_sigmas=0.5), b"codec-header")
    assert Setup.decode(setup.encode(), "x") == setup


@pytest.mark.parametrize("update", [UpdateBytes(0, 30, b"\x01\x02"), UpdateBytes(7, 0, b"", b"picture"),
                                    UpdateBytes(300, 35, b"\x05", b"pic")])
def test_update_round_trips(update):
    assert UpdateBytes.decode(update.encode(), "x") == update


def test_every_damaged_payload_is_one_error_never_a_crash():
    rng = np.random.default_rng(1)
    good = [UpdateBytes(9, 31, b"\x11\x22\x33", b"innovation").encode(),
            Setup(0.25, StateLimits(), b"h").encode()]
    for data in good:
        for _ in range(300):
            bad = bytearray(data[: rng.integers(0, len(data) + 1)])
            if bad and rng.random() < 0.7:
                bad[rng.integers(len(bad))] ^= 1 << int(rng.integers(8))
            for parse in (UpdateBytes.decode, Setup.decode):
                try:
                    parse(bytes(bad), "item at byte 5")
                except AppearanceWireError as exc:
                    assert str(exc).startswith("item at byte 5: appearance")
