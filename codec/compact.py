"""The compact on-the-wire form of a trained `FaceModel` (what ``--embed-model`` puts in a stream).

The float model file is ~0.4-0.75 MB, nearly all of it the texture basis (n x ~5000 float32) and
two raw frames. A decoder needs far less precision than that; the compact form (carphone, 5/30
components, ensemble SADM: ~40 kB; see ``python3 -m tools.compact_bench``) keeps:

* texture basis -- component i scaled by sigma_i = sqrt(lambda_i) (its typical contribution, in
  grey levels) and quantised with one uniform step (``texture_step`` grey levels) for all
  components: the step on the unit basis vector is ``texture_step / sigma_i``, so bits go where the
  variance is (reverse water-filling; low-variance components end up mostly zeros); the smallest
  int type that holds them, lzma;
* texture mean -- rounded to ``mean_step`` grey levels, coded in its reference-grid layout with
  the LOCO-I / JPEG-LS median predictor (MED), residuals lzma;
* background plate -- each YCrCb plane as a greyscale baseline JPEG (no colour conversion), luma
  at ``jpeg_luma``, chroma at ``jpeg_chroma`` quality;
* neutral frame -- likewise, but only the box around its head band (``crop_neutral``): the
  ``layered`` composition reads nothing else of it; outside the box the decoded neutral frame is
  the plate (so the ``warp`` / ``static`` backgrounds show the plate's scenery there);
* SADM arrays -- float16 with ``sadm_mantissa_bits`` of the 10 mantissa bits kept, stored as two
  byte planes (float32 where float16 cannot hold them); the kernel expansions' support vectors
  (training inputs, shared by SVR and KRR in an ensemble) stored once, as a row table plus
  per-member row indices;
* shape model and mesh/landmark points -- int16 fixed point with the finest power-of-two step that
  fits (pixel coordinates at most 1/256 px); eigenvalues and the pose float32; triangles uint8 /
  uint16; scalars float64.

Training parameters (``train_*``) are left out: a decoder does not need them.

Compaction is a projection: ``compact_model(m)`` = ``from_compact_bytes(to_compact_bytes(m))``, and
``to_compact_bytes(compact_model(m)) == to_compact_bytes(m)`` byte for byte. Every quantiser is
chosen so that re-quantising its own output gives the same integers (steps depend only on values
that are themselves stored exactly), and each JPEG plane is iterated to a fixed point of
encode/decode (``decode(encode(x)) == x``; a plane that does not reach one within
``jpeg_iterations`` is stored losslessly as PNG). So a sender that encodes with the compacted model
and a receiver that rebuilds it from the bytes hold the same model, and a fingerprint over either
(arrays or bytes) is stable. The encoder uses only exactly rounded arithmetic (elementwise numpy,
integer codecs), so the bytes do not depend on the machine -- only on the zlib, liblzma and
libjpeg builds (a different build may code the same model into different, equally valid bytes).

Container (all integers little-endian)::

    6   magic  b"SADMcm"
    1   version (1)
    then sections, head first (written as head shape mesh sadm tmean tbasis neutral plate), each:
    1   name length n (1..15), n bytes ASCII name
    4   payload length
    ..  payload
    4   CRC-32 (zlib) of everything before it

``head`` is deflated UTF-8 JSON: fps, meta, frame size, texture grid, component counts, the coding
parameters, the SADM member kinds, the neutral frame's box, and for every array section the list
of its arrays (name, dtype, shape[, fixed-point exponent]), so each section's decompressed size is
known -- and bounded -- before it is decompressed. Array sections (``shape``, ``mesh``, ``sadm``,
``tmean``, ``tbasis``) are raw LZMA2 (1 MiB dictionary) of the arrays' bytes in that order. Image
sections (``neutral``, ``plate``) hold three planes (Y, Cr, Cb), each ``1`` kind (0 JPEG, 1 PNG)
``4`` length and the image bytes; the image header's size is checked before anything is decoded.

Any damage -- truncation, bad lengths, a CRC mismatch, inconsistent arrays, an array no section
holds (`SECTION_ARRAYS`) -- raises `SadmError` with a one-line message; nothing is allocated beyond
the bounds the header allows, and all array sections together decompress to at most
``MAX_ARRAY_BYTES``, checked from the head before any is decompressed. A model that
decodes has been rendered once (neutral pose) before it is returned.
"""

from __future__ import annotations

import json
import lzma
import re
import struct
import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from codec.errors import SadmError
from codec.mesh import N_RING
from codec.model import MODEL_FORMAT, MODEL_VERSION, FaceModel
from codec.sadm import REGRESSORS, valid_pose_terms
from codec.texture import TextureLayout, TextureSpace

MAGIC = b"SADMcm"
VERSION = 2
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
#: Pixels kept around the head band's bounding box when the neutral frame is cropped.
NEUTRAL_MARGIN_PX = 8
#: Fraction bits of pixel coordinates (1/256 px).
PIXEL_BITS = 8
#: Everything stored in float16 must lie within this magnitude (float16 itself stops at 65504).
FLOAT16_LIMIT = 60000.0

_LZMA_DICT = 1 << 20
_LZMA_ENCODE = [{"id": lzma.FILTER_LZMA2, "preset": 9 | lzma.PRESET_EXTREME, "dict_size": _LZMA_DICT}]
_LZMA_DECODE = [{"id": lzma.FILTER_LZMA2, "dict_size": _LZMA_DICT}]
_DTYPES = {"f2": "<f2", "f4": "<f4", "f8": "<f8", "i1": "|i1", "i2": "<i2", "i4": "<i4", "i8": "<i8",
           "u1": "|u1", "u2": "<u2", "p2": "<f2"}
