"""The compact model container's constants and limits, and `CompactConfig` (the precision each part is
kept at): what the writer (`codec.model.compact_writer`) and the reader (`codec.model.compact_reader`) share.
The format itself is described in `codec.model.compact`."""

from __future__ import annotations

import lzma
import re
from dataclasses import dataclass

import numpy as np

from codec.errors import SadmError

MAGIC = b"SADMcm"
#: 3: canonical texture frame (issue 16): the basis at half the grid's resolution, images at a bounded one.
VERSION = 3
#: Largest compact model accepted (as the bitstream's largest embedded model).
MAX_BYTES = 16 * 1024 * 1024
MAX_HEAD_BYTES = 1 << 16
MAX_SECTIONS = 16
#: Largest frame / texture grid side, component count, array side and array element count.
MAX_FRAME_SIDE = 4096
MAX_GRID_SIDE = 1024
MAX_COMPONENTS = 255
MAX_ARRAY_SIDE = 1 << 20
MAX_ELEMENTS = 1 << 23
#: Most bytes the array sections may decompress to, all together (checked from the head before any
#: is decompressed; carphone's: about 0.3 MB).
MAX_ARRAY_BYTES = 64 << 20
MAX_SADM_MEMBERS = 8
#: Most halvings of the basis's resolution, and of the images'.
MAX_LEVELS = 3
#: The budget halves the images no further than this longest side, pixels.
MIN_IMAGE_SIDE = 160
#: Pixels kept around the head band's bounding box when the neutral frame is cropped.
NEUTRAL_MARGIN_PX = 8
#: Fraction bits of pixel coordinates (1/256 px).
PIXEL_BITS = 8
#: Everything stored in float16 must lie within this magnitude (float16 itself stops at 65504).
FLOAT16_LIMIT = 60000.0

_LZMA_DICT = 1 << 20
LZMA_ENCODE = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME, "dict_size": _LZMA_DICT}]
LZMA_DECODE = [{"id": lzma.FILTER_LZMA2, "dict_size": _LZMA_DICT}]
DTYPES = {"f2": "<f2", "f4": "<f4", "f8": "<f8", "i1": "|i1", "i2": "<i2", "i4": "<i4", "i8": "<i8",
           "u1": "|u1", "u2": "<u2", "p2": "<f2"}
ARRAY_NAME = re.compile(r"[a-z][a-z0-9_]{0,39}\Z")
SECTION_NAME = re.compile(rb"[a-z]{1,15}\Z")
ARRAY_SECTIONS = ("shape", "mesh", "sadm", "tmean", "tbasis")
#: The arrays each array section may hold (the ``sadm`` section: `SADM_ARRAY_NAME`); anything else is refused.
SECTION_ARRAYS = {
    "shape": {"shape_mean", "shape_basis", "shape_eigenvalues", "shape_total_variance", "texture_eigenvalues",
              "texture_total_variance"},
    "mesh": {"texture_points", "texture_triangles", "neutral_landmarks", "neutral_pose", "mesh_neutral_points",
             "mesh_band_reference", "mesh_border", "mesh_triangles", "mesh_head_triangles"},
    "tmean": {"texture_mean_residual"},
    "tbasis": {"texture_basis_step", "texture_basis_q"},  # q: the kept samples (`codec.model.compact_basis`)
}
#: SADM section arrays: the pose normalisation, the shared support-vector table, and member i's own
#: (``sadm<i>_<name>``, i < MAX_SADM_MEMBERS; which names each kind needs is checked when it is built).
SADM_ARRAY_NAME = re.compile(r"(sadm_pose_mean|sadm_pose_scale|sadm_support_table|sadm[0-7]_[a-z][a-z0-9_]*)\Z")
IMAGE_SECTIONS = ("neutral", "plate")
SECTIONS = ("head", *ARRAY_SECTIONS, *IMAGE_SECTIONS)
PLANE_JPEG, PLANE_PNG = 0, 1
#: Arrays each regressor kind stores (mlp: ``layers`` plus w<i>, b<i>).
KIND_ARRAYS = {"linear": {"weights"}, "poly2": {"weights", "bias"},
                "svr": {"support", "dual", "bias", "gamma"}, "krr": {"support", "dual", "bias", "gamma"}}


