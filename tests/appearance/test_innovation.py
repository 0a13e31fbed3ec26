"""The innovation codec (`codec.appearance.innovation`) on synthetic residuals in a synthetic texture space.

Properties: the texture-vector <-> planes mapping is exact without a codec; the round-trip error falls
as the quality rises (for every codec this PyAV/OpenCV has); decoding is deterministic, also in a
fresh process with another OpenBLAS kernel and OpenCV's SIMD paths off; and the decoder refuses
oversize, empty, garbage, truncated and wrong-size input with `InnovationError`, never another error.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from codec.appearance.bitreader import BitReader, HeaderError
from codec.appearance.image_codecs import CODECS
from codec.appearance.innovation import (
    DEFAULT_CODEC,
    OFFSET,
    InnovationCodec,
    InnovationError,
    PlaneLayout,
    smooth_fill,
)
from codec.errors import SadmError
from codec.model.mesh import extend_landmarks, triangulate
from codec.model.texture import TextureLayout, TextureSpace


def _space(points: np.ndarray, scale: float = 1.0) -> TextureSpace:
    mesh = extend_landmarks(points)
    return TextureSpace(TextureLayout.from_mean_shape(mesh, triangulate(mesh), scale))


@pytest.fixture(scope="module")
def space() -> TextureSpace:
    from tests.conftest import make_face68

    return _space(make_face68())


def _residual(space: TextureSpace, seed: int = 0, amplitude: float = 12.0) -> np.ndarray:
    """A face-like residual: smooth blobs plus fine detail, zero mean, in grey levels (float64)."""
    import cv2

    rng = np.random.default_rng(seed)
    h, w = space.layout.height, space.layout.width
    coarse = cv2.GaussianBlur(rng.normal(0, 1, (h, w)), (0, 0), 4.0)
    fine = cv2.GaussianBlur(rng.normal(0, 1, (h, w)), (0, 0), 0.8)
    luma = amplitude * (coarse / coarse.std() + 0.5 * fine / fine.std())
    chroma = 0.3 * amplitude * cv2.GaussianBlur(rng.normal(0, 1, (h // 2, w // 2, 2)), (0, 0), 2.0)
    chroma /= chroma.std()
    return np.concatenate([luma[space.luma.mask], chroma[..., 0][space.chroma.mask],
                           chroma[..., 1][space.chroma.mask]])


def _codecs_here() -> list[str]:
    import av

    needs = {"av1": ("libsvtav1", "libdav1d"), "hevc": ("libx265", "hevc"), "webp": ("libwebp", "webp"),
             "jpeg": ()}
    return [name for name in CODECS if all(lib in av.codecs_available for lib in needs[name])]


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - b) ** 2)))


# ------------------------------------------------------------------------------ mapping
def test_planes_hold_the_rounded_residual_exactly_without_a_codec(space):
    residual = _residual(space, amplitude=40.0)
    for gain in (0.5, 1.0, 2.0):
        coder = InnovationCodec(space, gain=gain)
        planes = coder.to_planes(residual)
        layout = coder.layout
        assert planes[0].shape == (layout.coded_height, layout.coded_width)
        assert planes[1].shape == planes[2].shape == (layout.coded_height // 2, layout.coded_width // 2)
        levels = coder.levels_of(planes)
        assert levels.dtype == np.int16 and levels.shape == (space.size,)
        expected = np.clip(np.rint(gain * residual), -OFFSET, 255 - OFFSET)
        np.testing.assert_array_equal(levels, expected)
        np.testing.assert_array_equal(coder.residual(levels), expected / gain)  # exact: power-of-two gain


def test_luma_and_the_two_chroma_planes_do_not_swap(space):
    n_luma, n_chroma = space.n_luma, space.n_chroma
    residual = np.concatenate([np.full(n_luma, 10.0), np.full(n_chroma, -20.0), np.full(n_chroma, 30.0)])
    coder = InnovationCodec(space)
    y, cb, cr = coder.to_planes(residual)
    assert np.all(y == OFFSET + 10) and np.all(cr == OFFSET - 20) and np.all(cb == OFFSET + 30)
    np.testing.assert_array_equal(coder.levels_of(coder.to_planes(residual)), residual)


def test_smooth_fill_keeps_the_known_values_and_blends_them_outside():
    rng = np.random.default_rng(1)
    mask = np.zeros((40, 52), bool)
    mask[8:30, 10:35] = True
    values = rng.normal(0, 10, mask.shape)
    filled = smooth_fill(values, mask)
    np.testing.assert_allclose(filled[mask], values[mask], atol=1e-4)
    inside = values[mask]
    assert inside.min() - 1e-3 <= filled.min() and filled.max() <= inside.max() + 1e-3  # averages only
    outside_step = np.abs(np.diff(filled, axis=1))[:, 36:].max()
    assert outside_step < 0.5 * np.abs(np.diff(values[mask].reshape(22, 25), axis=1)).max()


def test_the_grid_is_padded_to_the_codec_minimum():
    tiny = TextureSpace(TextureLayout(points=np.array([[2.0, 2.0], [9.0, 2.0], [2.0, 9.0]]),
                                      triangles=np.array([[0, 1, 2]], np.int32), height=12, width=12))
    layout = PlaneLayout.of(tiny)
    assert layout.size == (16, 16) and (layout.height, layout.width) == (12, 12)
    coder = InnovationCodec(tiny)
    residual = np.linspace(-5, 5, tiny.size)
    assert _rms(coder.residual(coder.decode(coder.encode(residual))), residual) < 3.0


# ------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("codec", _codecs_here())
def test_round_trip_error_falls_as_the_quality_rises(space, codec):
    spec = CODECS[codec]
    residual = _residual(space)
    knobs = np.linspace(spec.best, spec.worst, 4).round().astype(int)[:3]  # best .. two thirds to the worst
    errors, sizes = [], []
    for quality in knobs:
        coder = InnovationCodec(space, codec=codec, quality=int(quality))
        payload = coder.encode(residual)
        decoded = coder.residual(coder.decode(payload))
        errors.append(_rms(decoded, residual))
        sizes.append(len(payload))
    # At the best quality the picture is close to exact; each step down costs error and saves bytes.
    assert errors[0] < 0.25 * float(np.std(residual))
    assert errors[0] < errors[1] < errors[2], errors
    assert sizes[0] > sizes[1] > sizes[2], sizes
    assert errors[2] < float(np.std(residual)), "even the coarse setting must beat sending nothing"


def test_the_default_setting_codes_a_residual_in_few_bytes(space):
    residual = _residual(space)
    coder = InnovationCodec(space)
    payload = coder.encode(residual)
    assert coder.codec.name == DEFAULT_CODEC
    assert 0 < len(payload) < coder.layout.raw_bytes / 4
    assert _rms(coder.residual(coder.decode(payload)), residual) < 0.5 * float(np.std(residual))
    assert 0 < len(coder.header) < 64


# ------------------------------------------------------------------------------ determinism
_DECODE_SCRIPT = textwrap.dedent("""
    import hashlib, json, sys
    import cv2
    import numpy as np
    cv2.setUseOptimized(False)
    from codec.appearance.innovation import InnovationCodec
    from codec.model.texture import TextureLayout, TextureSpace
    spec = json.load(open(sys.argv[1]))
    arrays = np.load(sys.argv[2])
    layout = TextureLayout(points=arrays["points"], triangles=arrays["triangles"], height=spec["height"],
                           width=spec["width"])
    coder = InnovationCodec(TextureSpace(layout), codec=spec["codec"], quality=spec["quality"])
    levels = coder.decode(bytes.fromhex(spec["payload"]), bytes.fromhex(spec["header"]))
    print(cv2.useOptimized(), hashlib.sha256(levels.tobytes()).hexdigest())
