"""Small synthetic talking faces with known landmarks (no video, no tracking): a schematic face
(`tests.conftest.make_face68`) drawn as smooth shaded shapes whose mouth opens and closes while
the head moves, for tests that need a model whose texture depends on its shape."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np

from tests.conftest import make_face68

#: Lower-lip landmarks (outer 55-59, inner 65-67) that move down as the mouth opens.
LOWER_LIP = np.r_[55:60, 65:68]


def face_frames(count: int, *, seed: int = 0, size: tuple[int, int] = (200, 240),
                scale: float = 1.7) -> tuple[np.ndarray, np.ndarray]:
    """(count, H, W, 3) uint8 YCrCb frames and their (count, 68, 2) landmarks (pixels)."""
    rng = np.random.default_rng(seed)
    h, w = size
    base = make_face68() * scale
    ys, xs = np.mgrid[0:h, 0:w]
    background = (90 + 40 * xs / w + 20 * np.sin(ys / 9.0)).astype(np.float32)
    frames, marks = [], []
    for index in range(count):
        points = base.copy()
        opening = 3.0 * scale * (1 + np.sin(index * 0.9)) / 2
        points[LOWER_LIP, 1] += opening
        points[17:27, 1] -= 2.0 * scale * rng.random()  # brows raised
        points[48:68, 0] = points[48:68, 0].mean() + (points[48:68, 0] - points[48:68, 0].mean()) * (
            1 + 0.1 * rng.random())  # a wider mouth
        points += rng.normal(0.0, 0.2, points.shape)
        angle, zoom = rng.normal(0.0, 0.04), np.exp(rng.normal(0.0, 0.03))
        c, s = np.cos(angle) * zoom, np.sin(angle) * zoom
        points = points @ np.array([[c, s], [-s, c]]) + [w / 2, h / 2] + rng.normal(0.0, 3.0, 2)
        luma = background.copy()
        outline = np.concatenate([points[0:17], points[26:16:-1] - [0, 12 * scale]])
        _fill(luma, outline, 170)
        for eye in (points[36:42], points[42:48]):
            _fill(luma, eye, 50)
        for brow in (points[17:22], points[22:27]):
            cv2.polylines(luma, [np.round(brow * 16).astype(np.int32)], False, 80.0, 3, cv2.LINE_AA, 4)
        _fill(luma, points[48:60], 110)
        _fill(luma, points[60:68], 40 + 40 * (1 - opening / (3.0 * scale)))
        cv2.polylines(luma, [np.round(points[27:36] * 16).astype(np.int32)], False, 130.0, 2, cv2.LINE_AA, 4)
        luma = cv2.GaussianBlur(luma, (0, 0), 1.2) + rng.normal(0.0, 1.0, luma.shape)
        frame = np.full((h, w, 3), 128, np.uint8)
        frame[..., 0] = np.clip(luma + 0.5, 0, 255).astype(np.uint8)
        frame[..., 1] = np.clip(128 + (luma - 120) / 8, 0, 255).astype(np.uint8)
        frames.append(frame)
        marks.append(points)
    return np.stack(frames), np.stack(marks)


def _fill(image: np.ndarray, polygon: np.ndarray, value: float) -> None:
    cv2.fillPoly(image, [np.round(polygon * 16).astype(np.int32)], float(value), cv2.LINE_AA, 4)


def train_face_model(count: int = 30, seed: int = 0, **frame_options):
    """A `FaceModel` trained on `face_frames` (3 shape, 6 texture components, linear SADM)."""
    from codec.model.face_model import TrainConfig, train

    frames, marks = face_frames(count, seed=seed, **frame_options)
    model, _, _ = train(frames, marks, Fraction(30),
                        TrainConfig(shape_components=3, texture_components=6, regressor="linear"))
    return model, frames, marks
