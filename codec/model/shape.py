"""Shape model: generalised Procrustes alignment, pose, and PCA of the 68 landmarks (paper Eq. 1).

Every frame's landmarks are split into a pose — a similarity transform (scale, rotation, translation)
sent on its own — and a shape in the model's reference frame, ``s = s_mean + P_s b_s``. The reference
frame is in pixels: the mean shape is centred on the origin and scaled to the mean face size of the
training frames, so a pose scale of 1 means "as big as the average training face".

Pose vector convention (what travels in the bitstream): ``[log_scale, rotation_rad, tx_px, ty_px]``
with ``image_point = exp(log_scale) * R(rotation) @ reference_point + (tx, ty)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codec.errors import SadmError
from codec.model.pca import Pca, fit_pca

POSE_SIZE = 4


def similarity_fit(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares similarity mapping ``source`` (N, 2) onto ``target`` (N, 2) (Umeyama, no reflection).

    Returns the pose vector ``[log_scale, rotation, tx, ty]``.
    """
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    # For 2-D similarities the optimum has a closed form in complex numbers: b ~ z * a.
    za = a[:, 0] + 1j * a[:, 1]
    zb = b[:, 0] + 1j * b[:, 1]
    denom = float(np.vdot(za, za).real)
    if denom <= 0:
        raise ValueError("degenerate source shape (all points equal)")
    z = np.vdot(za, zb) / denom
    scale, angle = abs(z), float(np.angle(z))
    if scale <= 0:
        raise ValueError("degenerate target shape (all points equal)")
    rotated = scale * (mu_s[0] + 1j * mu_s[1]) * np.exp(1j * angle)
    t = (mu_t[0] + 1j * mu_t[1]) - rotated
    return np.array([np.log(scale), angle, t.real, t.imag])


def apply_pose(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Map reference-frame points (..., N, 2) to the image with pose ``[log_scale, rotation, tx, ty]``."""
    scale = np.exp(pose[0])
    c, s = np.cos(pose[1]) * scale, np.sin(pose[1]) * scale
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y + pose[2], s * x + c * y + pose[3]], axis=-1)


def invert_pose(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Map image points (N, 2) back to the reference frame (the inverse of `apply_pose`)."""
    scale = np.exp(-pose[0])
    c, s = np.cos(-pose[1]) * scale, np.sin(-pose[1]) * scale
    x, y = points[..., 0] - pose[2], points[..., 1] - pose[3]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def compose_pose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """Pose of ``apply_pose(apply_pose(p, inner), outer)``."""
    origin = apply_pose(np.array([[0.0, 0.0]]), inner)
    t = apply_pose(origin, outer)[0]
    return np.array([outer[0] + inner[0], outer[1] + inner[1], t[0], t[1]])


def generalized_procrustes(shapes: np.ndarray, iterations: int = 20, tol: float = 1e-10) -> np.ndarray:
    """Generalised Procrustes alignment of ``shapes`` (M, N, 2).

    Returns the mean shape (N, 2), centred on the origin, in pixels: scaled to the mean size (root
    mean square distance to the centroid) of the input shapes, rotated like the first shape.
    """
    centred = shapes - shapes.mean(axis=1, keepdims=True)
    sizes = np.sqrt((centred**2).sum(axis=(1, 2)) / shapes.shape[1])
    mean = centred[0] / sizes[0]
    for _ in range(iterations):
        aligned = np.stack([apply_pose(c, similarity_fit(c, mean)) for c in centred])
        new_mean = aligned.mean(axis=0)
        new_mean -= new_mean.mean(axis=0)
        # Keep the mean's size and orientation fixed (to the first frame's) so the iteration converges.
        new_mean = apply_pose(new_mean, similarity_fit(new_mean, mean))
        delta = float(np.abs(new_mean - mean).max())
        mean = new_mean
        if delta < tol:
            break
    rms = np.sqrt((mean**2).sum() / mean.shape[0])
    return mean * (sizes.mean() / rms)


@dataclass
class ShapeModel:
    """Mean shape (N, 2) in reference pixels and the PCA of aligned shapes (vectors of 2N values)."""

    mean: np.ndarray
    pca: Pca

    @property
    def n_components(self) -> int:
        return self.pca.n_components

    def pose_and_params(self, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split one frame's image landmarks (N, 2) into its pose (4,) and clamped b_s (n,).

        The pose is refined once against the model's own reconstruction, so that the part of the
        landmarks the few components cannot express does not bias the pose.
        """
        pose = similarity_fit(self.mean, landmarks)
        for _ in range(2):
            aligned = invert_pose(landmarks, pose)
            params = self.pca.project(aligned.reshape(-1), clamp=True)
            model_shape = self.reconstruct(params)
            pose = similarity_fit(model_shape, landmarks)
        aligned = invert_pose(landmarks, pose)
        return pose, self.pca.project(aligned.reshape(-1), clamp=True)

    def reconstruct(self, params: np.ndarray) -> np.ndarray:
        """Reference-frame shape (N, 2) from b_s (clamped to +-3 sqrt(lambda), paper Eq. 6)."""
        return self.pca.reconstruct(params, clamp=True).reshape(-1, 2)

    def to_image(self, pose: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Image landmarks (N, 2) in pixels for a pose and b_s."""
        return apply_pose(self.reconstruct(params), pose)


def fit_shape_model(
    landmarks: np.ndarray, *, components: int | None = None, variance: float | None = None
) -> tuple[ShapeModel, np.ndarray, np.ndarray]:
    """Build the shape model from training landmarks (M, N, 2) in image pixels.

    Returns the model, the poses (M, 4) and the shape parameters (M, n) of the training frames.
    """
    if landmarks.ndim != 3 or landmarks.shape[0] < 2:
        raise SadmError("shape model: need landmarks of at least two frames")
    mean = generalized_procrustes(landmarks)
    poses = np.stack([similarity_fit(mean, lm) for lm in landmarks])
    aligned = np.stack([invert_pose(lm, p) for lm, p in zip(landmarks, poses, strict=True)])
    pca = fit_pca(aligned.reshape(len(aligned), -1), components=components, variance=variance, what="shape")
    model = ShapeModel(mean=pca.mean.reshape(-1, 2), pca=pca)
    results = [model.pose_and_params(lm) for lm in landmarks]
    return model, np.stack([r[0] for r in results]), np.stack([r[1] for r in results])
