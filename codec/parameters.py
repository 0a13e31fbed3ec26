"""The parameter vector both ends of the codec agree on: ``[pose | b_s | b_g]`` per frame.

Why one module: the encoder builds these vectors, the bitstream codes them, the decoder, the
refiner and the live receiver take them apart again. The layout is written down here once:

* pose, `N_POSE` values ``[log_scale, rotation, tx, ty]`` (`codec.model.shape.apply_pose`; tx, ty in pixels);
* b_s, the model's shape components (`ShapeModel.n_components`), in units of the shape basis;
* b_g, the texture components, only when the texture layer is sent (``sadm encode --texture``).

How parameters become pixels is the model's (`FaceModel.render`); `render_parameters` only walks
the rows.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from codec.model.face_model import FaceModel

#: Pose values per frame: log scale, rotation (radians), translation x and y (pixels).
N_POSE = 4


@dataclass(frozen=True)
class ParameterLayout:
    """Where pose, b_s and b_g sit in a parameter vector of ``size`` values."""

    n_shape: int
    n_texture: int = 0

    @classmethod
    def of(cls, model: FaceModel, n_texture: int = 0) -> ParameterLayout:
        """The layout of ``model``'s vectors with ``n_texture`` texture values (0: no texture layer)."""
        return cls(model.shape.n_components, n_texture)

    @classmethod
    def for_width(cls, model: FaceModel, width: int) -> ParameterLayout:
        """The layout of ``model``'s vectors that are ``width`` values long (the rest after b_s is b_g)."""
        n_shape = model.shape.n_components
        return cls(n_shape, width - N_POSE - n_shape)

    @property
    def size(self) -> int:
        return N_POSE + self.n_shape + self.n_texture

    @property
    def pose(self) -> slice:
        return slice(0, N_POSE)

    @property
    def shape(self) -> slice:
        return slice(N_POSE, N_POSE + self.n_shape)

    @property
    def geometry(self) -> slice:
        """Pose and b_s together: what decides where the landmarks are."""
        return slice(0, N_POSE + self.n_shape)

    @property
    def texture(self) -> slice:
        return slice(N_POSE + self.n_shape, None)


def parameter_vectors(model: FaceModel, poses: np.ndarray, shape_params: np.ndarray,
                      texture_params: np.ndarray | None = None) -> np.ndarray:
    """Rows [pose, b_s(, b_g)] per frame: the (T, D) vectors the bitstream codes."""
    parts = [poses, shape_params] + ([texture_params] if texture_params is not None else [])
    return np.hstack(parts).astype(np.float64)


def split_vectors(model: FaceModel, values: np.ndarray,
                  texture: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Inverse of `parameter_vectors`: (poses, b_s, b_g or None)."""
    layout = ParameterLayout.of(model)
    return values[:, layout.pose], values[:, layout.shape], (values[:, layout.texture] if texture else None)


def neutral_vector(model: FaceModel, n_texture: int = 0) -> np.ndarray:
    """The parameter vector of the neutral frame: its pose, zero b_s (and zero b_g). What a
    receiver shows, and a sender codes, before the first face or the first received packet.

    It is also what the bitstream's vectors are relative to (both ends subtract / add it): intra
    frames then code how far the face is from where the neutral frame has it (a few steps), not the
    absolute pose (hundreds), and the stream needs no offsets of its own, since the receiver has the
    model and so the neutral pose."""
    layout = ParameterLayout.of(model, n_texture)
    return np.concatenate([model.neutral_pose, np.zeros(layout.size - N_POSE)])


def iter_rendered(model: FaceModel, values: np.ndarray, texture: bool) -> Iterator[np.ndarray]:
    """Decoded frames (H, W, 3) YCrCb, one at a time, from (T, D) reconstructed parameter vectors."""
    poses, shape, tex = split_vectors(model, values, texture)
    for i in range(len(values)):
        yield model.render(poses[i], shape[i], None if tex is None else tex[i])


def render_parameters(model: FaceModel, values: np.ndarray, texture: bool) -> np.ndarray:
    """Decoded frames (T, H, W, 3) YCrCb from (T, D) reconstructed parameter vectors."""
    return np.stack(list(iter_rendered(model, values, texture)))
