"""Layer items (sync A5 4C): per-frame bytes of a codec layer beside the parameter packets, written,
interleaved, read, accounted, and every damaged path (flipped, truncated, oversize, lost,
unexpected)."""

import dataclasses
import io

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bitstream import (
    APPEARANCE,
    BACKGROUND,
    MAX_LAYER_PAYLOAD,
    BitstreamError,
    EndMarker,
    Event,
    EventKind,
    LayerInterleaver,
    LayerItem,
    Packet,
    PacketParser,
    StreamHeader,
    StreamReader,
    StreamWriter,
    decode_stream,
    encode_header,
    encode_layer_item,
    encode_stream,
)
from bitstream.format import CONVENTIONAL, FLAG_LAYERS, LAYER_SYNC, MAX_LAYER_ID, parse_header
from bitstream.stream import MAX_BUFFER
from bitstream.synthetic import example_header, talking_head_track
from bitstream.varint import encode_varint
from tests.stream_mutations import MUTATION, mutate, parse_in_chunks

N_FRAMES = 30
FRAMES_PER_PACKET = 5


def _appearance(frame: int) -> bytes:
    """A payload that differs per frame, in length and content (some frames carry none: b"")."""
    rng = np.random.default_rng(frame)
    return rng.integers(0, 256, (frame * 7) % 41, dtype=np.uint8).tobytes()


LAYERS = {APPEARANCE: {f: _appearance(f) for f in range(N_FRAMES)},
          BACKGROUND: {f: bytes([0xA5, 0x4C, f]) * 3 for f in range(0, N_FRAMES, 10)}}
"""Appearance bytes on every frame, background bytes every 10th (holding sync-like bytes)."""


def _header(layers: bool = True, **kw) -> StreamHeader:
    return dataclasses.replace(example_header(N_FRAMES, frames_per_packet=FRAMES_PER_PACKET, **kw), layers=layers)


def _encode(header: StreamHeader, layers=None, values=None, **kw) -> tuple[bytes, object]:
    buf = io.BytesIO()
    values = talking_head_track(N_FRAMES) if values is None else values
    encoded = encode_stream(buf, header, values, layers=layers, **kw)
    return buf.getvalue(), encoded


@pytest.fixture(scope="module")
def layered():
    """(bytes, EncodedStream) of a layered stream with an embedded model."""
    return _encode(_header(model=bytes(range(100))), LAYERS, model=bytes(range(100)))


def _items(data: bytes) -> list:
    return list(StreamReader(data))


def _layer_items(items) -> list[LayerItem]:
    return [i for i in items if isinstance(i, LayerItem)]


def _events(items, kind: EventKind) -> list[Event]:
    return [i for i in items if isinstance(i, Event) and i.kind is kind]


def _key(item) -> tuple:
    """What an item says, without where it was read (offsets move when bytes are cut or added)."""
    return (type(item).__name__, *[v for k, v in dataclasses.asdict(item).items() if k != "offset"])


def _cut(data: bytes, item) -> bytes:
    """``data`` without the bytes of ``item`` (a lost item)."""
    return data[: item.offset] + data[item.offset + item.size :]


# ------------------------------------------------------------------------------------ the format
def test_layer_item_round_trips_through_the_parser():
    data = encode_layer_item(CONVENTIONAL, 70000, 255, b"\x00\xa5\x4c" * 5)
    assert data[:2] == LAYER_SYNC == b"\xa5\x4c" and data[2] == CONVENTIONAL
    parser = PacketParser(header=_header())
    (item,) = parser.feed(data)
    assert (item.layer, item.frame, item.seq, item.payload) == (CONVENTIONAL, 70000, 255, b"\x00\xa5\x4c" * 5)
    assert item.size == len(data) and item.framing_bytes == len(data) - 15
    assert len(data) - 15 == 2 + 1 + 3 + 1 + 1 + 4  # sync, layer, v3 frame, seq, v1 length, CRC-32


@pytest.mark.parametrize("args", [(0, 0, 0, b""), (MAX_LAYER_ID + 1, 0, 0, b""), (1, -1, 0, b""),
                                  (1, 1 << 32, 0, b""), (1, 0, 256, b""), (1, 0, 0, bytes(MAX_LAYER_PAYLOAD + 1))])
