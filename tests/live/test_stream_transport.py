"""Bytes-level transport: control messages, datagram parsing, loss detection, sinks (no faces).

Sockets here are real but local (127.0.0.1, ephemeral ports) and every one has a timeout.
"""

from __future__ import annotations

import socket

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bitstream.format import EndMarker, Packet, encode_end, encode_model_chunks, encode_packet
from bitstream.stream import StreamReader, StreamWriter
from bitstream.synthetic import example_header, example_stream
from bitstream.transport import (
    MAX_CONTROL_BODY,
    MAX_DATAGRAM_BYTES,
    ControlKind,
    ControlParser,
    DatagramSink,
    SequenceTracker,
    TcpSink,
    TransportError,
    connect_tcp,
    encode_control,
    item_kind,
    listen_tcp_and_udp,
    overhead_bytes,
    parse_address,
    parse_datagram,
    recv_control,
)

HEADER = example_header()


def _packet(seq: int, first: int | None, n: int = 10, intra: bool = False) -> Packet:
    data = encode_packet(seq, b"\x12\x34", n, intra, first_frame=first, default_frames=10)
    return parse_datagram(data, HEADER).item


def test_control_messages_round_trip_in_any_split():
    msgs = [(ControlKind.HAVE_MODEL, b""), (ControlKind.BUSY, "busy with 127.0.0.1:5"),
            (ControlKind.UDP_SOURCE, (40000).to_bytes(2, "big")), (ControlKind.END, encode_end(120, 12))]
    data = b"".join(encode_control(k, b) for k, b in msgs)
    for cut in range(len(data)):
        parser = ControlParser()
        got = parser.feed(data[:cut]) + parser.feed(data[cut:])
        assert [(m.kind, m.body) for m in got] == [(k, b.encode() if isinstance(b, str) else b) for k, b in msgs]
        assert parser.buffered == 0


@pytest.mark.parametrize("bad", [
    b"SADM\x01\x00\x00",  # a stream header where a control message belongs
    b"\xa5\x43\x63\x00\x00\x00\x00",  # unknown kind
    b"\xa5\x43\x01\xff\xff",  # absurd body length: refused before waiting for 64 kB
])
def test_control_parser_refuses_garbage_at_once(bad):
    with pytest.raises(TransportError):
        ControlParser().feed(bad)


def test_control_parser_refuses_a_bad_crc():
    data = bytearray(encode_control(ControlKind.REFUSED, "no"))
    data[-1] ^= 1
    with pytest.raises(TransportError, match="CRC"):
        ControlParser().feed(bytes(data))


def test_control_body_is_bounded():
    with pytest.raises(TransportError):
        encode_control(ControlKind.END, b"x" * (MAX_CONTROL_BODY + 1))
    assert len(encode_control(ControlKind.REFUSED, "y" * 5000)) == MAX_CONTROL_BODY + 7  # text is cut


def test_recv_control_times_out_and_reports_eof():
    server, _ = listen_tcp_and_udp("127.0.0.1", 0)
    try:
        client = connect_tcp("127.0.0.1", server.getsockname()[1], 2.0)
        peer, _ = server.accept()
        with pytest.raises(TransportError, match="no answer within 0.2 s"):
            recv_control(client, ControlParser(), 0.2, "receiver")
        peer.sendall(encode_control(ControlKind.READY) + encode_control(ControlKind.BYE, "7"))
        parser = ControlParser()
        assert recv_control(client, parser, 2.0).kind == ControlKind.READY
        assert recv_control(client, parser, 2.0).text == "7"  # the second one was kept
        peer.close()
        with pytest.raises(TransportError, match="closed the connection"):
            recv_control(client, parser, 2.0, "receiver")
        client.close()
    finally:
        server.close()


def test_parse_datagram_accepts_exactly_one_item():
    pkt = encode_packet(3, b"\x01\x02\x03", 10, True, first_frame=30, timestamp_us=123, default_frames=10)
    got = parse_datagram(pkt, HEADER)
    assert isinstance(got.item, Packet) and got.item.first_frame == 30 and got.item.timestamp_us == 123
    assert isinstance(parse_datagram(encode_end(60, 6), HEADER).item, EndMarker)
    bad = {
        "truncated": pkt[:-1],
        "trailing": pkt + b"\x00",
        "CRC": pkt[:-1] + bytes([pkt[-1] ^ 0xFF]),
        "no sync": b"\x00" * 20,
        "model chunk": encode_model_chunks(b"m" * 10)[0],
        "exceeds": b"\xa5\x5a" + b"\x00" * MAX_DATAGRAM_BYTES,
    }
    for what, data in bad.items():
        got = parse_datagram(data, HEADER)
        assert got.item is None and got.reason, what


