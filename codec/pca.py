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
    # Economy SVD on the smaller side: the sample count is small (tens to hundreds of frames).
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    eigenvalues = singular**2 / max(m - 1, 1)
    total = float(eigenvalues.sum())
    if components is None:
        fraction = 0.98 if variance is None else variance
        cumulative = np.cumsum(eigenvalues) / total if total > 0 else np.ones_like(eigenvalues)
        components = int(min(limit, np.searchsorted(cumulative, fraction - 1e-12) + 1))
    basis = vt[:components].T.copy()
    # Fix each component's sign (largest |loading| positive) so training twice gives the same model.
    signs = np.sign(basis[np.abs(basis).argmax(axis=0), np.arange(components)])
    basis *= np.where(signs == 0, 1.0, signs)
    return Pca(mean=mean, basis=basis, eigenvalues=eigenvalues[:components].copy(), total_variance=total)
