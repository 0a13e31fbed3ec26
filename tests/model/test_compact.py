"""The compact model form (codec/model/compact.py): round trip, idempotence, size, fidelity, and damage.

One small model (carphone frames 0:40, 5 shape / 10 texture components, ensemble SADM) is shared
by every test.
``python3 -m tools.compact_bench`` prints the sizes and dB losses of the full-size models.
"""

from __future__ import annotations

import io
import json
import struct
import time
import zlib

import numpy as np
import pytest

from codec.errors import SadmError
from codec.model.compact import (
    CompactConfig,
    compact_model,
    from_compact_bytes,
    section_sizes,
    to_compact_bytes,
)
from codec.model.compact_basis import doubled_basis_levels, keep
from codec.model.compact_format import VERSION
from codec.model.compact_reader import split_sections
from codec.model.face_model import FaceModel, TrainConfig, TrainingData, train
from codec.model.landmarks import track_frames
from codec.model.sadm import fit_sadm
from codec.video import carphone_path, read_video

TRAIN, HELD_OUT = slice(0, 40), slice(40, 52)
ENSEMBLE_HYPER = {"mlp": {"hidden": 16, "alpha": 1.0}, "svr": {"C": 1.0, "gamma": 0.05, "epsilon": 0.1},
                  "krr": {"alpha": 0.3, "gamma": 0.05}}


@pytest.fixture(scope="module")
def clip():
    video = read_video(carphone_path(), "0:52")
    tracked = track_frames(video.frames[..., 0], float(video.fps))
    return video, tracked


@pytest.fixture(scope="module")
def linear_model(clip) -> tuple[FaceModel, TrainingData]:
    video, tracked = clip
    model, _, data = train(video.frames[TRAIN], tracked.landmarks[TRAIN], video.fps,
                           TrainConfig(shape_components=5, texture_components=10, regressor="linear"))
    return model, data


@pytest.fixture(scope="module")
def model(linear_model) -> FaceModel:
    """The shared model, with the ensemble SADM (mlp + svr + krr: every kind of array) at fixed
    hyper-parameters (no search, to stay fast)."""
    base, data = linear_model
    sadm, _ = fit_sadm(data.shape_params, data.texture_params, base.shape.pca.sigmas, base.texture.pca.sigmas,
                       "ensemble", poses=data.poses, hyper=ENSEMBLE_HYPER)
    return FaceModel(**{**base.__dict__, "sadm": sadm, "meta": dict(base.meta, regressor=sadm.kind)})


@pytest.fixture(scope="module")
def blob(model) -> bytes:
    return to_compact_bytes(model)


@pytest.fixture(scope="module")
def compact(blob) -> FaceModel:
    return from_compact_bytes(blob)


def _reseal(data: bytes | bytearray) -> bytes:
    """Recompute the trailing CRC, so that damage reaches the parser behind it."""
    body = bytes(data[:-4])
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def _renders(model: FaceModel, clip, frames: slice) -> np.ndarray:
    _, tracked = clip
    out = []
    for points in tracked.landmarks[frames]:
        pose, shape_params = model.analyse(points)
        out.append(model.render(pose, shape_params))
    return np.stack(out)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(((a.astype(np.float64) - b) ** 2).mean())
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


# -- round trip, determinism, idempotence --------------------------------------------------------


