"""Wire format: header, packet, model chunk and end marker round trips and refusals."""

import dataclasses

import numpy as np
import pytest

from bitstream import (
    FORMAT_VERSION,
    BitstreamError,
    ScaleTables,
    StreamHeader,
    crc16,
    crc32,
    encode_end,
    encode_header,
    encode_model_chunks,
    encode_packet,
    parse_header,
)
from bitstream.format import (
    MAX_PAYLOAD,
    MODEL_CHUNK_BYTES,
    EndMarker,
    IncompleteError,
    InvalidItemError,
    ModelChunk,
    Packet,
    parse_item,
    payload_bound,
)
from bitstream.varint import BoundedVarInt, encode_varint


def _header(**kw) -> StreamHeader:
    base = dict(
        fps_num=30000, fps_den=1001, width=176, height=144, n_pose=4, n_shape=5, n_texture=0,
        steps=np.r_[0.004, 0.004, 0.5, 0.5, np.full(5, 0.1)], scales=ScaleTables.constant(9),
        intra_period=30, frames_per_packet=10, fingerprint=bytes(range(8)),
    )
    base.update(kw)
    return StreamHeader(**base)


def test_crc_check_values():
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE
    assert crc32(b"123456789") == 0xCBF43926


@pytest.mark.parametrize(
    "kw",
    [
        {},
        dict(intra_offsets=np.arange(9) * 1.5),
        dict(n_texture=20, steps=np.full(29, 0.3), scales=ScaleTables.constant(29), model_embedded=True),
        dict(n_shape=255, steps=np.full(259, 0.3), scales=ScaleTables.constant(259), intra_period=0),
        dict(momentum=np.array([0.75, -0.75, 1.125, 0, 0.125, -0.5, 0.25, 0.375, 0.5])),
        dict(n_shape=4, steps=np.full(8, 0.3), scales=ScaleTables.constant(8), momentum=np.full(8, 0.5)),
        dict(width=200, height=100, fps_num=7, fps_den=1),
        dict(total_frames=48),
        dict(total_frames=10**9, momentum=np.full(9, 0.25)),
    ],
)
def test_header_round_trip(kw):
    h = _header(**kw)
    data = encode_header(h)
    back = parse_header(data + b"trailing")
    assert back == h and back.size == len(data)
    assert back.texture_present == (h.n_texture > 0)
    assert back.frame_rate == h.frame_rate
    np.testing.assert_array_equal(back.steps, h.steps)
    np.testing.assert_array_equal(back.prediction, h.prediction)
    assert back.total_frames == h.total_frames
    assert back.scales == h.scales
    assert (back.width, back.height) == (h.width, h.height)


def test_header_size_is_21_plus_3_5_bytes_per_component():
    assert len(encode_header(_header())) == 21 + 3 * 9 + 5  # 53 bytes for pose + 5 shape, QCIF at 29.97 fps
    assert len(encode_header(_header(momentum=np.full(9, 0.5)))) == 53 + 5  # 4-bit coefficients
    assert len(encode_header(_header(momentum=np.zeros(9)))) == 53  # all-zero momentum is not sent
    assert len(encode_header(_header(intra_offsets=np.zeros(9)))) == 53 + 2 * 9
    texture = _header(n_texture=1, steps=np.ones(10), scales=ScaleTables.constant(10))
    assert len(encode_header(texture)) == 21 + 1 + 3 * 10 + 5  # the texture count only with the layer
    # A frame rate or size off the common lists is written out (code 0 + two varints each).
    assert len(encode_header(_header(fps_num=7, fps_den=1))) == 53 + 2
    assert len(encode_header(_header(width=200, height=100))) == 53 + 3
    assert len(encode_header(_header(total_frames=48))) == 53 + 1  # the clip's length, when known


def test_intra_scales_travel_as_4_bit_codes_on_a_half_octave_ladder():
    from bitstream.tables import INTRA_SCALE_CODE_VALUES

    intra = np.array([[5, 6, 16, 100, 256, 500, 724, 5000, 40], [0] * 9], dtype=np.uint16)
    tables = ScaleTables(intra, np.full((2, 9), 16, dtype=np.uint16))
    h = _header(scales=tables)
    carried = h.scales.intra[0].astype(np.float64)
    inside = (intra[0] >= 6) & (intra[0] <= 724)
    assert np.all(np.abs(np.log2(carried[inside] / intra[0][inside])) <= 0.25 + 1e-9)  # a quarter octave
    assert carried[0] == INTRA_SCALE_CODE_VALUES[1] and carried[7] == INTRA_SCALE_CODE_VALUES[15]  # clipped
    assert parse_header(encode_header(h)).scales == h.scales
    np.testing.assert_array_equal(h.scales.inter, tables.inter)  # inter parameters keep one byte each


def test_momentum_must_be_in_eighths_within_the_code_range():
    for bad in (0.1, 1.25, -0.875):
        with pytest.raises(BitstreamError, match="momentum"):
            _header(momentum=np.r_[bad, np.zeros(8)])


