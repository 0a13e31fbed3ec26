"""Writer/reader round trips, the incremental parser, and every damaged-stream path."""

import io
import socket
import threading

import numpy as np
import pytest

from bitstream import (
    BitstreamError,
    EndMarker,
    Event,
    EventKind,
    ModelData,
    Packet,
    PacketParser,
    StreamHeader,
    StreamReader,
    StreamWriter,
    decode_stream,
    encode_header,
    encode_model_chunks,
    plan_packets,
)
from bitstream.format import encode_packet
from bitstream.stream import MAX_BUFFER
from bitstream.synthetic import example_header, example_stream

MODEL = bytes(range(256)) * 3


@pytest.fixture(scope="module")
def stream():
    """(bytes, EncodedStream, values) of 60 frames, 6 packets, embedded 768-byte model."""
    return example_stream(60, model=MODEL, timestamps=True)


def _items(data: bytes) -> list:
    return list(StreamReader(data))


def _kinds(items) -> list:
    return [type(i).__name__ if not isinstance(i, Event) else i.kind.value for i in items]


def _packet_ends(data: bytes) -> list[int]:
    return [p.offset + p.size for p in _items(data) if isinstance(p, Packet)]


def test_round_trip_is_exact(stream):
    data, enc, _ = stream
    dec = decode_stream(data)
    values, got = dec.dense()
    assert got.all() and values.tobytes() == enc.reconstruction.tobytes()
    assert dec.events == [] and dec.model.data == MODEL and dec.model.fingerprint_ok
    assert dec.end.total_frames == 60 and dec.end.n_packets == 6
    assert dec.account.total_bytes == enc.account.total_bytes == len(data)


def test_items_come_in_stream_order(stream):
    data, _, _ = stream
    items = _items(data)
    assert _kinds(items) == ["StreamHeader", "ModelData"] + ["Packet"] * 6 + ["EndMarker"]
    packets = [i for i in items if isinstance(i, Packet)]
    assert [p.first_frame for p in packets] == list(range(0, 60, 10))
    assert [p.has_index for p in packets] == [True, False, False, True, False, False]
    assert [p.timestamp_us for p in packets] == [f * 33367 for f in range(0, 60, 10)]


def test_reader_accepts_file_objects(stream):
    data, _, _ = stream
    assert _kinds(StreamReader(io.BytesIO(data), chunk_size=7)) == _kinds(_items(data))


@pytest.mark.parametrize("chunk", [1, 2, 3, 17, 1000])
def test_incremental_parser_matches_whole_input(stream, chunk):
    data, _, _ = stream
    parser = PacketParser()
    items = []
    for i in range(0, len(data), chunk):
        items += parser.feed(data[i : i + chunk])
        assert parser.buffered <= MAX_BUFFER
    items += parser.finish()
    whole = _items(data)
    assert _kinds(items) == _kinds(whole)
    assert [p.payload for p in items if isinstance(p, Packet)] == [p.payload for p in whole if isinstance(p, Packet)]


def test_parser_over_a_socket(stream):
    data, _, _ = stream
    a, b = socket.socketpair()

    def send():
        with a:
            for i in range(0, len(data), 23):
                a.sendall(data[i : i + 23])

    thread = threading.Thread(target=send)
    thread.start()
    parser, items = PacketParser(), []
    with b:
        while chunk := b.recv(64):
            items += parser.feed(chunk)
    thread.join()
    items += parser.finish()
    assert _kinds(items) == _kinds(_items(data))


def test_parser_with_out_of_band_header_joins_mid_stream(stream):
    data, _, _ = stream
    items = _items(data)
    header = items[0]
    third = [i for i in items if isinstance(i, Packet)][3]
    parser = PacketParser(header=header)
    got = parser.feed(data[third.offset :]) + parser.finish()
    assert _kinds(got) == ["Packet"] * 3 + ["EndMarker", "gap", "model"]  # end says 6 packets


def test_garbage_keeps_the_buffer_bounded():
    parser = PacketParser(header=example_header())
    rng = np.random.default_rng(0)
    for _ in range(40):
        parser.feed(rng.integers(0, 256, 50_000, dtype=np.uint8).tobytes())
        assert parser.buffered <= MAX_BUFFER
    items = parser.finish()
    assert all(isinstance(i, Event) for i in items)