def test_round_trip_keeps_the_decoder_arrays(model, compact):
    full, small = model.decoder_arrays(), compact.decoder_arrays()
    assert set(small) == set(full)
    assert compact.training is None and compact.meta == model.meta and compact.fps == model.fps
    assert (compact.width, compact.height) == (model.width, model.height)
    assert compact.texture.n_components == 10 and compact.shape.n_components == 5
    assert compact.sadm.kind == model.sadm.kind and compact.sadm.uses_pose == model.sadm.uses_pose
    for name in ("texture_triangles", "mesh_triangles", "mesh_head_triangles", "texture_grid", "fps"):
        np.testing.assert_array_equal(small[name], full[name])
    # Each basis vector's kept samples (one pixel in four) are within half its step, the others
    # interpolated close to it; the mean within half its step.
    sigmas = np.sqrt(model.texture.pca.eigenvalues)
    steps = CompactConfig().texture_step / sigmas
    # Carphone's face is 22 px between the eyes, under the canonical grid's 64, so its grid is the
    # faces' own resolution and the whole basis is kept (nothing is finer than the faces).
    levels = doubled_basis_levels(compact.texture)
    assert levels == 0 and doubled_basis_levels(model.texture) == 0
    space = model.texture.space
    kept = [keep(m["texture_basis"].T.astype(np.float64), space, levels) for m in (full, small)]
    assert (np.abs(kept[1] - kept[0]) <= steps[:, None] * 0.5 + 1e-6).all()
    # Weighted by variance, the basis (unit vectors) keeps what matters: it is 0.05 on this model.
    error = ((small["texture_basis"] - full["texture_basis"]) ** 2).sum(axis=0)
    weighted = float((error * sigmas**2).sum() / (sigmas**2).sum())
    assert weighted < 0.15, weighted
    assert np.abs(small["texture_mean"] - full["texture_mean"]).max() <= CompactConfig().mean_step / 2 + 1e-6
    np.testing.assert_allclose(small["shape_basis"], full["shape_basis"], atol=1e-4)
    np.testing.assert_allclose(small["mesh_neutral_points"], full["mesh_neutral_points"], atol=1 / 256)
    # SADM predictions (in units of each component's sigma) barely move.
    predicted = [m.sadm.predict(np.zeros(5), model.neutral_pose) / sigmas for m in (model, compact)]
    np.testing.assert_allclose(predicted[1], predicted[0], atol=0.05)


def test_encoding_is_deterministic(model, blob):
    assert to_compact_bytes(model) == blob
    assert compact_model(model).fingerprint() == compact_model(model).fingerprint()


def test_compaction_is_idempotent(clip, blob, compact):
    again = to_compact_bytes(compact)
    assert again == blob  # byte for byte: a fingerprint over the bytes is stable too
    rebuilt = from_compact_bytes(again)
    assert rebuilt.fingerprint() == compact.fingerprint()
    np.testing.assert_array_equal(_renders(rebuilt, clip, HELD_OUT), _renders(compact, clip, HELD_OUT))


@pytest.mark.parametrize("config", [
    CompactConfig(crop_neutral=False, sadm_mantissa_bits=10, mean_step=0.25),
    CompactConfig(jpeg_iterations=1),  # no JPEG fixed point in one round: planes fall back to PNG
    CompactConfig(basis_levels=0),  # the basis at every pixel
    CompactConfig(basis_levels=2, image_side=64),  # images halved twice (176 -> 44 pixels wide)
], ids=["uncropped-fine", "png-fallback", "full-basis", "small-images"])
def test_other_settings_are_idempotent_too(model, config):
    blob = to_compact_bytes(model, config)
    assert to_compact_bytes(from_compact_bytes(blob), config) == blob


def _coded_step(blob: bytes) -> float:
    """The basis step (grey levels) the head says the model was coded with."""
    return json.loads(zlib.decompress(split_sections(blob, "test")["head"]))["texture_step"]