@pytest.mark.parametrize("rate", [(7, 1), (30000, 1001), (25, 2), (120000, 1001)])
def test_frame_rates_round_trip_named_or_written_out(rate):
    back = parse_header(encode_header(_header(fps_num=rate[0], fps_den=rate[1])))
    assert (back.fps_num, back.fps_den) == rate


def test_steps_are_snapped_to_the_one_byte_ladder_on_both_ends():
    from bitstream.format import STEP_CODE_VALUES, snap_steps, step_codes

    steps = np.r_[0.002, 0.016, 0.5, 0.5, 2.06, 2.06, 0.3, 440.0, 4000.0]
    h = _header(steps=steps)
    assert np.all(np.abs(np.log2(h.steps / steps)) <= 1 / 24 + 1e-12)  # within half a 1/12-octave rung
    np.testing.assert_array_equal(parse_header(encode_header(h)).steps, h.steps)
    np.testing.assert_array_equal(snap_steps(h.steps), h.steps)  # snapping is idempotent
    assert step_codes(STEP_CODE_VALUES[1:]).tolist() == list(range(1, 256))
    with pytest.raises(BitstreamError, match="outside"):
        step_codes([1e-4])
    with pytest.raises(BitstreamError, match="outside"):
        step_codes([1e5])


def test_header_refuses_intra_gaussian_scales_and_unknown_codes():
    intra = np.array([[16] * 9, [16] + [0] * 8], dtype=np.uint16)
    with pytest.raises(BitstreamError, match="Laplace scales only"):
        _header(scales=ScaleTables(intra, intra))
    for pos, value, what in ((6, 0x0F, "frame-rate code"), (6, 0xF1, "frame-size code"), (19, 0, "step code 0"),
                             (28, 0x05, "intra scale code 0")):
        data = bytearray(encode_header(_header()))
        data[pos] = value
        data[-2:] = crc16(bytes(data[:-2])).to_bytes(2, "big")
        with pytest.raises(BitstreamError, match=what):
            parse_header(bytes(data))


def test_newer_version_is_refused_clearly():
    data = bytearray(encode_header(_header()))
    data[4] = FORMAT_VERSION + 1
    with pytest.raises(BitstreamError, match=rf"byte 4: format version {FORMAT_VERSION + 1} is newer .* upgrade"):
        parse_header(bytes(data))


def test_older_version_is_refused_clearly():
    data = bytearray(encode_header(_header()))
    data[4] = FORMAT_VERSION - 1
    with pytest.raises(BitstreamError, match=rf"byte 4: format version {FORMAT_VERSION - 1} is older .* re-encode"):
        parse_header(bytes(data))


def test_wrong_magic_is_refused():
    data = bytearray(encode_header(_header()))
    data[:4] = b"RIFF"
    with pytest.raises(BitstreamError, match="bad magic"):
        parse_header(bytes(data))
    with pytest.raises(BitstreamError, match="bad magic"):
        parse_header(b"SX")


def test_header_corruption_is_detected_at_every_byte():
    data = encode_header(_header(intra_offsets=np.ones(9)))
    for i in range(len(data)):
        bad = bytearray(data)
        bad[i] ^= 0x41
        try:
            h = parse_header(bytes(bad))
        except (BitstreamError, IncompleteError):
            continue
        pytest.fail(f"corrupt byte {i} accepted: {h}")


def test_truncated_header_asks_for_more():
    data = encode_header(_header())
    for cut in range(len(data)):
        with pytest.raises(IncompleteError):
            parse_header(data[:cut])


def test_unknown_header_flags_are_refused():
    data = bytearray(encode_header(_header()))
    data[5] |= 0x80
    data[-2:] = crc16(bytes(data[:-2])).to_bytes(2, "big")
    with pytest.raises(BitstreamError, match="flag"):
        parse_header(bytes(data))


@pytest.mark.parametrize(
    "kw",
    [dict(fps_den=0), dict(frames_per_packet=0), dict(frames_per_packet=256), dict(steps=np.zeros(9)),
     dict(n_shape=256), dict(width=70000), dict(fingerprint=b"short"), dict(steps=np.ones(8)),
     dict(intra_offsets=np.full(9, np.nan))],
)
def test_invalid_header_fields_are_refused(kw):
    with pytest.raises(BitstreamError, match="stream header"):
        _header(**kw)


def _parse(data: bytes, header: StreamHeader | None = None):
    return parse_item(memoryview(data), 0, header or _header(), 0)


@pytest.mark.parametrize("first_frame", [None, 0, 127, 128, 10**9])
@pytest.mark.parametrize("timestamp", [None, 0, 1_234_567_890_123])
@pytest.mark.parametrize("n_frames", [10, 1, 255])
def test_packet_round_trip(first_frame, timestamp, n_frames):
    payload = bytes(range(40))
    data = encode_packet(
        200, payload, n_frames, intra=first_frame == 0, first_frame=first_frame, timestamp_us=timestamp,
        default_frames=10,
    )
    pkt = _parse(data)
    assert isinstance(pkt, Packet)
    assert (pkt.seq, pkt.n_frames, pkt.intra, pkt.payload) == (200, n_frames, first_frame == 0, payload)
    assert (pkt.first_frame, pkt.timestamp_us, pkt.size) == (first_frame, timestamp, len(data))
    assert pkt.intra_mask.sum() == int(first_frame == 0)


