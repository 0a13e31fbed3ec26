"""End-to-end tests of the codec on carphone: encode -> stream -> decode, exactness and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from bitstream.format import encode_header, parse_header
from codec.cli.main import main
from codec.decoder import decode_bytes, render_clip
from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
from codec.errors import SadmError
from codec.parameters import render_parameters
from codec.video import read_video
from codec.wire import WireModel
from tests.expected_figures import below


@pytest.fixture(scope="module")
def coded(carphone):
    wire = WireModel.of(carphone.model)
    test = slice(72, 96)
    values = analyse_frames(wire.model, carphone.frames[test], carphone.tracked.landmarks[test],
                            carphone.tracked.found[test], texture=False)
    data, encoded, header = encode_parameters(wire, values, EncoderSettings(), carphone.fps)
    return wire, values, data, encoded, header


def _first_packet_byte(data: bytes) -> int:
    """A byte inside the first packet's payload (after the parsed header)."""
    return parse_header(data).size + 8


def test_decoder_reproduces_the_encoders_local_reconstruction_bit_for_bit(coded):
    wire, values, data, encoded, _ = coded
    clip = decode_bytes(data, wire=wire)
    assert clip.concealed == 0
    np.testing.assert_array_equal(clip.values, encoded.reconstruction)
    local = render_parameters(wire.model, encoded.reconstruction, texture=False)
    np.testing.assert_array_equal(render_clip(clip), local)
    # Decoding twice gives the same frames.
    np.testing.assert_array_equal(render_clip(decode_bytes(data, wire=wire)), local)


def test_quantisation_loss_is_small(coded):
    _, values, _, encoded, header = coded
    # Closed-loop DPCM: every reconstructed value stays within half a step of the true one.
    error = np.abs(encoded.reconstruction - values)
    assert np.all(error <= 0.5 * header.steps + 1e-9)


def test_rate_is_in_the_kilobit_range(coded, carphone):
    _, _, data, encoded, _ = coded
    packets = encoded.account.bits_per_frame()
    assert packets["symbols"] + packets["framing"] < 60  # bits per frame, model and header excluded
    assert len(data) == encoded.account.total_bytes


def test_truncated_stream_decodes_complete_packets_and_reports_the_rest(coded):
    wire, _, data, _, _ = coded
    clip = decode_bytes(data[: len(data) - 40], wire=wire)
    assert 0 < clip.received.sum() < 24
    assert any("truncated" in str(e) for e in clip.stream.events)
    # The header says how long the clip is, so the report can count the missing tail.
    from codec.decoder import damage_report

    have = len(clip.values)
    assert parse_header(data).total_frames == 24
    assert f"{24 - have} of 24 frames are missing (frames {have}..23" in " ".join(damage_report(clip))


def test_corrupted_packet_is_concealed_and_one_frame_per_coded_frame_is_kept(coded):
    wire, _, data, _, header = coded
    damaged = bytearray(data)
    damaged[_first_packet_byte(data)] ^= 0xFF
    clip = decode_bytes(bytes(damaged), wire=wire)
    assert len(clip.values) == 24
    assert clip.concealed > 0


def test_model_that_does_not_match_the_stream_is_refused(coded, carphone):
    _, _, data, _, _ = coded
    other = carphone.model.refit_sadm("linear")
    with pytest.raises(SadmError, match="does not match"):
        decode_bytes(data, wire=WireModel.of(other))


def test_cli_encode_info_decode_round_trip(carphone, tmp_path, capsys):
    stream = tmp_path / "clip.sadm"
    out = tmp_path / "out.y4m"
    assert main(["encode", carphone.path, "-m", carphone.model_path, "-o", str(stream), "--frames", "72:84"]) == 0
    assert main(["info", str(stream), "--json"]) == 0
    assert '"frames": 12' in capsys.readouterr().out
    assert main(["decode", str(stream), "-m", carphone.model_path, "-o", str(out)]) == 0
    assert len(read_video(out).frames) == 12


def test_cli_embedded_model_needs_no_model_file(carphone, tmp_path):
    stream = tmp_path / "clip.sadm"
    out = tmp_path / "out.y4m"
    assert main(["encode", carphone.path, "-m", carphone.model_path, "-o", str(stream), "--frames", "72:78",
                 "--embed-model"]) == 0
    assert main(["decode", str(stream), "-o", str(out)]) == 0
    assert len(read_video(out).frames) == 6


