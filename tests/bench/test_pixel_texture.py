"""Raw texture updating by pixels (`codec.bench.pixel_texture`): rendering, image round trips, byte account."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from codec.bench import pixel_texture as pt
from codec.errors import SadmError
from codec.metrics import clip_scores


@pytest.fixture(scope="module")
def small():
    """A small model (carphone 0:40, 10 texture components, linear SADM) and test frames 40:46."""
    from codec.model.face_model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video
    from codec.wire import WireModel

    train_clip = read_video(carphone_path(), "0:40")
    tracked = track_clip(train_clip.frames, float(train_clip.fps))
    model, _, _ = train(train_clip.frames, tracked.landmarks, train_clip.fps,
                        TrainConfig(regressor="linear", texture_components=10))
    test_clip = read_video(carphone_path(), "40:46")
    test_tracked = track_clip(test_clip.frames, float(test_clip.fps))
    return WireModel.of(model), test_clip, test_tracked


def test_render_texture_is_model_render_with_the_vector(small):
    wire, clip, tracked = small
    model = wire.model
    pose, shape = model.analyse(tracked.landmarks[0])
    predicted = model.texture_params(shape, pose)
    assert np.array_equal(pt.render_texture(model, pose, shape, model.texture.reconstruct(predicted)),
                          model.render(pose, shape))
    sent = model.texture.pca.project(model.texture.space.sample(clip.frames[0], model.face_points(pose, shape)))
    assert np.array_equal(pt.render_texture(model, pose, shape, model.texture.reconstruct(sent)),
                          model.render(pose, shape, sent))


def test_texture_image_round_trip(small):
    wire, clip, tracked = small
    model = wire.model
    space = model.texture.space
    pose, shape = model.analyse(tracked.landmarks[2])
    g = space.sample(clip.frames[2], model.face_points(pose, shape))
    image = pt.texture_image(model, g)
    assert image.shape == (space.layout.height, space.layout.width, 3) and image.dtype == np.uint8
    back = pt.texture_from_image(model, image)
    assert back.shape == g.shape
    # Luma is carried exactly (8-bit samples); chroma goes up and back down a 2x grid.
    assert np.abs(back[: space.n_luma] - g[: space.n_luma]).max() <= 1.0
    assert np.abs(back[space.n_luma :] - g[space.n_luma :]).mean() < 1.5
    with pytest.raises(SadmError):
        pt.texture_from_image(model, image[:-2])


@pytest.mark.parametrize("fmt", ["jpeg", "webp"])
def test_image_stream_rebuilds_the_exact_files(small, fmt):
    wire, clip, tracked = small
    model = wire.model
    rng = np.random.default_rng(1)
    images = [pt.texture_image(model, model.texture.space.sample(f, model.face_points(*model.analyse(lm))))
              for f, lm in zip(clip.frames, tracked.landmarks, strict=True)]
    images.append(rng.integers(0, 256, images[0].shape, dtype=np.uint8))  # noise: a large frame too
    stream = pt.encode_images(images, fmt, 30)
    # Every byte is accounted for: fixed fields + length prefixes, the shared part, the images.
    assert stream.framing_bytes + stream.header_bytes + int(stream.frame_bytes.sum()) == len(stream.data)
    assert stream.data[6] == pt.MODE_SHARED
    if fmt == "jpeg":
        assert 300 < stream.header_bytes < 1000  # the tables, sent once
    name, decoded = pt.decode_images(stream.data)
    assert name == fmt and len(decoded) == len(images)
    ext, flag = pt.FORMATS[fmt][1:]
    for image, got in zip(images, decoded, strict=True):
        ok, file = cv2.imencode(ext, image, [flag, 30])
        assert ok and np.array_equal(got, cv2.imdecode(file, cv2.IMREAD_COLOR))


def test_image_stream_rejects_damage(small):
    wire, _, _ = small
    image = pt.texture_image(wire.model, wire.model.texture.pca.mean.astype(np.float32))
    data = pt.encode_images([image, image], "jpeg", 50).data
    for bad in (b"nope", data[:4] + bytes([9]) + data[5:], data[:-5]):
        with pytest.raises(SadmError):
            pt.decode_images(bad)
    with pytest.raises(SadmError):
        pt.encode_images([image], "png", 50)


def test_clip_rate_grows_and_quality_improves_with_image_quality(small):
    wire, clip, tracked = small
    results = {}
    for quality in (5, 60):
        coded = pt.encode_clip(wire, clip.frames, tracked.landmarks, tracked.found, clip.fps, "jpeg", quality)
        frames = pt.decode_clip(wire, coded.shape_stream, coded.images.data)
        assert frames.shape == clip.frames.shape
        assert coded.total_bytes == len(coded.shape_stream) + len(coded.images.data)
        results[quality] = (coded.total_bytes, clip_scores(clip.frames, frames, tracked.landmarks)["face_psnr"].mean())
    assert results[60][0] > results[5][0]
    assert results[60][1] > results[5][1] + 2.0
    assert results[60][1] > 30.0  # the face's own pixels, only JPEG-coded and resampled
