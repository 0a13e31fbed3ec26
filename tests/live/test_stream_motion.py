"""Live calls with the camera-motion layer (issue 17 in a call, `codec.live.motion`): carphone's
held-out frames 72:120 streamed on 127.0.0.1 with the model trained on 0:72 (its body moves, so the
layer's body fits are not empty). The sender's items are the file encoder's, byte for byte; over
TCP the receiver shows what `sadm decode` makes of the call's bytes; over UDP a lost item costs only
its own group's motion."""

from __future__ import annotations

import numpy as np
import pytest

from bitstream.layout import BACKGROUND
from codec.encoder import EncoderSettings, intra_period_for
from codec.live import ClipSource, ReplayAnalyser, SendOptions, run_sender
from codec.live.motion import MotionReceiver, MotionSender
from codec.motion.body import PlateMotion
from codec.motion.clip import code_motion
from codec.motion.coding import N_CAMERA, MotionDecoder, displacements_to_affine, point_displacements_to_affine
from tests.stream_helpers import finish, receiving, record_tcp_bytes

HELD_OUT = slice(72, 120)
FRAMES_PER_PACKET = 10


def _file_layer(carphone, wire, values, intra_period):
    frames, v = carphone.frames[HELD_OUT], values[HELD_OUT]
    layers, report = code_motion(wire.model, frames, v, intra_period, FRAMES_PER_PACKET)
    return layers.get(BACKGROUND, {}), report


@pytest.mark.parametrize("threaded", [True, False])
def test_the_live_sender_frame_by_frame_gives_the_file_items(carphone, wire, values, threaded):
    """48 frames: four whole groups and a short one (8 frames, whose last frame is a control only
    at the end): the items a live sender makes as frames come are the file's, byte for byte, and
    the body moved in them (so the comparison is not of empty items)."""
    period = intra_period_for(EncoderSettings(), carphone.fps)
    items, report = _file_layer(carphone, wire, values, period)
    sender = MotionSender(wire.model, FRAMES_PER_PACKET, period, threaded=threaded)
    live = {}
    frames, v = carphone.frames[HELD_OUT], values[HELD_OUT]
    for t in range(len(frames)):
        sender.frame(t, frames[t], v[t])
        live.update(sender.items())
    sender.finish()
    live.update(sender.items())
    sender.close()
    assert live == items and len(items) == 5
    assert sender.counts.body_estimated == report.body_estimated > 0
    assert sender.counts.controls == report.controls
    assert np.abs(report.decoded[:, N_CAMERA:]).max() >= 1.0  # the body moved by a pixel or more


def test_the_receiver_walk_gives_the_file_decoders_motion(carphone, wire, values):
    """Items fed one by one, each frame asked for once its group's item is in: the plate motion
    is the file decoder's (`MotionDecoder`) to the bit."""
    period = intra_period_for(EncoderSettings(), carphone.fps)
    items, _ = _file_layer(carphone, wire, values, period)
    n = len(values[HELD_OUT])
    receiver = MotionReceiver(wire.model, FRAMES_PER_PACKET, period)
    decoder = MotionDecoder(items, n, FRAMES_PER_PACKET, period, wire.model.width, wire.model.height,
                            receiver.points)
    assert receiver.plate_motion(0) is None  # nothing decoded yet: the plate as it is
    for key in sorted(items):
        receiver.item(key, items[key])
        for t in range(key, min(key + FRAMES_PER_PACKET, n)):
            np.testing.assert_array_equal(receiver.values(t), decoder.displacements[t])
            moved = receiver.plate_motion(t)
            np.testing.assert_array_equal(moved.affine, decoder.affine(t))
            np.testing.assert_array_equal(moved.body, decoder.body(t))
    assert receiver.keys == sorted(items) and not receiver.new_problems()


def _call(carphone, wire, values, *, udp=False, drop=0.0, seed=0, appearance=False):
    frames, v, found = carphone.frames[HELD_OUT], values[HELD_OUT], carphone.tracked.found[HELD_OUT]
    shown: dict[int, np.ndarray] = {}
    with receiving(wire, udp=udp, timeout=10.0, on_frame=lambda i, f, r: shown.__setitem__(i, f)) as (rx, result,
                                                                                                   thread):
        options = SendOptions("127.0.0.1", rx.address[1], udp=udp, realtime=False, timeout=10.0, conventional=None,
                              camera_motion=True, drop=drop, seed=seed, frames_per_packet=FRAMES_PER_PACKET,
                              appearance=appearance)
        sent = run_sender(wire, ClipSource.from_frames(frames, carphone.fps), options,
                          analyser=ReplayAnalyser(v, found))
        session = finish(result, thread).sessions[0]
    return sent, session, shown


