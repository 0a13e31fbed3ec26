"""The one concealing decoder (bitstream/concealment.py) and its three users: `decode_bytes`,
`FrameDecoder` and the live receiver's `Playout` give the same vectors for the same losses."""

from __future__ import annotations

import numpy as np
import pytest

from bitstream import OutputLimits, StreamReader
from bitstream.concealment import ConcealingDecoder, stack_rows
from bitstream.format import Packet, StreamHeader
from bitstream.synthetic import example_header
from codec.decoder import decode_bytes, render_clip
from codec.encoder import EncoderSettings, encode_parameters
from codec.live.playout import Playout
from codec.parameters import neutral_vector
from codec.session import FrameDecoder
from codec.wire import WireModel
from tests.tiny_model import train_tiny_model


def _rows(decoder: ConcealingDecoder, calls) -> tuple[np.ndarray, np.ndarray]:
    return stack_rows([call(decoder) for call in calls], decoder.origin.size)


def test_missing_frames_hold_the_last_received_vector_and_the_origin_before_any():
    header = example_header(intra_period=30, frames_per_packet=10)  # 9 components
    origin = np.arange(9.0)
    run = np.random.default_rng(3).normal(0.0, 1.0, (4, 9))
    decoder = ConcealingDecoder(header, origin)
    values, received = _rows(decoder, [lambda d: d.packet(2, run[:2]), lambda d: d.packet(6, run[2:]),
                                       lambda d: d.end(9)])
    assert received.tolist() == [False, False, True, True, False, False, True, True, False]
    np.testing.assert_array_equal(values[:2], [origin, origin])  # nothing received yet: the origin
    np.testing.assert_array_equal(values[[2, 3, 6, 7]], run + origin)  # coded vectors are relative to it
    np.testing.assert_array_equal(values[4:6], [run[1] + origin] * 2)  # the last received, held
    np.testing.assert_array_equal(values[8], run[3] + origin)
    assert decoder.timeline.concealed == 5 and decoder.timeline.received == 4


def test_repeated_frames_are_not_shown_twice_and_lost_frames_are_held_at_once():
    header = example_header(intra_period=30, frames_per_packet=10)
    decoder = ConcealingDecoder(header)
    first = decoder.packet(0, np.ones((5, 9)))
    again = decoder.packet(3, np.full((5, 9), 2.0))  # frames 3, 4 were shown: only 5..7 are new
    assert (first.count, again.start, again.count) == (5, 5, 3)
    lost = decoder.lost(12)  # frames 8..11 known lost (a packet that cannot be decoded)
    assert (lost.held_from, lost.held, lost.count) == (8, 4, 0) and np.all(lost.hold == 2.0)
    assert decoder.lost(12).held == 0 and decoder.end(12).held == 0  # nothing more is missing


class _FixedBudget:
    """A gap budget that grants at most ``most`` frames per gap."""

    def __init__(self, most: int):
        self.most, self.asked = most, []

    def grant(self, gap: int, now: float, received_frames: int) -> int:
        self.asked.append((gap, now, received_frames))
        return min(gap, self.most)


def test_a_budget_replaces_the_gap_rule_and_the_cap_still_holds():
    header = example_header(intra_period=30, frames_per_packet=10)
    budget = _FixedBudget(3)
    decoder = ConcealingDecoder(header, limits=OutputLimits(max_frames=12, max_bytes=0), budget=budget)
    decoder.packet(0, np.zeros((5, 9)), now=1.5)
    shown = decoder.packet(20, np.zeros((5, 9)), now=2.5)  # a 15-frame gap, within the file rule's 130
    assert shown.held == 3 and budget.asked == [(15, 2.5, 5)]
    assert shown.count == 4 and decoder.timeline.stopped  # 5 + 3 + 4 = the cap of 12
    assert decoder.timeline.dropped == 12 and not decoder.timeline.events[:-1]  # only the cap's event


@pytest.fixture(scope="module")
def lossy():
    """(wire, 60-frame stream, the same stream with packets lost): intra every 10 frames, 5 frames
    a packet, so losing an intra packet makes the inter packet after it undecodable."""
    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    rng = np.random.default_rng(5)
    values = np.tile(neutral_vector(model), (60, 1)) + rng.normal(0.0, 0.1, (60, 9))
    data, encoded, _ = encode_parameters(wire, values, EncoderSettings(intra_period=10, frames_per_packet=5), 30)
    packets = [p for p in StreamReader(data) if isinstance(p, Packet)]
    lost = [packets[i] for i in (2, 5, 11)]  # frames 10..19 (intra lost), 25..29, 55..59 (the last packet)
    cut = bytearray(data)
    for p in reversed(lost):
        del cut[p.offset : p.offset + p.size]
    return wire, encoded.reconstruction, bytes(cut)


def test_the_three_users_give_the_same_vectors_for_the_same_losses(lossy):
    wire, reconstruction, cut = lossy
    clip = decode_bytes(cut, wire=wire)
    runs = [(True, 10), (False, 10), (True, 5), (False, 5), (True, 25), (False, 5)]  # to the end marker's 60
    assert clip.received.tolist() == [flag for flag, n in runs for _ in range(n)]
    np.testing.assert_array_equal(clip.values[clip.received], reconstruction[clip.received])
    held = np.flatnonzero(~clip.received)
    np.testing.assert_array_equal(clip.values[held], clip.values[held - 1])  # each lost frame holds the last

    # the live receiver's playout, fed the packets that arrived
    items = list(StreamReader(cut))
    header = next(i for i in items if isinstance(i, StreamHeader))
    playout = Playout(header, neutral_vector(wire.model, header.n_texture), started=0.0)
    for k, item in enumerate(i for i in items if isinstance(i, Packet)):
        playout.packet(item, now=0.1 * k)
    playout.end(60, now=2.0)
    assert playout.received == clip.received.tolist()
    np.testing.assert_array_equal(np.array(playout.values), clip.values)

    # the frame-by-frame decoder: the frames of the same vectors
    decoder = FrameDecoder(wire)
    frames = [f for i in range(0, len(cut), 11) for f in decoder.decode(cut[i : i + 11])] + decoder.close()
    assert decoder.concealed == clip.concealed
    np.testing.assert_array_equal(np.stack(frames), render_clip(clip))