def test_bytes_under_the_budget_go_to_a_finer_basis_step(model):
    """The default budget leaves this small model room for the finest step; a budget between the
    sizes at two steps takes the finer of them that fits; no budget keeps ``texture_step``."""
    sizes = {step: len(to_compact_bytes(model, CompactConfig(texture_step=step, max_bytes=None)))
             for step in (1.5, 2.0, 2.5, 2.75, 3.0)}
    assert sizes[1.5] > sizes[2.0] > sizes[3.0]  # finer costs bytes: the choice is a real one
    assert _coded_step(to_compact_bytes(model)) == 1.5
    assert _coded_step(to_compact_bytes(model, CompactConfig(max_bytes=None))) == 3.0
    between = to_compact_bytes(model, CompactConfig(max_bytes=sizes[2.0] + 1))
    assert _coded_step(between) == 2.0 and len(between) == sizes[2.0]
    # Too tight even for the coarsest: the images are halved, and what that frees goes to the basis.
    tight = to_compact_bytes(model, CompactConfig(max_bytes=sizes[3.0] - 1))
    head = json.loads(zlib.decompress(split_sections(tight, "test")["head"]))
    assert len(tight) <= sizes[3.0] - 1 and head["image_levels"] > 0 and head["texture_step"] < 3.0
    # The finer step is worth its bytes: the basis is nearer the trained one.
    full = model.texture.pca.basis
    errors = {}
    for step in (1.5, 3.0):
        coded = from_compact_bytes(to_compact_bytes(model, CompactConfig(texture_step=step, max_bytes=None)))
        errors[step] = float(((coded.texture.pca.basis - full) ** 2).sum())
    assert errors[1.5] < 0.5 * errors[3.0]


@pytest.mark.parametrize("step", [1.5, 2.0, 2.5, 2.75, 3.0])
def test_a_model_keeps_the_step_it_was_coded_with(model, step):
    """Coding a rebuilt model again, with or without a budget, gives the same bytes: the writer
    finds the step on whose grid the basis lies (coarsest first), not a finer one the budget would
    allow; a step 3 basis also lies on the step 1.5 grid, which the coarsest-first rule handles."""
    blob = to_compact_bytes(model, CompactConfig(texture_step=step, max_bytes=None))
    rebuilt = from_compact_bytes(blob)
    for config in (CompactConfig(), CompactConfig(max_bytes=None), CompactConfig(max_bytes=len(blob))):
        again = to_compact_bytes(rebuilt, config)
        assert _coded_step(again) == step
        assert again == blob


def test_the_step_ladder_is_checked_and_ordered():
    with pytest.raises(SadmError, match="finer texture steps"):
        to_compact_bytes(None, CompactConfig(finer_texture_steps=(float("nan"),)))
    assert CompactConfig().basis_steps() == (3.0, 2.75, 2.5, 2.0, 1.5)
    assert CompactConfig(texture_step=2.0).basis_steps() == (2.0, 1.5)  # steps not finer are ignored


def test_full_resolution_basis_keeps_every_pixel_within_half_a_step(model):
    full = model.texture.pca.basis
    small = from_compact_bytes(to_compact_bytes(model, CompactConfig(basis_levels=0))).texture.pca.basis
    steps = CompactConfig().texture_step / np.sqrt(model.texture.pca.eigenvalues)
    assert (np.abs(small - full) <= steps * 0.5 + 1e-6).all()


def test_halved_images_come_back_at_frame_size(model):
    config = CompactConfig(image_side=64)
    small = to_compact_bytes(model, config)
    rebuilt = from_compact_bytes(small)
    assert rebuilt.plate.shape == model.plate.shape and rebuilt.neutral_frame.shape == model.neutral_frame.shape
    assert len(small) < len(to_compact_bytes(model))
    # Blurrier, but the same scene.
    assert _psnr(rebuilt.plate[..., 0], model.plate[..., 0]) > 20.0


def test_linear_sadm_round_trips_too(linear_model):
    model = linear_model[0]
    blob = to_compact_bytes(model)
    rebuilt = from_compact_bytes(blob)
    assert rebuilt.sadm.kind == "linear" and to_compact_bytes(rebuilt) == blob


def test_section_sizes_add_up(blob):
    sizes = section_sizes(blob)
    assert sum(sizes.values()) == len(blob)
    assert {"head", "tbasis", "tmean", "sadm", "neutral", "plate"} <= set(sizes)