def test_encoder_refuses_fields_out_of_bounds(args):
    with pytest.raises(BitstreamError):
        encode_layer_item(*args)


def test_header_flag_round_trips_and_old_layouts_are_unchanged():
    plain, flagged = encode_header(_header(False)), encode_header(_header(True))
    assert len(plain) == len(flagged) and plain[5] | FLAG_LAYERS == flagged[5] and not plain[5] & FLAG_LAYERS
    assert plain[6:-2] == flagged[6:-2]  # only the flag byte and the CRC differ
    assert parse_header(flagged).layers and not parse_header(plain).layers


def test_a_reader_refuses_a_flag_it_does_not_know():
    """What a version-4 reader without layers does with a layered stream, shown on the next bit."""
    from bitstream.checksum import crc16

    raw = bytearray(encode_header(_header(True)))
    raw[5] |= 0x40
    raw[-2:] = crc16(bytes(raw[:-2])).to_bytes(2, "big")
    with pytest.raises(BitstreamError, match="unknown flag bits 0x40"):
        parse_header(bytes(raw))


def test_without_layers_the_stream_is_what_it_was():
    header = _header(False)
    without, _ = _encode(header)
    assert _encode(header, {})[0] == without
    with pytest.raises(BitstreamError, match="does not declare layers"):
        _encode(header, LAYERS)
    writer = StreamWriter(io.BytesIO())
    writer.write_header(header)
    with pytest.raises(BitstreamError, match="declares no layers"):
        writer.write_layer(APPEARANCE, 0, b"x")


@pytest.mark.parametrize("layers", [{APPEARANCE: {N_FRAMES: b"x"}}, {0: {0: b"x"}},
                                    {APPEARANCE: {0: bytes(MAX_LAYER_PAYLOAD + 1)}}])
def test_encode_stream_refuses_bad_layers_before_writing(layers):
    buf = io.BytesIO()
    with pytest.raises(BitstreamError, match="layers"):
        encode_stream(buf, _header(), talking_head_track(N_FRAMES), layers=layers)
    assert buf.getvalue() == b""


# ------------------------------------------------------------------------------------ round trip
def test_round_trip_recovers_parameters_and_layers(layered):
    data, encoded = layered
    decoded = decode_stream(data)
    plain, _ = _encode(_header(model=bytes(range(100))), model=bytes(range(100)))
    reference = decode_stream(plain)
    assert decoded.events == []
    assert decoded.values.tobytes() == reference.values.tobytes() == encoded.reconstruction.tobytes()
    assert decoded.layers == LAYERS
    assert decoded.layer_payload(APPEARANCE, 7) == _appearance(7) and decoded.layer_payload(BACKGROUND, 7) is None
    account = decoded.account
    assert account.total_bytes == encoded.account.total_bytes == len(data)
    assert account.layer_bytes == len(data) - len(plain)  # the layer items are the only difference
    assert {k: (t.items, t.payload_bytes) for k, t in account.layers.items()} == {
        k: (len(v), sum(map(len, v.values()))) for k, v in LAYERS.items()}


def test_layer_items_follow_the_packet_that_carries_their_frame(layered):
    items = _items(layered[0])
    packet = None
    order = []
    for item in items:
        if isinstance(item, Packet):
            packet = item
        elif isinstance(item, LayerItem):
            assert packet is not None and packet.first_frame <= item.frame < packet.first_frame + packet.n_frames
            order.append((item.frame, item.layer))
    assert order == sorted(order) and len(order) == sum(map(len, LAYERS.values()))
    assert [i.seq for i in _layer_items(items) if i.layer == BACKGROUND] == [0, 1, 2]


@pytest.mark.parametrize("chunk", [1, 3, 64, 10_000])
def test_incremental_parser_matches_whole_input(layered, chunk):
    data = layered[0]
    assert repr(parse_in_chunks(data, chunk)) == repr(_items(data))


def test_interleaver_writes_late_items_at_once_and_holds_early_ones():
    header = _header()
    buf = io.BytesIO()
    writer = StreamWriter(buf)
    writer.write_header(header)
    interleaver = LayerInterleaver(writer)
    assert interleaver.add(APPEARANCE, 3, b"early") == [] and interleaver.pending == 1
    stats = writer.write_packet(b"\x00" * 4, n_frames=5, intra=True)
    written = interleaver.packets_written([stats])
    assert [(s.layer, s.frame, s.payload_bytes) for s in written] == [(APPEARANCE, 3, 5)]
    assert interleaver.pending == 0
    late = interleaver.add(BACKGROUND, 1, b"late")  # frame 1's packet is out already
    assert [(s.layer, s.frame, s.seq) for s in late] == [(BACKGROUND, 1, 0)]
    assert late[0].framing_bytes == late[0].item_bytes - 4


