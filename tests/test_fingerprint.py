"""One fingerprint scheme (bitstream.checksum.model_fingerprint) for both forms of a model: the
compact bytes, and the canonical serialisation of the exact model file's decoder arrays; a stream
coded against a model file under the old SHA-256 scheme is refused with one line saying why."""

from __future__ import annotations

import dataclasses
import hashlib
import subprocess
import sys

import numpy as np
import pytest

from bitstream.checksum import canonical_array_bytes, model_fingerprint
from bitstream.format import encode_header
from codec.encoder import EncoderSettings, encode_parameters
from codec.parameters import neutral_vector
from codec.wire import WireModel
from tests.tiny_model import train_tiny_model


@pytest.fixture(scope="module")
def tiny():
    return train_tiny_model()


def test_canonical_bytes_name_every_array_and_do_not_depend_on_order_or_byte_order():
    arrays = {"b": np.arange(6, dtype=">f4").reshape(2, 3), "a": np.array(2), "c": np.array("sadm-model")}
    chunks = list(canonical_array_bytes(arrays))
    assert chunks[0] == b"a|<i8|()\n" and chunks[2] == b"b|<f4|(2, 3)\n" and chunks[4] == b"c|<U10|()\n"
    assert chunks[3] == np.arange(6, dtype="<f4").tobytes()
    little = {"c": arrays["c"], "b": arrays["b"].astype("<f4"), "a": arrays["a"]}
    assert list(canonical_array_bytes(little)) == chunks
    assert model_fingerprint(iter(chunks)) == model_fingerprint(b"".join(chunks))  # chunks = their concatenation
    assert model_fingerprint(b"".join(chunks)) == hashlib.blake2b(b"".join(chunks), digest_size=8).digest()


def test_both_forms_of_a_model_are_named_by_the_same_scheme(tiny):
    exact, compact = WireModel.exact_of(tiny), WireModel.of(tiny)
    canonical = b"".join(canonical_array_bytes(tiny.decoder_arrays()))
    assert exact.fingerprint == tiny.fingerprint() == hashlib.blake2b(canonical, digest_size=8).digest()
    assert compact.fingerprint == hashlib.blake2b(compact.data, digest_size=8).digest()
    assert exact.fingerprint != compact.fingerprint  # two forms, two models: the stream says which


def _legacy_fingerprint(model) -> bytes:
    """The exact model's fingerprint before issue 14: SHA-256 over the same arrays, first 8 bytes."""
    digest = hashlib.sha256()
    for name, value in sorted(model.decoder_arrays().items()):
        value = np.ascontiguousarray(value)
        digest.update(f"{name}|{value.dtype.str}|{value.shape}".encode())
        digest.update(value.tobytes())
    return digest.digest()[:8]


def test_a_stream_coded_against_the_model_file_under_the_old_scheme_is_refused_in_one_line(tiny, tmp_path):
    path = tmp_path / "tiny.npz"
    tiny.save(path)
    values = np.tile(neutral_vector(tiny), (10, 1))
    data, _, header = encode_parameters(WireModel.exact_of(tiny), values, EncoderSettings(), 30)
    assert data.startswith(encode_header(header))
    old_header = encode_header(dataclasses.replace(header, fingerprint=_legacy_fingerprint(tiny)))
    (tmp_path / "old.sadm").write_bytes(old_header + data[len(encode_header(header)) :])
    result = subprocess.run([sys.executable, "-m", "codec.cli", "decode", "old.sadm", "-m", str(path),
                             "-o", "out.y4m"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sadm: error:")
    assert _legacy_fingerprint(tiny).hex() in lines[0] and "old SHA-256 fingerprint: re-encode" in lines[0]
    assert not (tmp_path / "out.y4m").exists()
