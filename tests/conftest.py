"""Shared fixtures for the face-model tests.

* ``face68``: a synthetic, face-like set of 68 landmarks (dlib order) with known geometry, for
  unit tests that need a plausible mesh without touching any video.
* ``carphone``: the carphone clip read once, tracked once and one model trained on frames 0:72
  (session scope: the end-to-end tests share it, so the expensive part runs once).

Every test that uses the carphone fixtures (directly or through another fixture) is marked ``e2e``
here, so ``python3 -m pytest -m "not e2e"`` is the fast subset of synthetic-data unit tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest


def _ellipse(centre, rx, ry, count, start=0.0, stop=2 * np.pi, endpoint=False):
    t = np.linspace(start, stop, count, endpoint=endpoint)
    return np.stack([centre[0] + rx * np.cos(t), centre[1] + ry * np.sin(t)], axis=1)


def make_face68() -> np.ndarray:
    """68 landmarks (x, y pixels, y down) of a schematic face centred near the origin, ~90 px tall."""
    jaw = _ellipse((0.0, -5.0), 40.0, 50.0, 17, np.pi, 0.0, endpoint=True)  # left ear -> chin (8) -> right
    brow_x = np.linspace(-32.0, -8.0, 5)
    left_brow = np.stack([brow_x, -20.0 - 4.0 * np.sin(np.linspace(0, np.pi, 5))], axis=1)
    right_brow = left_brow[::-1] * [-1.0, 1.0]
    bridge = np.stack([np.zeros(4), np.linspace(-15.0, 3.0, 4)], axis=1)
    nostrils = np.stack([np.linspace(-8.0, 8.0, 5), 8.0 + 1.5 * np.cos(np.linspace(-1.2, 1.2, 5))], axis=1)
    left_eye = _ellipse((-18.0, -10.0), 7.0, 3.0, 6, np.pi, -np.pi)
    right_eye = _ellipse((18.0, -10.0), 7.0, 3.0, 6, np.pi, -np.pi)
    mouth_outer = _ellipse((0.0, 25.0), 15.0, 6.0, 12, np.pi, -np.pi)
    mouth_inner = _ellipse((0.0, 25.0), 10.0, 3.0, 8, np.pi, -np.pi)
    points = np.concatenate([jaw, left_brow, right_brow, bridge, nostrils, left_eye, right_eye,
                             mouth_outer, mouth_inner])
    assert points.shape == (68, 2)
    # A tiny fixed jitter breaks the exact symmetries (co-circular points) of the construction.
    return points + np.random.default_rng(68).normal(0.0, 0.05, points.shape)


#: Fixtures that read and model the carphone clip: a test using any of them is end-to-end.
CARPHONE_FIXTURES = frozenset({"carphone", "wire", "values"})


def pytest_configure(config) -> None:
    # One BLAS thread, as every sadm command runs (see `codec.cli.main`): the products are small and
    # spinning OpenBLAS workers make them several times slower on a loaded machine. Tests that check
    # results across thread counts set them in a subprocess's environment, which this does not touch.
    from threadpoolctl import threadpool_limits

    config.sadm_blas_limit = threadpool_limits(limits=1, user_api="blas")


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if CARPHONE_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.e2e)


@pytest.fixture
def face68() -> np.ndarray:
    return make_face68()


@dataclass
class Carphone:
    """The carphone clip, its tracked landmarks, and one model trained on frames 0:72."""

    frames: np.ndarray
    fps: object
    path: str
    tracked: object
    model: object
    report: object
    training: object
    model_path: str

    TRAIN = slice(0, 72)
    TEST = slice(72, 120)


@pytest.fixture(scope="session")
def carphone(tmp_path_factory) -> Carphone:
    from codec.model.face_model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video

    path = carphone_path()
    clip = read_video(path)
    tracked = track_clip(clip.frames, float(clip.fps))
    model, report, training = train(clip.frames[Carphone.TRAIN], tracked.landmarks[Carphone.TRAIN], clip.fps,
                                    TrainConfig(), meta={"source": "carphone", "frames": "0:72"})
    model_path = str(tmp_path_factory.mktemp("carphone") / "carphone.npz")
    model.save(model_path)
    return Carphone(frames=clip.frames, fps=clip.fps, path=path, tracked=tracked, model=model, report=report,
                    training=training, model_path=model_path)


@pytest.fixture(scope="session")
def wire(carphone):
    """The carphone model's compact wire form: what a live stream sends and both ends render with."""
    from codec.wire import WireModel

    return WireModel.of(carphone.model)


@pytest.fixture(scope="session")
def values(carphone, wire):
    """Parameters of every carphone frame, as the live sender's tracker computes them."""
    from codec.encoder import analyse_frames

    t = carphone.tracked
    return analyse_frames(wire.model, carphone.frames, t.landmarks, t.found, texture=False)
