"""The frame-by-frame API (codec.session) on carphone: bytes as `sadm encode` would write them for a
live sender, decodable by `sadm decode`, and a decoder that takes them in any slicing."""

import numpy as np
import pytest

from bitstream import Packet, StreamReader
from codec.decoder import decode_bytes, render_clip
from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
from codec.errors import SadmError
from codec.session import FrameDecoder, FrameEncoder
from codec.synthesis import track_clip
from codec.wire import WireModel, model_misfit

TEST = slice(72, 96)


@pytest.fixture(scope="module")
def wire(carphone):
    return WireModel.of(carphone.model)


@pytest.fixture(scope="module")
def encoded(carphone, wire):
    """(stream bytes, the chunks encode() and close() returned, the FrameEncoder)."""
    encoder = FrameEncoder(wire, carphone.fps)
    chunks = [encoder.encode(frame) for frame in carphone.frames[TEST]] + [encoder.close()]
    return b"".join(chunks), chunks, encoder


def _decode_in_slices(data: bytes, decoder: FrameDecoder, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    frames, at = [], 0
    while at < len(data):
        step = int(rng.integers(1, 40))
        frames += decoder.decode(data[at : at + step])
        at += step
    return frames + decoder.close()


def test_bytes_come_out_as_packets_complete(encoded):
    data, chunks, encoder = encoded
    assert encoder.frames == 24 and encoder.faces == 24
    assert chunks[0].startswith(b"SADM")  # the header comes with the first frame
    # 10 frames a packet, an intra frame every 30: packets close at frames 10, 20 and (on close) 24
    assert [i for i, c in enumerate(chunks[1:], 1) if c] == [9, 19, 24]


def test_the_stream_is_what_a_file_encode_with_training_tables_writes(carphone, wire, encoded):
    data, _, encoder = encoded
    seen = track_clip(carphone.frames[TEST], carphone.fps, model=carphone.model)
    values = analyse_frames(wire.model, carphone.frames[TEST], seen.landmarks, seen.found, texture=False)
    reference, file_encoded, _ = encode_parameters(wire, values, EncoderSettings(tables="training"), carphone.fps)
    clip = decode_bytes(data, wire=wire)
    assert clip.concealed == 0 and len(clip.values) == 24
    assert clip.values.tobytes() == encoder.reconstruction.tobytes()
    assert np.array_equal(encoder.reconstruction, file_encoded.reconstruction)
    payloads = [[p.payload for p in StreamReader(d) if isinstance(p, Packet)] for d in (data, reference)]
    assert payloads[0] == payloads[1]


def test_decoder_in_any_slicing_gives_the_file_decoders_frames(wire, encoded):
    data, _, _ = encoded
    expected = render_clip(decode_bytes(data, wire=wire))
    decoder = FrameDecoder(wire)
    frames = _decode_in_slices(data, decoder)
    assert len(frames) == 24 and decoder.concealed == 0 and decoder.events == []
    assert np.array_equal(np.stack(frames), expected)


def test_embedded_model_needs_no_model(carphone, wire):
    encoder = FrameEncoder(wire, carphone.fps, embed_model=True)
    data = b"".join([encoder.encode(f) for f in carphone.frames[72:78]] + [encoder.close()])
    frames = _decode_in_slices(data, FrameDecoder())
    assert len(frames) == 6


def test_a_damaged_packet_is_concealed_and_reported(wire, encoded):
    data, _, _ = encoded
    victim = [p for p in StreamReader(data) if isinstance(p, Packet)][1]
    bad = bytearray(data)
    bad[victim.offset + victim.size - 3] ^= 0x40
    decoder = FrameDecoder(wire)
    frames = np.stack(_decode_in_slices(bytes(bad), decoder))
    # frames 10..19 are lost, and 20..23 (an inter packet after the loss) cannot be decoded: the
    # last frame decoded before the loss is held to the end marker's count
    assert len(frames) == 24 and decoder.concealed == 14 and decoder.events
    expected = render_clip(decode_bytes(data, wire=wire))
    assert np.array_equal(frames[:10], expected[:10])
    assert all(np.array_equal(f, expected[9]) for f in frames[10:])


def test_a_stream_cut_short_returns_what_arrived(wire, encoded):
    data, _, _ = encoded
    packets = [p for p in StreamReader(data) if isinstance(p, Packet)]
    decoder = FrameDecoder(wire)
    frames = _decode_in_slices(data[: packets[1].offset + 5], decoder)
    assert len(frames) == 10 and decoder.events


def test_a_stream_for_another_model_is_refused(carphone, encoded):
    data, _, _ = encoded
    with pytest.raises(SadmError, match="names model"):
        FrameDecoder(WireModel.exact_of(carphone.model)).decode(data)
    with pytest.raises(SadmError, match="no model"):
        FrameDecoder().decode(data)


def test_frames_of_the_wrong_size_are_refused(carphone, wire):
    encoder = FrameEncoder(wire, carphone.fps)
    with pytest.raises(SadmError, match=r"\(144, 176, 3\) uint8"):
        encoder.encode(carphone.frames[0][:100])
    with pytest.raises(SadmError, match="exact model"):
        FrameEncoder(WireModel.exact_of(carphone.model), carphone.fps, embed_model=True)


def test_a_stream_whose_counts_or_size_differ_from_the_model_is_refused(wire, encoded):
    import copy

    header = next(iter(StreamReader(encoded[0])))
    assert model_misfit(wire, header) is None
    wider = copy.copy(header)
    object.__setattr__(wider, "width", header.width + 16)
    assert "frame size 192x144" in model_misfit(wire, wider)
    fewer = copy.copy(header)
    object.__setattr__(fewer, "n_shape", header.n_shape - 1)
    assert "component counts" in model_misfit(wire, fewer)


def test_bytes_that_are_not_a_stream_raise_one_error_type(wire, encoded):
    decoder = FrameDecoder(wire)
    with pytest.raises(SadmError, match="not a sadm stream"):
        decoder.decode(b"RIFF" + bytes(200))
    decoder = FrameDecoder(wire)
    frames = decoder.decode(encoded[0]) + decoder.close()
    assert len(frames) == 24 and decoder.close() == []
    with pytest.raises(SadmError, match="already closed"):
        decoder.decode(encoded[0])


@pytest.mark.parametrize(("fps", "settings", "message"), [
    (0, {}, "fps must be a positive"), (float("nan"), {}, "fps must be a positive"),
    (30, {"quality": 101}, "quality must be an integer in 0..100"),
    (30, {"frames_per_packet": 0}, "frames per packet 0"),
    (30, {"refine_iterations": -1}, "refine_iterations must be 0..100"),
])
def test_the_frame_encoder_refuses_settings_out_of_range(wire, fps, settings, message):
    with pytest.raises(SadmError, match=message):
        FrameEncoder(wire, fps, **settings)


def test_a_refining_frame_encoder_sends_a_better_face_at_about_the_same_rate(carphone, wire, encoded):
    from codec.metrics import clip_scores

    plain_data = encoded[0]
    refining = FrameEncoder(wire, carphone.fps, refine_iterations=1)
    refined_data = b"".join(refining.encode(frame) for frame in carphone.frames[TEST]) + refining.close()
    faces = []
    for data in (plain_data, refined_data):
        decoder = FrameDecoder(wire)
        frames = np.stack(decoder.decode(data) + decoder.close())
        faces.append(clip_scores(carphone.frames[TEST], frames, carphone.tracked.landmarks[TEST])["face_psnr"].mean())
    assert faces[1] > faces[0] + 0.2  # dB
    assert len(refined_data) < 1.15 * len(plain_data)


def test_a_stream_with_a_layer_is_refused_rather_than_drawn_without_it(carphone, wire):
    """FrameDecoder draws the parameters only: under the conventional layer's scene cut it would
    paint the model's face where there is none, so a stream with any layer item is refused with a
    line that says what to use instead."""
    from bitstream.layout import CONVENTIONAL

    values = analyse_frames(wire.model, carphone.frames[TEST], carphone.tracked.landmarks[TEST],
                            carphone.tracked.found[TEST], texture=False)
    data, _, _ = encode_parameters(wire, values, EncoderSettings(), carphone.fps,
                                   layers={CONVENTIONAL: {3: b"\x00" * 8}})
    with pytest.raises(SadmError, match="conventional layer, which FrameDecoder does not draw.*decode_bytes"):
        FrameDecoder(wire).decode(data)
