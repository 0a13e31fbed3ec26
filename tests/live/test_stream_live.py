"""Live streaming end to end on carphone over real sockets on 127.0.0.1 (ephemeral ports).

Every socket has a timeout and every thread is joined with one, so a hang fails the test instead of
blocking the suite. Most senders use precomputed parameters instead of the live tracker (the
tracker itself is covered once, in the bit-exactness test).
"""

from __future__ import annotations

import io
import json
import urllib.request

import numpy as np
import pytest

from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
from codec.live import (
    ClipSource,
    FigurePrinter,
    OutputSink,
    ReplayAnalyser,
    SendOptions,
    run_sender,
)
from codec.parameters import render_parameters
from codec.video import read_video
from tests.stream_helpers import finish, receiving


def send(wire, rx, frames, fps, vals, printer=None, **options):
    """Stream ``frames`` (parameters ``vals``) to ``rx``; options as SendOptions (default --fast)."""
    opts = SendOptions("127.0.0.1", rx.address[1], **{"realtime": False, "timeout": 5.0, **options})
    return run_sender(wire, ClipSource.from_frames(frames, fps), opts, printer=printer, analyser=ReplayAnalyser(vals))


def test_tcp_stream_matches_sadm_encode_bit_for_bit_then_skips_the_model(carphone, wire, values):
    from codec.synthesis import track_clip

    clip = read_video(carphone.path, "72:96")
    tracked = track_clip(clip.frames, float(clip.fps), model=wire.model)  # what `sadm encode` does
    expected_values = analyse_frames(wire.model, clip.frames, tracked.landmarks, tracked.found, texture=False)
    # A live sender cannot see the clip ahead, so it codes what `sadm encode --tables training` codes.
    _, encoded, _ = encode_parameters(wire, expected_values, EncoderSettings(tables="training"), clip.fps,
                                      shot_changes=tracked.shot_change)
    shown = []
    with receiving(sessions=2, on_frame=lambda i, f, ok: shown.append(f)) as (rx, result, thread):
        first = run_sender(wire, ClipSource(carphone.path, "72:96"), SendOptions("127.0.0.1", rx.address[1],
                                                                                  realtime=False, timeout=5.0))
        second = send(wire, rx, carphone.frames[72:82], carphone.fps, values[72:82])
        report = finish(result, thread)
    a, b = report.sessions
    assert first.model_needed and first.model_bytes > 0 and a.model_bytes == first.model_bytes
    assert not second.model_needed and second.model_bytes == 0 and b.model_held and b.model_bytes == 0
    assert first.receiver_frames == 24 and a.completed and a.received.all()
    np.testing.assert_array_equal(a.values, encoded.reconstruction)  # same tracker, DPCM, packets
    np.testing.assert_array_equal(first.reconstruction, encoded.reconstruction)
    np.testing.assert_array_equal(np.stack(shown[:24]), render_parameters(wire.model, encoded.reconstruction, False))
    assert len(shown) == 34


@pytest.mark.parametrize("intra_period", [None, 30])
def test_udp_loss_is_concealed_and_recovered_at_intra_frames(carphone, wire, values, intra_period):
    with receiving(udp=True) as (rx, result, thread):
        sent = send(wire, rx, carphone.frames, carphone.fps, values, udp=True, drop=0.2, seed=4,
                    intra_period=intra_period)
        report = finish(result, thread)
    s = report.sessions[0]
    assert sent.figures["dropped_datagrams"] >= 2
    assert len(s.values) == 120 and s.completed  # no frame missing: concealed ones count
    assert 0 < s.figures["concealed_frames"] == int((~s.received).sum())
    np.testing.assert_array_equal(s.values[s.received], sent.reconstruction[s.received])
    # Each concealed run starts at a packet boundary and lasts until an intra frame (or the end).
    runs, start = [], None
    for i, ok in enumerate(list(s.received) + [True]):
        if not ok and start is None:
            start = i
        elif ok and start is not None:
            runs.append((start, i))
            start = None
    assert sent.intra_period == (intra_period or 10)  # UDP default: every packet starts with an intra frame
    for a, b in runs:
        assert a % 10 == 0 and (b % sent.intra_period == 0 or b == 120), runs
        held = s.values[a:b]
        assert (held == held[0]).all()  # the last parameters, held
    assert s.recoveries_frames == [b - a for a, b in runs if b < 120]


