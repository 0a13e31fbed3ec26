"""Principal component analysis with the clamping of paper Eq. 6, shared by shape and texture.

A `Pca` keeps the mean, an orthonormal basis (D, n) and the eigenvalues (variances, in squared data
units), so that parameters can be clamped to +-3 sqrt(lambda_i) before use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codec.errors import SadmError

CLAMP_SIGMAS = 3.0


@dataclass
class Pca:
    """``x = mean + basis @ b``; ``eigenvalues`` are the variances of b; ``total_variance`` of x."""

    mean: np.ndarray
    basis: np.ndarray
    eigenvalues: np.ndarray
    total_variance: float

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[1])

    @property
    def sigmas(self) -> np.ndarray:
        """Standard deviation of each parameter (sqrt of its eigenvalue)."""
        return np.sqrt(self.eigenvalues)

    @property
    def variance_kept(self) -> float:
        """Fraction of the training variance the kept components explain."""
        return float(self.eigenvalues.sum() / self.total_variance) if self.total_variance > 0 else 1.0

    def clamp(self, params: np.ndarray) -> np.ndarray:
        """Clamp parameters (..., n) to +-3 sqrt(lambda) (paper Eq. 6)."""
        limit = CLAMP_SIGMAS * self.sigmas
        return np.clip(params, -limit, limit)

    def project(self, x: np.ndarray, *, clamp: bool = True) -> np.ndarray:
        """Parameters (..., n) of data (..., D)."""
        params = (x - self.mean) @ self.basis
        return self.clamp(params) if clamp else params

    def reconstruct(self, params: np.ndarray, *, clamp: bool = True) -> np.ndarray:
        """Data (..., D) from parameters (..., n)."""
        if clamp:
            params = self.clamp(params)
        return self.mean + params @ self.basis.T


def fit_pca(
    data: np.ndarray, *, components: int | None = None, variance: float | None = None, what: str = "data"
) -> Pca:
    """PCA of ``data`` (M, D): keep ``components`` components, or enough to explain ``variance`` (0-1).

    With M samples at most M - 1 components carry variance; asking for more is an error that names
    the limit rather than padding the basis with noise.
    """
    m = data.shape[0]
    limit = min(m - 1, data.shape[1])
    if components is not None and variance is not None:
        raise SadmError(f"{what} model: give a component count or a variance fraction, not both")
    if components is not None and not 1 <= components <= limit:
        raise SadmError(
            f"{what} model: {components} components asked, but {m} training frames allow 1 to {limit}"
        )
    if variance is not None and not 0.0 < variance <= 1.0:
        raise SadmError(f"{what} model: variance fraction {variance} must be in (0, 1]")
    mean = data.mean(axis=0)
    centred = data - mean
    eigenvalues, basis_all = _principal_axes(centred)
    eigenvalues = eigenvalues / max(m - 1, 1)
    total = float(np.einsum("ij,ij->", centred, centred)) / max(m - 1, 1)
    if components is None:
        fraction = 0.98 if variance is None else variance
        cumulative = np.cumsum(eigenvalues) / total if total > 0 else np.ones_like(eigenvalues)
        components = int(min(limit, np.searchsorted(cumulative, fraction - 1e-12) + 1))
    if components > basis_all.shape[1]:
        raise SadmError(f"{what} model: {components} components asked, but the {m} training frames vary "
                        f"in only {basis_all.shape[1]} independent directions")
    basis = basis_all[:, :components].copy()
    # Fix each component's sign (largest |loading| positive) so training twice gives the same model.
    signs = np.sign(basis[np.abs(basis).argmax(axis=0), np.arange(components)])
    basis *= np.where(signs == 0, 1.0, signs)
    return Pca(mean=mean, basis=basis, eigenvalues=eigenvalues[:components].copy(), total_variance=total)


def _principal_axes(centred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared singular values (descending) and right singular vectors (D, k) of ``centred`` (M, D).

    Through the eigen-decomposition of the smaller Gram matrix, not an SVD of the data: a texture
    matrix is a few hundred frames by ~50,000 pixels, and `np.linalg.svd` of 120 x 53468 took 79-205 s
    on a 2-core AMD EPYC against about 2 s this way (issue 13). With M <= D the frames' Gram matrix
    ``X X^T`` (M, M) gives the left vectors U and the basis is ``X^T U / s``; with M > D (shapes:
    136 coordinates) the covariance ``X^T X`` (D, D) gives the basis directly. Squaring the matrix
    squares its condition number, which costs accuracy only in components whose variance is below
    about 1e-8 of the largest, far below anything a model keeps; below 1e-12 a direction is dropped.
    """
    m, d = centred.shape
    if m <= d:
        values, vectors = np.linalg.eigh(centred @ centred.T)
    else:
        values, vectors = np.linalg.eigh(centred.T @ centred)
    order = np.argsort(values)[::-1][: min(m - 1, d) if m > 1 else 1]
    values = np.maximum(values[order], 0.0)
    # Variances below 1e-12 of the largest are rounding noise of the squared matrix (its own
    # noise floor is about 1e-16 of the largest), not data.
    live = values > values[0] * 1e-12 if values.size and values[0] > 0 else np.zeros(len(values), bool)
    values = values[live]
    vectors = vectors[:, order[live]]
    if m <= d:
        vectors = (centred.T @ vectors) / np.sqrt(values)
    return values, vectors
