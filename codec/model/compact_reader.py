"""Compact bytes -> model: the container split and checked section by section against the limits
in `codec.model.compact_format` before anything is decompressed, then the model rebuilt (see `codec.model.compact`)."""

from __future__ import annotations

import json
import lzma
import re
import struct
import zlib

import numpy as np

from codec.errors import SadmError
from codec.model.compact_basis import kept_count, restore
from codec.model.compact_format import (
    ARRAY_NAME,
    ARRAY_SECTIONS,
    DTYPES,
    KIND_ARRAYS,
    LZMA_DECODE,
    MAGIC,
    MAX_ARRAY_BYTES,
    MAX_ARRAY_SIDE,
    MAX_BYTES,
    MAX_COMPONENTS,
    MAX_ELEMENTS,
    MAX_FRAME_SIDE,
    MAX_GRID_SIDE,
    MAX_HEAD_BYTES,
    MAX_LEVELS,
    MAX_SADM_MEMBERS,
    MAX_SECTIONS,
    SADM_ARRAY_NAME,
    SECTION_ARRAYS,
    SECTION_NAME,
    SECTIONS,
    VERSION,
)
from codec.model.compact_pixels import decode_image, med_decode, texture_masks
from codec.model.compact_scale import grow_image
from codec.model.face_model import MODEL_FORMAT, MODEL_VERSION, FaceModel
from codec.model.mesh import N_RING
from codec.model.sadm import REGRESSORS, valid_pose_terms
from codec.model.texture import TextureLayout, TextureSpace

# ----------------------------------------------------------------------------------------------
# Decoder


def as_bytes(data, where: str) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise SadmError(f"{where}: compact model must be bytes, not {type(data).__name__}")
    return bytes(data)


def split_sections(data: bytes, where: str) -> dict[str, bytes]:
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
        if not SECTION_NAME.match(name_bytes) or pos + 1 + n + 4 > len(body):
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
    """Whether ``section`` may hold an array called ``name`` (`SECTION_ARRAYS`, `SADM_ARRAY_NAME`)."""
    return SADM_ARRAY_NAME.match(name) is not None if section == "sadm" else name in SECTION_ARRAYS[section]


def _array_layout(spec, section: str) -> tuple[list, int]:
    """The arrays a section declares, (name, dtype, shape, offset, exponent, planar) each, and its
    decompressed size in bytes: checked before anything is decompressed."""
    if not isinstance(spec, list) or len(spec) > 64:
        raise SadmError(f"bad array list for section {section!r}")
    layout, total = [], 0
    for entry in spec:
        if not (isinstance(entry, list) and len(entry) in (3, 4) and isinstance(entry[0], str)
                and ARRAY_NAME.match(entry[0]) and isinstance(entry[1], str) and entry[1] in DTYPES
                and isinstance(entry[2], list) and len(entry[2]) <= 3):
            raise SadmError(f"bad array entry in section {section!r}")
        if not _allowed_array(section, entry[0]):
            raise SadmError(f"unknown array {entry[0]!r} in section {section!r}")
        shape = tuple(_int(d, 0, MAX_ARRAY_SIDE, f"array {entry[0]} side") for d in entry[2])
        count = int(np.prod(shape, dtype=np.int64))
        if count > MAX_ELEMENTS:
            raise SadmError(f"array {entry[0]} of {count} elements is too large")
        dtype = np.dtype(DTYPES[entry[1]])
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
    decoder = lzma.LZMADecompressor(format=lzma.FORMAT_RAW, filters=LZMA_DECODE)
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


def decode_compact(data, where: str) -> FaceModel:
    sections = split_sections(as_bytes(data, where), where)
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
    basis_levels = _int(head.get("basis_levels"), 0, MAX_LEVELS, "basis levels")
    image_levels = _int(head.get("image_levels"), 0, MAX_LEVELS, "image levels")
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
    mean = med_decode(residuals.astype(np.int64), texture_masks(space))
    steps = _need(arrays, "texture_basis_step", (n_texture,))
    if (steps <= 0).any():
        raise SadmError("texture basis steps must be positive")
    q = _need(arrays, "texture_basis_q", (n_texture, kept_count(space, basis_levels)), "i")
    basis = restore(q.astype(np.float32) * steps.astype(np.float32)[:, None], space, basis_levels).T

    # -- images, stored at (height, width) halved ``image_levels`` times
    small = (height, width)
    for _ in range(image_levels):
        small = ((small[0] + 1) // 2, (small[1] + 1) // 2)
    small_plate = decode_image(sections["plate"], *small, "background plate")
    plate = grow_image(small_plate, height, width, image_levels)
    neutral = grow_image(_neutral_frame(head, sections["neutral"], small_plate), height, width, image_levels)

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
        "neutral_frame": neutral,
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
    neutral[y0:y1, x0:x1] = decode_image(payload, y1 - y0, x1 - x0, "neutral frame")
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
        expected = KIND_ARRAYS.get(kind)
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