def test_truncation_at_every_byte(stream):
    data, _, _ = stream
    header_size = _items(data)[0].size
    ends = _packet_ends(data)
    for cut in range(len(data)):
        prefix = data[:cut]
        if cut < header_size:
            with pytest.raises(BitstreamError, match="stream header|empty stream"):
                _items(prefix)
            continue
        items = _items(prefix)
        packets = [i for i in items if isinstance(i, Packet)]
        assert len(packets) == sum(e <= cut for e in ends), cut
        last = items[-1]
        assert isinstance(last, Event) and last.kind is EventKind.TRUNCATED, (cut, items[-3:])
        assert sum(isinstance(i, Event) and i.kind is EventKind.TRUNCATED for i in items) == 1
        assert not any(isinstance(i, Event) and i.kind is EventKind.RESYNC for i in items), cut


def test_crc_flip_skips_one_packet_and_resyncs(stream):
    data, enc, _ = stream
    packets = [i for i in _items(data) if isinstance(i, Packet)]
    victim = packets[1]
    bad = bytearray(data)
    bad[victim.offset + victim.size - 4] ^= 0x10  # inside the payload
    items = _items(bytes(bad))
    events = [i for i in items if isinstance(i, Event)]
    assert events[0].kind is EventKind.RESYNC and events[0].offset == victim.offset
    assert events[0].length == victim.size and "CRC mismatch" in events[0].reason
    assert events[1].kind is EventKind.GAP and "sequence 2, expected 1 (1 lost)" in events[1].reason
    assert len([i for i in items if isinstance(i, Packet)]) == 5
    values, got = decode_stream(bytes(bad)).dense()
    # frames 10..29 are lost (the damaged packet and the inter packet after it); 30.. decode exactly
    assert got.tolist() == [True] * 10 + [False] * 20 + [True] * 30
    assert values[got].tobytes() == enc.reconstruction[got].tobytes()


def test_removed_packet_is_reported_as_a_gap(stream):
    data, _, _ = stream
    packets = [i for i in _items(data) if isinstance(i, Packet)]
    p = packets[4]
    cut = data[: p.offset] + data[p.offset + p.size :]
    events = [i for i in _items(cut) if isinstance(i, Event)]
    assert [e.kind for e in events] == [EventKind.GAP, EventKind.GAP]
    assert "expected 4" in events[0].reason and "1 missing" in events[1].reason
    _, got = decode_stream(cut).dense()
    assert got.tolist() == [True] * 40 + [False] * 20


def test_inserted_garbage_is_skipped_without_loss(stream):
    data, enc, _ = stream
    p = [i for i in _items(data) if isinstance(i, Packet)][2]
    junk = b"\xa5\x5a\x07\x00\x05hello" + bytes(range(50))
    bad = data[: p.offset] + junk + data[p.offset :]
    events = [i for i in _items(bad) if isinstance(i, Event)]
    assert len(events) == 1 and events[0].kind is EventKind.RESYNC
    assert events[0].offset == p.offset and events[0].length == len(junk)
    values, got = decode_stream(bad).dense()
    assert got.all() and values.tobytes() == enc.reconstruction.tobytes()


def test_absurd_length_field_is_skipped(stream):
    data, _, _ = stream
    p = [i for i in _items(data) if isinstance(i, Packet)][2]
    forged = bytearray(data[p.offset : p.offset + p.size])
    forged[4] = 0xFF  # length varint's first byte -> continuation: a huge length
    bad = data[: p.offset] + bytes(forged) + data[p.offset + p.size :]
    events = [i for i in _items(bad) if isinstance(i, Event)]
    assert events[0].kind is EventKind.RESYNC and events[0].offset == p.offset
    assert "exceeds bound" in events[0].reason or "varint" in events[0].reason or "CRC" in events[0].reason


def test_bytes_after_the_end_marker(stream):
    data, _, _ = stream
    items = _items(data + b"junk after end")
    assert isinstance(items[-2], EndMarker)
    assert items[-1].kind is EventKind.TRAILING and items[-1].length == 14


def test_missing_model_chunk_is_reported():
    model = bytes(200_000)
    data, _, _ = example_stream(20, model=model)
    h = _items(data)[0].size
    c0, c1, c2, c3 = (len(c) for c in encode_model_chunks(model))
    events = [i for i in _items(data[: h + c0] + data[h + c0 + c1 :]) if isinstance(i, Event)]
    assert [(e.kind, e.reason) for e in events] == [(EventKind.MODEL, "model incomplete: 3 of 4 chunks")]
    # drop the whole model: the header promised one
    events = [i for i in _items(data[:h] + data[h + c0 + c1 + c2 + c3 :]) if isinstance(i, Event)]
    assert [e.kind for e in events] == [EventKind.MODEL]


