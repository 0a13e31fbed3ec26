"""The surround layer on synthetic frames: pictures every period round-trip, a lost or hostile
entry is refused without a wrong picture, and the decoder draws the model's face on them."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from codec.conventional.video import CODEC_NAMES, SegmentFormat
from codec.metrics import psnr
from codec.surround import surround_scale
from codec.surround.layer import SurroundPictures, code_surround, payload_bytes
from tests.conventional.test_layer import moving_frames

FPS = Fraction(30)


def _fmt(width: int = 64, height: int = 48, scale: int = 1) -> SegmentFormat:
    return SegmentFormat.for_frame(CODEC_NAMES["vp9"], 40, scale, width, height)


def test_pictures_every_period_of_each_model_run_round_trip():
    frames = moving_frames(14)
    drawn = np.ones(14, bool)
    drawn[6:8] = False  # the conventional layer's frames: the surround has none there
    payloads, report = code_surround(frames, drawn, _fmt(), 3, FPS, frames_per_item=4)
    assert sorted(report.pictures) == [0, 3, 8, 11]  # every 3rd frame of the runs 0:6 and 8:14
    assert report.segments == [(0, 6, 3), (8, 14, 3)]
    walk = SurroundPictures(payloads, 64, 48)
    for t in range(14):
        picture = walk.picture(t)
        if t in report.pictures:
            np.testing.assert_array_equal(picture, report.pictures[t])
            assert psnr(frames[t][..., 0], picture[..., 0]) > 30.0
        else:
            assert picture is None
    assert walk.decoded == 4 and not walk.notices
    parts = payload_bytes(payloads)
    assert parts["pictures"] == 4 and parts["segments"] == 2 and not parts["damaged"]
    assert parts["packets"] == report.packet_bytes
    assert parts["packets"] + parts["fields"] == sum(len(p) for p in payloads.values())


def test_a_lost_entry_ends_its_segment_and_a_hostile_one_is_refused():
    frames = moving_frames(12)
    payloads, report = code_surround(frames, np.ones(12, bool), _fmt(), 2, FPS, frames_per_item=2)
    lost = {k: v for k, v in payloads.items() if k != 4}  # the item carrying frame 4's picture
    walk = SurroundPictures(lost, 64, 48)
    shown = [walk.picture(t) for t in range(12)]
    assert [t for t, p in enumerate(shown) if p is not None] == [0, 2]  # nothing after the gap
    assert any("frame 4 is missing" in line for line in walk.notices)
    # A segment that declares another frame size is refused, not decoded at that size.
    walk = SurroundPictures(payloads, 128, 96)
    assert all(walk.picture(t) is None for t in range(12))
    assert any("declares" in line for line in walk.notices)
    # A damaged item is reported in one line, and its pictures are not shown.
    walk = SurroundPictures({**payloads, 0: b"\xff\xff\xff"}, 64, 48)
    assert walk.picture(0) is None and walk.notices


def test_period_out_of_range_is_refused():
    with pytest.raises(ValueError, match="period"):
        code_surround(moving_frames(4), np.ones(4, bool), _fmt(), 0, FPS, 2)


def test_the_picture_size_follows_the_frame_width():
    assert [surround_scale(w) for w in (64, 176, 640, 1280)] == [1, 2, 4, 8]
    assert [surround_scale(w, finer=True) for w in (64, 176, 640, 1280)] == [1, 1, 2, 4]


def test_the_decoder_draws_the_model_face_on_the_surround_pictures():
    """A scene unlike the model's plate: with the surround layer the decoded frames are close to
    it; on a picture's own frame the face is pasted straight on that picture."""
    from bitstream.layout import SURROUND
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, encode_parameters
    from codec.parameters import ParameterLayout, neutral_vector, render_parameters
    from codec.surround.clip import surround_layer
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    n = 12
    values = np.tile(neutral_vector(model), (n, 1))
    values[:, 2] += np.linspace(0, 2, n)  # the head drifts right by two pixels
    plain = render_parameters(model, values, False)
    scene = np.pad(moving_frames(1)[0], ((48, 48), (56, 56), (0, 0)), mode="edge")[None]
    frames = plain.copy()
    outside = np.ones(plain.shape[1:3], bool)
    outside[40:104, 50:126] = False  # around the face: a scene the plate never showed
    frames[:, outside] = scene[:, outside]  # a still scene: the held frames are right too
    layer = surround_layer(frames, np.ones(n, bool), 90, FPS, 3, period=4)
    data, _, _ = encode_parameters(wire, values, EncoderSettings(), FPS, layers={SURROUND: layer.items})
    clip = decode_bytes(data, wire=wire)
    assert clip.has_surround
    decoded = render_clip(clip)
    layout = ParameterLayout.of(model)
    for t in range(n):
        assert psnr(frames[t][..., 0], decoded[t][..., 0]) > psnr(frames[t][..., 0], plain[t][..., 0]) + 3.0, t
        if t % 4 == 0:
            picture = layer.report.pictures[t]
            row = clip.values[t]
            from codec.model.compose import Backdrop

            expected = model.render(row[layout.pose], row[layout.shape],
                                    backdrop=Backdrop(picture, picture, model.frame_mesh), background="static")
            np.testing.assert_array_equal(decoded[t], expected)