@dataclass(frozen=True)
class CompactConfig:
    """How coarsely to code the model (the decoder needs none of this: it reads what was used)."""

    #: Quantisation step of sigma_i * (basis vector i), in grey levels (all components alike).
    #: `tools.compact_bench` on carphone at the camera's scale (5/30, ensemble): 2 cost 39.6 kB and
    #: 0.06 dB of held-out face PSNR, 3 cost 35.5 kB and 0.19 dB. In the canonical frame (64 px
    #: between the eyes) on single_face 640x360, 3 instead of 2.5 saves 6.5 kB for 0.04 dB, which
    #: keeps the model within 64 kB (`tools.canonical_size`). This is the coarsest step: under a
    #: budget, a finer one of `finer_texture_steps` is taken where the model still fits.
    texture_step: float = 3.0
    #: Finer basis steps (grey levels, finest first) tried while the model stays within
    #: ``max_bytes`` at the images' resolution the rules give: the basis's quantisation is nearly all
    #: that compaction costs in face PSNR (on single_face 640x360 step 3 costs 0.20 dB of held-out
    #: SADM face PSNR against the float model, step 2 0.12), so bytes under the budget go there
    #: first. A model rebuilt from compact bytes keeps the step it was coded with (the coarsest of
    #: these and ``texture_step`` on whose grid its basis lies), so compaction stays a projection.
    #: Ignored without a budget; steps not below ``texture_step`` are ignored too.
    finer_texture_steps: tuple[float, ...] = (1.5, 2.0, 2.5, 2.75)
    #: Rounding step of the mean texture, grey levels (a power of two): its rounding error (variance
    #: step^2 / 12) is far below SADM's (about 30 grey levels^2); 2 instead of 1 saves 4.4 kB on
    #: single_face for 0.02 dB.
    mean_step: float = 2.0
    #: JPEG quality of the luma and of the chroma planes of the neutral frame and the plate.
    jpeg_luma: int = 90
    jpeg_chroma: int = 80
    #: Encode/decode rounds allowed to reach a JPEG fixed point before falling back to PNG.
    jpeg_iterations: int = 24
    #: Keep only the box around the head band of the neutral frame (all that the default ``layered``
    #: composition reads); outside it the decoded neutral frame is the plate.
    crop_neutral: bool = True
    #: Mantissa bits kept of the SADM arrays' float16 values (10: all of them).
    sadm_mantissa_bits: int = 6
    #: Halvings of the texture basis's resolution (`codec.model.compact_basis`; 0: every pixel).
    #: None: as many as the canonical grid is finer than the training faces (a power of two at
    #: least: texture pixels per camera pixel), so a small face's upsampled basis costs what its
    #: camera's pixels hold. A face at or above the grid's resolution keeps every pixel: halving its
    #: basis cost 0.4 dB of held-out face PSNR on single_face (`tools.canonical_size`).
    basis_levels: int | None = None
    #: Longest side, in pixels, the neutral frame and the plate are stored at: a larger frame's are
    #: halved until they fit, and doubled back by the receiver (`codec.model.compact_scale`).
    image_side: int = 400
    #: The compact model's budget, bytes (issue 16: 64 kB whatever the camera, read as 64 000 bytes, not
    #: 65 536, so that it holds however kB is read): while the model is
    #: larger, the images are halved again (down to `MIN_IMAGE_SIDE`), then the basis (when
    #: ``basis_levels`` is None). None: no budget. The budget is a target, not a guarantee: a model
    #: still larger at the coarsest resolutions is written as it is.
    max_bytes: int | None = 64_000

    def check(self) -> None:
        if not (np.isfinite(self.texture_step) and 0.0 < self.texture_step <= 1024.0):
            raise SadmError(f"compact model: texture step {self.texture_step} must be in (0, 1024]")
        if any(not (np.isfinite(step) and 0.0 < step <= 1024.0) for step in self.finer_texture_steps):
            raise SadmError(f"compact model: finer texture steps {self.finer_texture_steps} must be in (0, 1024]")
        mantissa, _ = np.frexp(self.mean_step)
        if not (np.isfinite(self.mean_step) and 2.0**-6 <= self.mean_step <= 16.0 and mantissa == 0.5):
            raise SadmError(f"compact model: mean step {self.mean_step} must be a power of two in [1/64, 16]")
        for name in ("jpeg_luma", "jpeg_chroma"):
            quality = getattr(self, name)
            if not (isinstance(quality, int) and 1 <= quality <= 100):
                raise SadmError(f"compact model: {name} {quality!r} must be an integer in 1..100")
        if not (isinstance(self.jpeg_iterations, int) and 1 <= self.jpeg_iterations <= 100):
            raise SadmError(f"compact model: jpeg_iterations {self.jpeg_iterations!r} must be in 1..100")
        if not (isinstance(self.sadm_mantissa_bits, int) and 1 <= self.sadm_mantissa_bits <= 10):
            raise SadmError(f"compact model: sadm_mantissa_bits {self.sadm_mantissa_bits!r} must be in 1..10")
        if self.basis_levels is not None and not (
                isinstance(self.basis_levels, int) and 0 <= self.basis_levels <= MAX_LEVELS):
            raise SadmError(f"compact model: basis_levels {self.basis_levels!r} must be in 0..{MAX_LEVELS}")
        if self.max_bytes is not None and not (isinstance(self.max_bytes, int) and self.max_bytes > 0):
            raise SadmError(f"compact model: max_bytes {self.max_bytes!r} must be a positive integer or None")
        if not (isinstance(self.image_side, int) and 16 <= self.image_side <= MAX_FRAME_SIDE):
            raise SadmError(f"compact model: image_side {self.image_side!r} must be in 16..{MAX_FRAME_SIDE}")

    def basis_steps(self) -> tuple[float, ...]:
        """The basis steps the writer may use, coarsest first: ``texture_step`` and the finer ones
        of ``finer_texture_steps`` (those not below it are ignored)."""
        finer = {float(step) for step in self.finer_texture_steps if step < self.texture_step}
        return tuple(sorted({float(self.texture_step), *finer}, reverse=True))
