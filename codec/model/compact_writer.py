"""Model -> compact bytes: each part quantised to its `CompactConfig` precision, packed into sections
(see `codec.model.compact` for the format); the images and the mean texture are `codec.model.compact_pixels`'."""

from __future__ import annotations

import json
import lzma
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from codec.errors import SadmError
from codec.model.compact_basis import doubled_basis_levels, keep
from codec.model.compact_format import (
    DTYPES,
    FLOAT16_LIMIT,
    LZMA_ENCODE,
    MAGIC,
    MAX_COMPONENTS,
    MAX_FRAME_SIDE,
    MAX_GRID_SIDE,
    MAX_HEAD_BYTES,
    MAX_LEVELS,
    MAX_SADM_MEMBERS,
    MIN_IMAGE_SIDE,
    NEUTRAL_MARGIN_PX,
    PIXEL_BITS,
    SECTIONS,
    VERSION,
    CompactConfig,
)
from codec.model.compact_pixels import encode_image, med_encode, texture_masks
from codec.model.compact_scale import doubled_levels, image_levels, shrink_image
from codec.model.face_model import FaceModel
from codec.model.mesh import N_LANDMARKS, N_RING
from codec.model.texture import TextureLayout, TextureSpace


class CompactWriter:
    def __init__(self, model: FaceModel, config: CompactConfig):
        self.model = model
        self.config = config
        self.head: dict = {}
        self.payloads: dict[str, bytes] = {}
        self._kept_at: dict[int, np.ndarray] = {}  # basis levels -> the basis's stored samples (`_kept`)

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
        # Resolutions: the rules', or those a model rebuilt from compact bytes already has (so that
        # coding it again gives the same bytes); then halved further while over the budget, the
        # images first (face PSNR does not see them), down to MIN_IMAGE_SIDE, then the basis.
        basis_free = cfg.basis_levels is None
        self.head["basis_levels"] = max(self._basis_levels(), doubled_basis_levels(m.texture) if basis_free else 0)
        coded_step = self._coded_step()
        self.head["texture_step"] = coded_step or float(cfg.texture_step)
        self._arrays("tbasis", self._basis_arrays())
        self.head["image_levels"] = max(image_levels(m.height, m.width, cfg.image_side),
                                        min(doubled_levels(m.neutral_frame), doubled_levels(m.plate)))
        self._images()
        while cfg.max_bytes is not None and len(self._pack()) > cfg.max_bytes:
            if self.head["image_levels"] < min(MAX_LEVELS, image_levels(m.height, m.width, MIN_IMAGE_SIDE)):
                self.head["image_levels"] += 1
                self._images()
            elif basis_free and self.head["basis_levels"] < MAX_LEVELS:
                self.head["basis_levels"] += 1
                self._arrays("tbasis", self._basis_arrays())
            else:
                break  # as small as it goes: over the budget
        if cfg.max_bytes is not None and coded_step is None:
            self._finest_step_within(cfg.max_bytes)  # the bytes under the budget (or the halvings freed)
        return self._pack()

    def _finest_step_within(self, budget: int) -> None:
        """Take the finest of `CompactConfig.finer_texture_steps` with which the model fits ``budget``
        bytes (the images at the rules' resolution); none fits: keep ``texture_step``.

        By bisection over the ladder, finest first, taking a coarser step to code in fewer bytes
        (lzma of the coarser codes): each trial is one lzma pass over the basis (0.7 s at 640x360),
        so 2-3 trials instead of up to 4. Measured by hand (``WireModel.of``, 2-core AMD EPYC VM):
        single_face 0:43 at 640x360 (step 2.75) 2.9 s instead of 4.4; carphone 0:72 (step 1.5, the
        finest, once found in one trial) 0.52 s instead of 0.35; the same bytes."""
        if len(self._pack()) > budget:
            return
        coded = {float(self.head["texture_step"]): (self.payloads["tbasis"], self.head["arrays"]["tbasis"])}
        ladder = [float(step) for step in reversed(self.config.basis_steps()[1:])]  # finest first
        lo, hi = 0, len(ladder)  # the answer's index in ladder; len(ladder): none fits, the coarse step
        while lo < hi:
            mid = (lo + hi) // 2
            self.head["texture_step"] = ladder[mid]
            self._arrays("tbasis", self._basis_arrays())
            coded[ladder[mid]] = (self.payloads["tbasis"], self.head["arrays"]["tbasis"])
            if len(self._pack()) <= budget:
                hi = mid
            else:
                lo = mid + 1
        step = ladder[lo] if lo < len(ladder) else next(iter(coded))
        self.head["texture_step"] = step
        self.payloads["tbasis"], self.head["arrays"]["tbasis"] = coded[step]

    def _coded_step(self) -> float | None:
        """The step of a basis that is already quantised (a model rebuilt from compact bytes): the
        coarsest of ``texture_step`` and `CompactConfig.finer_texture_steps` on whose grid every
        kept sample lies exactly, as the reader builds it (float32 code times float32 step); None
        for a trained basis. Coarsest first: a grid of step s also holds every multiple of it."""
        texture = self.model.texture
        kept = self._kept(self.head["basis_levels"])
        eigenvalues = _f4(texture.pca.eigenvalues)
        for step in self.config.basis_steps():
            steps = _basis_steps(eigenvalues, step)
            codes = np.rint(kept / steps.astype(np.float64)[:, None])
            if np.abs(codes).max(initial=0.0) <= 2**24 and np.array_equal(
                    codes.astype(np.float32) * steps[:, None], kept.astype(np.float32)):
                return step
        return None

    def _kept(self, levels: int) -> np.ndarray:
        """The texture basis's stored samples at ``levels`` halvings (`codec.model.compact_basis.keep`),
        made once per resolution: the budget's search codes the basis at several steps."""
        if levels not in self._kept_at:
            texture = self.model.texture
            self._kept_at[levels] = keep(np.asarray(texture.pca.basis, np.float64).T, texture.space, levels)
        return self._kept_at[levels]

    def _images(self) -> None:
        m, cfg = self.model, self.config
        levels = self.head["image_levels"]
        neutral, plate = shrink_image(m.neutral_frame, levels), shrink_image(m.plate, levels)
        x0, y0, x1, y1 = box = self._neutral_box(levels) if cfg.crop_neutral else [0, 0, *plate.shape[1::-1]]
        self.head["neutral_box"] = box
        luma, chroma = cfg.jpeg_luma, cfg.jpeg_chroma
        self.payloads["neutral"] = encode_image(neutral[y0:y1, x0:x1], luma, chroma, cfg.jpeg_iterations)
        self.payloads["plate"] = encode_image(plate, luma, chroma, cfg.jpeg_iterations)

    def _pack(self) -> bytes:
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

    def _basis_levels(self) -> int:
        """`CompactConfig.basis_levels`, or when None the halvings that bring the texture grid down
        to the training faces' resolution: floor(log2(texture pixels per image pixel)), measured on
        the STORED (fixed-point) landmarks of the layout and the mean shape, so that coding the
        compacted model again decides alike."""
        if self.config.basis_levels is not None:
            return self.config.basis_levels
        m = self.model
        grid = _fixed(m.texture.space.layout.points, PIXEL_BITS).values()[: N_LANDMARKS]
        mean = _fixed(m.shape.pca.mean, PIXEL_BITS).values().reshape(-1, 2)
        if len(mean) != N_LANDMARKS:
            return 0
        spread = [np.sqrt(((p - p.mean(axis=0)) ** 2).sum()) for p in (grid, mean)]
        scale = spread[0] / max(spread[1], 1e-12)
        return int(np.clip(np.floor(np.log2(max(scale, 1e-12))), 0, MAX_LEVELS))

    def _neutral_box(self, levels: int) -> list[int]:
        """[x0, y0, x1, y1]: the head band's bounding box in the stored (``levels`` times halved)
        neutral frame plus a margin, on the 8-pixel JPEG block grid. Computed from the STORED
        (fixed-point) band points, so that coding the compacted model again gives the same box."""
        m = self.model
        width, height = -(-m.width >> levels), -(-m.height >> levels)
        points = _fixed(m.frame_mesh.neutral_points, PIXEL_BITS).values()[N_RING : 2 * N_RING] / (1 << levels)
        low = np.floor((points.min(axis=0) - NEUTRAL_MARGIN_PX) / 8).astype(int) * 8
        high = np.ceil((points.max(axis=0) + NEUTRAL_MARGIN_PX) / 8).astype(int) * 8
        x0, y0 = max(int(low[0]), 0), max(int(low[1]), 0)
        x1, y1 = min(int(high[0]), width), min(int(high[1]), height)
        return [x0, y0, x1, y1] if x1 > x0 and y1 > y0 else [0, 0, width, height]

    def _arrays(self, section: str, arrays: list[tuple[str, np.ndarray | _Fixed]]) -> None:
        spec, blob = [], bytearray()
        codes = {np.dtype(v): k for k, v in DTYPES.items() if k != "p2"}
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
        self.payloads[section] = lzma.compress(bytes(blob), format=lzma.FORMAT_RAW, filters=LZMA_ENCODE)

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
        residuals = med_encode(np.rint(values).astype(np.int64), texture_masks(space))
        return [("texture_mean_residual", _smallest_int(residuals))]

    def _basis_arrays(self) -> list[tuple[str, np.ndarray]]:
        texture = self.model.texture
        steps = _basis_steps(_f4(texture.pca.eigenvalues), self.head["texture_step"])
        kept = self._kept(self.head["basis_levels"])
        q = np.rint(kept / steps.astype(np.float64)[:, None])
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