_NAME = re.compile(r"[a-z][a-z0-9_]{0,39}\Z")
_SECTION_NAME = re.compile(rb"[a-z]{1,15}\Z")
ARRAY_SECTIONS = ("shape", "mesh", "sadm", "tmean", "tbasis")
#: The arrays each array section may hold (the ``sadm`` section: `_SADM_ARRAY`); anything else is refused.
SECTION_ARRAYS = {
    "shape": {"shape_mean", "shape_basis", "shape_eigenvalues", "shape_total_variance", "texture_eigenvalues",
              "texture_total_variance"},
    "mesh": {"texture_points", "texture_triangles", "neutral_landmarks", "neutral_pose", "mesh_neutral_points",
             "mesh_band_reference", "mesh_border", "mesh_triangles", "mesh_head_triangles"},
    "tmean": {"texture_mean_residual"},
    "tbasis": {"texture_basis_step", "texture_basis_q"},
}
#: SADM section arrays: the pose normalisation, the shared support-vector table, and member i's own
#: (``sadm<i>_<name>``, i < MAX_SADM_MEMBERS; which names each kind needs is checked when it is built).
_SADM_ARRAY = re.compile(r"(sadm_pose_mean|sadm_pose_scale|sadm_support_table|sadm[0-7]_[a-z][a-z0-9_]*)\Z")
IMAGE_SECTIONS = ("neutral", "plate")
SECTIONS = ("head", *ARRAY_SECTIONS, *IMAGE_SECTIONS)
_PLANE_JPEG, _PLANE_PNG = 0, 1
#: Arrays each regressor kind stores (mlp: ``layers`` plus w<i>, b<i>).
_KIND_ARRAYS = {"linear": {"weights"}, "poly2": {"weights", "bias"},
                "svr": {"support", "dual", "bias", "gamma"}, "krr": {"support", "dual", "bias", "gamma"}}


@dataclass(frozen=True)
class CompactConfig:
    """How coarsely to code the model (the decoder needs none of this: it reads what was used)."""

    #: Quantisation step of sigma_i * (basis vector i), in grey levels (all components alike).
    #: `tools.compact_bench` on carphone (5/30, ensemble): 2 costs 39.6 kB and 0.06 dB of held-out
    #: face PSNR, 3 costs 35.5 kB and 0.19 dB (SADM's sharper faces show the basis's coarseness).
    texture_step: float = 2.0
    #: Rounding step of the mean texture, grey levels (a power of two).
    mean_step: float = 1.0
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

    def check(self) -> None:
        if not (np.isfinite(self.texture_step) and 0.0 < self.texture_step <= 1024.0):
            raise SadmError(f"compact model: texture step {self.texture_step} must be in (0, 1024]")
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


# ----------------------------------------------------------------------------------------------
# Public API


def to_compact_bytes(model: FaceModel, config: CompactConfig | None = None) -> bytes:
    """The model's compact form (see the module docstring); deterministic."""
    config = config or CompactConfig()
    config.check()
    return _Encoder(model, config).encode()


def from_compact_bytes(data: bytes, where: str = "stream") -> FaceModel:
    """Rebuild a model from `to_compact_bytes` output; any damage raises `SadmError`."""
    try:
        return _decode(data, where)
    except SadmError:
        raise
    except (ValueError, TypeError, IndexError, KeyError, ArithmeticError, struct.error, lzma.LZMAError,
            zlib.error, cv2.error, np.linalg.LinAlgError, MemoryError, RecursionError) as exc:
        kind = "cv2.error" if isinstance(exc, cv2.error) else type(exc).__name__
        raise SadmError(f"{where}: damaged compact model ({kind})") from None


def compact_model(model: FaceModel, config: CompactConfig | None = None) -> FaceModel:
    """``from_compact_bytes(to_compact_bytes(model))``: the model both ends of a stream use."""
    return from_compact_bytes(to_compact_bytes(model, config), "compact model")


def section_sizes(data: bytes, where: str = "stream") -> dict[str, int]:
    """Bytes per section (payload plus its name/length framing); ``container`` is magic, version, CRC."""
    sections = _split(_as_bytes(data, where), where)
    sizes = {name: len(payload) + 1 + len(name) + 4 for name, payload in sections.items()}
    sizes["container"] = len(MAGIC) + 1 + 4
    return sizes


# ----------------------------------------------------------------------------------------------
# Encoder


