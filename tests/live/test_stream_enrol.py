"""Enrolment in the call (issue 16 part 3): a sender with no model records the first seconds, trains
in the background, sends the model in parts while every frame goes as a conventional picture, then
switches to the model; the receiver shows it all as one session. Real sockets on 127.0.0.1;
carphone stands in for the camera."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from bitstream.transport import ControlKind, ControlParser, TransportError, encode_control
from codec.errors import SadmError
from codec.live import ClipSource, SendOptions
from codec.live.enrol_sender import EnrolOptions, run_enrolled
from codec.live.enrol_wire import (
    PICTURE_PIECE_BYTES,
    EnrolStart,
    parse_picture,
    parse_start,
    picture_messages,
)
from codec.metrics import psnr
from tests.stream_helpers import finish, receiving

ENROL_S = 2.0  # carphone at 29.97 frames/s: a 60-frame window


# ------------------------------------------------------------------------------ wire (synthetic)
def test_enrol_start_round_trips_and_bad_values_are_refused():
    start = EnrolStart(176, 144, Fraction(30000, 1001), 60, 10, True)
    messages = ControlParser().feed(start.encode())
    assert len(messages) == 1 and messages[0].kind == ControlKind.ENROL
    assert parse_start(messages[0].body) == start
    body = bytearray(messages[0].body)
    body[0:2] = (9000).to_bytes(2, "big")  # a frame 9000 pixels wide
    with pytest.raises(TransportError, match="frame size"):
        parse_start(bytes(body))
    with pytest.raises(TransportError, match="expected 18"):
        parse_start(bytes(body[:10]))


def test_a_large_picture_goes_in_pieces_and_comes_back_whole():
    entry = bytes(range(256)) * 600  # 153600 bytes: three pieces
    messages = picture_messages(7, entry)
    assert len(messages) == -(-len(entry) // PICTURE_PIECE_BYTES) == 3
    parser = ControlParser()
    got = [parse_picture(m.body) for m in parser.feed(b"".join(messages))]
    assert [(i, last) for i, last, _ in got] == [(7, False), (7, False), (7, True)]
    assert b"".join(piece for _, _, piece in got) == entry


def test_control_parser_stops_at_enrol_done_and_hands_back_the_stream():
    parser = ControlParser(stop_at=frozenset({ControlKind.ENROL_DONE}))
    stream = b"SADM and the rest of the stream header"
    data = encode_control(ControlKind.ENROL_STATUS, "training") + encode_control(ControlKind.ENROL_DONE, b"\0\0\0\1")
    messages = parser.feed(data + stream[:10]) + parser.feed(stream[10:])
    assert [m.kind for m in messages] == [ControlKind.ENROL_STATUS, ControlKind.ENROL_DONE]
    assert parser.stopped and parser.rest() == stream
    with pytest.raises(TransportError, match="body length"):  # a long body only for pictures and model parts
        ControlParser().feed(b"\xa5\x43" + bytes([ControlKind.ENROL_STATUS]) + (2000).to_bytes(2, "big"))


# ------------------------------------------------------------------------------ calls
def _enrolled_call(frames, fps, enrol_s, tmp_path=None, *, realtime=False, timeout=5.0, tries=1):
    """Stream ``frames`` with no model; returns (sender report or the SadmError, receive report,
    shown frame indices in order, shown frames by index, the receiver)."""
    order: list[int] = []
    shown: dict[int, np.ndarray] = {}

    def on_frame(index, frame, received):
        order.append(index)
        shown[index] = frame

    from codec.live import OutputSink

    save = None if tmp_path is None else str(tmp_path / "enrolled.npz")
    output = None if tmp_path is None else OutputSink(str(tmp_path / "call.y4m"))
    with receiving(None, on_frame=on_frame, timeout=timeout, output=output) as (rx, result, thread):
        options = SendOptions("127.0.0.1", rx.address[1], realtime=realtime, timeout=timeout, conventional="vp9",
                              conventional_fit_budget_ms=None)
        try:
            sent = run_enrolled(ClipSource.from_frames(frames, fps), options,
                                EnrolOptions(seconds=enrol_s, save_model=save, tries=tries))
        except SadmError as exc:
            rx.stop()
            sent = exc
        report = finish(result, thread)
    if output is not None:
        output.close()
    return sent, report, order, shown, rx


@pytest.fixture(scope="module")
def enrolled(carphone, tmp_path_factory):
    return _enrolled_call(carphone.frames, carphone.fps, ENROL_S, tmp_path_factory.mktemp("enrol"))


def test_enrolment_shows_every_frame_then_switches_to_the_model(carphone, enrolled):
    sent, report, order, shown, rx = enrolled
    n = len(carphone.frames)
    assert order == list(range(n))  # every frame once, in order: no gap, no duplicate at the switch
    session = report.sessions[0]
    assert report.output_frames == n and session.completed and len(report.sessions) == 1  # -o: every frame
    e, k = session.enrolment, sent.enrolment.frames
    assert e["frames"] == k and k >= round(ENROL_S * float(carphone.fps)) and sent.receiver_frames == n
    assert sent.frames == session.figures["frames"] == n - k > 0  # the model's frames follow the pictures
    for t in range(k):  # enrolment: the conventional codec's pictures of the source
        assert psnr(carphone.frames[t][..., 0], shown[t][..., 0]) > 25.0, t
    wire = rx.store.get(bytes.fromhex(e["fingerprint"]))
    assert session.conventional.frames == 0
    for j, v in enumerate(session.values):  # then the model's render of the parameters received (no texture)
        np.testing.assert_array_equal(shown[k + j], wire.model.render(v[:4], v[4:], None))
    # the frame after the switch shows frame k, not a repeat of the picture before it
    face = (slice(30, 110), slice(50, 130))
    assert not np.array_equal(shown[k][face], shown[k - 1][face])


def test_the_receiver_holds_the_model_the_sender_trained_sent_in_parts_while_pictures_flowed(enrolled):
    from codec.model.face_model import FaceModel
    from codec.wire import WireModel

    sent, report, _, _, rx = enrolled
    e, r = report.sessions[0].enrolment, sent.enrolment
    assert e["fingerprint"] == r.fingerprint and e["model_bytes"] == r.model_bytes > 10_000
    saved = WireModel.of(FaceModel.load(r.saved))  # --save-model keeps the very model sent
    assert saved.fingerprint.hex() == r.fingerprint and rx.store.get(saved.fingerprint).data == saved.data
    assert r.model_parts > 1 and e["pictures_during_model"] >= r.model_parts - 1 > 0
    assert r.train_cpu_s > 0 and r.faces == r.window
    # The stream's analyser was warmed on frames of the transfer (so the switch does not wait for
    # dlib's detector); the stream's figures count only the stream's own frames.
    assert 1 <= r.warmed_frames <= r.model_parts and sent.frames == report.sessions[0].figures["frames"]


def test_a_faceless_camera_stops_enrolment_with_one_line_and_the_receiver_keeps_the_pictures():
    rng = np.random.default_rng(0)
    ramp = np.linspace(40, 200, 176, dtype=np.float32)[None, :, None]
    frames = np.stack([np.clip(ramp + rng.normal(0, 6, (144, 176, 3)), 0, 255).astype(np.uint8)
                       for _ in range(24)])
    frames[..., 1:] = 128
    sent, report, order, _, _ = _enrolled_call(frames, Fraction(30), 0.5)
    assert isinstance(sent, SadmError) and "\n" not in str(sent)
    assert "no face in 0.5 s" in str(sent) and "keep your face in view" in str(sent)
    assert report.sessions == [] and any("enrolment failed at the sender: enrolment: no face" in r
                                         for r in report.refused)
    assert order == list(range(15))  # the window's pictures were shown; the sender stopped after it


def test_enrolment_records_again_after_a_faceless_window_and_trains_on_the_window_with_the_face(carphone):
    """Someone out of view as the call starts: the first window has no face, so the sender says so
    to both ends and records the next one; the call goes on to the model without a gap."""
    grey = np.full((15, *carphone.frames.shape[1:]), 128, np.uint8)
    grey[..., 0] = 90
    frames = np.concatenate([grey, carphone.frames[:75]])
    sent, report, order, _, _ = _enrolled_call(frames, carphone.fps, 0.5, tries=2)
    assert not isinstance(sent, SadmError), sent
    e = sent.enrolment
    assert e.attempts == 2 and e.window_start == 15 and e.faces >= 10 and e.window == 15
    assert order == list(range(len(frames)))  # every frame once, in order, across the retry and the switch
    session = report.sessions[0]
    assert session.completed and session.enrolment["frames"] == e.frames > 30
    # two faceless windows in a row with two tries: one line that says it tried twice
    sent, report, order, _, _ = _enrolled_call(np.concatenate([grey, grey, grey]), carphone.fps, 0.5, tries=2)
    assert isinstance(sent, SadmError) and "\n" not in str(sent)
    assert "no face in 0.5 s" in str(sent) and "on try 2 of 2; keep your face in view" in str(sent), sent
    assert order == list(range(30)) and report.sessions == []


def test_a_clip_shorter_than_the_window_and_a_window_too_short_are_one_line_errors(carphone):
    sent, report, order, _, _ = _enrolled_call(carphone.frames[:20], carphone.fps, ENROL_S)
    assert isinstance(sent, SadmError) and "ended after 20 frames" in str(sent) and "--enrol 2 records 60" in str(sent)
    assert order == list(range(20)) and any("enrolment failed" in r for r in report.refused)
    with pytest.raises(SadmError, match=r"--enrol 0.1: 3 frames at 29.97 frames/s; at least 10 are needed"):
        run_enrolled(ClipSource.from_frames(carphone.frames, carphone.fps), SendOptions("127.0.0.1", 9),
                     EnrolOptions(seconds=0.1))


def test_the_command_line_says_one_line_for_a_faceless_camera_and_for_enrol_with_a_model(tmp_path, carphone):
    import subprocess
    import sys

    from codec.video import write_video

    grey = np.full((24, 144, 176, 3), 128, np.uint8)
    write_video(str(tmp_path / "grey.y4m"), grey, Fraction(30))
    with receiving(None) as (rx, result, thread):
        run = subprocess.run([sys.executable, "-m", "codec.cli", "stream", "send", "grey.y4m", "--enrol", "0.5",
                              "--enrol-tries", "1", "--fast", "--to", f"127.0.0.1:{rx.address[1]}", "--timeout", "5"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    last = run.stderr.strip().splitlines()[-1]
    assert last == "sadm: error: enrolment: no face in 0.5 s of grey.y4m (15 frames); keep your face in view", last
    with receiving(None) as (rx, result, thread):  # by default it records again; the clip ends during the retry
        run = subprocess.run([sys.executable, "-m", "codec.cli", "stream", "send", "grey.y4m", "--enrol", "0.5",
                              "--fast", "--to", f"127.0.0.1:{rx.address[1]}", "--timeout", "5"], cwd=tmp_path,
                             capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    lines = run.stderr.strip().splitlines()
    assert any("no face in 0.5 s of grey.y4m (15 frames); recording again (try 2 of 3)" in line for line in lines)
    assert lines[-1] == ("sadm: error: enrolment: grey.y4m ended after 24 frames, 9 into try 2 of 3 (before it: no "
                         "face in 0.5 s of grey.y4m (15 frames)); keep your face in view, or give -m MODEL"), lines[-1]
    run = subprocess.run([sys.executable, "-m", "codec.cli", "stream", "send", "grey.y4m", "-m", carphone.model_path,
                          "--enrol", "4", "--to", "127.0.0.1:9"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2 and run.stderr.strip().splitlines() == [
        f"sadm: error: --enrol is for a call that trains its model (without -m); -m {carphone.model_path} gives one"]
    run = subprocess.run([sys.executable, "-m", "codec.cli", "stream", "send", "grey.y4m", "-m", carphone.model_path,
                          "--enrol-tries", "2", "--to", "127.0.0.1:9"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 2 and run.stderr.strip().splitlines()[-1].startswith("sadm: error: --enrol-tries is for")


def test_a_short_enrolment_window_trains_with_as_many_components_as_its_frames_allow(carphone):
    """The smallest window enrolment accepts (`MIN_FACES` frames with a face) trains; with the
    default 30 texture components it failed ("30 training frames allow 1 to 29")."""
    from codec.live.trainer import MIN_FACES, enrolment_config
    from codec.model.face_model import TrainConfig, train

    default = TrainConfig()
    assert enrolment_config(1000).texture_components == default.texture_components
    assert enrolment_config(1000).shape_components == default.shape_components
    for faces in (MIN_FACES, 30):
        config = enrolment_config(faces)
        assert config.texture_components == min(default.texture_components, faces - 1)
        model, report, _ = train(carphone.frames[:faces], carphone.tracked.landmarks[:faces], carphone.fps, config)
        assert report.frames == faces and report.texture_components <= faces - 1