def test_summary_names_the_layers_only_when_there_are_some(layered):
    plain, _ = _encode(_header(False))
    summary = decode_stream(plain).account.summary()
    assert "layer" not in summary and summary.endswith("model 0 bytes")
    account = decode_stream(layered[0]).account
    assert "; layers: appearance " in account.summary() and "background" in account.summary()
    bits = account.bits_per_frame()
    split = account.layer_bits_per_frame()
    assert bits["layers"] == pytest.approx(sum(b["payload"] + b["framing"] for b in split.values()))
    assert bits["total"] == pytest.approx(8 * (len(layered[0]) - account.model_bytes) / N_FRAMES)
    assert "layers" not in decode_stream(plain).account.bits_per_frame()


def test_largest_payload_round_trips_within_the_buffer_bound():
    header = _header()
    big = bytes(np.random.default_rng(3).integers(0, 256, MAX_LAYER_PAYLOAD, dtype=np.uint8))
    data, _ = _encode(header, {APPEARANCE: {4: big}})
    parser = PacketParser()
    got = []
    for i in range(0, len(data), 50_000):
        got += parser.feed(data[i : i + 50_000])
        assert parser.buffered <= MAX_BUFFER
    got += parser.finish()
    assert [i.payload for i in _layer_items(got)] == [big]
    assert not [i for i in got if isinstance(i, Event)]


# ------------------------------------------------------------------------------------ damage
def test_a_flipped_byte_loses_that_item_only(layered):
    data, _ = layered
    items = _items(data)
    victim = [i for i in _layer_items(items) if i.layer == APPEARANCE and len(i.payload) > 10][3]
    broken = bytearray(data)
    broken[victim.offset + victim.size - 6] ^= 0x10  # in the payload, just before the CRC
    got = _items(bytes(broken))
    resync = _events(got, EventKind.RESYNC)
    assert len(resync) == 1 and resync[0].offset == victim.offset and "CRC" in resync[0].reason
    gaps = _events(got, EventKind.GAP)
    assert len(gaps) == 1 and "appearance" in gaps[0].reason and "1 lost" in gaps[0].reason
    assert _layer_items(got) == [i for i in _layer_items(items) if i is not victim]
    decoded = decode_stream(bytes(broken))
    assert decoded.frames.size == N_FRAMES  # every parameter frame still decodes
    assert decoded.layer_payload(APPEARANCE, victim.frame) is None
    assert sum(map(len, decoded.layers.values())) == sum(map(len, LAYERS.values())) - 1


def test_a_flipped_length_field_resynchronises_at_the_next_item(layered):
    data, _ = layered
    items = _items(data)
    victim = [i for i in _layer_items(items) if i.layer == APPEARANCE and 20 < len(i.payload) < 128][0]
    assert victim.frame < 128  # so the length is the one byte after sync, layer, frame and seq
    broken = bytearray(data)
    broken[victim.offset + 5] ^= 0x01
    got = _items(bytes(broken))
    assert [_key(i) for i in got if isinstance(i, (Packet, EndMarker))] == \
        [_key(i) for i in items if isinstance(i, (Packet, EndMarker))]
    assert [_key(i) for i in _layer_items(got)] == [_key(i) for i in _layer_items(items) if i is not victim]
    assert _events(got, EventKind.RESYNC)[0].offset == victim.offset


def test_a_lost_layer_item_is_a_gap_in_that_layer_only(layered):
    data, _ = layered
    items = _items(data)
    lost = [i for i in _layer_items(items) if i.layer == BACKGROUND][1]
    got = _items(_cut(data, lost))
    gaps = _events(got, EventKind.GAP)
    assert len(gaps) == 1 and gaps[0].reason.startswith("background item") and "expected 1 (1 lost)" in gaps[0].reason
    assert not _events(got, EventKind.RESYNC)
    two = [i for i in _layer_items(items) if i.layer == APPEARANCE][5:7]
    got = _items(_cut(_cut(data, two[1]), two[0]))
    assert ["appearance" in g.reason and "(2 lost)" in g.reason for g in _events(got, EventKind.GAP)] == [True]


