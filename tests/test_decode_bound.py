"""`sadm decode`, `decode_bytes` and `FrameDecoder` output no more than `bitstream.output_bound`
allows, however far a forged packet jumps (issue 19's 140-byte stream), and say so."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from bitstream import OutputLimits, StreamReader
from bitstream.format import EndMarker, Packet, StreamHeader, encode_end, encode_header, encode_packet
from bitstream.output_bound import RESYNC_HOLD_FRAMES
from codec.decoder import damage_report, decode_bytes
from codec.encoder import EncoderSettings, encode_parameters
from codec.parameters import neutral_vector
from codec.session import FrameDecoder
from codec.video import read_video
from codec.wire import WireModel
from tests.tiny_model import train_tiny_model


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """(model path, wire, 20-frame stream: two intra packets of 10, header total 20)."""
    model = train_tiny_model()
    path = tmp_path_factory.mktemp("tiny") / "tiny.npz"
    model.save(path)
    wire = WireModel.exact_of(model)
    values = np.tile(neutral_vector(model), (20, 1)) + np.random.default_rng(0).normal(0.0, 0.1, (20, 9))
    data, _, _ = encode_parameters(wire, values, EncoderSettings(intra_period=10, frames_per_packet=10), 30)
    return str(path), wire, data


def _jump(data: bytes, frame: int, *, declare: bool) -> bytes:
    """The stream with its second packet moved to ``frame`` (valid CRC); without ``declare`` the
    header says no length and the end marker claims ``frame + 10`` frames (the worst case)."""
    parts, header = [], None
    for item in StreamReader(data):
        if isinstance(item, StreamHeader):
            header = item if declare else dataclasses.replace(item, total_frames=None)
            parts.append(encode_header(header))
        elif isinstance(item, Packet):
            parts.append(encode_packet(item.seq, item.payload, item.n_frames, item.intra,
                                       first_frame=frame if item.seq == 1 else item.first_frame,
                                       default_frames=header.frames_per_packet, n_components=header.n_components))
        elif isinstance(item, EndMarker):
            parts.append(encode_end(item.total_frames if declare else frame + 10, item.n_packets))
    return b"".join(parts)


@pytest.mark.parametrize("frame", [5000, 100_000])
def test_decode_bytes_resynchronises_on_a_forged_jump(tiny, frame):
    _, wire, data = tiny
    forged = _jump(data, frame, declare=False)
    assert len(forged) < 140
    clip = decode_bytes(forged, wire=wire)
    assert len(clip.values) == 20 + RESYNC_HOLD_FRAMES and clip.received.sum() == 20
    assert any("resynchronised" in line for line in damage_report(clip))
    declared = decode_bytes(_jump(data, frame, declare=True), wire=wire)
    assert len(declared.values) == 20  # the header's 20 frames, whatever the packet claims


def test_frame_decoder_applies_the_same_bound(tiny):
    _, wire, data = tiny
    forged = _jump(data, 100_000, declare=False)
    decoder = FrameDecoder(wire)
    frames = []
    for i in range(0, len(forged), 7):
        frames += decoder.decode(forged[i : i + 7])
    frames += decoder.close()
    assert len(frames) == decoder.frames == 20 + RESYNC_HOLD_FRAMES
    assert decoder.concealed == RESYNC_HOLD_FRAMES
    assert any("resynchronised" in e.reason for e in decoder.events)
    held = frames[10 : 10 + RESYNC_HOLD_FRAMES]
    assert all(f is held[0] for f in held) and not held[0].flags.writeable  # one frame of memory
    capped = FrameDecoder(wire, OutputLimits(max_frames=12))
    assert len(capped.decode(forged) + capped.close()) == 12 and capped.stopped


def _sadm(*argv, cwd):
    return subprocess.run([sys.executable, "-m", "codec.cli", *argv], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


def test_sadm_decode_of_a_forged_jump_writes_a_bounded_clip_and_says_why(tiny, tmp_path):
    model_path, _, data = tiny
    (tmp_path / "jump.sadm").write_bytes(_jump(data, 100_000, declare=False))
    result = _sadm("decode", "jump.sadm", "-m", model_path, "-o", "out.y4m", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert len(read_video(tmp_path / "out.y4m").frames) == 20 + RESYNC_HOLD_FRAMES
    assert "resynchronised" in result.stderr and "99980 not output" in result.stderr
    assert "Traceback" not in result.stderr


def test_sadm_decode_stops_at_max_frames_and_exits_non_zero(tiny, tmp_path):
    model_path, _, data = tiny
    (tmp_path / "clip.sadm").write_bytes(data)
    result = _sadm("decode", "clip.sadm", "-m", model_path, "-o", "out.y4m", "--max-frames", "12", cwd=tmp_path)
    assert result.returncode == 1
    assert "--max-frames 12" in result.stderr and "holds the first 12 frames only" in result.stderr
    assert len(read_video(tmp_path / "out.y4m").frames) == 12
    result = _sadm("decode", "clip.sadm", "-m", model_path, "-o", "all.y4m", "--max-bytes", "2M", cwd=tmp_path)
    assert result.returncode == 0, result.stderr  # 20 frames of 76032 bytes fit in 2 MiB
    assert len(read_video(tmp_path / "all.y4m").frames) == 20