# -- size and fidelity ----------------------------------------------------------------------------


def test_size_is_far_below_the_float_model(model, blob):
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **model.decoder_arrays())
    assert len(blob) < buffer.tell() / 6
    assert len(blob) < 40_000


def test_renders_match_the_full_model(model, compact, clip):
    full, small = _renders(model, clip, HELD_OUT), _renders(compact, clip, HELD_OUT)
    assert _psnr(full, small) > 40.0
    assert _psnr(full[..., 0], small[..., 0]) > 40.0


def test_coarser_settings_give_smaller_models(model, blob):
    coarse = to_compact_bytes(model, CompactConfig(texture_step=8.0, finer_texture_steps=(), jpeg_luma=75,
                                                   jpeg_chroma=60))
    assert len(coarse) < len(blob)
    assert from_compact_bytes(coarse).texture.n_components == 10
    with pytest.raises(SadmError, match="power of two"):
        to_compact_bytes(model, CompactConfig(mean_step=0.3))


# -- damage ---------------------------------------------------------------------------------------


def _decode_or_error(data) -> FaceModel | None:
    """Decode; only SadmError may come out, and quickly."""
    started = time.perf_counter()
    try:
        return from_compact_bytes(data, "test")
    except SadmError as exc:
        message = str(exc)
        assert message.startswith("test: ") and "\n" not in message
        return None
    finally:
        assert time.perf_counter() - started < 5.0


def test_every_truncation_is_refused(blob):
    for cut in np.unique(np.linspace(0, len(blob) - 1, 50).astype(int)):
        with pytest.raises(SadmError):
            from_compact_bytes(blob[:cut])
        # ... also when the CRC is made to match, so the framing checks are exercised.
        if cut >= 11:
            assert _decode_or_error(_reseal(blob[:cut] + b"\0\0\0\0")) is None


def test_byte_flips_are_caught(blob):
    rng = np.random.default_rng(1)
    for pos in rng.integers(0, len(blob), 50):
        damaged = bytearray(blob)
        damaged[pos] ^= int(rng.integers(1, 256))
        with pytest.raises(SadmError):
            from_compact_bytes(bytes(damaged))


def test_byte_flips_behind_a_valid_crc_never_escape(blob):
    """With the CRC recomputed, damage reaches every parser: the result is a SadmError or a model
    that renders."""
    rng = np.random.default_rng(2)
    sizes = section_sizes(blob)
    head_end = 7 + sizes["head"]
    positions = np.concatenate([rng.integers(7, head_end, 12), rng.integers(head_end, len(blob) - 4, 28)])
    decoded = 0
    for pos in positions:
        damaged = bytearray(blob)
        damaged[pos] ^= int(rng.integers(1, 256))
        result = _decode_or_error(_reseal(damaged))
        if result is not None:
            decoded += 1
            result.render(result.neutral_pose, np.zeros(result.shape.n_components))
    assert decoded < len(positions)


def test_other_inputs_are_refused(blob):
    other = bytes([VERSION + 1])
    for bad in (b"", b"SADMcm", blob[:6] + other + blob[7:], b"PK\x03\x04" + blob[4:], bytes(len(blob))):
        with pytest.raises(SadmError):
            from_compact_bytes(bad)
    with pytest.raises(SadmError, match=f"version {VERSION + 1}"):
        from_compact_bytes(_reseal(blob[:6] + other + blob[7:]))
    with pytest.raises(SadmError, match="bytes"):
        from_compact_bytes("not bytes")  # type: ignore[arg-type]
    # A section length pointing far beyond the data.
    damaged = bytearray(blob)
    damaged[12:16] = struct.pack("<I", 0xFFFFFFF0)
    with pytest.raises(SadmError, match="overruns"):
        from_compact_bytes(_reseal(damaged))
    assert from_compact_bytes(bytearray(blob)).texture.n_components == 10
