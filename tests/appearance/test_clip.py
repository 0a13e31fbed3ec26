"""The appearance layer on carphone: both ends hold the same state, rate control, loss, bad input."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from bitstream.layout import APPEARANCE
from codec.appearance.clip import encode_with_appearance, stream_kbps
from codec.appearance.coding import AppearanceSettings
from codec.decoder import decode_bytes, iter_frames
from codec.encoder import EncoderSettings
from codec.errors import SadmError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def layered(carphone, wire, values):
    test = carphone.TEST
    return encode_with_appearance(wire, values[test], EncoderSettings(), carphone.fps, carphone.frames[test],
                                  carphone.tracked.found[test], AppearanceSettings(lam=150.0), digests=True)


def _walk_digests(clip) -> list[str]:
    from codec.parameters import ParameterLayout

    walk = clip.appearance_decoder(strict=True)
    layout = ParameterLayout.of(clip.wire.model)
    out = []
    for t, row in enumerate(clip.values):
        walk.texture(t, row[layout.pose], row[layout.shape], True)
        out.append(walk.layer.state.digest())
    return out


def test_decoder_holds_the_encoders_state_after_every_frame(layered, wire):
    kinds = layered.report.counts()
    assert kinds.get("innovation", 0) >= 1 and kinds.get("correction", 0) >= 1  # the layer is exercised
    clip = decode_bytes(layered.data, wire=wire)
    assert _walk_digests(clip) == layered.report.digests


def test_layer_buys_face_psnr_over_sadm_alone(layered, carphone, wire, values):
    from codec.encoder import encode_parameters
    from codec.metrics import clip_scores

    test = carphone.TEST
    points = carphone.tracked.landmarks[test]
    with_layer = np.stack(list(iter_frames(decode_bytes(layered.data, wire=wire))))
    plain, _, _ = encode_parameters(wire, values[test], EncoderSettings(), carphone.fps)
    without = np.stack(list(iter_frames(decode_bytes(plain, wire=wire))))
    frames = carphone.frames[test]
    gain = clip_scores(frames, with_layer, points)["face_psnr"].mean() - \
        clip_scores(frames, without, points)["face_psnr"].mean()
    assert gain > 0.5  # measured +1.5 dB at this lambda; the layer must at least clearly help


def _frames_hash(data: bytes, wire) -> str:
    h = hashlib.sha256()
    for frame in iter_frames(decode_bytes(data, wire=wire)):
        h.update(frame.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("env", [{"OPENBLAS_CORETYPE": "Sandybridge", "OPENBLAS_NUM_THREADS": "1"},
                                 {"OPENBLAS_NUM_THREADS": "2"}])
def test_frames_are_identical_under_another_blas_kernel_and_thread_count(layered, wire, tmp_path, env):
    stream = tmp_path / "a.sadm"
    stream.write_bytes(layered.data)
    model = tmp_path / "wire.sadmw"
    model.write_bytes(wire.data)
    code = ("import sys; from tests.appearance.test_clip import _frames_hash; from codec.wire import WireModel;"
            f"w = WireModel.from_bytes(open({str(model)!r}, 'rb').read(), 'm');"
            f"print(_frames_hash(open({str(stream)!r}, 'rb').read(), w))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, **env}, capture_output=True,
                         text=True, timeout=300, check=True)
    assert out.stdout.strip() == _frames_hash(layered.data, wire)


def test_rate_control_meets_its_target_within_ten_percent(carphone, wire, values):
    """At 2 kbit/s no lambda does it with the default settings (one innovation makes 2.86 kbit/s,
    none 1.07): the search goes on to its fallbacks (`codec.appearance.clip.fallbacks`)."""
    test = carphone.TEST
    for target in (2.0, 6.0):
        coded = encode_with_appearance(wire, values[test], EncoderSettings(), carphone.fps, carphone.frames[test],
                                       carphone.tracked.found[test], AppearanceSettings(lam=1.0), rate_kbps=target)
        rate = stream_kbps(coded, float(carphone.fps), len(values[test]))
        assert abs(rate - target) <= 0.1 * target, (target, rate)


def _drop_layer_item(data: bytes, wire, frame: int) -> bytes:
    """The stream with the appearance item keyed at ``frame`` cut out."""
    from bitstream.items import LayerItem
    from bitstream.stream import StreamReader

    for item in StreamReader(data):
        if isinstance(item, LayerItem) and item.layer == APPEARANCE and item.frame == frame:
            return data[: item.offset] + data[item.offset + item.size:]
    raise AssertionError(f"no appearance item at frame {frame}")


def test_a_lost_update_stops_the_layer_without_drift_and_strict_makes_it_an_error(layered, wire):
    keys = sorted(decode_bytes(layered.data, wire=wire).stream.layers[APPEARANCE])
    lost = keys[len(keys) // 2]
    damaged = _drop_layer_item(layered.data, wire, lost)
    clean = list(iter_frames(decode_bytes(layered.data, wire=wire)))
    notices: list[str] = []
    frames = list(iter_frames(decode_bytes(damaged, wire=wire), notices=notices))
    assert len(frames) == len(clean)
    assert all(np.array_equal(a, b) for a, b in zip(frames[:lost], clean[:lost], strict=True))
    later_updates = [k for k in keys if k > lost]
    if later_updates:  # the next update sees the hole: the layer stops and says so once
        assert len(notices) == 1 and "appearance layer stopped" in notices[0]
    with pytest.raises(SadmError, match="appearance"):
        list(iter_frames(decode_bytes(damaged, wire=wire), strict=True))


def _sadm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "codec.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def test_command_line_codes_the_layer_and_info_splits_it(carphone, tmp_path):
    import json

    stream = str(tmp_path / "r.sadm")
    done = _sadm("encode", carphone.path, "-m", carphone.model_path, "--frames", "72:102", "--appearance",
                 "--quality", "45", "-o", stream)
    assert done.returncode == 0, done.stderr
    assert "appearance layer" in done.stdout
    info = json.loads(_sadm("info", stream, "--json").stdout)
    parts = info["layers"]["appearance"]
    assert parts["setup"] > 0 and parts["framing"] > 0
    assert abs(sum(parts[k] for k in ("setup", "corrections", "innovations", "fields")) - parts["payload"]) < 1e-6
    decoded = _sadm("decode", stream, "-m", carphone.model_path, "-o", str(tmp_path / "r.y4m"), "--strict")
    assert decoded.returncode == 0, decoded.stderr


@pytest.mark.parametrize("flags, message", [(["--rate", "fast"], "a rate in kbit/s"),
                                            (["--appearance", "--texture"], "does not combine with --texture")])
def test_bad_appearance_flags_get_one_line(carphone, tmp_path, flags, message):
    done = _sadm("encode", carphone.path, "-m", carphone.model_path, "--frames", "72:80", *flags,
                 "-o", str(tmp_path / "x.sadm"))
    assert done.returncode != 0 and message in done.stderr
    assert "Traceback" not in done.stderr and not (tmp_path / "x.sadm").exists()


def test_a_lambda_at_which_no_frame_updates_leaves_the_layer_out(carphone, wire, values):
    """At a lambda where nothing pays, the stream carries no appearance item (not even the setup)
    and decodes to SADM alone's frames: SADM-only rates cost no more than SADM alone."""
    from codec.encoder import encode_parameters

    test = slice(72, 84)
    none = encode_with_appearance(wire, values[test], EncoderSettings(), carphone.fps, carphone.frames[test],
                                  carphone.tracked.found[test], AppearanceSettings(lam=1e9))
    assert set(none.report.counts()) <= {"none", "nothing"} and none.report.bytes_by_part["setup"] == 0
    clip = decode_bytes(none.data, wire=wire)
    assert not clip.has_appearance
    plain, _, _ = encode_parameters(wire, values[test], EncoderSettings(), carphone.fps)
    np.testing.assert_array_equal(np.stack(list(iter_frames(clip))),
                                  np.stack(list(iter_frames(decode_bytes(plain, wire=wire)))))
    assert len(none.data) <= len(plain) + 4  # the layer flag's header bits, no items
