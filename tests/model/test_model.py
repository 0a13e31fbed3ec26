"""The trained FaceModel (codec/model/face_model.py) end to end on carphone: persistence, rendering, quality."""

from __future__ import annotations

import struct
import zipfile

import cv2
import numpy as np
import pytest

from codec.errors import SadmError
from codec.metrics import hull_mask, psnr
from codec.model.compact import from_compact_bytes, to_compact_bytes
from codec.model.face_model import MODEL_VERSION, FaceModel, train
from codec.model.texture import CANONICAL_IOD_PX, inter_ocular_distance
from codec.synthesis import synthesise

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def loaded(carphone):
    return FaceModel.load(carphone.model_path)


@pytest.fixture(scope="module")
def test_params(carphone):
    """(pose, b_s) of a few held-out frames."""
    return [carphone.model.analyse(carphone.tracked.landmarks[i]) for i in (72, 90, 105, 119)]


def _arrays(path):
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


# ---------------------------------------------------------------------------------- the model


def test_trained_model_shape(carphone):
    model, report = carphone.model, carphone.report
    assert report.frames == 72
    assert model.shape.n_components == 5 and model.texture.n_components == 30
    assert model.neutral_frame.shape == (144, 176, 3) and model.neutral_frame.dtype == np.uint8
    np.testing.assert_array_equal(model.neutral_frame, carphone.frames[report.neutral_index])
    assert model.fps == carphone.fps
    assert 0.0 < report.texture_variance_kept <= 1.0


# -------------------------------------------------------------------------------- persistence


def test_save_load_render_is_bit_identical(carphone, loaded, test_params):
    for pose, shape_params in test_params:
        for background in ("layered", "warp", "static"):
            np.testing.assert_array_equal(loaded.render(pose, shape_params, background=background),
                                          carphone.model.render(pose, shape_params, background=background))
        zeros = np.zeros(loaded.texture.n_components)
        np.testing.assert_array_equal(loaded.render(pose, shape_params, zeros),
                                      carphone.model.render(pose, shape_params, zeros))


def test_load_save_load_is_stable(carphone, loaded, tmp_path, test_params):
    again = tmp_path / "again.npz"
    loaded.save(again)
    twice = FaceModel.load(again)
    pose, shape_params = test_params[1]
    np.testing.assert_array_equal(twice.render(pose, shape_params), loaded.render(pose, shape_params))
    assert twice.fingerprint() == loaded.fingerprint()
    assert twice.meta == carphone.model.meta


def test_fingerprint_is_stable_across_save_and_load(carphone, loaded):
    fingerprint = carphone.model.fingerprint()
    assert isinstance(fingerprint, bytes) and len(fingerprint) == 8
    assert loaded.fingerprint() == fingerprint
    assert carphone.model.fingerprint() == fingerprint  # and deterministic


@pytest.mark.parametrize("name", ["neutral_frame", "plate", "texture_basis", "shape_mean", "sadm_pose_mean",
                                  "mesh_border"])
