"""A small face model trained in well under a second on synthetic frames (no video, no tracking),
for tests of input handling that need a real model file but not a good one."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from tests.conftest import make_face68


def train_tiny_model(frames: int = 24, seed: int = 0):
    """A `FaceModel` (176x144, 5 shape and 5 texture components, linear SADM) trained on noise
    frames with jittered schematic landmarks."""
    from codec.model.face_model import TrainConfig, train

    rng = np.random.default_rng(seed)
    base = make_face68() * 0.6 + [88.0, 70.0]
    images = np.full((frames, 144, 176, 3), 128, np.uint8)
    images[..., 0] = rng.integers(60, 200, (frames, 144, 176), dtype=np.uint8)
    marks = np.stack([base + rng.normal(0.0, 1.0, base.shape) + rng.normal(0.0, 2.0, 2) for _ in range(frames)])
    model, _, _ = train(images, marks, Fraction(30), TrainConfig(texture_components=5, regressor="linear"))
    return model
