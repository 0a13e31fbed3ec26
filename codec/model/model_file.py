"""Reading a model `.npz` without trusting it: names, dtypes and shapes first, data only then.

A model file is a zip of ``.npy`` arrays. Its size on disk says little about what it holds: a
3 GiB array of zeros deflates to a few MB, and ``np.load`` followed by reading every array would
allocate all of it before anything is validated. So `read_model_arrays` reads the zip directory
and each member's ``.npy`` header (``numpy.lib.format``: magic, then dtype and shape, without the
data) and refuses, with one line naming the file and the array:

* a member that is not a known model array (`ARRAY_KINDS`, the SADM members' ``SADM_MEMBER``
  names, the training parameters), or a name given twice;
* a dtype of another kind than the array's (float, integer, unsigned, text), objects (pickles)
  and structured dtypes, or a number of dimensions other than the array's;
* a member whose size in the zip directory disagrees with its header (data missing or extra);
* a single array over ``MAX_ARRAY_BYTES``, or all of them together over ``MAX_MODEL_BYTES``;
* more than ``MAX_MEMBERS`` members.

Only then are the arrays read, each exactly its declared size (``allow_pickle=False``). The format
and version header is checked by `FaceModel.from_arrays`, the relations between arrays (basis rows,
frame sizes) by the model's constructor.
"""

from __future__ import annotations

import os
import re
import zipfile
import zlib

import numpy as np

from codec.errors import SadmError

MAX_MODEL_BYTES = 256 << 20
"""Most bytes all arrays of a model file may hold once read (256 MiB; carphone's: about 2 MB)."""
MAX_ARRAY_BYTES = MAX_MODEL_BYTES
"""Most bytes one array may hold."""
MAX_MEMBERS = 256
"""Most members a model file may have (carphone's: 41)."""

#: Every array a model file may hold: name -> (dtype kinds, number of dimensions). Kinds are numpy's:
#: f float, i/u integer, U text.
ARRAY_KINDS: dict[str, tuple[str, int]] = {
    "format": ("U", 0), "version": ("iu", 0), "meta": ("U", 0), "fps": ("iu", 1),
    "shape_mean": ("f", 1), "shape_basis": ("f", 2), "shape_eigenvalues": ("f", 1),
    "shape_total_variance": ("f", 0),
    "texture_points": ("f", 2), "texture_triangles": ("iu", 2), "texture_grid": ("iu", 1),
    "texture_mean": ("f", 1), "texture_basis": ("f", 2), "texture_eigenvalues": ("f", 1),
    "texture_total_variance": ("f", 0),
    "neutral_frame": ("u", 3), "neutral_landmarks": ("f", 2), "neutral_pose": ("f", 1), "plate": ("u", 3),
    "mesh_neutral_points": ("f", 2), "mesh_band_reference": ("f", 2), "mesh_border": ("f", 2),
    "mesh_triangles": ("iu", 2), "mesh_head_triangles": ("iu", 2),
    "sadm_members": ("iu", 0), "sadm_pose_mean": ("f", 1), "sadm_pose_scale": ("f", 1),
    "sadm_pose_terms": ("iu", 1),
    "train_poses": ("f", 2), "train_shape_params": ("f", 2), "train_texture_params": ("f", 2),
}
#: SADM member arrays (``sadm<i>_<name>``, i < 8): the regressors' own (`codec.model.sadm.ArrayMap`);
#: an MLP's layer arrays are ``w<j>`` and ``b<j>``.
SADM_MEMBER: dict[str, tuple[str, int]] = {
    "kind": ("U", 0), "weights": ("f", 2), "bias": ("f", 1), "support": ("f", 2), "dual": ("f", 2),
    "gamma": ("f", 0), "layers": ("iu", 1),
}
_SADM_NAME = re.compile(r"sadm([0-7])_([a-z]+|[wb][0-7])\Z")


def expected_kind(name: str) -> tuple[str, int] | None:
    """(dtype kinds, dimensions) of a model array by its name; None for a name no model has."""
    if name in ARRAY_KINDS:
        return ARRAY_KINDS[name]
    match = _SADM_NAME.match(name)
    if match is None:
        return None
    part = match.group(2)
    if re.fullmatch(r"[wb][0-7]", part):
        return ("f", 2 if part[0] == "w" else 1)
    return SADM_MEMBER.get(part)


def _header(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, header bytes) from a member's ``.npy`` header, reading no array data."""
    with archive.open(info) as handle:
        version = np.lib.format.read_magic(handle)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
        else:
            raise ValueError(f"npy format version {version[0]}.{version[1]} not supported")
        return tuple(int(n) for n in shape), np.dtype(dtype), handle.tell()


def check_model_archive(archive: zipfile.ZipFile, where: str) -> list[zipfile.ZipInfo]:
    """The members of a model file, each checked from its header (see the module docstring)."""
    members = archive.infolist()
    if len(members) > MAX_MEMBERS:
        raise SadmError(f"{where}: {len(members)} members, more than a model file has ({MAX_MEMBERS})")
    seen: set[str] = set()
    declared: list[tuple[zipfile.ZipInfo, str, int]] = []  # member, array name, bytes its header says
    total = 0
    for info in members:
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        kind = expected_kind(name) if info.filename.endswith(".npy") else None
        if kind is None:
            raise SadmError(f"{where}: unknown array {info.filename!r}: not part of a sadm model")
        if name in seen:
            raise SadmError(f"{where}: array {name!r} appears twice")
        seen.add(name)
        try:
            shape, dtype, header_bytes = _header(archive, info)
        except (ValueError, EOFError, OSError, zipfile.BadZipFile, zlib.error, RuntimeError,
                NotImplementedError) as exc:
            raise SadmError(f"{where}: array {name!r} has no readable npy header ({_reason(exc)})") from None
        kinds, ndim = kind
        if dtype.hasobject or dtype.fields is not None or dtype.kind not in kinds or len(shape) != ndim:
            raise SadmError(f"{where}: array {name!r} is {dtype}{list(shape)}; a model's is "
                            f"{ndim}-dimensional of kind {'/'.join(kinds)}")
        size = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if size > MAX_ARRAY_BYTES:
            raise SadmError(f"{where}: array {name!r} declares {size} bytes ({dtype}{list(shape)}), "
                            f"more than a model array may ({MAX_ARRAY_BYTES})")
        total += size
        if total > MAX_MODEL_BYTES:
            raise SadmError(f"{where}: arrays up to {name!r} declare {total} bytes, more than a model "
                            f"file may hold ({MAX_MODEL_BYTES})")
        declared.append((info, name, header_bytes + size))
    for info, name, size in declared:  # then the zip directory must agree with the headers
        if info.file_size != size:
            raise SadmError(f"{where}: array {name!r} is {info.file_size} bytes in the zip directory, "
                            f"its header says {size}")
    return members


def read_model_arrays(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every array of a model file by name, after `check_model_archive` (SadmError otherwise)."""
    where = str(path)
    try:
        with zipfile.ZipFile(where) as archive:
            arrays = {}
            for info in check_model_archive(archive, where):
                with archive.open(info) as handle:
                    arrays[info.filename[:-4]] = np.lib.format.read_array(handle, allow_pickle=False)
            return arrays
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError, RuntimeError,
            NotImplementedError) as exc:
        raise SadmError(f"{where}: not a readable sadm model file ({type(exc).__name__})") from None


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__