@pytest.mark.parametrize("udp, frames_per_packet", [(False, 10), (True, 1)])
def test_realtime_latency_rate_and_json_figures(carphone, wire, values, udp, frames_per_packet):
    out_rx, out_tx = io.StringIO(), io.StringIO()
    with receiving(udp=udp, printer=FigurePrinter(True, out=out_rx)) as (rx, result, thread):
        sent = send(wire, rx, carphone.frames[72:112], carphone.fps, values[72:112], udp=udp, realtime=True,
                    frames_per_packet=frames_per_packet, printer=FigurePrinter(True, out=out_tx))
        report = finish(result, thread)
    # The sender's own share: a packet's closing frame's capture to the packet leaving (issue 16 part 4).
    t = sent.figures
    assert 0 <= t["send_delay_ms"] <= t["send_delay_p95_ms"] <= t["send_delay_max_ms"] < 1000, t
    f = report.sessions[0].figures
    grouping = (frames_per_packet - 1) / float(carphone.fps) * 1000
    assert f["frames"] == 40 and f["concealed_frames"] == 0
    # Capture -> display beyond the grouping delay, mean over frames: measured, and no frame waits
    # a packet's time more (issue 16's 50 ms bar is `tools.live_bench`'s figure, not a timed test).
    assert 0 <= f["beyond_grouping_ms"] < 1000
    assert f["latency_ms"] == pytest.approx(f["grouping_ms"] + f["beyond_grouping_ms"], abs=1e-6)
    assert f["grouping_ms"] == pytest.approx(grouping, abs=40)
    assert f["kbps_payload"] < 1.5 < f["kbps_wire"]
    lines = [json.loads(x) for x in out_rx.getvalue().splitlines()]
    kinds = {x["type"] for x in lines}
    assert {"figures", "session"} <= kinds
    figures = [x for x in lines if x["type"] == "figures"]
    assert {"kbps_payload", "kbps_wire", "fps", "lost_packets", "concealed_frames", "latency_ms"} <= set(figures[0])
    assert any(json.loads(x)["type"] == "figures" for x in out_tx.getvalue().splitlines())


def test_model_cache_keeps_received_models(carphone, wire, values, tmp_path):
    cache = str(tmp_path / "models")
    for expect_transfer in (True, False):
        with receiving(cache=cache) as (rx, result, thread):
            sent = send(wire, rx, carphone.frames[72:82], carphone.fps, values[72:82])
            report = finish(result, thread)
        assert sent.model_needed is expect_transfer
        assert report.sessions[0].model_held is not expect_transfer
    assert (tmp_path / "models" / (wire.fingerprint.hex() + ".sadmw")).read_bytes() == wire.data


def test_output_file_and_live_view(carphone, wire, values, tmp_path):
    from codec.live.view import LiveView

    out = str(tmp_path / "live.y4m")
    view = LiveView(0).start()
    try:
        assert view.address[0] == "127.0.0.1"
        with receiving(output=OutputSink(out), view=view) as (rx, result, thread):
            send(wire, rx, carphone.frames[72:92], carphone.fps, values[72:92])
            report = finish(result, thread)
        assert report.output_frames == 20
        with urllib.request.urlopen(view.url, timeout=5) as page:
            assert b'src="/stream.mjpg"' in page.read()
        with urllib.request.urlopen(view.url + "frame.jpg", timeout=5) as jpeg:
            assert jpeg.headers["Content-Type"] == "image/jpeg" and jpeg.read(2) == b"\xff\xd8"
        with urllib.request.urlopen(view.url + "figures.json", timeout=5) as figures:
            assert json.loads(figures.read())["frames"] == 20
        with urllib.request.urlopen(view.url + "stream.mjpg", timeout=5) as mjpeg:
            assert "multipart/x-mixed-replace" in mjpeg.headers["Content-Type"]
            assert mjpeg.read(64).startswith(b"--sadmframe\r\nContent-Type: image/jpeg")
    finally:
        view.close()
    rx.output.close()
    clip = read_video(out)
    assert len(clip.frames) == 20
    np.testing.assert_array_equal(clip.frames, render_parameters(wire.model, report.sessions[0].values, False))


def test_a_refining_live_sender_sends_what_the_frame_encoder_refines(carphone, wire):
    from codec.session import FrameEncoder

    with receiving(wire) as (rx, result, thread):
        sent = run_sender(wire, ClipSource(carphone.path, "72:84"),
                          SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=5.0, refine_iterations=1),
                          printer=FigurePrinter(False, out=io.StringIO(), err=io.StringIO()))
        report = finish(result, thread)
    reference = FrameEncoder(wire, carphone.fps, refine_iterations=1)
    for frame in carphone.frames[72:84]:
        reference.encode(frame)
    reference.close()
    assert sent.refine_iterations == 1 and report.sessions[0].received.all()
    np.testing.assert_array_equal(sent.reconstruction, reference.reconstruction)
    plain = FrameEncoder(wire, carphone.fps)
    for frame in carphone.frames[72:84]:
        plain.encode(frame)
    assert not np.array_equal(plain.reconstruction, reference.reconstruction)  # refinement changed what was sent


def test_frames_rendered_ahead_of_their_time_are_the_frames_rendered_when_due(carphone, wire, values, tmp_path):
    # In real time a packet's frames fall due a frame period apart: the receiver renders each next
    # one in the wait before it (`Receiver._prepare`), and what it shows must not change.
    out = str(tmp_path / "ahead.y4m")
    with receiving(output=OutputSink(out)) as (rx, result, thread):
        send(wire, rx, carphone.frames[72:102], carphone.fps, values[72:102], realtime=True)
        report = finish(result, thread)
    rx.output.close()
    session = report.sessions[0]
    assert session.figures["frames"] == 30 and session.made_ahead >= 20  # all but each packet's first
    np.testing.assert_array_equal(read_video(out).frames, render_parameters(wire.model, session.values, False))
