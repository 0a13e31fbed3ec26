"""The output bound (bitstream/output_bound.py): what a decoder outputs is bounded by what it received.

A forged frame index, a forged end-marker count or a huge declared length must not turn a few
bytes into millions of frames; real losses must still be concealed one frame per coded frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bitstream import EventKind, OutputLimits, StreamReader, concealable_gap, decode_stream
from bitstream.format import EndMarker, Packet, StreamHeader, encode_end, encode_header, encode_packet
from bitstream.output_bound import MAX_CONCEALED_GAP, RESYNC_HOLD_FRAMES, FrameTimeline
from bitstream.synthetic import example_header, example_stream


def _forge(data: bytes, firsts: dict[int, int] | None = None, *, end_total: int | None = None,
           header_total: int | None = None, drop: set[int] | None = None) -> bytes:
    """The stream with packet ``i``'s first frame set to ``firsts[i]`` (valid CRCs), packets in
    ``drop`` removed, the end marker's total and the header's total replaced when given."""
    firsts, drop = firsts or {}, drop or set()
    parts, index, header = [], 0, None
    for item in StreamReader(data):
        if isinstance(item, StreamHeader):
            header = dataclasses.replace(item, total_frames=header_total) if header_total is not None else item
            parts.append(encode_header(header))
        elif isinstance(item, Packet):
            if index not in drop:
                first = firsts.get(index, item.first_frame)
                parts.append(encode_packet(item.seq, item.payload, item.n_frames, item.intra, first_frame=first,
                                           default_frames=header.frames_per_packet,
                                           n_components=header.n_components))
            index += 1
        elif isinstance(item, EndMarker):
            parts.append(encode_end(item.total_frames if end_total is None else end_total, item.n_packets))
    return b"".join(parts)


@pytest.fixture(scope="module")
def intra_stream():
    """60 frames, 6 packets of 10, every packet intra (so each one decodes wherever it claims to be)."""
    data, encoded, _ = example_stream(60, intra_period=10)
    return data, encoded


def test_concealable_gap_is_a_few_intra_periods_and_capped():
    assert concealable_gap(example_header(intra_period=30, frames_per_packet=10)) == 4 * 30 + 10
    assert concealable_gap(example_header(intra_period=0, frames_per_packet=10)) == 4 * 10 + 10
    assert concealable_gap(example_header(intra_period=65535, frames_per_packet=10)) == MAX_CONCEALED_GAP


@pytest.mark.parametrize("jump", [5000, 100_000, (1 << 32) - 60])
def test_a_forged_jump_is_a_resynchronisation_not_millions_of_frames(intra_stream, jump):
    data, encoded = intra_stream
    forged = _forge(data, {i: jump + 10 * (i - 1) for i in range(1, 6)}, end_total=jump + 50)
    stream = decode_stream(forged)
    out = stream.playout()
    # 10 frames, a short hold, then the 50 frames the packets really carry (at the new position)
    assert len(out.values) == 10 + RESYNC_HOLD_FRAMES + 50
    assert out.received.sum() == 60 and (~out.received).sum() == RESYNC_HOLD_FRAMES
    assert np.array_equal(out.values[out.received], encoded.reconstruction)
    bound = [e for e in out.events if e.kind is EventKind.BOUND]
    assert len(bound) == 1 and "resynchronised" in bound[0].reason and str(jump - 10) in bound[0].reason
    assert out.timeline.dropped == jump - 10 - RESYNC_HOLD_FRAMES


def test_a_forged_end_marker_count_does_not_conceal_billions_of_frames(intra_stream):
    data, _ = intra_stream
    out = decode_stream(_forge(data, end_total=(1 << 35) - 1)).playout()
    assert len(out.values) == 60 + RESYNC_HOLD_FRAMES
    assert any("before the end" in e.reason for e in out.events)


def test_nothing_past_the_declared_frame_count_is_output(intra_stream):
    data, encoded = intra_stream
    out = decode_stream(_forge(data, {1: 100_000}, header_total=60)).playout()
    # packet 1 claims frames past the declared 60: dropped; its successors keep their own indices
    assert len(out.values) == 60
    assert out.received.tolist() == [True] * 10 + [False] * 10 + [True] * 40
    assert any("declared 60 frames" in e.reason for e in out.events)


def test_real_losses_are_still_concealed_one_frame_per_coded_frame():
    data, encoded, _ = example_stream(240, intra_period=30)  # gap bound 130 frames
    # frames 30..129 lost (packets 3..12), then 130..149 undecodable until the intra frame at 150:
    # a 120-frame gap, within the 130-frame bound
    cut = _forge(data, drop=set(range(3, 13)))
    out = decode_stream(cut).playout()
    assert len(out.values) == 240 and out.received.tolist() == [True] * 30 + [False] * 120 + [True] * 90
    assert not [e for e in out.events if e.kind is EventKind.BOUND]
    assert np.array_equal(out.values[out.received], encoded.reconstruction[out.received])


def test_the_hard_cap_stops_the_output_and_says_which_flag_raises_it():
    data, _, _ = example_stream(60)
    out = decode_stream(data).playout(OutputLimits(max_frames=25))
    assert len(out.values) == 25 and out.timeline.stopped
    assert any("--max-frames 25" in e.reason for e in out.events)
    frame = 176 * 144 * 3
    out = decode_stream(data).playout(OutputLimits(max_bytes=7 * frame + frame // 2))
    assert len(out.values) == 7 and out.timeline.stopped
    assert any("--max-bytes" in e.reason for e in out.events)
    assert len(decode_stream(data).playout(OutputLimits(0, 0)).values) == 60  # 0: no cap


def test_decode_stream_keeps_no_more_decoded_frames_than_the_cap():
    data, _, _ = example_stream(60)
    stream = decode_stream(data, limits=OutputLimits(max_frames=15))
    assert stream.frames.tolist() == list(range(15)) and stream.values.shape == (15, 9)
    assert [e.kind for e in stream.events] == [EventKind.BOUND]


def test_output_is_bounded_by_the_packets_received_whatever_they_claim():
    """Random forged indices and counts on every packet: the output never exceeds the frames the
    packets carry plus one bounded gap per packet (and one at the end), nor the declared count."""
    data, _, _ = example_stream(60, intra_period=10)
    rng = np.random.default_rng(19)
    gap = concealable_gap(example_header(intra_period=10))
    for _ in range(200):
        firsts = {i: int(rng.integers(0, 1 << 32)) if rng.random() < 0.5 else int(rng.integers(0, 400))
                  for i in range(6)}
        declared = int(rng.integers(1, 1 << 20)) if rng.random() < 0.3 else None
        out = decode_stream(_forge(data, firsts, end_total=int(rng.integers(0, 1 << 35)),
                                   header_total=declared)).playout()
        assert len(out.values) <= 60 + 7 * gap
        if declared is not None:
            assert len(out.values) <= declared


def test_the_timeline_places_runs_in_order_and_skips_repeats():
    timeline = FrameTimeline(example_header(intra_period=30))
    assert timeline.place(0, 10) == timeline.place(0, 10).__class__(0, 0, 10)
    assert timeline.place(5, 10).count == 5  # frames 5..9 were already output
    placed = timeline.place(40, 10)
    assert (placed.held, placed.start, placed.count) == (25, 40, 10)
    assert timeline.output == 10 + 5 + 25 + 10 and timeline.concealed == 25
    assert timeline.finish(70) == 20 and timeline.output == 70


def test_a_stream_with_no_decodable_frame_plays_out_only_its_bounded_tail():
    data, _, _ = example_stream(60, intra_period=30)
    packets = [i for i in StreamReader(data) if isinstance(i, Packet)]
    damaged = bytearray(data)
    damaged[packets[0].offset + 3] ^= 0xFF  # the only decodable start: nothing after it decodes
    damaged[packets[3].offset + 3] ^= 0xFF  # the intra packet at frame 30
    out = decode_stream(bytes(damaged)).playout()
    assert out.received.sum() == 0 and len(out.values) == 60  # the end marker's 60, within the bound