def test_fingerprint_changes_when_an_array_changes(carphone, name):
    arrays = carphone.model.to_arrays()
    before = FaceModel.from_arrays(arrays).fingerprint()
    assert before == carphone.model.fingerprint()
    value = np.array(arrays[name], copy=True)
    value.flat[value.size // 2] += 1
    assert FaceModel.from_arrays(dict(arrays, **{name: value})).fingerprint() != before


def test_fingerprint_ignores_training_parameters(carphone):
    arrays = carphone.model.to_arrays()
    changed = dict(arrays, train_poses=arrays["train_poses"] + 1.0)
    assert FaceModel.from_arrays(changed).fingerprint() == carphone.model.fingerprint()


def test_saved_model_has_no_pickles(carphone):
    arrays = _arrays(carphone.model_path)  # allow_pickle=False: raises on any object array
    assert all(value.dtype != object for value in arrays.values())
    assert str(arrays["format"]) == "sadm-model" and int(arrays["version"]) == MODEL_VERSION


def test_other_version_is_refused(carphone, tmp_path):
    arrays = _arrays(carphone.model_path)
    arrays["version"] = np.array(999)
    path = tmp_path / "future.npz"
    np.savez(path, **arrays)
    with pytest.raises(SadmError, match="version") as info:
        FaceModel.load(path)
    assert "999" in str(info.value) and str(path) in str(info.value)


def test_a_model_from_before_the_canonical_frame_is_refused(carphone, tmp_path):
    """Version 2 sampled the texture at the camera's scale; it is refused in one line, not misread."""
    arrays = _arrays(carphone.model_path)
    arrays["version"] = np.array(2)
    path = tmp_path / "v2.npz"
    np.savez(path, **arrays)
    with pytest.raises(SadmError) as info:
        FaceModel.load(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message and "version 2" in message and "retrain" in message


# ------------------------------------------------------------------------ the canonical frame


@pytest.fixture(scope="module")
def upscaled(carphone):
    """The default model trained on carphone 0:40 at its own size and at 4x (704x576, bicubic,
    landmarks scaled)."""
    frames, landmarks = carphone.frames[:40], carphone.tracked.landmarks[:40]
    big = np.stack([cv2.resize(f, (4 * f.shape[1], 4 * f.shape[0]), interpolation=cv2.INTER_CUBIC) for f in frames])
    small_model, _, _ = train(frames, landmarks, carphone.fps)
    big_model, _, _ = train(big, 4.0 * landmarks + 1.5, carphone.fps)
    return small_model, big_model


def test_texture_grid_is_bounded_whatever_the_resolution_and_a_small_face_is_not_enlarged(upscaled):
    small, big = upscaled
    # At 4x (eyes about 88 px apart) the grid is shrunk to the canonical distance ...
    assert inter_ocular_distance(big.texture.space.layout.points[:68]) == pytest.approx(CANONICAL_IOD_PX, rel=1e-6)
    # ... at carphone's own size (about 22 px) it is the camera's scale, as before the canonical frame.
    eyes = inter_ocular_distance(small.texture.space.layout.points[:68])
    assert eyes == pytest.approx(inter_ocular_distance(small.shape.mean), rel=1e-6) and eyes < CANONICAL_IOD_PX
    assert small.texture.space.size < big.texture.space.size


def test_compact_model_stays_within_budget_at_four_times_the_resolution(upscaled):
    sizes = [len(to_compact_bytes(m)) for m in upscaled]
    assert max(sizes) <= 64_000, sizes
    # The 4x model renders at 4x from the same canonical texture.
    big = from_compact_bytes(to_compact_bytes(upscaled[1]))
    assert big.render(big.neutral_pose, np.zeros(big.shape.n_components)).shape == (576, 704, 3)


def test_missing_header_is_refused(carphone, tmp_path):
    arrays = _arrays(carphone.model_path)
    del arrays["format"]
    path = tmp_path / "headless.npz"
    np.savez(path, **arrays)
    with pytest.raises(SadmError, match="not a sadm model"):
        FaceModel.load(path)


def test_missing_array_is_refused(carphone, tmp_path):
    arrays = _arrays(carphone.model_path)
    del arrays["plate"]
    path = tmp_path / "incomplete.npz"
    np.savez(path, **arrays)
    with pytest.raises(SadmError, match="damaged"):
        FaceModel.load(path)


@pytest.mark.parametrize("kind", ["text", "empty", "truncated", "missing"])
def test_unreadable_model_file_is_refused(carphone, tmp_path, kind):
    path = tmp_path / "bad.npz"
    raw = open(carphone.model_path, "rb").read()
    if kind == "text":
        path.write_text("this is not a model\n")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(SadmError) as info:
        FaceModel.load(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def _corrupt_member(raw: bytes, member: str) -> bytes:
    """The model file with the first bytes of one member's compressed data inverted (zip intact)."""
    import io

    info = zipfile.ZipFile(io.BytesIO(raw)).getinfo(member)
    name_length, extra_length = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + name_length + extra_length
    blob = bytearray(raw)
    blob[start : start + 64] = bytes(b ^ 0xFF for b in blob[start : start + 64])
    return bytes(blob)


@pytest.mark.parametrize("member", ["texture_basis.npy", "neutral_frame.npy", "shape_mean.npy"])
def test_damaged_compressed_data_is_refused(carphone, tmp_path, member):
    """Damage inside one member's deflate stream (zip directory intact) makes numpy raise zlib.error."""
    path = tmp_path / "damaged.npz"
    path.write_bytes(_corrupt_member(open(carphone.model_path, "rb").read(), member))
    with pytest.raises(SadmError) as info:
        FaceModel.load(path)
    assert str(path) in str(info.value)


def test_save_needs_npz_suffix(carphone, tmp_path):
    with pytest.raises(SadmError, match="npz"):
        carphone.model.save(tmp_path / "model.bin")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("background", ["static", "warp", "layered"])
def test_render_backgrounds(carphone, test_params, background):
    pose, shape_params = test_params[2]
    frame = carphone.model.render(pose, shape_params, background=background)
    assert frame.shape == (144, 176, 3) and frame.dtype == np.uint8
    # Far from the head (the top-left corner) every background shows the scene.
    corner = (slice(0, 12), slice(0, 12))
    assert np.abs(frame[corner].astype(int) - carphone.model.neutral_frame[corner]).mean() < 10


def test_render_static_background_is_the_neutral_frame_outside_the_face(carphone, test_params):
    model = carphone.model
    pose, shape_params = test_params[0]
    frame = model.render(pose, shape_params, background="static")
    face = hull_mask(model.face_points(pose, shape_params), frame.shape, scale=1.05)
    np.testing.assert_array_equal(frame[~face], model.neutral_frame[~face])


@pytest.mark.parametrize("option", [{"background": "ghost"}, {"seam": "glue"}])
def test_render_bad_option_is_a_sadm_error(carphone, test_params, option):
    pose, shape_params = test_params[0]
    with pytest.raises(SadmError):
        carphone.model.render(pose, shape_params, **option)


def test_neutral_frame_parameters_reproduce_the_neutral_frame(carphone):
    model, index = carphone.model, carphone.report.neutral_index
    data = carphone.training
    frame = model.render(model.neutral_pose, data.shape_params[index], data.texture_params[index])
    face = hull_mask(model.neutral_landmarks, frame.shape)
    assert psnr(model.neutral_frame[..., 0], frame[..., 0], face) > 30.0
    assert psnr(model.neutral_frame, frame) > 30.0


def test_texture_params_replace_the_sadm_prediction(carphone, test_params):
    model = carphone.model
    pose, shape_params = test_params[0]
    predicted = model.texture_params(shape_params, pose)
    np.testing.assert_array_equal(model.render(pose, shape_params, predicted), model.render(pose, shape_params))
    assert not np.array_equal(model.render(pose, shape_params, np.zeros_like(predicted)),
                              model.render(pose, shape_params))


@pytest.fixture(scope="module")
def held_out(carphone):
    test = carphone.TEST
    return synthesise(carphone.model, carphone.frames[test], carphone.tracked.landmarks[test],
                      carphone.tracked.found[test])


def test_held_out_face_psnr(held_out):
    assert held_out.frames.shape == (48, 144, 176, 3)
    assert held_out.mean("sadm", "face_psnr") > 20.0
    assert held_out.mean("true_texture", "face_psnr") >= held_out.mean("mean_texture", "face_psnr")
    # The frame's own texture, no PCA, bounds what any texture model can give through warp and paste.
    assert held_out.mean("own_texture", "face_psnr") > held_out.mean("true_texture", "face_psnr") + 3.0
    for name in ("sadm", "mean_texture", "true_texture", "own_texture", "static_paste"):
        for measure in ("face_psnr", "head_psnr", "full_psnr"):
            values = held_out.scores[name][measure]
            assert values.shape == (48,) and np.all((values > 10) & (values < 99))


def test_refit_sadm(carphone, test_params):
    refitted = carphone.model.refit_sadm("linear")
    assert refitted.sadm.kind == "linear" and refitted.meta["regressor"] == "linear"
    assert carphone.model.sadm.kind == carphone.report.regressor  # the original is untouched
    pose, shape_params = test_params[0]
    assert refitted.render(pose, shape_params).shape == (144, 176, 3)
    with pytest.raises(SadmError):
        carphone.model.refit_sadm("forest")