@pytest.mark.parametrize("appearance", [False, True])
def test_tcp_call_moves_the_plate_as_sadm_decode_does(carphone, wire, values, monkeypatch, appearance):
    """The call's bytes decode as a file (`sadm decode`) to the frames the receiver showed, the
    body's motion among them (a frame differs from the unmoved plate's render); with the
    appearance layer too, its learned faces drawn on the moved plate."""
    from codec.decoder import decode_bytes, iter_frames

    written = record_tcp_bytes(monkeypatch)
    sent, session, shown = _call(carphone, wire, values, appearance=appearance)
    n = len(values[HELD_OUT])
    assert (session.appearance is not None and session.appearance.counts.updates > 0) == appearance
    assert sorted(shown) == list(range(n)) and sent.motion.items == 5 and session.motion.keys == [0, 10, 20, 30, 40]
    clip = decode_bytes(bytes(written), None, wire=wire)
    assert clip.has_motion and clip.has_appearance == appearance
    notices: list[str] = []
    moved = 0
    for t, frame in enumerate(iter_frames(clip, notices=notices)):
        np.testing.assert_array_equal(frame, shown[t])
        v = session.values[t]
        moved += not np.array_equal(frame, wire.model.render(v[:4], v[4:]))
    assert moved >= n // 2 and not notices


def test_udp_loss_costs_only_the_lost_items_groups(carphone, wire, values):
    """20 % of the datagrams dropped: every frame is still shown; a group whose item and the one
    before it arrived is drawn with the motion the whole layer gives (every UDP item is intra, so
    a loss never breaks the chain past its own group), the others with the last motion held."""
    sent, session, shown = _call(carphone, wire, values, udp=True, drop=0.2, seed=4)
    n = len(values[HELD_OUT])
    period = sent.intra_period
    items, _ = _file_layer(carphone, wire, values, period)
    assert sorted(shown) == list(range(n))
    got = set(session.motion.keys)
    assert got and len(got) < len(items), "the seed is to lose some items but not all"
    assert any("background layer" in e for e in session.events)
    decoder = MotionDecoder(items, n, FRAMES_PER_PACKET, period, wire.model.width, wire.model.height,
                            session.motion.points)
    checked = 0
    for key in sorted(got):
        if key and key - FRAMES_PER_PACKET not in got:
            continue
        for t in range(key, min(key + FRAMES_PER_PACKET, n)):
            v = session.values[t]
            moved = PlateMotion(decoder.affine(t), decoder.body(t), session.motion.weight)
            np.testing.assert_array_equal(shown[t], wire.model.render(v[:4], v[4:], plate_motion=moved))
            checked += 1
    assert checked >= FRAMES_PER_PACKET


def test_the_receiver_holds_the_last_motion_past_a_missing_item(wire):
    """A hand-made walk: controls for group 0, group 1's item lost, group 2's refused (predicted
    from a control the receiver lacks, intra period 30 frames): the frames after hold group 0's
    last control, and the problem is told once."""
    from codec.motion.coding import encode_layer

    n = 30
    values = np.zeros((n, 12))
    values[:, 0] = np.linspace(0.0, 6.0, n)  # the camera drifts right
    items, _ = encode_layer(values, np.ones((n, 12), bool), FRAMES_PER_PACKET, 30)
    receiver = MotionReceiver(wire.model, FRAMES_PER_PACKET, 30)
    receiver.item(0, items[0])
    receiver.item(20, items[20])
    held = receiver.values(9)
    np.testing.assert_array_equal(receiver.values(25), held)
    assert receiver.keys == [0] and len(receiver.new_problems()) == 1 and not receiver.new_problems()
    affine = receiver.plate_motion(25).affine
    np.testing.assert_array_equal(affine, displacements_to_affine(held[:N_CAMERA], wire.model.width,
                                                                  wire.model.height))
    np.testing.assert_array_equal(receiver.plate_motion(25).body, point_displacements_to_affine(held[N_CAMERA:],
                                                                                              receiver.points))


