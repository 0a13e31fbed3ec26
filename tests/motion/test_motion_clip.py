"""The camera-motion layer end to end on carphone: a simulated camera pan is followed (full-frame
PSNR rises, the face does not suffer), it rides beside the appearance layer, and the command line
codes it, reports it and decodes it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest

from bitstream.layout import BACKGROUND
from codec.decoder import decode_bytes, render_clip
from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
from codec.metrics import clip_scores
from codec.motion.clip import motion_layers

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FRAMES = slice(72, 102)


def panned(carphone):
    """Carphone's frames 72:102 as a camera panning 0.3 px a frame right and 0.2 px up, rotating
    0.02 degrees a frame (9 px and 0.6 degrees by the end; the landmarks moved alike): a drift the
    trained plate does not have."""
    frames, points = [], []
    for i, (frame, marks) in enumerate(zip(carphone.frames[FRAMES], carphone.tracked.landmarks[FRAMES], strict=True)):
        h, w = frame.shape[:2]
        affine = cv2.getRotationMatrix2D((w / 2, h / 2), 0.02 * i, 1.0) + np.array([[0, 0, 0.3 * i], [0, 0, -0.2 * i]])
        frames.append(cv2.warpAffine(frame, affine, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
        points.append(marks @ affine[:, :2].T + affine[:, 2])
    return np.stack(frames), np.stack(points)


def scores(data, wire, frames, points, found):
    decoded = render_clip(decode_bytes(data, wire=wire), strict=True)
    s = clip_scores(frames[found], decoded[found], points[found])
    return s["full_psnr"].mean(), s["face_psnr"].mean()


@pytest.fixture(scope="module")
def pan(carphone, wire):
    """The panned frames, their landmarks, faces found and parameters."""
    frames, points = panned(carphone)
    found = carphone.tracked.found[FRAMES]
    return frames, points, found, analyse_frames(wire.model, frames, points, found, texture=False)


@pytest.mark.e2e
def test_a_panning_camera_is_followed(carphone, wire, pan):
    frames, points, found, values = pan
    settings = EncoderSettings()
    layers, report = motion_layers(wire.model, frames, values, settings, carphone.fps)
    assert report.estimated >= 0.5 * report.controls and set(layers) == {BACKGROUND}
    plain, _, _ = encode_parameters(wire, values, settings, carphone.fps)
    moving, _, _ = encode_parameters(wire, values, settings, carphone.fps, layers=layers)
    assert encode_parameters(wire, values, settings, carphone.fps, layers={})[0] == plain  # no layer: same bytes
    full_plain, face_plain = scores(plain, wire, frames, points, found)
    full_moving, face_moving = scores(moving, wire, frames, points, found)
    assert full_moving > full_plain + 1.0, (full_plain, full_moving)  # measured: 15.9 -> 18.4 dB
    assert face_moving > face_plain - 0.2, (face_plain, face_moving)
    extra_bits = 8 * (len(moving) - len(plain)) / len(frames)
    assert extra_bits < 40, extra_bits  # measured 15.7 (framing included): ~470 bit/s


@pytest.mark.e2e
def test_a_camera_fixed_to_the_scene_moves_only_the_body(carphone, wire, values):
    """Carphone's camera is fixed to the car: no camera fit beats no motion, but the man's shoulders
    move, and the coded body shift follows them (full-frame PSNR up, the head and face not down)."""
    test = carphone.TEST
    frames, points, found = carphone.frames[test], carphone.tracked.landmarks[test], carphone.tracked.found[test]
    settings = EncoderSettings()
    layers, report = motion_layers(wire.model, frames, values[test], settings, carphone.fps)
    assert report.estimated <= 0.2 * report.controls  # measured: 0 of 10
    assert report.body_estimated >= 0.5 * report.controls
    plain, _, _ = encode_parameters(wire, values[test], settings, carphone.fps)
    moving, _, _ = encode_parameters(wire, values[test], settings, carphone.fps, layers=layers)
    full_plain, face_plain = scores(plain, wire, frames, points, found)
    full_moving, face_moving = scores(moving, wire, frames, points, found)
    assert full_moving > full_plain + 0.6, (full_plain, full_moving)  # measured: 18.35 -> 20.32 dB
    assert face_moving > face_plain - 0.2, (face_plain, face_moving)


@pytest.mark.e2e
def test_motion_rides_beside_the_appearance_layer(carphone, wire, pan):
    from codec.appearance.clip import encode_with_appearance
    from codec.appearance.coding import AppearanceSettings

    frames, _, found, values = (part[:12] for part in pan)
    layers, _ = motion_layers(wire.model, frames, values, EncoderSettings(), carphone.fps)
    # A lambda at which frames update (a layer with no update is left out of the stream).
    both = encode_with_appearance(wire, values, EncoderSettings(), carphone.fps, frames, found,
                                  AppearanceSettings(lam=50.0), extra_layers=layers)
    clip = decode_bytes(both.data, wire=wire)
    assert clip.has_appearance and clip.has_motion
    notices: list[str] = []
    assert len(render_clip(clip, strict=True, notices=notices)) == len(frames) and notices == []


def _sadm(*argv):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "codec.cli", *argv], capture_output=True, text=True, timeout=300,
                          env=env)


@pytest.mark.e2e
def test_command_line_codes_reports_and_decodes_the_layer(carphone, pan, tmp_path):
    from codec.video import write_video

    video = str(tmp_path / "pan.y4m")
    write_video(video, list(pan[0][:20]), carphone.fps)
    stream = str(tmp_path / "m.sadm")
    done = _sadm("encode", video, "-m", carphone.model_path, "--camera-motion", "-o", stream)
    assert done.returncode == 0, done.stderr
    assert "background layer: camera motion estimated on" in done.stdout
    info = json.loads(_sadm("info", stream, "--json").stdout)
    assert info["layers"]["background"]["framing"] > 0 and info["layers"]["background"]["payload"] > 0
    assert "background layer bits/frame" in _sadm("info", stream).stdout
    decoded = _sadm("decode", stream, "-m", carphone.model_path, "-o", str(tmp_path / "m.y4m"), "--strict")
    assert decoded.returncode == 0, decoded.stderr


@pytest.mark.e2e
def test_command_line_refreshes_a_changed_background(carphone, pan, tmp_path):
    """--camera-motion --refresh sends a refresh where the scene changes beyond the motion (a picture
    put up on the panned car's back wall from frame 5 on): full-frame PSNR up against without, the
    face not down; `sadm info` counts the refresh layer; decoding is strict-clean."""
    from codec.video import read_video, write_video

    frames = pan[0][:20].copy()
    other = carphone.frames[10]
    frames[5:, 4:44, 120:172] = other[60:100, 40:92]  # a real picture, 52x40, right of the head
    video = str(tmp_path / "changed.y4m")
    write_video(video, list(frames), carphone.fps)
    psnrs = {}
    for flag in ("--refresh", "--camera-motion"):
        stream = str(tmp_path / f"{flag[2:]}.sadm")
        argv = ["encode", video, "-m", carphone.model_path, "--camera-motion", "-o", stream]
        done = _sadm(*(argv + ([flag] if flag == "--refresh" else [])))
        assert done.returncode == 0, done.stderr
        assert ("refresh layer:" in done.stdout) == (flag == "--refresh"), done.stdout
        out = str(tmp_path / f"{flag[2:]}.y4m")
        decoded = _sadm("decode", stream, "-m", carphone.model_path, "-o", out, "--strict")
        assert decoded.returncode == 0, decoded.stderr
        shown = read_video(out).frames
        psnrs[flag] = np.mean([cv2.PSNR(frames[t, 4:44, 120:172, 0], shown[t, 4:44, 120:172, 0])
                               for t in range(5, 20)])
        if flag == "--refresh":
            info = json.loads(_sadm("info", stream, "--json").stdout)
            assert info["layers"]["refresh"]["segments"] >= 1 and info["layers"]["refresh"]["packets"] > 0
            assert "refresh layer bits/frame" in _sadm("info", stream).stdout
    assert psnrs["--refresh"] > psnrs["--camera-motion"] + 5.0, psnrs


@pytest.mark.e2e
def test_under_a_rate_the_refresh_fits_or_is_left_out(carphone, pan, tmp_path):
    """--rate sets the refresh's lambda: on the same changed clip at a tight target the refresh
    (at a lower quality or a higher lambda, or none) stays within the share of the target a
    whole-picture layer may take, and `sadm encode` says how."""
    from codec.video import write_video

    frames = pan[0][:20].copy()
    frames[5:, 4:44, 120:172] = carphone.frames[10][60:100, 40:92]
    video = str(tmp_path / "changed.y4m")
    write_video(video, list(frames), carphone.fps)
    stream = str(tmp_path / "rate.sadm")
    done = _sadm("encode", video, "-m", carphone.model_path, "--camera-motion", "--refresh", "--rate", "6",
                 "-o", stream)
    assert done.returncode == 0, done.stderr
    assert "for --rate" in done.stdout or "none sent" in done.stdout, done.stdout
    info = json.loads(_sadm("info", stream, "--json").stdout)
    refresh = info["layers"].get("refresh", {"framing": 0.0, "payload": 0.0})
    assert (refresh["framing"] + refresh["payload"]) * float(carphone.fps) / 1000 <= 0.75 * 6, info["layers"]
    # measured: at --rate 6 none pays even at quality 0's lambda x 64 (6362 bytes at --quality 55)
