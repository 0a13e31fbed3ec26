"""Sender and receiver agree on what was lost: with ``--drop`` the sender counts the packets it
dropped on purpose, the receiver the packets written (its end marker says how many) that it never
placed; on 127.0.0.1 nothing else is lost, so the two counts are equal."""

from __future__ import annotations

import pytest

from codec.live import ClipSource, ReplayAnalyser, SendOptions, run_sender, sender_text
from tests.stream_helpers import finish, receiving


@pytest.mark.parametrize("drop, seed", [(0.5, 0), (0.5, 7), (0.2, 3)])
def test_sender_and_receiver_count_the_same_lost_packets(carphone, wire, values, drop, seed):
    with receiving(udp=True) as (rx, result, thread):
        opts = SendOptions("127.0.0.1", rx.address[1], udp=True, drop=drop, seed=seed, realtime=False, timeout=5.0)
        sent = run_sender(wire, ClipSource.from_frames(carphone.frames, carphone.fps), opts,
                          analyser=ReplayAnalyser(values))
        report = finish(result, thread)
    s = report.sessions[0].figures
    lost = sent.figures["lost_packets"]
    assert lost > 0 and s["lost_packets"] == lost  # the same count
    assert s["packets"] == sent.figures["packets"] - lost  # and the same definition: written - placed
    assert sent.figures["dropped_datagrams"] >= lost
    assert f"{lost} of them dropped on purpose" in sender_text(sent, "udp")
    assert sent.receiver_frames == 120 == s["frames"]
