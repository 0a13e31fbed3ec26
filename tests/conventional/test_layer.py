"""The conventional layer on synthetic frames: segments round-trip, the decoder shows exactly the
encoder's pictures, a lost entry holds the last picture (never the model), the stream carries it."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from codec.conventional.decide import FrameFit, reason_for
from codec.conventional.layer import ConventionalPictures, code_conventional, payload_bytes, runs
from codec.conventional.plate import PlateChain
from codec.conventional.video import CODEC_NAMES, SegmentDecoder, SegmentFormat, encode_segment
from codec.metrics import psnr
from codec.parameters import ParameterLayout

FPS = Fraction(30)


def moving_frames(n: int = 8, width: int = 64, height: int = 48, seed: int = 0) -> np.ndarray:
    """(n, h, w, 3) uint8 YCrCb: a smooth pattern drifting two pixels a frame, with a little noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    frames = []
    for t in range(n):
        luma = 128 + 60 * np.sin((x + 2 * t) / 7.0) * np.cos(y / 9.0)
        frame = np.stack([luma, 128 + 20 * np.sin(y / 11.0), 128 + 20 * np.cos(x / 13.0)], axis=-1)
        frames.append(np.clip(frame + rng.normal(0, 1.0, frame.shape), 0, 255).astype(np.uint8))
    return np.stack(frames)


def test_runs_are_the_true_stretches():
    assert runs(np.array([0, 1, 1, 0, 0, 1, 0, 1], bool)) == [(1, 3), (5, 6), (7, 8)]
    assert runs(np.zeros(4, bool)) == []
    assert runs(np.ones(3, bool)) == [(0, 3)]


@pytest.mark.parametrize("codec", ["vp9", "av1", "hevc"])
def test_segment_round_trip_one_packet_a_frame(codec):
    frames = moving_frames()
    fmt = SegmentFormat.for_frame(CODEC_NAMES[codec], 20, 1, 64, 48)
    packets = encode_segment(frames, fmt, FPS)
    assert len(packets) == len(frames)
    assert len(packets[0]) > max(len(p) for p in packets[1:])  # the key frame first, then predicted frames
    pictures = SegmentDecoder(fmt, 64, 48).decode(packets)
    assert len(pictures) == len(frames)
    assert all(p.shape == (48, 64, 3) for p in pictures)
    assert min(psnr(f[..., 0], p[..., 0]) for f, p in zip(frames, pictures, strict=True)) > 30.0


def test_reduced_size_segment_comes_back_at_full_size_and_smaller():
    frames = moving_frames(width=90, height=50)  # odd halves: padded to even sizes
    full = SegmentFormat.for_frame(1, 30, 1, 90, 50)
    half = SegmentFormat.for_frame(1, 30, 2, 90, 50)
    assert (half.width, half.height) == (46, 26)
    big, small = encode_segment(frames, full, FPS), encode_segment(frames, half, FPS)
    assert sum(map(len, small)) < sum(map(len, big))
    pictures = SegmentDecoder(half, 90, 50).decode(small)
    assert pictures[0].shape == (50, 90, 3)
    assert psnr(frames[3][..., 0], pictures[3][..., 0]) > 20.0


def test_decoder_walk_shows_the_encoders_pictures_and_nothing_else():
    frames = moving_frames(12)
    mask = np.array([0, 1, 1, 1, 0, 0, 1, 1, 1, 1, 1, 0], bool)
    fmt = SegmentFormat.for_frame(1, 30, 1, 64, 48)
    payloads, report = code_conventional(frames, mask, fmt, FPS, frames_per_item=5)
    assert report.segments == [(1, 4), (6, 11)]
    assert sorted(payloads) == [0, 5, 10]  # one item per packet group holding a conventional frame
    walk = ConventionalPictures(payloads, 64, 48)
    for t in range(len(frames)):
        picture = walk.picture(t)
        if mask[t]:
            np.testing.assert_array_equal(picture, report.pictures[t])
        else:
            assert picture is None
    assert walk.held == 0 and not walk.notices
    parts = payload_bytes(payloads)
    assert (parts["frames"], parts["segments"]) == (8, 2)
    assert parts["packets"] == report.packet_bytes


def test_a_lost_item_holds_the_last_picture_until_the_next_segment():
    frames = moving_frames(12)
    mask = np.array([0, 1, 1, 1, 1, 1, 1, 1, 0, 1, 1, 0], bool)
    fmt = SegmentFormat.for_frame(1, 30, 1, 64, 48)
    payloads, report = code_conventional(frames, mask, fmt, FPS, frames_per_item=4)
    del payloads[4]  # frames 4..7 of the first segment are lost
    walk = ConventionalPictures(payloads, 64, 48)
    shown = [walk.picture(t) for t in range(len(frames))]
    for t in (4, 5, 6, 7):  # still the conventional layer's frames: the last picture, never the model
        np.testing.assert_array_equal(shown[t], report.pictures[3])
    np.testing.assert_array_equal(shown[9], report.pictures[9])  # the next key frame decodes again
    assert shown[8] is None and shown[11] is None
    assert walk.held == 4 and walk.notices


