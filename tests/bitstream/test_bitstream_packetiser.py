"""The packetiser: frames one at a time -> the packets of the grouping rule, byte for byte those of a
batch reference (DPCM of the whole clip, then the packets cut from it)."""

import io

import numpy as np
import pytest

from bitstream import (
    BitstreamError,
    EntropyCoder,
    Packet,
    Packetiser,
    StreamReader,
    StreamWriter,
    decode_stream,
    encode_stream,
    intra_mask_for,
    plan_packets,
    quant,
)
from bitstream.packetiser import TIMESTAMP_MODULUS_US
from bitstream.synthetic import example_header, talking_head_track


def _segment_plans(n: int, frames_per_packet: int, mask: np.ndarray) -> list[tuple[int, int, bool]]:
    """The grouping rule stated over the whole clip: cut at every intra frame, then every F frames."""
    starts = [*np.flatnonzero(mask).tolist(), n]
    return [(s, min(frames_per_packet, e - s), s == a) for a, e in zip(starts[:-1], starts[1:], strict=True)
            for s in range(a, e, frames_per_packet)]


def _batch_stream(header, values, mask, stamps=None, rounding=quant.DEFAULT_ROUNDING) -> bytes:
    """The stream written from a batch DPCM of all frames and the segment plans (the reference)."""
    symbols, _ = quant.encode(values, header.steps, mask, header.intra_offsets, rounding, header.momentum)
    coder = EntropyCoder(header.scales)
    out = io.BytesIO()
    writer = StreamWriter(out)
    writer.write_header(header)
    for start, n, intra in _segment_plans(len(values), header.frames_per_packet, mask):
        block, m = symbols[start : start + n], mask[start : start + n]
        writer.write_packet(coder.encode_group(block, m), n_frames=n, intra=intra,
                            timestamp_us=None if stamps is None else int(stamps[start]),
                            ideal_bits=coder.information_bits(block, m))
    writer.close()
    return out.getvalue()


CASES = [(10, 30, []), (10, 30, [15, 47, 48]), (1, 10, [3]), (7, 0, [20]), (8, 30, [0, 63]), (30, 30, []),
         (255, 0, [5])]


@pytest.mark.parametrize("frames_per_packet, intra_period, cuts", CASES)
def test_plans_follow_the_segment_rule(frames_per_packet, intra_period, cuts):
    extra = np.zeros(64, dtype=bool)
    extra[cuts] = True
    mask = intra_mask_for(64, intra_period, extra)
    plans = [(p.start, p.n_frames, p.intra) for p in plan_packets(64, frames_per_packet, intra_period, extra)]
    assert plans == _segment_plans(64, frames_per_packet, mask)


@pytest.mark.parametrize("frames_per_packet, intra_period, cuts", CASES)
def test_stream_equals_the_batch_reference(frames_per_packet, intra_period, cuts):
    header = example_header(frames_per_packet=frames_per_packet, intra_period=intra_period)
    values = talking_head_track(64, seed=7)
    extra = np.zeros(64, dtype=bool)
    extra[cuts] = True
    mask = intra_mask_for(64, intra_period, extra)
    stamps = 1_000 + np.arange(64, dtype=np.int64) * 33_367
    out = io.BytesIO()
    encoded = encode_stream(out, header, values, timestamps_us=stamps, extra_intra=extra)
    assert out.getvalue() == _batch_stream(header, values, mask, stamps)
    symbols, recon = quant.encode(values, header.steps, mask, header.intra_offsets, momentum=header.momentum)
    np.testing.assert_array_equal(encoded.symbols, symbols)
    assert encoded.reconstruction.tobytes() == recon.tobytes()
    packets = [i for i in StreamReader(out.getvalue()) if isinstance(i, Packet)]
    assert [(p.first_frame, p.n_frames, p.intra) for p in packets] == _segment_plans(64, frames_per_packet, mask)


def test_origin_is_taken_off_before_coding_and_put_back_in_the_reconstruction():
    header = example_header()
    values = talking_head_track(25, seed=2)
    origin = np.linspace(-3.0, 3.0, header.n_components)
    plain, shifted = io.BytesIO(), io.BytesIO()
    reference = encode_stream(plain, header, values)
    writer = StreamWriter(shifted)
    writer.write_header(header)
    packetiser = Packetiser(header, writer, origin=origin)
    for row in values + origin:
        packetiser.push(row)
    packetiser.flush()
    writer.close()
    assert shifted.getvalue() == plain.getvalue()
    np.testing.assert_array_equal(np.array(packetiser.reconstruction), reference.reconstruction + origin)


def test_a_flush_mid_stream_sends_the_group_and_coding_goes_on():
    header = example_header(frames_per_packet=10, intra_period=30)
    values = talking_head_track(40, seed=3)
    out = io.BytesIO()
    writer = StreamWriter(out)
    writer.write_header(header)
    packetiser = Packetiser(header, writer)
    sizes = [s.n_frames for row in values[:14] for s in packetiser.push(row)]
    sizes += [s.n_frames for s in packetiser.flush()]
    sizes += [s.n_frames for row in values[14:] for s in packetiser.push(row)]
    sizes += [s.n_frames for s in packetiser.flush()]
    writer.close()
    assert sizes == [10, 4, 10, 6, 10] and packetiser.frame == 40
    decoded = decode_stream(out.getvalue())
    assert decoded.values.tobytes() == np.array(packetiser.reconstruction).tobytes()


def test_split_packets_carry_their_own_first_frames_time():
    header = example_header(frames_per_packet=30, intra_period=30)
    values = talking_head_track(30, seed=4)
    out = io.BytesIO()
    writer = StreamWriter(out, index_every_packet=True)
    writer.write_header(header)
    packetiser = Packetiser(header, writer, max_packet_bytes=40)
    start = TIMESTAMP_MODULUS_US - 10_000  # wraps within the group
    stats = [s for row in values for s in packetiser.push(row, start)]
    writer.close()
    assert len(stats) > 2 and stats[0].first_frame == 0
    packets = [i for i in StreamReader(out.getvalue()) if isinstance(i, Packet)]
    assert [p.first_frame for p in packets] == [s.first_frame for s in stats]
    period_us = 1e6 / float(header.frame_rate)
    for p in packets:  # each split rounds to the microsecond: at most 5 halvings of 30 frames
        assert 0 <= p.timestamp_us < TIMESTAMP_MODULUS_US
        assert abs((p.timestamp_us - start) % TIMESTAMP_MODULUS_US - p.first_frame * period_us) <= 3
    assert any(p.timestamp_us < start for p in packets)  # the clock wrapped inside the group


def test_bad_counts_are_refused():
    header = example_header()
    values = talking_head_track(12, seed=1)
    with pytest.raises(BitstreamError, match="extra intra flags"):
        encode_stream(io.BytesIO(), header, values, extra_intra=np.zeros(11, dtype=bool))
    with pytest.raises(BitstreamError, match="timestamps"):
        encode_stream(io.BytesIO(), header, values, timestamps_us=np.zeros(13, dtype=np.int64))
    with pytest.raises(BitstreamError, match="frames per packet"):
        plan_packets(12, 0, 30)