def test_a_small_coloured_patch_keeps_its_colour_at_the_finer_size():
    """A bow-tie-sized red patch (10x6 px) on the body: up the ladder, where the pictures are coded
    at the frame's own size, the decoded patch keeps most of its redness (Cr above grey; measured
    74 %), far more than at the reduced size, whose 4:2:0 chroma is 44x36 (measured 30 %)."""
    from bitstream.layout import SURROUND
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, encode_parameters
    from codec.parameters import neutral_vector, render_parameters
    from codec.surround.clip import surround_layer
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    n = 12
    values = np.tile(neutral_vector(model), (n, 1))
    values[:, 2] += np.linspace(0, 2, n)
    frames = render_parameters(model, values, False)
    scene = np.pad(moving_frames(1)[0], ((48, 48), (56, 56), (0, 0)), mode="edge")[None]
    outside = np.ones(frames.shape[1:3], bool)
    outside[40:104, 50:126] = False
    frames[:, outside] = scene[:, outside]
    rows, cols = slice(114, 120), slice(30, 40)
    frames[:, rows, cols] = (80, 200, 110)  # Y, Cr, Cb: red
    kept = {}
    for quality in (55, 80):  # the default (88x72) and a finer rung (176x144)
        layer = surround_layer(frames, np.ones(n, bool), quality, FPS, 3)
        data, _, _ = encode_parameters(wire, values, EncoderSettings(), FPS, layers={SURROUND: layer.items})
        decoded = render_clip(decode_bytes(data, wire=wire))
        kept[layer.fmt.width] = (decoded[:, rows, cols, 1].astype(float).mean() - 128.0) / (200.0 - 128.0)
    assert kept[176] > 0.6 and kept[176] > kept[88] + 0.25, kept


def test_no_scene_colour_streaks_into_the_head_band_between_pictures():
    """A head moving right 1 px a frame in front of a green scene: on every frame, held ones
    included, the ring of the head band around the face (hair, ears, neck: drawn from the last
    picture, moved with the pose) shows the person, not the scene (no pixel of it green;
    pasting the face on the held picture unmoved measured 1.7-2 % green there)."""
    import cv2

    from bitstream.layout import SURROUND
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, encode_parameters
    from codec.metrics import hull_mask
    from codec.model.compose import band_cover
    from codec.parameters import ParameterLayout, neutral_vector, render_parameters
    from codec.surround.clip import surround_layer
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    layout = ParameterLayout.of(model)
    n = 12
    values = np.tile(neutral_vector(model), (n, 1))
    values[:, 2] += np.linspace(0, 12, n)
    frames = render_parameters(model, values, False)
    green = (150, 60, 60)  # Y, Cr, Cb
    for t, row in enumerate(values):
        frames[t][~band_cover(model.head_band(row[layout.pose], row[layout.shape]), frames.shape[1:3], 0)] = green
    for quality in (55, 80):  # half size every 6th frame, full size every 4th
        layer = surround_layer(frames, np.ones(n, bool), quality, FPS, 3)
        data, _, _ = encode_parameters(wire, values, EncoderSettings(), FPS, layers={SURROUND: layer.items})
        clip = decode_bytes(data, wire=wire)
        decoded = render_clip(clip)
        for t, row in enumerate(clip.values):
            pose, b_s = row[layout.pose], row[layout.shape]
            band = band_cover(model.head_band(pose, b_s), frames.shape[1:3], 0).astype(np.uint8)
            face = hull_mask(model.shape.to_image(pose, b_s), frames.shape[1:3]).astype(np.uint8)
            ring = cv2.erode(band, np.ones((5, 5), np.uint8)).astype(bool) & ~cv2.dilate(face, np.ones((3, 3),
                                                                                                   np.uint8)).astype(bool)
            shown = decoded[t][ring].astype(int)
            scene = (np.abs(shown[:, 1] - green[1]) < 30) & (np.abs(shown[:, 2] - green[2]) < 30)
            assert ring.sum() > 100 and scene.mean() < 0.005, (quality, t, scene.mean())