def test_reasons():
    good = FrameFit(face_db=30.0, full_db=22.0)
    assert reason_for(False, None) == "no face"
    assert reason_for(True, good) == "model"
    assert reason_for(True, FrameFit(30.0, 8.0)) == "scene"
    assert reason_for(True, FrameFit(15.0, 22.0)) == "poor fit"
    assert reason_for(True, good, residual=40.0) == "other person"


def test_stream_carries_the_layer_and_model_frames_keep_their_packets():
    from codec.conventional.clip import FrameChoice, encode_with_conventional
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, encode_parameters
    from codec.parameters import neutral_vector, render_parameters
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    frames = np.stack([np.pad(f, ((48, 48), (56, 56), (0, 0)), mode="edge") for f in moving_frames(20)])
    values = np.tile(neutral_vector(model), (20, 1))
    values[:, 0] += np.linspace(0, 1, 20)  # some motion in the parameters
    mask = np.zeros(20, bool)
    mask[8:14] = True
    choice = FrameChoice(mask, ["poor fit" if m else "model" for m in mask])
    coded = encode_with_conventional(wire, values, EncoderSettings(), FPS, frames, choice, codec_quality=30)
    plain, encoded, _ = encode_parameters(wire, values, EncoderSettings(), FPS)
    np.testing.assert_array_equal(coded.encoded.reconstruction, encoded.reconstruction)
    decoded = render_clip(decode_bytes(coded.data, wire=wire))
    model_frames = render_parameters(model, encoded.reconstruction, False)
    # The run's last picture shows the scene as it is now, which the trained plate does not: it
    # becomes the plate of the model frames after the run (codec.conventional.plate).
    assert coded.report.plates == {13}
    plate = PlateChain(model).candidate(coded.report.pictures[13], encoded.reconstruction, 13, 14)
    layout = ParameterLayout.of(model)
    for t in range(20):
        if mask[t]:
            np.testing.assert_array_equal(decoded[t], coded.report.pictures[t])
            assert psnr(frames[t][..., 0], decoded[t][..., 0]) > 30.0
        elif t < 8:
            np.testing.assert_array_equal(decoded[t], model_frames[t])
        else:
            row = encoded.reconstruction[t]
            np.testing.assert_array_equal(decoded[t], model.render(row[layout.pose], row[layout.shape],
                                                                   backdrop=model.backdrop.with_plate(plate)))
            assert psnr(frames[t][..., 0], decoded[t][..., 0]) > psnr(frames[t][..., 0], model_frames[t][..., 0])
    assert coded.encoded.account.layer_bits_per_frame()  # the layer is counted
    assert len(coded.data) > len(plain)


def test_a_run_whose_picture_is_another_scene_does_not_become_the_plate():
    """A cut to another scene and back: drawing the model over that scene's last picture would be
    worse than the trained plate, and the encoder measures it and leaves the plate alone."""
    from codec.conventional.clip import FrameChoice, encode_with_conventional
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings
    from codec.parameters import neutral_vector, render_parameters
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    values = np.tile(neutral_vector(model), (16, 1))
    scene = render_parameters(model, values[:1], False)[0]
    frames = np.stack([scene] * 16)
    other = np.clip(255 - scene.astype(np.int32), 0, 255).astype(np.uint8)  # another scene: the negative
    mask = np.zeros(16, bool)
    mask[6:10] = True
    frames[mask] = other
    choice = FrameChoice(mask, ["scene" if m else "model" for m in mask])
    coded = encode_with_conventional(wire, values, EncoderSettings(), FPS, frames, choice, codec_quality=30)
    assert coded.report.plates == set()
    decoded = render_clip(decode_bytes(coded.data, wire=wire))
    np.testing.assert_array_equal(decoded[12], scene)


