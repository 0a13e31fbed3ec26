"""The compact model's texture basis at a reduced resolution: each component's samples on every
``2**levels``-th pixel of the texture grid, doubled back by interpolation (`codec.model.compact_scale`)
at the receiver.

Why: a component is an image of the canonical texture grid (luma, then the Cr and Cb half grids);
what it holds, the texture's change with expression and pose, is smooth, while its pixel count,
and with it the quantised basis's bytes, grows with the square of the grid's side. Keeping one
sample in four costs little face PSNR and a quarter of the bytes (``python3 -m tools.canonical_size``).

Only the kept pixels inside the mesh are stored (in grid order); the receiver fills the rest of the
small grid from the nearest kept pixel inside, doubles it up to the grid, and keeps the mesh's
pixels. A kept pixel comes back exactly (doubling copies even pixels), so the writer, given a model
the reader built, stores the same numbers again: compaction stays a projection.
"""

from __future__ import annotations

import numpy as np

from codec.errors import SadmError
from codec.model.compact_scale import double
from codec.model.texture import TextureModel, TextureSpace, nearest_inside


def _planes(space: TextureSpace) -> list[np.ndarray]:
    """The three planes' masks, in texture-vector order: luma, Cr, Cb."""
    return [space.luma.mask, space.chroma.mask, space.chroma.mask]


def kept_count(space: TextureSpace, levels: int) -> int:
    """Samples stored per component."""
    step = 1 << levels
    return sum(int(mask[::step, ::step].sum()) for mask in _planes(space))


def keep(vectors: np.ndarray, space: TextureSpace, levels: int) -> np.ndarray:
    """The stored samples (n, `kept_count`) of texture vectors (n, size)."""
    step, out, start = 1 << levels, [], 0
    for mask in _planes(space):
        count = int(mask.sum())
        grid = np.zeros((len(vectors), *mask.shape), vectors.dtype)
        grid[:, mask] = vectors[:, start : start + count]
        out.append(grid[:, ::step, ::step][:, mask[::step, ::step]])
        start += count
    return np.concatenate(out, axis=1)


def restore(kept: np.ndarray, space: TextureSpace, levels: int) -> np.ndarray:
    """Texture vectors (n, size) float32 from stored samples (n, `kept_count`) float32."""
    step, out, start = 1 << levels, [], 0
    for mask in _planes(space):
        small = mask[::step, ::step]
        count = int(small.sum())
        if count == 0:
            raise SadmError("texture grid too small for its basis resolution")
        flat = np.zeros((len(kept), small.size), np.float32)
        flat[:, small.ravel()] = kept[:, start : start + count]
        grid = flat[:, nearest_inside(small)].reshape(len(kept), *small.shape)
        sizes = [mask.shape]
        for _ in range(levels):
            sizes.append(((sizes[-1][0] + 1) // 2, (sizes[-1][1] + 1) // 2))
        for h, w in reversed(sizes[:-1]):
            grid = double(grid, h, w)
        out.append(grid[:, mask])
        start += count
    return np.concatenate(out, axis=1)


def doubled_basis_levels(texture: TextureModel, most: int = 3) -> int:
    """The levels a basis rebuilt by `restore` was doubled by (0 for a trained one): the largest
    for which restoring its own kept samples gives it back exactly."""
    basis = np.asarray(texture.pca.basis).T.astype(np.float32)
    for levels in range(most, 0, -1):
        if np.array_equal(restore(keep(basis, texture.space, levels), texture.space, levels), basis):
            return levels
    return 0