def test_a_light_change_reaches_the_decoded_scene_at_the_next_picture():
    """The scene brightens by 40 grey levels at frame 6 (a light switched on): the frames held on
    the picture before it still show the old light, and from the next picture on (frame 8, a
    picture every 4th frame at quality 80) the decoded scene has the new light, within a few grey
    levels (measured: 1.7 below)."""
    from bitstream.layout import SURROUND
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, encode_parameters
    from codec.parameters import neutral_vector, render_parameters
    from codec.surround.clip import surround_layer
    from codec.wire import WireModel
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    wire = WireModel.exact_of(model)
    n = 12
    values = np.tile(neutral_vector(model), (n, 1))
    frames = render_parameters(model, values, False)
    outside = np.ones(frames.shape[1:3], bool)
    outside[30:114, 40:136] = False  # well away from the head
    scene = np.pad(moving_frames(1)[0], ((48, 48), (56, 56), (0, 0)), mode="edge")
    for t in range(n):
        lit = scene.astype(int)
        lit[..., 0] += 40 if t >= 6 else 0
        frames[t][outside] = np.clip(lit, 0, 255).astype(np.uint8)[outside]
    layer = surround_layer(frames, np.ones(n, bool), 80, FPS, 3)
    assert layer.period == 4
    data, _, _ = encode_parameters(wire, values, EncoderSettings(), FPS, layers={SURROUND: layer.items})
    decoded = render_clip(decode_bytes(data, wire=wire))
    offset = [float(decoded[t][outside][:, 0].astype(int).mean() - frames[t][outside][:, 0].astype(int).mean())
              for t in range(n)]
    assert all(abs(offset[t]) < 4.0 for t in (*range(6), *range(8, n))), offset
    assert all(offset[t] < -30.0 for t in (6, 7)), offset  # held on the picture of frame 4


def test_a_plate_from_a_picture_changes_only_where_the_head_may_be():
    from codec.model.compose import band_cover, plate_from_picture
    from codec.parameters import ParameterLayout, neutral_vector
    from tests.tiny_model import train_tiny_model

    model = train_tiny_model()
    layout = ParameterLayout.of(model)
    row = neutral_vector(model)
    band = model.head_band(row[layout.pose], row[layout.shape])
    rng = np.random.default_rng(3)
    picture = rng.integers(0, 256, (model.height, model.width, 3), dtype=np.uint8)
    cover = band_cover(band, picture.shape[:2])
    assert 0 < cover.sum() < cover.size
    for scale in (1, 2):
        plate = plate_from_picture(picture, [band], scale)
        np.testing.assert_array_equal(plate[~cover], picture[~cover])
        assert np.any(plate[cover] != picture[cover])
    # a flat scene around the head fills the head's place with that scene, within a grey level
    flat = np.full_like(picture, (90, 140, 110))
    flat[cover] = (250, 60, 200)  # the head
    for scale in (1, 2):
        assert np.abs(plate_from_picture(flat, [band], scale)[cover].astype(int) - (90, 140, 110)).max() <= 1


def test_the_setting_climbs_with_the_quality_unless_the_period_is_given_and_each_coding_is_done_once():
    from codec.surround import DEFAULT_PERIOD, RUNG_QUALITIES, RUNGS, period_for_quality, rung_for_quality
    from codec.surround.clip import SurroundPlan

    assert period_for_quality(55) == DEFAULT_PERIOD
    assert [rung_for_quality(q) for q in RUNG_QUALITIES] == list(RUNGS)  # one quality on each rung
    # up the ladder nothing gets coarser: the size never shrinks, the codec and the period never coarsen
    for low, high in zip(RUNGS, RUNGS[1:], strict=False):
        assert high.finer >= low.finer and (high.finer > low.finer or (high.coarser_by >= low.coarser_by
                                                                        and high.period <= low.period))
    frames = moving_frames(8, 176, 144)  # two sizes: 88x72 reduced, 176x144 finer
    plan = SurroundPlan(frames, np.ones(8, bool), FPS, 4)
    assert plan.at(55).period == DEFAULT_PERIOD and plan.at(100).period == RUNGS[-1].period
    assert plan.at(100).fmt.width == 2 * plan.at(55).fmt.width
    assert plan.at(54) is plan.at(55)  # the same rung: coded once
    assert plan.below(plan.at(55)) == [plan.at(q) for q in (40, 25, 10)]
    fixed = SurroundPlan(frames, np.ones(8, bool), FPS, 4, period=3)
    assert fixed.at(0).period == fixed.at(100).period == 3 == fixed.for_rate(55, 1000.0, 0.0).period
    assert fixed.below(fixed.at(55)) == []
    assert plan.for_rate(55, 1e6, 0.0) is plan.at(100)  # room for the top rung
    assert plan.for_rate(55, 0.1, 0.0) is plan.at(0)  # no room: the lowest