@pytest.mark.parametrize("content", [b"", b"not a stream at all", b"SADM\xff" + bytes(40)])
def test_cli_refuses_non_streams_in_one_line_and_writes_nothing(tmp_path, capsys, carphone, content):
    stream = tmp_path / "bad.sadm"
    stream.write_bytes(content)
    out = tmp_path / "out.y4m"
    assert main(["decode", str(stream), "-m", carphone.model_path, "-o", str(out)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sadm: error:")
    assert not out.exists()


def test_cli_strict_exits_non_zero_on_damage(coded, carphone, tmp_path):
    wire, _, data, _, _ = coded
    damaged = bytearray(data)
    damaged[_first_packet_byte(data)] ^= 0xFF
    stream = tmp_path / "damaged.sadm"
    stream.write_bytes(bytes(damaged))
    out = tmp_path / "out.y4m"
    assert main(["decode", str(stream), "-m", carphone.model_path, "-o", str(out)]) == 0
    assert len(read_video(out).frames) == 24
    assert main(["decode", str(stream), "-m", carphone.model_path, "-o", str(out), "--strict"]) != 0


def test_shot_changes_get_intra_frames_and_decode_exactly(carphone):
    wire = WireModel.of(carphone.model)
    test = slice(72, 96)
    values = analyse_frames(wire.model, carphone.frames[test], carphone.tracked.landmarks[test],
                            carphone.tracked.found[test], texture=False)
    cuts = np.zeros(24, bool)
    cuts[7] = True
    data, encoded, _ = encode_parameters(wire, values, EncoderSettings(), carphone.fps, shot_changes=cuts)
    clip = decode_bytes(data, wire=wire)
    np.testing.assert_array_equal(clip.values, encoded.reconstruction)
    # Frame 7 is coded absolutely (intra) and starts a packet; without the cut it is predicted.
    from bitstream.format import Packet
    from bitstream.stream import StreamReader

    packets = [item for item in StreamReader(data) if isinstance(item, Packet)]
    assert [(p.first_frame, p.intra) for p in packets][:2] == [(0, True), (7, True)]
    plain, _, _ = encode_parameters(wire, values, EncoderSettings(), carphone.fps)
    assert [p.first_frame for p in StreamReader(plain) if isinstance(p, Packet)][:2] == [0, 10]


def test_stream_for_a_receiver_holding_the_model_file_uses_the_exact_model(carphone):
    """Without --embed-model the stream names the .npz itself: decoding with -m renders with the model
    file (no compaction loss), bit for bit what the encoder reconstructed."""
    from codec.model.face_model import FaceModel

    loaded = FaceModel.load(carphone.model_path)
    exact = WireModel.for_stream(loaded, embed=False)
    assert exact.exact and exact.fingerprint == loaded.fingerprint()
    test = slice(72, 80)
    values = analyse_frames(loaded, carphone.frames[test], carphone.tracked.landmarks[test],
                            carphone.tracked.found[test], texture=False)
    data, encoded, header = encode_parameters(exact, values, EncoderSettings(), carphone.fps)
    assert header.fingerprint == loaded.fingerprint()[: len(header.fingerprint)]
    clip = decode_bytes(data, model_path=carphone.model_path)
    assert clip.wire.exact
    local = render_parameters(loaded, encoded.reconstruction, texture=False)
    np.testing.assert_array_equal(render_clip(clip), local)
    compact_frames = render_parameters(WireModel.of(loaded).model, encoded.reconstruction, texture=False)
    assert not np.array_equal(compact_frames, local)  # the two forms really differ
    with pytest.raises(SadmError, match="cannot embed"):
        encode_parameters(exact, values, EncoderSettings(embed_model=True), carphone.fps)


def test_stream_coded_against_the_compact_model_decodes_with_the_model_file(carphone):
    """A live or embedded stream names the compact form; a receiver with the .npz rebuilds it."""
    from codec.model.face_model import FaceModel

    compact = WireModel.for_stream(FaceModel.load(carphone.model_path), embed=True)
    test = slice(72, 80)
    values = analyse_frames(compact.model, carphone.frames[test], carphone.tracked.landmarks[test],
                            carphone.tracked.found[test], texture=False)
    data, encoded, _ = encode_parameters(compact, values, EncoderSettings(), carphone.fps)
    clip = decode_bytes(data, model_path=carphone.model_path)
    assert not clip.wire.exact and clip.wire.fingerprint == compact.fingerprint
    np.testing.assert_array_equal(render_clip(clip), render_parameters(compact.model, encoded.reconstruction, False))


def test_tables_fitted_to_the_clip_cost_fewer_bits_and_decode_exactly(carphone):
    """`tables="clip"` (the default for whole clips) fits the header's entropy tables to the coded
    frames' own residuals: fewer symbol bits than the training frames' tables on held-out frames,
    the same header size, and the decoder reads them from the header like any others."""
    wire = WireModel.exact_of(carphone.model)
    test = slice(72, 120)
    values = analyse_frames(wire.model, carphone.frames[test], carphone.tracked.landmarks[test],
                            carphone.tracked.found[test], texture=False)
    own, own_encoded, own_header = encode_parameters(wire, values, EncoderSettings(tables="clip", momentum=False),
                                                     carphone.fps)
    base, base_encoded, base_header = encode_parameters(wire, values, EncoderSettings(tables="training",
                                                                                      momentum=False), carphone.fps)
    assert own_header.scales != base_header.scales and own_header.size == base_header.size
    np.testing.assert_array_equal(own_encoded.reconstruction, base_encoded.reconstruction)  # same quantiser
    assert own_encoded.account.payload_bytes < base_encoded.account.payload_bytes
    np.testing.assert_array_equal(decode_bytes(own, wire=wire).values, own_encoded.reconstruction)
    # A clip too short to fit its own tables falls back to the training frames'.
    _, _, short_header = encode_parameters(wire, values[:8], EncoderSettings(tables="clip"), carphone.fps)
    _, _, short_base = encode_parameters(wire, values[:8], EncoderSettings(tables="training"), carphone.fps)
    assert short_header.scales == short_base.scales
    np.testing.assert_array_equal(short_header.prediction, short_base.prediction)
    with pytest.raises(SadmError, match="entropy tables"):
        EncoderSettings(tables="guess")


def test_momentum_prediction_is_fitted_sent_and_saves_bits_on_carphone(carphone):
    """The default header carries per-component momentum coefficients fitted to the clip; pose
    motion on carphone is smooth enough that they pay for their header bytes many times over."""
    wire = WireModel.exact_of(carphone.model)
    test = slice(72, 120)
    values = analyse_frames(wire.model, carphone.frames[test], carphone.tracked.landmarks[test],
                            carphone.tracked.found[test], texture=False)
    data, encoded, header = encode_parameters(wire, values, EncoderSettings(), carphone.fps)
    plain, plain_encoded, plain_header = encode_parameters(wire, values, EncoderSettings(momentum=False),
                                                           carphone.fps)
    assert header.momentum is not None and plain_header.momentum is None
    assert np.all(header.prediction[:4] > 0)  # the pose components continue their motion
    assert len(encode_header(header)) == len(encode_header(plain_header)) + 5  # nine 4-bit coefficients
    assert len(data) < len(plain) - 5
    np.testing.assert_array_equal(decode_bytes(data, wire=wire).values, encoded.reconstruction)
    assert np.all(np.abs(encoded.reconstruction - values) <= 0.5 * header.steps + 1e-9)


def test_default_stream_meets_the_bitstream_bar_on_held_out_carphone(carphone, tmp_path):
    """The bitstream's properties on both held-out splits that tools/quant_sweep measures (trained
    and tracked as `sadm train` + `sadm encode` do): at the default quality about a kilobit per
    second with every byte counted and a decoded face close to the unquantised synthesis; quality 0
    takes far fewer bits. The bounds are in tests/expected/figures.json; the bar itself (0.15 dB)
    is quant_sweep's to print."""
    from codec.encoder import DEFAULT_QUALITY
    from tools.quant_sweep import sweep_split

    for train_range, test_range in (("0:72", "72:120"), ("48:120", "0:48")):
        rows = {row["quality"]: row for row in sweep_split(carphone.path, train_range, test_range,
                                                           [DEFAULT_QUALITY, 0], [0.5], str(tmp_path))}
        default, lowest = rows[DEFAULT_QUALITY], rows[0]
        assert default["total_bits"] <= below("bitstream.default_bits_per_frame"), default
        assert default["loss_db"] <= below("bitstream.default_loss_db"), default
        assert lowest["total_bits"] <= below("bitstream.quality0_bits_per_frame"), lowest


def test_model_file_that_does_not_match_names_all_three_fingerprints(coded, carphone, tmp_path):
    """With -m, a mismatch says which model the stream wants and what the file (and its compact
    form) are, so a user can tell which .npz to fetch."""
    _, _, data, _, header = coded
    other = carphone.model.refit_sadm("linear")
    path = str(tmp_path / "other.npz")
    other.save(path)
    from codec.model.face_model import FaceModel

    with pytest.raises(SadmError) as info:
        decode_bytes(data, model_path=path, where="clip.sadm")
    message = str(info.value)
    wanted = header.fingerprint.hex()
    assert message.startswith(f"{path}: model does not match the stream (clip.sadm names model {wanted}")
    assert FaceModel.load(path).fingerprint().hex() in message and "\n" not in message


def test_info_shows_momentum_and_a_stream_cut_short(coded, tmp_path, capsys):
    _, _, data, _, header = coded
    whole, cut = tmp_path / "whole.sadm", tmp_path / "cut.sadm"
    whole.write_bytes(data)
    cut.write_bytes(data[: len(data) - 40])
    assert main(["info", str(whole)]) == 0
    text = capsys.readouterr().out
    assert "prediction momentum per component: " + " ".join(f"{a:g}" for a in header.prediction) in text
    assert "cut short" not in text
    assert main(["info", str(cut), "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["frames_expected"] == 24 and info["frames"] < 24
    assert main(["info", str(cut)]) == 0
    assert "the stream says it has 24 frames: it is cut short" in capsys.readouterr().out
