"""The one model-stream check (codec.wire.check_stream_model) that file decoding and FrameDecoder share."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from codec.errors import SadmError
from codec.wire import check_stream_model, model_misfit


def _wire(fingerprint: bytes = b"\x01" * 8, n_shape: int = 5, n_texture: int = 30, size=(176, 144)):
    model = SimpleNamespace(shape=SimpleNamespace(n_components=n_shape),
                            texture=SimpleNamespace(n_components=n_texture), width=size[0], height=size[1])
    return SimpleNamespace(fingerprint=fingerprint, model=model)


def _header(fingerprint: bytes = b"\x01" * 8, n_shape: int = 5, n_texture: int = 0, size=(176, 144)):
    return SimpleNamespace(fingerprint=fingerprint, n_shape=n_shape, n_texture=n_texture, width=size[0],
                           height=size[1], counts=(4, n_shape, n_texture))


def test_a_fitting_model_passes_with_or_without_the_texture_layer():
    check_stream_model(_wire(), _header(), "clip.sadm")
    check_stream_model(_wire(), _header(n_texture=30), "clip.sadm")


def test_another_models_stream_is_refused_naming_both_fingerprints():
    with pytest.raises(SadmError, match=r"^clip\.sadm: .*names model 0202020202020202, this one is 0101"):
        check_stream_model(_wire(), _header(fingerprint=b"\x02" * 8), "clip.sadm")


@pytest.mark.parametrize(("header", "why"), [
    (_header(n_shape=4), "component counts"),
    (_header(n_texture=7), "component counts"),
    (_header(size=(192, 144)), "frame size 192x144"),
])
def test_a_stream_whose_counts_or_size_differ_is_refused(header, why):
    assert why in model_misfit(_wire(), header)
    with pytest.raises(SadmError, match=f"^stream: stream {why}"):
        check_stream_model(_wire(), header, "stream")