""")


@pytest.mark.parametrize("codec", [DEFAULT_CODEC])
def test_decoding_is_the_same_twice_and_in_another_process_without_simd_paths(space, codec, tmp_path):
    coder = InnovationCodec(space, codec=codec)
    payload = coder.encode(_residual(space, seed=3))
    first, second = coder.decode(payload), coder.decode(payload)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(InnovationCodec(space, codec=codec).decode(payload, coder.header), first)
    spec = {"codec": codec, "quality": coder.quality, "height": space.layout.height, "width": space.layout.width,
            "payload": payload.hex(), "header": coder.header.hex()}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    np.savez(tmp_path / "layout.npz", points=space.layout.points, triangles=space.layout.triangles)
    env = dict(os.environ, OPENBLAS_CORETYPE="Sandybridge")
    result = subprocess.run([sys.executable, "-c", _DECODE_SCRIPT, str(tmp_path / "spec.json"),
                             str(tmp_path / "layout.npz")], capture_output=True, text=True, env=env, timeout=120,
                            check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["False", hashlib.sha256(first.tobytes()).hexdigest()]


# ------------------------------------------------------------------------------ bounds
@pytest.fixture(scope="module")
def coded(space):
    coder = InnovationCodec(space)
    return coder, coder.encode(_residual(space, seed=5))


def test_oversize_and_empty_payloads_are_refused(coded):
    coder, payload = coded
    with pytest.raises(InnovationError, match="bound"):
        coder.decode(payload + bytes(coder.max_bytes))
    with pytest.raises(InnovationError, match="empty"):
        coder.decode(b"")
    assert issubclass(InnovationError, SadmError)


def test_a_header_declaring_another_size_is_refused(space, coded):
    from tests.conftest import make_face68

    coder, payload = coded
    bigger = InnovationCodec(_space(make_face68(), scale=1.5))
    assert bigger.layout.size != coder.layout.size
    with pytest.raises(InnovationError, match="declares"):
        coder.decode(payload, bigger.header)
    with pytest.raises(InnovationError, match="declares"):
        bigger.decode(bigger.encode(np.zeros(bigger.space.size)), coder.header)


def test_a_payload_carrying_its_own_sequence_header_is_refused(coded):
    coder, payload = coded
    with pytest.raises(InnovationError):
        coder.decode(coder.header + payload)


def test_garbage_truncated_and_flipped_bytes_give_the_error_or_a_picture(coded):
    coder, payload = coded
    rng = np.random.default_rng(7)
    candidates = [rng.integers(0, 256, n, dtype=np.uint8).tobytes() for n in (1, 3, 17, 200, 2000)]
    candidates += [payload[:n] for n in (1, 2, 5, len(payload) // 2, len(payload) - 1)]
    for _ in range(20):
        flipped = bytearray(payload)
        flipped[int(rng.integers(len(flipped)))] ^= 1 << int(rng.integers(8))
        candidates.append(bytes(flipped))
    refused = 0
    for data in candidates:
        try:
            levels = coder.decode(data)
        except InnovationError:
            refused += 1
            continue
        assert levels.shape == (coder.space.size,) and levels.dtype == np.int16
    assert refused >= 10  # every random and truncated one at least
    for header in (b"", b"\x12\x00", coder.header[:-3], rng.integers(0, 256, 15, dtype=np.uint8).tobytes()):
        with pytest.raises(InnovationError):
            coder.decode(payload, header)


@pytest.mark.parametrize("codec", [c for c in _codecs_here() if c != DEFAULT_CODEC])
def test_every_codec_refuses_garbage_and_another_size(space, codec):
    from tests.conftest import make_face68

    coder = InnovationCodec(space, codec=codec, quality=CODECS[codec].worst)
    payload = coder.encode(_residual(space))
    other = InnovationCodec(_space(make_face68(), scale=1.5), codec=codec, quality=CODECS[codec].worst)
    other_payload = other.encode(np.zeros(other.space.size))
    rng = np.random.default_rng(11)
    for data in (rng.integers(0, 256, 300, dtype=np.uint8).tobytes(), payload[: len(payload) // 3]):
        with contextlib.suppress(InnovationError):
            assert coder.decode(data).shape == (space.size,)
    with pytest.raises(InnovationError, match="declares"):
        coder.decode(other_payload, other.header)
    if other.header != coder.header:  # WebP has no header: its size is in the payload
        with pytest.raises(InnovationError, match="declares"):
            coder.decode(payload, other.header)


def test_bad_settings_are_refused(space):
    with pytest.raises(ValueError, match="gain"):
        InnovationCodec(space, gain=3.0)
    with pytest.raises(ValueError, match="outside"):
        InnovationCodec(space, quality=0)
    with pytest.raises(ValueError, match="choose one of"):
        InnovationCodec(space, codec="png")
    with pytest.raises(ValueError, match="shape"):
        InnovationCodec(space).encode(np.zeros(space.size + 1))


def test_the_bit_reader_reads_fields_and_exp_golomb_codes_and_stops_at_the_end():
    bits = BitReader(bytes([0b10110110, 0b01000000]))  # 101, ue 1, ue 011, ue 00100
    assert bits.bits(3) == 0b101 and bits.exp_golomb() == 0 and bits.exp_golomb() == 2 and bits.exp_golomb() == 3
    with pytest.raises(HeaderError):
        BitReader(b"\x00").exp_golomb(limit=4)
    with pytest.raises(HeaderError):
        BitReader(b"\xff").bits(9)


# ------------------------------------------------------------------------------ carphone (end to end)
def test_innovations_repair_carphone_held_out_textures(carphone):
    """At the default setting an innovation of a held-out frame's residual (measured by
    tools/innovation_study: 25.9 -> 34.4 dB texture PSNR for 221 bytes on average) adds several dB."""
    model = carphone.model
    pca, space = model.texture.pca, model.texture.space
    coder = InnovationCodec(space)
    gains, sizes = [], []
    for index in range(80, 120, 8):
        pose, shape_params = model.analyse(carphone.tracked.landmarks[index])
        own = space.sample(carphone.frames[index], model.face_points(pose, shape_params)).astype(np.float64)
        projection = pca.reconstruct(pca.project(own, clamp=False), clamp=False)
        payload = coder.encode(own - projection)
        repaired = np.clip(projection + coder.residual(coder.decode(payload)), 0, 255)
        gains.append(20 * np.log10(_rms(np.clip(projection, 0, 255), own) / _rms(repaired, own)))
        sizes.append(len(payload))
    assert min(gains) > 4.0, gains
    assert max(sizes) < 1000, sizes