def test_truncated_inside_a_layer_item(layered):
    data, _ = layered
    items = _items(data)
    victim = [i for i in _layer_items(items) if len(i.payload) > 10][-1]
    for cut in (victim.offset + 1, victim.offset + 5, victim.offset + victim.size - 1):
        got = _items(data[:cut])
        truncated = _events(got, EventKind.TRUNCATED)
        assert len(truncated) == 1 and truncated[0].offset == victim.offset
        assert _layer_items(got) == [i for i in _layer_items(items) if i.offset < victim.offset]


def _prefix(length: int) -> bytes:
    return LAYER_SYNC + bytes([APPEARANCE]) + encode_varint(0) + bytes([0]) + encode_varint(length)


def test_oversize_length_is_refused_before_any_buffering():
    parser = PacketParser(header=_header())
    assert parser.feed(_prefix(1000)) == [] and parser.buffered == len(_prefix(1000))  # waits for 1000 bytes
    parser = PacketParser(header=_header())
    assert parser.feed(_prefix(MAX_LAYER_PAYLOAD + 1)) == [] and parser.buffered == 0  # refused at once
    (event,) = parser.finish()[:1]
    assert event.kind is EventKind.RESYNC and f"exceeds bound {MAX_LAYER_PAYLOAD}" in event.reason


def test_a_layer_item_in_an_unflagged_stream_is_reported_and_skipped():
    data, _ = _encode(_header(False))
    items = _items(data)
    first = [i for i in items if isinstance(i, Packet)][0]
    at = first.offset + first.size
    stray = encode_layer_item(APPEARANCE, 2, 0, bytes([0xA5, 0x50]) * 8)  # packet-like bytes inside
    got = _items(data[:at] + stray + data[at:])
    (event,) = [i for i in got if isinstance(i, Event)]
    assert event.kind is EventKind.RESYNC and event.offset == at and event.length == len(stray)
    assert "declares no layers" in event.reason
    assert not _layer_items(got)
    assert [_key(i) for i in got[1:] if not isinstance(i, Event)] == [_key(i) for i in items[1:]]
    assert decode_stream(data[:at] + stray + data[at:]).layers == {}


def test_a_datagram_may_be_one_layer_item_and_a_longer_one_only_reassembled():
    from bitstream.transport import MAX_DATAGRAM_BYTES, parse_datagram

    item = encode_layer_item(APPEARANCE, 0, 0, b"xyz")
    got = parse_datagram(item, _header())
    assert got.item is not None and got.item.payload == b"xyz" and got.item.layer == APPEARANCE
    assert parse_datagram(item + b"\x00", _header()).item is None  # one item, nothing after it
    long = encode_layer_item(APPEARANCE, 0, 0, bytes(2 * MAX_DATAGRAM_BYTES))
    assert parse_datagram(long, _header()).item is None
    assert parse_datagram(long, _header(), max_bytes=len(long)).item.payload == bytes(2 * MAX_DATAGRAM_BYTES)


# ------------------------------------------------------------------------------------ fuzz
FUZZ_BASE, _ = _encode(_header(model=bytes(range(60))), LAYERS, model=bytes(range(60)))
FUZZ_HEADER_BYTES = PacketParser().feed(FUZZ_BASE)[0].size


@settings(max_examples=300, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(MUTATION, min_size=1, max_size=6), chunk=st.integers(1, 97), keep_header=st.booleans())
def test_damaged_layered_streams_only_yield_events_or_a_header_error(ops, chunk, keep_header):
    data = mutate(FUZZ_BASE, ops, FUZZ_HEADER_BYTES if keep_header else 0)
    try:
        decoded = decode_stream(data)
    except BitstreamError as exc:  # only an unusable stream header may raise
        assert "\n" not in str(exc) and not keep_header
        return
    assert all("\n" not in e.reason for e in decoded.events)
    for layer, frames in decoded.layers.items():  # what arrives is what was sent (CRC-32 checked)
        for frame, payload in frames.items():
            assert LAYERS[layer][frame] == payload
    assert repr(parse_in_chunks(data, chunk)) == repr(parse_in_chunks(data, len(data) + 1))
