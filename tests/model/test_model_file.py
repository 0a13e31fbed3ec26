"""Model files are checked before they are read (codec/model/model_file.py, codec/model/compact.py).

A model `.npz` with an extra 3 GiB array of zeros is a few MB on disk; reading every array before
validating any would allocate all of it. These files are built with zipfile and a streamed `.npy`
header, so the tests never allocate what the headers declare.
"""

from __future__ import annotations

import subprocess
import sys
import tracemalloc
import zipfile

import numpy as np
import pytest

import codec.model.compact_reader as compact_reader
import codec.model.compact_writer as compact_writer
from codec.errors import SadmError
from codec.model.compact import from_compact_bytes, to_compact_bytes
from codec.model.face_model import FaceModel
from codec.model.model_file import MAX_MODEL_BYTES
from tests.tiny_model import train_tiny_model

HUGE = 3 << 30  # 3 GiB


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    model = train_tiny_model()
    path = tmp_path_factory.mktemp("model") / "tiny.npz"
    model.save(path)
    return model, path


def _npy_header(shape: tuple[int, ...], dtype: str) -> bytes:
    """The bytes of a `.npy` header for an array of ``shape`` and ``dtype`` (no data)."""
    import io

    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buffer.getvalue()  # magic, length and the header dict


def _with_members(source, target, extra: dict[str, bytes], *, drop: tuple[str, ...] = (), replace=None):
    """A copy of the model file ``source`` with members added (name -> raw bytes), dropped or replaced."""
    replace = replace or {}
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as new:
        for info in old.infolist():
            if info.filename not in drop:
                new.writestr(info.filename, replace.get(info.filename, old.read(info.filename)))
        for name, data in extra.items():
            new.writestr(name, data)
    return target


def _load_refused(path, *needles: str) -> str:
    tracemalloc.start()
    try:
        with pytest.raises(SadmError) as caught:
            FaceModel.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    for needle in needles:
        assert needle in message, message
    assert peak < 64 << 20  # nothing near what the header declares was allocated
    return message


def test_the_saved_model_loads(tiny):
    model, path = tiny
    assert FaceModel.load(path).fingerprint() == model.fingerprint()


def test_an_unknown_array_is_refused_by_name_before_reading(tiny, tmp_path):
    _, path = tiny
    # the case: an extra 3 GiB zero array (here only its header and a few bytes of data)
    bomb = _with_members(path, tmp_path / "bomb.npz", {"extra.npy": _npy_header((HUGE,), "|u1") + bytes(4096)})
    _load_refused(bomb, "'extra.npy'", "unknown array")
    other = _with_members(path, tmp_path / "notes.npz", {"notes.txt": b"hello"})
    _load_refused(other, "'notes.txt'")


