"""The parameter vector layout `[pose | b_s | b_g]` (codec.parameters): one definition, both ends."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from codec.parameters import N_POSE, ParameterLayout, neutral_vector, parameter_vectors, split_vectors


def _model(n_shape: int = 3):
    """Only what the layout reads from a model: the shape component count and the neutral pose."""
    return SimpleNamespace(shape=SimpleNamespace(n_components=n_shape), neutral_pose=np.array([0.1, 0.2, 80.0, 60.0]))


def test_layout_slices_cover_the_vector_in_order():
    layout = ParameterLayout(n_shape=3, n_texture=2)
    vector = np.arange(layout.size, dtype=float)
    assert layout.size == N_POSE + 3 + 2
    assert vector[layout.pose].tolist() == [0, 1, 2, 3]
    assert vector[layout.shape].tolist() == [4, 5, 6]
    assert vector[layout.texture].tolist() == [7, 8]
    assert vector[layout.geometry].tolist() == [0, 1, 2, 3, 4, 5, 6]


def test_layout_for_width_counts_the_texture_values():
    model = _model(3)
    assert ParameterLayout.for_width(model, N_POSE + 3).n_texture == 0
    assert ParameterLayout.for_width(model, N_POSE + 3 + 5) == ParameterLayout(3, 5)


def test_split_inverts_join():
    model = _model(3)
    rng = np.random.default_rng(0)
    poses, shapes, textures = rng.normal(size=(6, 4)), rng.normal(size=(6, 3)), rng.normal(size=(6, 5))
    joined = parameter_vectors(model, poses, shapes, textures)
    back = split_vectors(model, joined, texture=True)
    for part, original in zip(back, (poses, shapes, textures), strict=True):
        np.testing.assert_array_equal(part, original)
    assert split_vectors(model, parameter_vectors(model, poses, shapes), texture=False)[2] is None


def test_neutral_vector_is_the_neutral_pose_then_zeros():
    model = _model(3)
    neutral = neutral_vector(model, n_texture=2)
    np.testing.assert_array_equal(neutral[ParameterLayout(3, 2).pose], model.neutral_pose)
    assert neutral.shape == (N_POSE + 3 + 2,) and not neutral[N_POSE:].any()