def test_model_fingerprint_mismatch_is_reported(stream):
    data, _, _ = stream
    h = _items(data)[0]
    other = StreamHeader(**{**{f: getattr(h, f) for f in (
        "fps_num", "fps_den", "width", "height", "n_pose", "n_shape", "n_texture", "steps", "scales",
        "intra_period", "frames_per_packet", "intra_offsets", "model_embedded")}, "fingerprint": b"\1" * 8})
    bad = encode_header(other) + data[h.size :]
    items = _items(bad)
    model = next(i for i in items if isinstance(i, ModelData))
    assert not model.fingerprint_ok
    assert any(isinstance(i, Event) and i.kind is EventKind.MODEL for i in items)


def test_bad_magic_and_newer_version_raise(stream):
    data, _, _ = stream
    with pytest.raises(BitstreamError, match="bad magic"):
        _items(b"RIFF" + data[4:])
    with pytest.raises(BitstreamError, match="newer"):
        _items(data[:4] + b"\x09" + data[5:])
    with pytest.raises(BitstreamError, match="empty"):
        _items(b"")


def test_event_messages_are_one_line(stream):
    data, _, _ = stream
    rng = np.random.default_rng(4)
    bad = bytearray(data)
    for i in rng.integers(120, len(data), 30):
        bad[i] ^= 0xFF
    for item in _items(bytes(bad)):
        if isinstance(item, Event):
            assert "\n" not in str(item) and item.reason


def test_writer_checks_order_and_sends_index_after_skips():
    header = example_header()
    buf = io.BytesIO()
    w = StreamWriter(buf)
    with pytest.raises(BitstreamError, match="write_header"):
        w.write_packet(b"", n_frames=10, intra=True)
    w.write_header(header)
    with pytest.raises(BitstreamError, match="already"):
        w.write_header(header)
    s0 = w.write_packet(b"", n_frames=10, intra=True)
    s1 = w.write_packet(b"", n_frames=10, intra=False)
    s2 = w.write_packet(b"", n_frames=10, intra=False, first_frame=40)  # frames 20..39 dropped
    with pytest.raises(BitstreamError, match="before"):
        w.write_packet(b"", n_frames=10, intra=False, first_frame=10)
    account = w.close()
    assert (s0.first_frame, s1.first_frame, s2.first_frame) == (0, 10, 40)
    assert s1.framing_bytes == 6 and s2.framing_bytes == 7
    packets = [i for i in _items(buf.getvalue()) if isinstance(i, Packet)]
    assert [p.first_frame for p in packets] == [0, 10, 40]
    assert account.n_frames == 30 and account.n_packets == 3


def test_packets_never_straddle_intra_frames():
    for f, period in [(10, 30), (8, 30), (7, 0), (255, 30), (1, 1)]:
        plans = plan_packets(100, f, period)
        assert sum(p.n_frames for p in plans) == 100 and plans[0].start == 0
        assert all(p.n_frames <= f for p in plans)
        intra = {p.start for p in plans if p.intra}
        assert intra == ({0} if period == 0 else set(range(0, 100, period)))


def test_packet_with_wrong_frame_count_for_its_payload_is_contained(stream):
    """A packet whose payload does not decode (valid CRC, forged) costs its frames, not the stream."""
    data, _, _ = stream
    items = _items(data)
    header, packets = items[0], [i for i in items if isinstance(i, Packet)]
    forged = encode_packet(3, b"\xff" * 40, 10, True, first_frame=30, default_frames=10, n_components=9)
    p = packets[3]
    bad = data[: p.offset] + forged + data[p.offset + p.size :]
    dec = decode_stream(bad)
    assert dec.frames.size >= 30 and header.n_components == 9


def test_tally_counts_each_decoded_packets_bits_once(stream):
    data, enc, _ = stream
    assert decode_stream(data).tally is None
    tally = decode_stream(data, tally=True).tally
    assert tally.frames == 60 and tally.payload_bits == 8 * enc.account.payload_bytes
    assert tally.component_bits.sum() == pytest.approx(enc.account.ideal_symbol_bits)
    assert (tally.component_bits > 0).all()


def test_tally_leaves_out_packets_that_did_not_decode(stream):
    data, _, _ = stream
    victim = [i for i in _items(data) if isinstance(i, Packet)][1]
    bad = bytearray(data)
    bad[victim.offset + victim.size - 4] ^= 0x10
    whole = decode_stream(data, tally=True).tally
    damaged = decode_stream(bytes(bad), tally=True).tally
    # the damaged packet is dropped and the inter packet after it cannot be decoded: 2 of 6 lost
    assert damaged.frames == 40
    assert 0 < damaged.component_bits.sum() < whole.component_bits.sum()