def test_inter_packet_framing_is_six_bytes():
    data = encode_packet(5, b"x" * 30, 10, intra=False, default_frames=10)
    assert len(data) - 30 == 6  # sync + kind/flags, sequence, length, CRC-16
    pkt = _parse(data)
    assert pkt.framing_bytes == 6 and pkt.first_frame is None and not pkt.has_index


def test_every_packet_kind_byte_starts_a_packet_and_nothing_else_does():
    from bitstream.format import ITEM_SYNCS, item_kind_of

    for intra in (False, True):
        for first in (None, 3):
            for stamp in (None, 7):
                for count in (10, 4):
                    data = encode_packet(1, b"ab", count, intra, first_frame=first, timestamp_us=stamp,
                                         default_frames=10)
                    assert item_kind_of(data) == "packet" and data[:2] in ITEM_SYNCS
    assert len({bytes([0xA5, 0x50 | f]) for f in range(16)} & ITEM_SYNCS) == 16
    assert item_kind_of(b"\xa5\x4d") == "model" and item_kind_of(b"\xa5\x45") == "end"
    assert item_kind_of(b"\xa5\x60") is None and item_kind_of(b"\xa4\x50") is None


def test_packet_field_bounds_are_enforced_when_building():
    with pytest.raises(BitstreamError):
        encode_packet(256, b"", 10, False)
    with pytest.raises(BitstreamError):
        encode_packet(0, b"", 0, False)
    with pytest.raises(BitstreamError):
        encode_packet(0, b"", 256, False)
    with pytest.raises(BitstreamError):
        encode_packet(0, b"x" * (MAX_PAYLOAD + 1), 10, False)
    with pytest.raises(BitstreamError, match="bound"):
        encode_packet(0, b"x" * 1000, 10, False, n_components=9)


def _with_crc(body: bytes) -> bytes:
    return body + crc16(body).to_bytes(2, "big")


def test_absurd_payload_length_is_refused_before_waiting_for_it():
    # valid CRC over a prefix claiming a 60000-byte payload for 10 frames x 9 components
    body = b"\xa5\x50\x00" + encode_varint(60000)
    with pytest.raises(InvalidItemError, match="exceeds bound"):
        _parse(body)
    assert payload_bound(10, 9) < 1000


def test_bad_crc_is_invalid():
    data = bytearray(encode_packet(1, b"abc", 10, False, default_frames=10))
    bad = bytearray(data)
    bad[-3] ^= 1
    with pytest.raises(InvalidItemError, match="CRC"):
        _parse(bytes(bad))


def test_truncated_packet_asks_for_more():
    data = encode_packet(1, b"abcdef", 3, True, first_frame=90, timestamp_us=5)
    for cut in range(len(data)):
        with pytest.raises(IncompleteError):
            _parse(data[:cut])


def test_overlong_varint_is_invalid():
    with pytest.raises(InvalidItemError, match="varint"):
        _parse(b"\xa5\x50\x00" + b"\xff" * 10)
    assert BoundedVarInt(3).parse(b"\xff\xff\x7f") == (1 << 21) - 1


def test_model_chunks_round_trip():
    model = bytes(np.random.default_rng(0).integers(0, 256, 200_000, dtype=np.uint8))
    chunks = encode_model_chunks(model)
    assert len(chunks) == -(-len(model) // MODEL_CHUNK_BYTES)
    parts = [_parse(c) for c in chunks]
    assert all(isinstance(p, ModelChunk) and p.total == len(model) and p.count == len(chunks) for p in parts)
    assert b"".join(p.data for p in sorted(parts, key=lambda p: p.index)) == model
    small = encode_model_chunks(b"m" * 10, chunk_bytes=3)
    assert len(small) == 4


def test_model_bounds():
    with pytest.raises(BitstreamError):
        encode_model_chunks(b"")
    with pytest.raises(BitstreamError):
        encode_model_chunks(b"x", chunk_bytes=0)
    body = b"\xa5\x4d" + encode_varint(0) + encode_varint(1) + encode_varint(1 << 25) + encode_varint(10)
    with pytest.raises(InvalidItemError, match="model length"):
        _parse(body)


def test_end_marker_round_trip():
    e = _parse(encode_end(123456, 4321))
    assert isinstance(e, EndMarker) and (e.total_frames, e.n_packets) == (123456, 4321)


def test_unknown_marker_is_invalid():
    with pytest.raises(InvalidItemError, match="sync"):
        _parse(b"\xa5\x00\x00\x00")


def test_header_equality_ignores_position():
    h = _header()
    assert dataclasses.replace(h, offset=5, size=9) == h
    assert _header(width=100) != h