def test_the_plate_flag_needs_a_decoded_picture_of_that_very_frame():
    from codec.conventional.layer import PLATE, SEGMENT_START, ConventionalPictures, parse_entry

    entry = parse_entry(bytes([PLATE]) + bytes([2]) + b"packet", "test")
    assert entry.plate and entry.starts is None and entry.packet == b"packet"
    assert not parse_entry(bytes([0, 2]) + b"p", "test").plate
    start = parse_entry(bytes([SEGMENT_START | PLATE, 1, 1, 30, 1, 64, 48]) + b"p", "test")
    assert start.plate and start.starts is not None
    frames = moving_frames(6)
    mask = np.array([0, 1, 1, 1, 0, 0], bool)
    fmt = SegmentFormat.for_frame(CODEC_NAMES["vp9"], 30, 1, 64, 48)
    payloads, report = code_conventional(frames, mask, fmt, FPS, 1, lambda pictures: {max(pictures)})
    assert report.plates == {3}

    def walk(items):
        pictures = ConventionalPictures(items, 64, 48)
        shown = [pictures.picture(t) for t in range(6)]
        return pictures, shown

    pictures, shown = walk(payloads)
    assert pictures.plate_frame == 3 and pictures.plate is shown[3]
    lost = {k: v for k, v in payloads.items() if k != 3}  # the flagged entry is lost: its picture is held
    pictures, shown = walk(lost)
    assert pictures.plate is None and pictures.held == 1


def _tiny_stream_inputs(n: int = 20):
    from codec.conventional.clip import FrameChoice
    from codec.parameters import neutral_vector
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    rng = np.random.default_rng(1)
    frames = np.stack([np.pad(f, ((48, 48), (56, 56), (0, 0)), mode="edge") for f in moving_frames(n)])
    frames = np.clip(frames + rng.normal(0, 6, frames.shape), 0, 255).astype(np.uint8)  # costly to code
    values = np.tile(neutral_vector(model), (n, 1))
    mask = np.zeros(n, bool)
    mask[4:] = True
    return WireModel.exact_of(model), frames, values, FrameChoice(mask, ["no face" if m else "model" for m in mask])


def test_rate_control_meets_the_rate_and_shrinks_the_picture_only_when_it_must():
    from codec.conventional.clip import encode_with_conventional, stream_kbps
    from codec.encoder import EncoderSettings

    wire, frames, values, choice = _tiny_stream_inputs()
    free = encode_with_conventional(wire, values, EncoderSettings(), FPS, frames, choice, codec_quality=10)
    free_kbps = stream_kbps(free, float(FPS), len(values))
    target = free_kbps / 3
    met = encode_with_conventional(wire, values, EncoderSettings(), FPS, frames, choice, rate_kbps=target)
    assert stream_kbps(met, float(FPS), len(values)) <= target
    assert met.fmt.scale == 1 and met.fmt.quality > 10  # a coarser quality at full size was enough
    floor = min(kbps for scale, _, kbps in met.tried if scale == 1)
    low = encode_with_conventional(wire, values, EncoderSettings(), FPS, frames, choice, rate_kbps=floor * 0.6)
    assert low.fmt.scale > 1  # under the full-size floor: reduced resolution


def test_short_model_gaps_between_conventional_runs_are_bridged():
    from codec.conventional.clip import BRIDGE_FRAMES, bridge_gaps

    m, c = "model", "no face"
    reasons = [m, c, m, c, *[m] * (BRIDGE_FRAMES + 1), c, m]
    choice = bridge_gaps(reasons)
    assert choice.reasons[2] == "bridge" and choice.conventional[1:4].all()
    assert not choice.conventional[4:4 + BRIDGE_FRAMES + 1].any()  # a longer gap stays with the model
    assert not choice.conventional[0] and not choice.conventional[-1]  # the clip's ends are not gaps


def test_a_segment_declaring_another_size_is_held_not_decoded():
    frames = moving_frames(4)
    fmt = SegmentFormat.for_frame(1, 30, 1, 64, 48)
    payloads, _ = code_conventional(frames, np.ones(4, bool), fmt, FPS, frames_per_item=10)
    walk = ConventionalPictures(payloads, 128, 96)  # the stream says 128x96: the segment's 64x48 is refused
    shown = [walk.picture(t) for t in range(4)]
    assert all(p is not None and p.shape == (96, 128, 3) for p in shown)
    assert walk.held == 4 and "declares 64x48" in walk.notices[0]
    damaged = {0: payloads[0][:12]}  # cut inside the first entry
    walk = ConventionalPictures(damaged, 64, 48)
    assert walk.picture(0) is None and walk.notices  # an unparsable item is reported, nothing is drawn from it


def test_a_lost_segment_start_still_keeps_the_model_off_its_frames():
    frames = moving_frames(12)
    mask = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 0, 0], bool)
    fmt = SegmentFormat.for_frame(1, 30, 1, 64, 48)
    payloads, _ = code_conventional(frames, mask, fmt, FPS, frames_per_item=4)
    del payloads[4]  # frames 4..7, the segment's start among them
    walk = ConventionalPictures(payloads, 64, 48)
    shown = [walk.picture(t) for t in range(12)]
    assert all(shown[t] is not None for t in (8, 9))  # held (mid-grey: nothing decoded yet), never the model
    assert shown[8].mean() == 128 and shown[10] is None
    assert walk.notices