def test_sadm_stream_send_camera_motion_on_the_command_line(carphone, wire, tmp_path, capsys):
    """The command line with its own tracker: --camera-motion sends the layer, both ends say so."""
    from codec.cli.main import main
    from codec.video import write_video

    write_video(tmp_path / "clip.y4m", list(carphone.frames[72:102]), 30)
    with receiving(wire) as (rx, result, thread):
        code = main(["stream", "send", str(tmp_path / "clip.y4m"), "-m", carphone.model_path, "--to",
                     f"127.0.0.1:{rx.address[1]}", "--fast", "--camera-motion"])
        session = finish(result, thread).sessions[0]
    out = capsys.readouterr().out
    assert code == 0 and "camera motion: " in out and session.figures["frames"] == 30, out
    assert session.motion is not None and session.motion.keys == [0, 10, 20]


def test_garbage_items_never_crash_the_receiver(wire):
    """Random keys and payloads (a peer's bytes, past the item's CRC): the receiver refuses or
    walks them and never raises; whatever it draws with is finite."""
    import random

    from codec.parameters import neutral_vector

    rng = random.Random(11)
    receiver = MotionReceiver(wire.model, FRAMES_PER_PACKET, 30)
    v = neutral_vector(wire.model, 0)
    drawn = 0
    for _ in range(500):
        key = rng.choice([rng.randrange(-20, 400), FRAMES_PER_PACKET * rng.randrange(0, 40)])
        receiver.item(key, bytes(rng.randrange(256) for _ in range(rng.randrange(0, 24))))
        moved = receiver.plate_motion(rng.randrange(0, 400))
        if moved is not None:
            assert np.all(np.isfinite(moved.affine)) and np.all(np.isfinite(moved.body))
            if drawn < 20:  # a frame drawn with it: the plate warped and resampled however wild the motion
                frame = wire.model.render(v[:4], v[4:], plate_motion=moved)
                assert frame.shape == wire.model.plate.shape and frame.dtype == np.uint8
                drawn += 1
    assert receiver.items == 500 and receiver.walk.problems and drawn == 20
    assert len(receiver.controls) <= 64


def test_under_a_rate_the_call_counts_the_motion_items(carphone, wire, values):
    """--rate 4 with --camera-motion, 240 frames (carphone 72:120 forth and back): everything the
    call sends, the motion's items with the rest, within +-10 % of the target (the motion's 0.5
    kbit/s left out of the appearance layer's bucket put the call at 4.58 kbit/s, 15 % over)."""
    idx = np.r_[np.arange(72, 120), np.arange(119, 71, -1)]
    idx = np.r_[idx, idx, idx][:240]
    with receiving(wire, timeout=10.0) as (rx, result, thread):
        options = SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=10.0, conventional="vp9",
                              conventional_fit_budget_ms=None, rate_kbps=4.0, camera_motion=True)
        sent = run_sender(wire, ClipSource.from_frames(carphone.frames[idx], carphone.fps), options,
                          analyser=ReplayAnalyser(values[idx], carphone.tracked.found[idx]))
        finish(result, thread)
    f = sent.figures
    kbps = 8 * (f["packet_bytes"] + f.get("layer_bytes", 0)) * float(carphone.fps) / 1000 / sent.frames
    assert sent.motion.item_bytes > 0 and abs(kbps - 4.0) <= 0.4, kbps


def test_a_call_whose_frames_give_no_fit_says_so_once(carphone, wire, values):
    """Flat grey frames (nothing to match the plate to) with carphone's parameters: the sender
    says once, after a second of control frames, that nothing could be fitted; the call goes on
    and every frame is shown on the unmoved plate."""
    import io

    from codec.live.figures import FigurePrinter

    frames = np.full_like(carphone.frames[HELD_OUT], 128)
    err = io.StringIO()
    shown: dict[int, np.ndarray] = {}
    with receiving(wire, timeout=10.0, on_frame=lambda i, f, r: shown.__setitem__(i, f)) as (rx, result, thread):
        options = SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=10.0, conventional=None,
                              camera_motion=True)
        sent = run_sender(wire, ClipSource.from_frames(frames, carphone.fps), options,
                          analyser=ReplayAnalyser(values[HELD_OUT], carphone.tracked.found[HELD_OUT]),
                          printer=FigurePrinter(False, live=False, out=io.StringIO(), err=err))
        session = finish(result, thread).sessions[0]
    assert sent.motion.controls == 10 and sent.motion.estimated == sent.motion.body_estimated == 0
    assert err.getvalue().count("camera motion: none of the first 6 control frames") == 1, err.getvalue()
    v = session.values[-1]
    np.testing.assert_array_equal(shown[len(frames) - 1], wire.model.render(v[:4], v[4:]))