def test_a_known_array_declaring_gigabytes_is_refused_from_its_header(tiny, tmp_path):
    _, path = tiny
    huge = _npy_header((30, HUGE // 120), "<f4") + bytes(4096)
    bomb = _with_members(path, tmp_path / "big.npz", {}, replace={"texture_basis.npy": huge})
    _load_refused(bomb, "'texture_basis'", "declares 3221225400 bytes")


def test_the_total_of_all_arrays_is_capped(tiny, tmp_path):
    _, path = tiny
    each = MAX_MODEL_BYTES // 2 + 1  # every array under the cap on its own, not together
    parts = {f"train_{name}.npy": _npy_header((each // 8, 1), "<f8") + bytes(64)
             for name in ("poses", "shape_params", "texture_params")}
    bomb = _with_members(path, tmp_path / "total.npz", {}, replace=parts)
    _load_refused(bomb, "more than a model file may hold")


@pytest.mark.parametrize("member, header, needle", [
    ("plate.npy", _npy_header((144, 176, 3), "|O"), "'plate' is object"),
    ("plate.npy", _npy_header((144, 176), "|u1"), "3-dimensional"),
    ("shape_mean.npy", _npy_header((136,), "<i8"), "kind f"),
    ("meta.npy", b"\x93NUMPY\x03\x00" + bytes(16), "no readable npy header"),
])
def test_a_wrong_dtype_or_shape_is_refused(tiny, tmp_path, member, header, needle):
    _, path = tiny
    bad = _with_members(path, tmp_path / "bad.npz", {}, replace={member: header + bytes(64)})
    _load_refused(bad, needle)


def test_an_array_whose_data_is_not_its_declared_size_is_refused(tiny, tmp_path):
    _, path = tiny
    with zipfile.ZipFile(path) as archive:
        raw = archive.read("plate.npy")
    short = _with_members(path, tmp_path / "short.npz", {}, replace={"plate.npy": raw[:-100]})
    _load_refused(short, "'plate'", "its header says")
    longer = _with_members(path, tmp_path / "long.npz", {}, replace={"plate.npy": raw + bytes(100)})
    _load_refused(longer, "'plate'")


def test_a_repeated_array_is_refused(tiny, tmp_path):
    _, path = tiny
    with zipfile.ZipFile(path) as archive:
        raw = archive.read("plate.npy")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name
        twice = _with_members(path, tmp_path / "twice.npz", {"plate.npy": raw})
    _load_refused(twice, "'plate' appears twice")


def test_sadm_reports_a_bomb_model_in_one_line_and_quickly(tiny, tmp_path):
    _, path = tiny
    _with_members(path, tmp_path / "bomb.npz", {"extra.npy": _npy_header((HUGE,), "|u1") + bytes(4096)})
    result = subprocess.run([sys.executable, "-m", "codec.cli", "encode", "clip.y4m", "-m", "bomb.npz", "-o",
                             "out.sadm"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.splitlines() == ["sadm: error: bomb.npz: unknown array 'extra.npy': not part of a "
                                          "sadm model"]


# -- the compact form (what a stream embeds) ------------------------------------------------------


@pytest.fixture(scope="module")
def blob(tiny):
    return to_compact_bytes(tiny[0])


def test_a_compact_model_with_an_unknown_array_is_refused(tiny, monkeypatch):
    model, _ = tiny
    shape_arrays = compact_writer.CompactWriter._shape_arrays
    monkeypatch.setattr(compact_writer.CompactWriter, "_shape_arrays",
                        lambda self: [*shape_arrays(self), ("extra", np.zeros(1000))])
    with pytest.raises(SadmError, match="unknown array 'extra' in section 'shape'"):
        from_compact_bytes(to_compact_bytes(model), "test")


def test_a_compact_model_member_array_of_no_member_is_refused(tiny, monkeypatch):
    model, _ = tiny
    sadm_arrays = compact_writer.CompactWriter._sadm_arrays
    monkeypatch.setattr(compact_writer.CompactWriter, "_sadm_arrays",
                        lambda self: [*sadm_arrays(self), ("sadm5_weights", np.zeros((2, 2)))])
    with pytest.raises(SadmError, match="'sadm5_weights' belongs to no SADM member"):
        from_compact_bytes(to_compact_bytes(model), "test")


def test_the_compact_array_sections_are_capped_together(blob, monkeypatch):
    from_compact_bytes(blob)  # within the cap as it is
    head = compact_reader._read_head(compact_reader.split_sections(blob, "t")["head"])
    sizes = [compact_reader._array_layout(spec, name)[1] for name, spec in head["arrays"].items()]
    monkeypatch.setattr(compact_reader, "MAX_ARRAY_BYTES", max(sizes) + 1)  # each section fits, not all of them
    with pytest.raises(SadmError, match="array sections declare"):
        from_compact_bytes(blob, "test")


def test_a_saved_model_has_the_mode_of_a_new_file(tiny, tmp_path):
    import os

    old = os.umask(0o027)
    try:
        tiny[0].save(tmp_path / "m.npz")
    finally:
        os.umask(old)
    assert os.stat(tmp_path / "m.npz").st_mode & 0o777 == 0o640