def test_absurd_length_field_in_a_datagram_is_refused_without_waiting():
    # sync + kind (index present), seq, first frame 0, length 2**21 - 1: far above the payload bound.
    data = b"\xa5\x52\x00\x00" + b"\xff\xff\x7f" + b"\x00\x00"
    got = parse_datagram(data, HEADER)
    assert got.item is None and "exceeds bound" in got.reason


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_parse_datagram_never_raises(data):
    got = parse_datagram(data, HEADER)
    assert got.item is None or isinstance(got.item, (Packet, EndMarker))


def test_sequence_tracker_counts_losses_across_the_wrap_and_drops_late_packets():
    tracker = SequenceTracker()
    seqs = [254, 255, 0, 3, 4]  # 1 and 2 lost, across the 8-bit wrap
    results = [tracker.accept(_packet(s, None if i else 0))[1] for i, s in enumerate(seqs)]
    assert results == [0, 0, 0, 2, 0] and tracker.lost == 2
    assert tracker.accept(_packet(2, None))[0] is None and tracker.late == 1  # late arrival: dropped


def test_sequence_tracker_places_frames_by_index_or_by_order():
    tracker = SequenceTracker()
    first, _ = tracker.accept(_packet(0, 0, intra=True))
    second, _ = tracker.accept(_packet(1, None))
    assert (first.first_frame, second.first_frame) == (0, 10)
    after_loss, lost = tracker.accept(_packet(3, None))
    assert lost == 1 and after_loss.first_frame is None  # unknown until an indexed packet
    indexed, _ = tracker.accept(_packet(4, 40))
    assert indexed.first_frame == 40
    assert tracker.accept(_packet(5, 30))[0] is None  # starts before frames already placed


class _FakeUdp:
    def __init__(self):
        self.sent = []

    def send(self, data):
        self.sent.append(bytes(data))


class _FakeSide(TcpSink):
    def __init__(self):
        self.got = []
        self.bytes_sent = self.packets_sent = 0

    def write(self, data):
        self.got.append(bytes(data))
        return len(data)


def _sink_run(drop: float, seed: int) -> tuple[DatagramSink, _FakeUdp, _FakeSide]:
    udp, side = _FakeUdp(), _FakeSide()
    sink = DatagramSink(udp, side, drop=drop, seed=seed)
    data, _, _ = example_stream(n_frames=300, model=b"model bytes")
    writer = StreamWriter(sink, index_every_packet=True)
    for item in StreamReader(data):
        if hasattr(item, "fps_num"):
            writer.write_header(item)
        elif hasattr(item, "fingerprint_ok"):
            writer.write_model(item.data)
        elif isinstance(item, Packet):
            writer.write_packet(item.payload, n_frames=item.n_frames, intra=item.intra)
    writer.close()
    return sink, udp, side


def test_datagram_sink_routes_items_and_drops_reproducibly():
    sink, udp, side = _sink_run(0.2, seed=5)
    assert [item_kind(d) for d in side.got] == ["header", "model"]  # the side channel: header, model
    assert all(item_kind(d) in ("packet", "end") for d in udp.sent)
    assert sink.datagrams_sent + sink.datagrams_dropped == 31  # 30 packets + end marker
    assert 2 <= sink.datagrams_dropped <= 12
    again, udp2, _ = _sink_run(0.2, seed=5)
    assert udp2.sent == udp.sent  # same seed, same losses
    assert _sink_run(0.0, seed=5)[0].datagrams_dropped == 0
    assert sink.end_marker is not None and item_kind(sink.end_marker) == "end"


def test_overhead_and_addresses():
    assert overhead_bytes("udp") == 28 and overhead_bytes("tcp") == 40
    assert parse_address("127.0.0.1:5000") == ("127.0.0.1", 5000)
    assert parse_address("[::1]:0") == ("::1", 0)
    for bad in ("5000", "127.0.0.1:", "127.0.0.1:http", "127.0.0.1:70000", ":5000"):
        with pytest.raises(TransportError):
            parse_address(bad)


def test_tcp_and_udp_share_one_port():
    tcp, udp = listen_tcp_and_udp("127.0.0.1", 0)
    try:
        assert tcp.getsockname()[1] == udp.getsockname()[1]
        assert tcp.type == socket.SOCK_STREAM and udp.type == socket.SOCK_DGRAM
    finally:
        tcp.close()
        udp.close()