class _Encoder:
    def __init__(self, model: FaceModel, config: CompactConfig):
        self.model = model
        self.config = config
        self.head: dict = {}
        self.payloads: dict[str, bytes] = {}

    def encode(self) -> bytes:
        m, cfg = self.model, self.config
        layout = m.texture.space.layout
        if m.texture.n_components > MAX_COMPONENTS or m.shape.n_components > MAX_COMPONENTS:
            raise SadmError(f"compact model: at most {MAX_COMPONENTS} components per model")
        if max(m.width, m.height) > MAX_FRAME_SIDE or max(layout.width, layout.height) > MAX_GRID_SIDE:
            raise SadmError(f"compact model: frames up to {MAX_FRAME_SIDE} and texture grids up to "
                            f"{MAX_GRID_SIDE} pixels a side")
        self.head = {
            "fps": [m.fps.numerator, m.fps.denominator],
            "meta": m.meta,
            "frame": [m.height, m.width],
            "grid": [layout.height, layout.width],
            "texture_size": int(m.texture.space.size),
            "n_shape": m.shape.n_components,
            "n_texture": m.texture.n_components,
            "texture_step": float(cfg.texture_step),
            "mean_step": float(cfg.mean_step),
            "jpeg": [cfg.jpeg_luma, cfg.jpeg_chroma],
            "sadm": {"kinds": [member.kind for member in m.sadm.members], "pose": m.sadm.uses_pose,
                     "pose_terms": list(m.sadm.pose_terms)},
            "arrays": {},
        }
        self._arrays("shape", self._shape_arrays())
        self._arrays("mesh", self._mesh_arrays())
        self._arrays("sadm", self._sadm_arrays())
        self._arrays("tmean", self._mean_arrays())
        self._arrays("tbasis", self._basis_arrays())
        luma, chroma = cfg.jpeg_luma, cfg.jpeg_chroma
        x0, y0, x1, y1 = box = self._neutral_box() if cfg.crop_neutral else [0, 0, m.width, m.height]
        self.head["neutral_box"] = box
        self.payloads["neutral"] = _encode_image(m.neutral_frame[y0:y1, x0:x1], luma, chroma, cfg.jpeg_iterations)
        self.payloads["plate"] = _encode_image(m.plate, luma, chroma, cfg.jpeg_iterations)
        try:
            head = json.dumps(self.head, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        except (TypeError, ValueError) as exc:
            raise SadmError(f"compact model: the model's meta is not plain JSON ({exc})") from None
        if len(head) > MAX_HEAD_BYTES:
            raise SadmError(f"compact model: header of {len(head)} bytes (meta too large?)")
        head = zlib.compress(head, 9)
        out = bytearray(MAGIC) + bytes([VERSION])
        for name in SECTIONS:
            payload = head if name == "head" else self.payloads[name]
            out += bytes([len(name)]) + name.encode() + struct.pack("<I", len(payload)) + payload
        out += struct.pack("<I", zlib.crc32(out) & 0xFFFFFFFF)
        return bytes(out)

    def _neutral_box(self) -> list[int]:
        """[x0, y0, x1, y1]: the head band's bounding box in the neutral frame plus a margin, on the
        8-pixel JPEG block grid. Computed from the STORED (fixed-point) band points, so that coding the
        compacted model again gives the same box."""
        m = self.model
        points = _fixed(m.frame_mesh.neutral_points, PIXEL_BITS).values()[N_RING : 2 * N_RING]
        low = np.floor((points.min(axis=0) - NEUTRAL_MARGIN_PX) / 8).astype(int) * 8
        high = np.ceil((points.max(axis=0) + NEUTRAL_MARGIN_PX) / 8).astype(int) * 8
        x0, y0 = max(int(low[0]), 0), max(int(low[1]), 0)
        x1, y1 = min(int(high[0]), m.width), min(int(high[1]), m.height)
        return [x0, y0, x1, y1] if x1 > x0 and y1 > y0 else [0, 0, m.width, m.height]

    def _arrays(self, section: str, arrays: list[tuple[str, np.ndarray | _Fixed]]) -> None:
        spec, blob = [], bytearray()
        codes = {np.dtype(v): k for k, v in _DTYPES.items() if k != "p2"}
        for name, value in arrays:
            extra = []
            if isinstance(value, _Planar16):
                bits = value.bits.astype("<u2")
                spec.append([name, "p2", list(bits.shape)])
                blob += (bits >> 8).astype(np.uint8).tobytes() + (bits & 0xFF).astype(np.uint8).tobytes()
                continue
            if isinstance(value, _Fixed):
                value, extra = value.q, [value.exponent]
            value = np.asarray(value)
            if value.dtype.byteorder == ">":
                value = value.astype(value.dtype.newbyteorder("<"))
            spec.append([name, codes[value.dtype], list(value.shape), *extra])
            blob += value.tobytes()
        self.head["arrays"][section] = spec
        self.payloads[section] = lzma.compress(bytes(blob), format=lzma.FORMAT_RAW, filters=_LZMA_ENCODE)

    def _shape_arrays(self) -> list[tuple[str, np.ndarray]]:
        shape, texture = self.model.shape.pca, self.model.texture.pca
        return [("shape_mean", _fixed(shape.mean, PIXEL_BITS)), ("shape_basis", _fixed(shape.basis)),
                ("shape_eigenvalues", _f4(shape.eigenvalues)),
                ("shape_total_variance", np.array(shape.total_variance, "<f8")),
                ("texture_eigenvalues", _f4(texture.eigenvalues)),
                ("texture_total_variance", np.array(texture.total_variance, "<f8"))]

    def _mesh_arrays(self) -> list[tuple[str, np.ndarray]]:
        m = self.model
        layout = m.texture.space.layout
        points: np.ndarray | _Fixed = _fixed(layout.points, PIXEL_BITS)
        # Fixed-point points unless that moves a pixel in or out of the mesh (the basis is per pixel).
        rebuilt = TextureSpace(TextureLayout(points.values(), layout.triangles, layout.height, layout.width))
        space = m.texture.space
        if not (np.array_equal(rebuilt.luma.mask, space.luma.mask)
                and np.array_equal(rebuilt.chroma.mask, space.chroma.mask)):
            points = np.asarray(layout.points, "<f8")
        mesh = m.frame_mesh
        return [("texture_points", points), ("texture_triangles", _index(layout.triangles)),
                ("neutral_landmarks", _fixed(m.neutral_landmarks, PIXEL_BITS)), ("neutral_pose", _f4(m.neutral_pose)),
                ("mesh_neutral_points", _fixed(mesh.neutral_points, PIXEL_BITS)),
                ("mesh_band_reference", _fixed(mesh.band_reference, PIXEL_BITS)),
                ("mesh_border", _fixed(mesh.border, PIXEL_BITS)), ("mesh_triangles", _index(mesh.triangles)),
                ("mesh_head_triangles", _index(mesh.head_triangles))]

    def _sadm_arrays(self) -> list[tuple[str, np.ndarray]]:
        sadm = self.model.sadm
        if not 1 <= len(sadm.members) <= MAX_SADM_MEMBERS:
            raise SadmError(f"compact model: {len(sadm.members)} SADM members")
        out: list[tuple[str, np.ndarray]] = []
        if sadm.uses_pose:
            out += [("sadm_pose_mean", _f4(sadm.pose_mean)), ("sadm_pose_scale", _f4(sadm.pose_scale))]
        bits = self.config.sadm_mantissa_bits
        table: list[bytes] = []
        rows: dict[bytes, int] = {}
        supports: list[tuple[int, np.ndarray]] = []
        for i, member in enumerate(sadm.members):
            for key in sorted(member.arrays):
                value = np.asarray(member.arrays[key])
                if key == "support" and value.ndim == 2:
                    support = _half_or_single(value, bits)
                    if isinstance(support, _Planar16):
                        supports.append((i, support.bits))
                        continue
                out.append((f"sadm{i}_{key}", _sadm_value(value, bits)))
        if supports:
            # Kernel members' support vectors are training inputs: store each distinct one once.
            width = supports[0][1].shape[1]
            if any(s.shape[1] != width for _, s in supports):
                raise SadmError("compact model: SADM support vectors of different lengths")
            for i, support in supports:
                index = []
                for row in support:
                    key = row.tobytes()
                    if key not in rows:
                        rows[key] = len(table)
                        table.append(key)
                    index.append(rows[key])
                out.append((f"sadm{i}_support_index", _index(np.array(index, np.int64))))
            joined = np.frombuffer(b"".join(table), np.uint16).reshape(len(table), width)
            out.append(("sadm_support_table", _Planar16(joined)))
        return out

    def _mean_arrays(self) -> list[tuple[str, np.ndarray]]:
        space = self.model.texture.space
        step = self.config.mean_step
        values = np.asarray(self.model.texture.pca.mean, np.float64) / step
        if not np.isfinite(values).all() or np.abs(values).max(initial=0.0) > 8191:
            raise SadmError("compact model: texture mean out of range")
        residuals = _med_encode(np.rint(values).astype(np.int64), _texture_masks(space))
        return [("texture_mean_residual", _smallest_int(residuals))]

    def _basis_arrays(self) -> list[tuple[str, np.ndarray]]:
        texture = self.model.texture
        steps = _basis_steps(_f4(texture.pca.eigenvalues), self.config.texture_step)
        q = np.rint(np.asarray(texture.pca.basis, np.float64).T / steps.astype(np.float64)[:, None])
        if not np.isfinite(q).all() or np.abs(q).max(initial=0.0) > 2**30:
            raise SadmError("compact model: texture basis out of range")
        return [("texture_basis_step", steps), ("texture_basis_q", _smallest_int(q.astype(np.int64)))]


@dataclass
class _Fixed:
    """int16 values ``q`` standing for ``q * 2**-exponent``."""

    q: np.ndarray
    exponent: int

    def values(self) -> np.ndarray:
        return np.ldexp(self.q.astype(np.float64), -self.exponent)


def _fixed(value: np.ndarray, max_exponent: int = 30) -> _Fixed:
    """Fixed point in int16 with the finest power-of-two step (at most ``max_exponent`` fraction bits)
    that holds the largest magnitude. Re-quantising the result picks the same step and integers."""
    value = np.asarray(value, np.float64)
    if not np.isfinite(value).all():
        raise SadmError("compact model: the model holds non-finite values")
    largest = float(np.abs(value).max(initial=0.0))
    exponent = max_exponent
    while exponent > -16 and largest * 2.0**exponent > 32767:
        exponent -= 1
    if largest * 2.0**exponent > 32767:
        raise SadmError("compact model: coordinates out of range")
    return _Fixed(np.rint(np.ldexp(value, exponent)).astype("<i2"), exponent)


def _f4(value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, np.float64)
    if not np.isfinite(value).all():
        raise SadmError("compact model: the model holds non-finite values")
    return value.astype("<f4")


def _basis_steps(eigenvalues32: np.ndarray, texture_step: float) -> np.ndarray:
    """Per-component steps on the unit basis vectors (float32): texture_step / sigma_i."""
    sigmas = np.sqrt(np.maximum(eigenvalues32.astype(np.float64), 0.0))
    return (texture_step / np.maximum(sigmas, 1e-6)).astype("<f4")


@dataclass
class _Planar16:
    """float16 bit patterns, stored as two byte planes (high bytes, then low bytes: the high bytes --
    sign, exponent, top of the mantissa -- compress well once apart from the noisy low ones)."""

    bits: np.ndarray  # uint16


def _round_mantissa(bits: np.ndarray, keep: int) -> np.ndarray:
    """float16 bit patterns rounded (to nearest, ties to even) to ``keep`` of their 10 mantissa bits;
    rounding an already rounded pattern changes nothing."""
    drop = 10 - keep
    if drop <= 0:
        return bits
    wide = bits.astype(np.uint32)
    magnitude, sign = wide & 0x7FFF, wide & 0x8000
    magnitude = ((magnitude + (1 << (drop - 1)) - 1 + ((magnitude >> drop) & 1)) >> drop) << drop
    return (sign | magnitude).astype(np.uint16)


def _half_or_single(value: np.ndarray, mantissa_bits: int = 10) -> _Planar16 | np.ndarray:
    """float16 (mantissa rounded) if every value fits, else float32. Decided on the rounded values,
    so that coding the result again decides alike."""
    single = np.asarray(value, np.float64).astype(np.float32)
    if not np.isfinite(single).all():
        raise SadmError("compact model: SADM holds non-finite values")
    with np.errstate(over="ignore"):
        bits = _round_mantissa(single.astype(np.float16).view(np.uint16), mantissa_bits)
    half = bits.view(np.float16)
    if np.isfinite(half).all() and np.abs(half.astype(np.float32)).max(initial=0.0) <= FLOAT16_LIMIT:
        return _Planar16(bits)
    return single.astype("<f4")


def _sadm_value(value: np.ndarray, mantissa_bits: int) -> np.ndarray | _Planar16:
    if value.dtype.kind in "iu":
        return value.astype("<i8")
    if value.ndim == 0:
        if not np.isfinite(value):
            raise SadmError("compact model: SADM holds non-finite values")
        return value.astype("<f8")
    return _half_or_single(value, mantissa_bits)


def _index(value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, np.int64)
    if value.size and (value.min() < 0 or value.max() > 65535):
        raise SadmError("compact model: index arrays must lie in 0..65535")
    return value.astype("|u1" if value.size == 0 or value.max() < 256 else "<u2")


def _smallest_int(value: np.ndarray) -> np.ndarray:
    low, high = (int(value.min()), int(value.max())) if value.size else (0, 0)
    for dtype in ("|i1", "<i2", "<i4"):
        info = np.iinfo(dtype)
        if info.min <= low and high <= info.max:
            return value.astype(dtype)
    raise SadmError("compact model: integer array out of range")


# ----------------------------------------------------------------------------------------------
# Images: one greyscale plane per channel, JPEG iterated to a fixed point, PNG as the fallback


def _encode_image(image: np.ndarray, luma_quality: int, chroma_quality: int, iterations: int) -> bytes:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise SadmError("compact model: frames must be (H, W, 3) uint8")
    out = bytearray()
    for channel in range(3):
        quality = luma_quality if channel == 0 else chroma_quality
        kind, data = _encode_plane(np.ascontiguousarray(image[..., channel]), quality, iterations)
        out += bytes([kind]) + struct.pack("<I", len(data)) + data
    return bytes(out)


def _encode_plane(plane: np.ndarray, quality: int, iterations: int) -> tuple[int, bytes]:
    h, w = plane.shape
    current = plane
    for _ in range(iterations):
        ok, buf = cv2.imencode(".jpg", current, [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_OPTIMIZE, 1,
                                                 cv2.IMWRITE_JPEG_PROGRESSIVE, 0])
        if not ok:
            break
        data = _strip_jpeg(buf.tobytes())
        decoded = _decode_plane(_PLANE_JPEG, data, h, w, "compact model")
        if np.array_equal(decoded, current):
            return _PLANE_JPEG, data
        current = decoded
    # No fixed point: store the ORIGINAL plane losslessly (a second pass then decides the same way).
    ok, buf = cv2.imencode(".png", plane, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise SadmError("compact model: could not encode an image plane")
    return _PLANE_PNG, buf.tobytes()


def _strip_jpeg(data: bytes) -> bytes:
    """Drop APPn and COM segments (the JFIF header: a decoder needs none of it for one grey plane)."""
    out, pos = bytearray(data[:2]), 2
    while pos + 4 <= len(data) and data[pos] == 0xFF:
        marker = data[pos + 1]
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if marker == 0xDA:
            break
        if not (0xE0 <= marker <= 0xEF or marker == 0xFE):
            out += data[pos : pos + 2 + length]
        pos += 2 + length
    return bytes(out + data[pos:])


def _check_jpeg(data: bytes, h: int, w: int) -> None:
    """Baseline, 8-bit, one component, exactly (h, w): checked on the markers before decoding."""
    if data[:2] != b"\xff\xd8":
        raise SadmError("not a JPEG image")
    pos, size = 2, None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise SadmError("bad JPEG marker")
        marker = data[pos + 1]
        if marker == 0xFF:
            pos += 1
            continue
        if marker in (0x01, 0xD8, 0xD9) or 0xD0 <= marker <= 0xD7:
            raise SadmError("unexpected JPEG marker")
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if length < 2 or pos + 2 + length > len(data):
            raise SadmError("truncated JPEG segment")
        segment = data[pos + 4 : pos + 2 + length]
        if marker in (0xC0, 0xC1):
            if size is not None or len(segment) != 9:
                raise SadmError("bad JPEG frame header")
            size = (segment[0], int.from_bytes(segment[1:3], "big"), int.from_bytes(segment[3:5], "big"), segment[5])
            if size != (8, h, w, 1):
                raise SadmError(f"JPEG plane is {size[2]}x{size[1]}, {size[3]} component(s); expected {w}x{h}, 1")
        elif 0xC2 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            raise SadmError("only baseline JPEG planes are read")
        elif marker == 0xDA:
            if size is None:
                raise SadmError("JPEG scan before its frame header")
            return
        pos += 2 + length
    raise SadmError("truncated JPEG image")


def _check_png(data: bytes, h: int, w: int) -> None:
    if len(data) < 33 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise SadmError("not a PNG image")
    width, height = struct.unpack(">II", data[16:24])
    if (width, height, data[24], data[25], data[28]) != (w, h, 8, 0, 0):
        raise SadmError(f"PNG plane is {width}x{height}; expected 8-bit grey {w}x{h}, not interlaced")


def _decode_plane(kind: int, data: bytes, h: int, w: int, where: str) -> np.ndarray:
    try:
        if kind == _PLANE_JPEG:
            _check_jpeg(data, h, w)
        elif kind == _PLANE_PNG:
            _check_png(data, h, w)
        else:
            raise SadmError(f"unknown image plane kind {kind}")
    except SadmError as exc:
        raise SadmError(f"{where}: {exc}") from None
    try:
        plane = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error:
        plane = None
    if plane is None or plane.shape != (h, w) or plane.dtype != np.uint8:
        raise SadmError(f"{where}: an image plane does not decode")
    return plane


def _decode_image(payload: bytes, h: int, w: int, where: str) -> np.ndarray:
    planes, pos = [], 0
    for _ in range(3):
        if pos + 5 > len(payload):
            raise SadmError(f"{where}: truncated image plane")
        kind = payload[pos]
        (length,) = struct.unpack_from("<I", payload, pos + 1)
        pos += 5
        if length > len(payload) - pos:
            raise SadmError(f"{where}: image plane of {length} bytes overruns its section")
        planes.append(_decode_plane(kind, payload[pos : pos + length], h, w, where))
        pos += length
    if pos != len(payload):
        raise SadmError(f"{where}: {len(payload) - pos} stray bytes after the image planes")
    return np.ascontiguousarray(np.dstack(planes))


# ----------------------------------------------------------------------------------------------
# The mean texture: LOCO-I median prediction in the reference grid (exact integer arithmetic)


def _texture_masks(space: TextureSpace) -> list[np.ndarray]:
    """The masks of the texture vector's three parts, in vector order: luma, Cr, Cb."""
    return [space.luma.mask, space.chroma.mask, space.chroma.mask]


def _med_encode(values: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    """Prediction residuals of a texture vector of ints, plane by plane (see `_med_decode`)."""
    out, start = [], 0
    for mask in masks:
        count = int(mask.sum())
        grid = np.zeros(mask.shape, np.int64)
        grid[mask] = values[start : start + count]
        out.append(values[start : start + count] - _med_predict(grid, mask)[mask])
        start += count
    return np.concatenate(out)


def _med_predict(grid: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-pixel prediction from the causal neighbours inside the mask (vectorised twin of the loop)."""
    def shifted(a: np.ndarray, dy: int, dx: int, fill: float) -> np.ndarray:
        out = np.full_like(a, fill)
        out[dy:, dx:] = a[: a.shape[0] - dy, : a.shape[1] - dx]
        return out

    a, b, c = shifted(grid, 0, 1, 0), shifted(grid, 1, 0, 0), shifted(grid, 1, 1, 0)
    has_a, has_b, has_c = shifted(mask, 0, 1, False), shifted(mask, 1, 0, False), shifted(mask, 1, 1, False)
    inside = grid[mask]
    last = np.zeros(mask.shape, np.int64)
    last[mask] = np.concatenate([[0], inside[:-1]])
    low, high = np.minimum(a, b), np.maximum(a, b)
    med = np.where(c >= high, low, np.where(c <= low, high, a + b - c))
    return np.where(has_a & has_b & has_c, med,
                    np.where(has_a & has_b, (a + b) // 2, np.where(has_a, a, np.where(has_b, b, last))))


def _med_decode(residuals: np.ndarray, masks: list[np.ndarray]) -> np.ndarray:
    """The texture vector of ints from its residuals (the sequential decoder of `_med_predict`)."""
    values = np.empty(len(residuals), np.int64)
    res = residuals.tolist()
    k = 0
    for mask in masks:
        h, w = mask.shape
        inside = mask.tolist()
        grid = [[0] * w for _ in range(h)]
        last = 0
        for y in range(h):
            row, up, inside_row = grid[y], grid[y - 1] if y else None, inside[y]
            inside_up = inside[y - 1] if y else None
            for x in range(w):
                if not inside_row[x]:
                    continue
                has_a = x > 0 and inside_row[x - 1]
                has_b = y > 0 and inside_up[x]
                if has_a and has_b:
                    a, b = row[x - 1], up[x]
                    if x > 0 and inside_up[x - 1]:
                        c = up[x - 1]
                        low, high = (a, b) if a < b else (b, a)
                        pred = low if c >= high else high if c <= low else a + b - c
                    else:
                        pred = (a + b) // 2
                elif has_a:
                    pred = row[x - 1]
                elif has_b:
                    pred = up[x]
                else:
                    pred = last
                last = row[x] = pred + res[k]
                values[k] = last
                k += 1
    return values


# ----------------------------------------------------------------------------------------------
# Decoder


def _as_bytes(data, where: str) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise SadmError(f"{where}: compact model must be bytes, not {type(data).__name__}")
    return bytes(data)


def _split(data: bytes, where: str) -> dict[str, bytes]:
    """Check magic, version, CRC and framing; the sections by name (``head`` first)."""
    if len(data) > MAX_BYTES:
        raise SadmError(f"{where}: compact model of {len(data)} bytes exceeds {MAX_BYTES}")
    if len(data) < len(MAGIC) + 1 + 4 or data[: len(MAGIC)] != MAGIC:
        raise SadmError(f"{where}: not a compact sadm model (no {MAGIC.decode()} header)")
    version = data[len(MAGIC)]
    if version != VERSION:
        raise SadmError(f"{where}: compact model version {version}, but this sadm reads version {VERSION}")
    body, (crc,) = data[:-4], struct.unpack("<I", data[-4:])
    if zlib.crc32(body) & 0xFFFFFFFF != crc:
        raise SadmError(f"{where}: compact model is damaged or truncated (CRC mismatch)")
    sections: dict[str, bytes] = {}
    pos = len(MAGIC) + 1
    while pos < len(body):
        if len(sections) >= MAX_SECTIONS:
            raise SadmError(f"{where}: compact model has more than {MAX_SECTIONS} sections")
        n = body[pos]
        name_bytes = body[pos + 1 : pos + 1 + n]
        if not _SECTION_NAME.match(name_bytes) or pos + 1 + n + 4 > len(body):
            raise SadmError(f"{where}: bad section name at byte {pos}")
        name = name_bytes.decode()
        (length,) = struct.unpack_from("<I", body, pos + 1 + n)
        start = pos + 1 + n + 4
        if length > len(body) - start:
            raise SadmError(f"{where}: section {name!r} of {length} bytes overruns the data")
        if name in sections or name not in SECTIONS:
            raise SadmError(f"{where}: {'repeated' if name in sections else 'unknown'} section {name!r}")
        if not sections and name != "head":
            raise SadmError(f"{where}: compact model does not start with its head section")
        sections[name] = body[start : start + length]
        pos = start + length
    missing = [name for name in SECTIONS if name not in sections]
    if missing:
        raise SadmError(f"{where}: compact model lacks section(s) {', '.join(missing)}")
    return sections


def _int(value, low: int, high: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise SadmError(f"{what} {value!r} out of range {low}..{high}")
    return value


def _real(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise SadmError(f"bad {what} {value!r}")
    return float(value)


def _pair(value, low: int, high: int, what: str) -> tuple[int, int]:
    if not isinstance(value, list) or len(value) != 2:
        raise SadmError(f"bad {what}")
    return _int(value[0], low, high, what), _int(value[1], low, high, what)


def _read_head(payload: bytes) -> dict:
    inflate = zlib.decompressobj()
    text = inflate.decompress(payload, MAX_HEAD_BYTES + 1)
    if len(text) > MAX_HEAD_BYTES or not inflate.eof or inflate.unused_data:
        raise SadmError("head section does not inflate")
    try:
        head = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise SadmError("head section is not JSON") from None
    if not isinstance(head, dict):
        raise SadmError("head section is not a JSON object")
    for key in ("fps", "meta", "frame", "grid", "texture_size", "n_shape", "n_texture", "mean_step", "sadm",
                "arrays"):
        if key not in head:
            raise SadmError(f"head lacks {key!r}")
    if not isinstance(head["meta"], dict):
        raise SadmError("head meta is not an object")
    return head


def _allowed_array(section: str, name: str) -> bool:
    """Whether ``section`` may hold an array called ``name`` (`SECTION_ARRAYS`, `_SADM_ARRAY`)."""
    return _SADM_ARRAY.match(name) is not None if section == "sadm" else name in SECTION_ARRAYS[section]


def _array_layout(spec, section: str) -> tuple[list, int]:
    """The arrays a section declares, (name, dtype, shape, offset, exponent, planar) each, and its
    decompressed size in bytes: checked before anything is decompressed."""
    if not isinstance(spec, list) or len(spec) > 64:
        raise SadmError(f"bad array list for section {section!r}")
    layout, total = [], 0
    for entry in spec:
        if not (isinstance(entry, list) and len(entry) in (3, 4) and isinstance(entry[0], str)
                and _NAME.match(entry[0]) and isinstance(entry[1], str) and entry[1] in _DTYPES
                and isinstance(entry[2], list) and len(entry[2]) <= 3):
            raise SadmError(f"bad array entry in section {section!r}")
        if not _allowed_array(section, entry[0]):
            raise SadmError(f"unknown array {entry[0]!r} in section {section!r}")
        shape = tuple(_int(d, 0, MAX_ARRAY_SIDE, f"array {entry[0]} side") for d in entry[2])
        count = int(np.prod(shape, dtype=np.int64))
        if count > MAX_ELEMENTS:
            raise SadmError(f"array {entry[0]} of {count} elements is too large")
        dtype = np.dtype(_DTYPES[entry[1]])
        exponent = None
        if len(entry) == 4:
            exponent = _int(entry[3], -16, 30, f"array {entry[0]} exponent")
            if dtype.kind != "i":
                raise SadmError(f"fixed-point array {entry[0]} must be integer")
        layout.append((entry[0], dtype, shape, total, exponent, entry[1] == "p2"))
        total += count * dtype.itemsize
    if total > MAX_ARRAY_BYTES:
        raise SadmError(f"section {section!r} too large")
    return layout, total


def _unpack_arrays(layout: list, total: int, payload: bytes, section: str) -> dict[str, np.ndarray]:
    decoder = lzma.LZMADecompressor(format=lzma.FORMAT_RAW, filters=_LZMA_DECODE)
    raw = decoder.decompress(payload, max_length=total + 1)
    if len(raw) == total and not decoder.eof and not decoder.needs_input:
        raw += decoder.decompress(b"", max_length=1)
    if len(raw) != total or not decoder.eof or decoder.unused_data:
        raise SadmError(f"section {section!r} does not decompress to its {total} bytes")
    arrays: dict[str, np.ndarray] = {}
    for name, dtype, shape, offset, exponent, planar in layout:
        if name in arrays:
            raise SadmError(f"array {name!r} repeated")
        count = int(np.prod(shape, dtype=np.int64))
        if planar:
            high = np.frombuffer(raw, np.uint8, count, offset).astype(np.uint16)
            low = np.frombuffer(raw, np.uint8, count, offset + count).astype(np.uint16)
            value = ((high << 8) | low).view(np.float16).reshape(shape)
        else:
            value = np.frombuffer(raw, dtype, count, offset).reshape(shape)
        if exponent is not None:
            value = np.ldexp(value.astype(np.float64), -exponent)
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise SadmError(f"array {name!r} holds non-finite values")
        arrays[name] = value
    return arrays


def _need(arrays: dict[str, np.ndarray], name: str, shape: tuple, kinds: str = "f") -> np.ndarray:
    """The array ``name``, checked for its dtype kind and shape (None in ``shape``: any size)."""
    if name not in arrays:
        raise SadmError(f"array {name!r} missing")
    value = arrays[name]
    if value.dtype.kind not in kinds or value.ndim != len(shape) or any(
            s is not None and s != d for s, d in zip(shape, value.shape, strict=True)):
        raise SadmError(f"array {name!r} is {value.dtype}{list(value.shape)}, expected {kinds}{list(shape)}")
    return value


def _triangles(arrays: dict[str, np.ndarray], name: str, n_points: int) -> np.ndarray:
    tri = _need(arrays, name, (None, 3), "u").astype(np.int64)
    if len(tri) == 0 or tri.max() >= n_points:
        raise SadmError(f"{name}: indices beyond the {n_points} points")
    return tri


def _decode(data, where: str) -> FaceModel:
    sections = _split(_as_bytes(data, where), where)
    try:
        return _build(sections, where)
    except SadmError as exc:
        message = str(exc)
        raise SadmError(message if message.startswith(f"{where}:") else f"{where}: compact model: {message}") from None


def _build(sections: dict[str, bytes], where: str) -> FaceModel:
    head = _read_head(sections["head"])
    height, width = _pair(head["frame"], 1, MAX_FRAME_SIDE, "frame size")
    grid_h, grid_w = _pair(head["grid"], 2, MAX_GRID_SIDE, "texture grid")
    fps_num, fps_den = _pair(head["fps"], 1, 1 << 31, "fps")
    size = _int(head["texture_size"], 1, 3 * MAX_GRID_SIDE**2, "texture size")
    n_shape = _int(head["n_shape"], 1, MAX_COMPONENTS, "shape components")
    n_texture = _int(head["n_texture"], 1, MAX_COMPONENTS, "texture components")
    mean_step = _real(head["mean_step"], "mean step")
    if not 0 < mean_step <= 16:
        raise SadmError(f"mean step {mean_step} out of range")
    sadm_head = head["sadm"]
    if not (isinstance(sadm_head, dict) and isinstance(sadm_head.get("kinds"), list)
            and isinstance(sadm_head.get("pose"), bool) and 1 <= len(sadm_head["kinds"]) <= MAX_SADM_MEMBERS
            and all(k in REGRESSORS for k in sadm_head["kinds"])):
        raise SadmError("bad SADM description")
    pose_terms = sadm_head.get("pose_terms")
    if not (isinstance(pose_terms, list) and all(type(t) is int for t in pose_terms)
            and valid_pose_terms(pose_terms)):
        raise SadmError("bad SADM pose terms")
    if not isinstance(head["arrays"], dict):
        raise SadmError("bad array lists")
    layouts = {}
    for section in ARRAY_SECTIONS:
        if section not in head["arrays"]:
            raise SadmError(f"no array list for section {section!r}")
        layouts[section] = _array_layout(head["arrays"][section], section)
    declared = sum(total for _, total in layouts.values())
    if declared > MAX_ARRAY_BYTES:
        raise SadmError(f"array sections declare {declared} bytes, more than {MAX_ARRAY_BYTES}")
    arrays: dict[str, np.ndarray] = {}
    for section, (layout, total) in layouts.items():
        part = _unpack_arrays(layout, total, sections[section], section)
        if set(part) & set(arrays):
            raise SadmError(f"section {section!r} repeats arrays")
        arrays.update(part)
    strays = [k for k in arrays if re.match(r"sadm(\d)_", k) and int(k[4]) >= len(sadm_head["kinds"])]
    if strays:
        raise SadmError(f"array {strays[0]!r} belongs to no SADM member")

    # -- shape model and eigenvalues
    shape_mean = _need(arrays, "shape_mean", (None,))
    n_coords = len(shape_mean)
    if n_coords < 6 or n_coords % 2:
        raise SadmError(f"shape mean of {n_coords} values")
    _need(arrays, "shape_basis", (n_coords, n_shape))
    if (_need(arrays, "shape_eigenvalues", (n_shape,)) <= 0).any():
        raise SadmError("shape variances must be positive")
    if (_need(arrays, "texture_eigenvalues", (n_texture,)) < 0).any():
        raise SadmError("texture variances must not be negative")
    for name in ("shape_total_variance", "texture_total_variance"):
        _need(arrays, name, ())

    # -- texture layout (the masks fix which pixels the texture vector holds)
    points = _need(arrays, "texture_points", (None, 2)).astype(np.float64)
    if len(points) < 3 or points.min() < -4 or points[:, 0].max() > grid_w + 4 or points[:, 1].max() > grid_h + 4:
        raise SadmError("texture points outside the texture grid")
    tri = _triangles(arrays, "texture_triangles", len(points))
    space = TextureSpace(TextureLayout(points=points, triangles=tri.astype(np.int32), height=grid_h, width=grid_w))
    if space.size != size:
        raise SadmError(f"texture layout holds {space.size} values, the head says {size}")

    # -- frame geometry
    mesh_points = _need(arrays, "mesh_neutral_points", (None, 2))
    band = _need(arrays, "mesh_band_reference", (N_RING, 2))
    border = _need(arrays, "mesh_border", (None, 2))
    if len(mesh_points) != 2 * N_RING + len(border) or len(band) != N_RING:
        raise SadmError("frame mesh points do not add up")
    _triangles(arrays, "mesh_triangles", len(mesh_points))
    _triangles(arrays, "mesh_head_triangles", 2 * N_RING)
    _need(arrays, "neutral_landmarks", (n_coords // 2, 2))
    pose = np.abs(_need(arrays, "neutral_pose", (4,)))
    if pose[0] > 10 or pose[1] > 100 or pose[2:].max() > 4 * MAX_FRAME_SIDE:
        raise SadmError("neutral pose out of range")

    # -- texture mean and basis
    residuals = _need(arrays, "texture_mean_residual", (size,), "i")
    mean = _med_decode(residuals.astype(np.int64), _texture_masks(space))
    steps = _need(arrays, "texture_basis_step", (n_texture,))
    if (steps <= 0).any():
        raise SadmError("texture basis steps must be positive")
    q = _need(arrays, "texture_basis_q", (n_texture, size), "i")
    basis = (q.astype(np.float32) * steps.astype(np.float32)[:, None]).T

    # -- images
    plate = _decode_image(sections["plate"], height, width, "background plate")

    # -- SADM
    sadm = _sadm_arrays(arrays, sadm_head["kinds"], pose_terms if sadm_head["pose"] else None, n_shape, n_texture)

    out = {
        "format": np.array(MODEL_FORMAT), "version": np.array(MODEL_VERSION),
        "meta": np.array(json.dumps(head["meta"], sort_keys=True)),
        "fps": np.array([fps_num, fps_den], np.int64),
        "shape_mean": shape_mean, "shape_basis": arrays["shape_basis"],
        "shape_eigenvalues": arrays["shape_eigenvalues"], "shape_total_variance": arrays["shape_total_variance"],
        "texture_points": points, "texture_triangles": tri.astype(np.int32),
        "texture_grid": np.array([grid_h, grid_w], np.int64),
        "texture_mean": (mean.astype(np.float64) * mean_step).astype(np.float32),
        "texture_basis": np.ascontiguousarray(basis),
        "texture_eigenvalues": arrays["texture_eigenvalues"],
        "texture_total_variance": arrays["texture_total_variance"],
        "neutral_frame": _neutral_frame(head, sections["neutral"], plate),
        "neutral_landmarks": arrays["neutral_landmarks"], "neutral_pose": arrays["neutral_pose"],
        "plate": plate,
        "mesh_neutral_points": mesh_points, "mesh_band_reference": band, "mesh_border": border,
        "mesh_triangles": arrays["mesh_triangles"].astype(np.int32),
        "mesh_head_triangles": arrays["mesh_head_triangles"].astype(np.int32),
        **sadm,
    }
    model = FaceModel.from_arrays(out, where)
    # A model that decodes must render: try the neutral pose once.
    model.render(model.neutral_pose, np.zeros(n_shape))
    return model


def _neutral_frame(head: dict, payload: bytes, plate: np.ndarray) -> np.ndarray:
    """The neutral frame: its coded box over the plate."""
    box = head.get("neutral_box")
    height, width = plate.shape[:2]
    if not isinstance(box, list) or len(box) != 4:
        raise SadmError("bad neutral frame box")
    x0, x1 = _int(box[0], 0, width - 1, "neutral box x0"), _int(box[2], 1, width, "neutral box x1")
    y0, y1 = _int(box[1], 0, height - 1, "neutral box y0"), _int(box[3], 1, height, "neutral box y1")
    if x1 <= x0 or y1 <= y0:
        raise SadmError("empty neutral frame box")
    neutral = plate.copy()
    neutral[y0:y1, x0:x1] = _decode_image(payload, y1 - y0, x1 - x0, "neutral frame")
    return neutral


def _sadm_arrays(arrays: dict[str, np.ndarray], kinds: list[str], pose_terms: list[int] | None, n_shape: int,
                 n_texture: int) -> dict[str, np.ndarray]:
    """The SADM's arrays as `Sadm.from_npz` reads them; ``pose_terms`` None when it takes no pose."""
    d_in = n_shape + (len(pose_terms) if pose_terms is not None else 0)
    out: dict[str, np.ndarray] = {"sadm_members": np.array(len(kinds))}
    if pose_terms is not None:
        n_pose = len(pose_terms)
        out["sadm_pose_terms"] = np.array(pose_terms, np.int64)
        out["sadm_pose_mean"] = _need(arrays, "sadm_pose_mean", (n_pose,)).astype(np.float64)
        out["sadm_pose_scale"] = _need(arrays, "sadm_pose_scale", (n_pose,)).astype(np.float64)
        if (out["sadm_pose_scale"] <= 0).any():
            raise SadmError("SADM pose scale must be positive")
    table = arrays.get("sadm_support_table")
    for i, kind in enumerate(kinds):
        prefix = f"sadm{i}_"
        names = {k[len(prefix):] for k in arrays if k.startswith(prefix)}
        member = {}
        if f"{prefix}support_index" in arrays:
            if table is None or table.dtype.kind != "f" or table.ndim != 2 or f"{prefix}support" in arrays:
                raise SadmError("bad SADM support table")
            index = _need(arrays, f"{prefix}support_index", (None,), "u").astype(np.int64)
            if index.size and index.max() >= len(table):
                raise SadmError("SADM support index beyond the table")
            member["support"] = table[index]
            names = (names - {"support_index"}) | {"support"}
        member.update({k: arrays[prefix + k] for k in names if k != "support" or "support" not in member})
        expected = _KIND_ARRAYS.get(kind)
        if kind == "mlp":
            layers = member.get("layers")
            if layers is None or layers.dtype.kind != "i" or layers.shape != (1,) or not 1 <= int(layers[0]) <= 8:
                raise SadmError("bad MLP layer count")
            expected = {"layers"} | {f"{p}{j}" for j in range(int(layers[0])) for p in "wb"}
        if names != expected:
            raise SadmError(f"SADM member {i} ({kind}) holds {sorted(names)}")
        _check_member(kind, member, d_in, n_texture, i)
        out[f"{prefix}kind"] = np.array(kind)
        out.update({prefix + k: (v if v.dtype.kind in "iu" else v.astype(np.float64)) for k, v in member.items()})
    return out


def _check_member(kind: str, a: dict[str, np.ndarray], d_in: int, n_out: int, i: int) -> None:
    def need(name: str, shape: tuple) -> np.ndarray:
        return _need({f"sadm{i}_{k}": v for k, v in a.items()}, f"sadm{i}_{name}", shape)

    if kind == "linear":
        need("weights", (n_out, d_in))
    elif kind == "poly2":
        need("weights", (n_out, d_in + d_in * (d_in + 1) // 2))
        need("bias", (n_out,))
    elif kind == "mlp":
        layers = int(a["layers"][0])
        width = d_in
        for j in range(layers):
            w = need(f"w{j}", (width, n_out if j == layers - 1 else None))
            width = w.shape[1]
            need(f"b{j}", (width,))
    else:  # svr, krr
        support = need("support", (None, d_in))
        need("dual", (len(support), n_out))
        need("bias", (n_out,))
        if not 0 < float(need("gamma", ())) < 1e6:
            raise SadmError(f"SADM member {i}: bad kernel width")