def test_figure_lines_on_a_terminal_and_as_json():
    import io
    import json

    from bitstream.accounting import PacketStats
    from codec.live import FigurePrinter, LiveFigures

    figures = LiveFigures("recv", "udp", 30.0)
    figures.packet(PacketStats(0, 0, 10, packet_bytes=42, payload_bytes=30))
    for _ in range(10):
        figures.frame(0.31, 0.3)
    d = figures.window(figures.started + 1.0)
    assert d["kbps_payload"] == pytest.approx(0.24) and d["kbps_wire"] == pytest.approx(8 * (42 + 28) / 1000)
    assert d["beyond_grouping_ms"] == pytest.approx(10.0)
    assert "send_delay_ms" not in figures.totals()  # only a real-time sender measures it
    for delay in (0.010, 0.020, 0.030, 0.040):
        figures.sent(delay)
    totals = figures.totals()
    assert totals["send_delay_ms"] == pytest.approx(25.0) and totals["send_delay_max_ms"] == pytest.approx(40.0)
    assert 35.0 < totals["send_delay_p95_ms"] < 40.0
    err = io.StringIO()
    tty = FigurePrinter(False, live=True, err=err, out=io.StringIO())
    tty.figures(d)
    tty.notice("something happened")
    assert err.getvalue().startswith("\r\x1b[K recv") or err.getvalue().startswith("\r\x1b[Krecv")
    assert "latency 310 ms (300 grouping + 10)" in err.getvalue() and "sadm: something happened\n" in err.getvalue()
    quiet_err = io.StringIO()
    FigurePrinter(False, live=False, err=quiet_err).figures(d)  # not a terminal: quiet
    assert quiet_err.getvalue() == ""
    out = io.StringIO()
    FigurePrinter(True, out=out, err=io.StringIO()).figures(d)
    assert json.loads(out.getvalue())["type"] == "figures"


@pytest.mark.parametrize("frames_per_packet, intra_period, cuts", [(10, 30, []), (10, 30, [15, 47]), (1, 10, [3]),
                                                                   (7, 0, [20])])
def test_live_encoder_writes_the_same_bytes_as_the_batch_encoder(frames_per_packet, intra_period, cuts):
    import io

    import numpy as np

    from bitstream.packetiser import Packetiser
    from bitstream.pipeline import encode_stream
    from bitstream.synthetic import talking_head_track

    header = example_header(frames_per_packet=frames_per_packet, intra_period=intra_period)
    values = talking_head_track(64, seed=3)
    extra = np.zeros(64, dtype=bool)
    extra[cuts] = True
    batch = io.BytesIO()
    expected = encode_stream(batch, header, values, extra_intra=extra)
    live = io.BytesIO()
    writer = StreamWriter(live)
    writer.write_header(header)
    encoder = Packetiser(header, writer)
    for i, row in enumerate(values):
        encoder.push(row, shot_change=bool(extra[i]))
    encoder.flush()
    writer.close()
    assert live.getvalue() == batch.getvalue()
    np.testing.assert_array_equal(np.array(encoder.reconstruction), expected.reconstruction)


def test_live_encoder_with_a_dead_zone_matches_the_batch_encoder():
    import io

    import numpy as np

    from bitstream.packetiser import Packetiser
    from bitstream.pipeline import encode_stream
    from bitstream.synthetic import talking_head_track

    header = example_header()
    values = talking_head_track(40, seed=5)
    batch = io.BytesIO()
    expected = encode_stream(batch, header, values, rounding=0.35)
    nearest = io.BytesIO()
    encode_stream(nearest, header, values)
    assert nearest.getvalue() != batch.getvalue()  # the dead zone changes the symbols
    live = io.BytesIO()
    writer = StreamWriter(live)
    writer.write_header(header)
    encoder = Packetiser(header, writer, rounding=0.35)
    for row in values:
        encoder.push(row)
    encoder.flush()
    writer.close()
    assert live.getvalue() == batch.getvalue()
    np.testing.assert_array_equal(np.array(encoder.reconstruction), expected.reconstruction)


def test_live_encoder_splits_packets_that_would_not_fit_a_datagram():
    import io

    import numpy as np

    from bitstream.packetiser import Packetiser
    from bitstream.pipeline import decode_stream
    from bitstream.synthetic import talking_head_track

    header = example_header(frames_per_packet=30, intra_period=30)
    values = talking_head_track(60, seed=4)
    out = io.BytesIO()
    writer = StreamWriter(out, index_every_packet=True)
    writer.write_header(header)
    encoder = Packetiser(header, writer, max_packet_bytes=40)
    sizes = []
    for row in values:
        sizes += [s.packet_bytes for s in encoder.push(row, 1_000_000)]
    writer.close()
    assert len(sizes) > 2 and max(sizes) <= 40 + 20  # split down to single frames if need be
    decoded = decode_stream(out.getvalue())
    np.testing.assert_array_equal(decoded.values, np.array(encoder.reconstruction))
