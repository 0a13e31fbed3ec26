"""Bounded work in the live receiver: jumps in the frame index, chains of jumps, the per-session
frame cap, and peers that try to hold the receiver (trickling bytes, floods of junk connections).

Real sockets on 127.0.0.1 (ephemeral ports); every socket has a timeout and every thread a join
bound, so a hang fails the test instead of blocking the suite.
"""

from __future__ import annotations

import contextlib
import socket
import time

import pytest

from bitstream.format import StreamHeader, encode_end, encode_packet
from bitstream.transport import ControlKind, ControlParser, encode_control, recv_control
from codec.errors import SadmError
from codec.live import ClipSource, ReplayAnalyser, SendOptions, run_sender
from codec.live.budget import LOSS_RATIO, SLACK_S
from tests.stream_helpers import finish, receiving, stream_items

SOCK_S = 5.0


@pytest.fixture(scope="module")
def stream(carphone, wire, values):
    """A 30-frame stream as items: header bytes, parsed header, packets (parsed and bytes), end."""
    items, cut, _ = stream_items(wire, values[72:102], carphone.fps)
    return {"header_bytes": cut[0], "header": items[0], "packets": items[1:4], "packet_bytes": cut[1:4],
            "end": cut[4]}


def jumped(stream, first_frame: int, seq: int = 1) -> bytes:
    """The stream's first (intra) packet again, re-indexed to start at ``first_frame``."""
    pkt, header = stream["packets"][0], stream["header"]
    return encode_packet(seq, pkt.payload, pkt.n_frames, True, first_frame=first_frame,
                         default_frames=header.frames_per_packet, n_components=header.n_components)


def client(rx) -> socket.socket:
    return socket.create_connection(("127.0.0.1", rx.address[1]), timeout=SOCK_S)


def answer(sock):
    return recv_control(sock, ControlParser(), SOCK_S, "receiver")


def allowed(received: int, seconds: float, header: StreamHeader) -> int:
    """The concealment budget's bound (codec.live.budget) for a session that lasted ``seconds``."""
    margin = header.intra_period + 2 * header.frames_per_packet
    return received + margin + LOSS_RATIO * received + int((seconds + SLACK_S) * float(header.frame_rate))


@pytest.mark.parametrize("udp", [False, True])
def test_a_jump_to_frame_30000_is_a_resynchronisation_not_30000_concealed_frames(wire, stream, udp):
    """The issue's case: a valid 93-byte stream whose second packet jumps to frame 30000."""
    first, far = stream["packet_bytes"][0], jumped(stream, 30000)
    end = encode_end(30010, 2)
    assert len(stream["header_bytes"] + first + far + end) < 160
    started = time.monotonic()
    with receiving(wire, udp=udp) as (rx, result, thread), client(rx) as c:
        c.sendall(stream["header_bytes"])
        assert answer(c).kind == ControlKind.HAVE_MODEL
        if udp:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                u.bind(("127.0.0.1", 0))
                c.sendall(encode_control(ControlKind.UDP_SOURCE, u.getsockname()[1].to_bytes(2, "big")))
                time.sleep(0.05)
                for datagram in (first, far):
                    u.sendto(datagram, ("127.0.0.1", rx.address[1]))
                time.sleep(0.1)
                c.sendall(encode_control(ControlKind.END, end))
        else:
            c.sendall(first + far + end)
        bye = answer(c)
        report = finish(result, thread)
    s = report.sessions[0]
    seconds = time.monotonic() - started
    assert bye.kind == ControlKind.BYE and s.completed
    assert int(bye.text) == len(s.values) <= allowed(20, seconds, stream["header"]) < 1000
    assert s.received.sum() == 20  # both packets decoded; what lies between is skipped, not concealed
    assert any("resynchronised" in e for e in s.events)


def test_chains_of_jumps_draw_on_one_budget(wire, stream):
    """60 packets, each jumping 45 frames (under one intra period plus margin each): together they
    may not conceal more than the budget allows for the frames really received."""
    header = stream["header"]
    started = time.monotonic()
    with receiving(wire) as (rx, result, thread), client(rx) as c:
        c.sendall(stream["header_bytes"])
        assert answer(c).kind == ControlKind.HAVE_MODEL
        packets = [jumped(stream, 55 * k, seq=k % 256) for k in range(60)]
        c.sendall(b"".join(packets) + encode_end(55 * 60, 60))
        bye = answer(c)
        report = finish(result, thread)
    s = report.sessions[0]
    received = int(s.received.sum())
    assert received == 600 and bye.kind == ControlKind.BYE
    assert len(s.values) <= allowed(received, time.monotonic() - started, header)
    assert len(s.values) < 55 * 60  # the 2700 claimed gap frames were not all concealed


def test_max_frames_ends_a_session(wire, carphone, values):
    with receiving(wire, max_frames=25) as (rx, result, thread):
        opts = SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=SOCK_S)
        with contextlib.suppress(SadmError):  # the sender sees the receiver end the session
            run_sender(wire, ClipSource.from_frames(carphone.frames[72:112], carphone.fps), opts,
                       analyser=ReplayAnalyser(values[72:112]))
        rx.stop()
        thread.join(SOCK_S)
        report = result["report"]
    s = report.sessions[0]
    assert len(s.values) == 25 and not s.completed and "--max-frames" in s.reason


def test_a_trickling_peer_cannot_hold_the_session(wire, carphone, values, stream):
    """After a valid header, one byte every 0.3 s: the packet deadline (1 s) is not moved by bytes."""
    with receiving(wire, timeout=1.0) as (rx, result, thread):
        with client(rx) as c:
            c.sendall(stream["header_bytes"])
            assert answer(c).kind == ControlKind.HAVE_MODEL
            started = time.monotonic()
            closed = False
            for byte in stream["packet_bytes"][0] * 3:
                try:
                    c.sendall(bytes([byte]))
                except OSError:
                    closed = True
                    break
                time.sleep(0.3)
                if time.monotonic() - started > 4.0:
                    break
            held = time.monotonic() - started
        assert closed or held < 4.0
        assert held < 3.0, f"the trickling peer held the session for {held:.1f} s"
        sent = run_sender(wire, ClipSource.from_frames(carphone.frames[72:82], carphone.fps),
                          SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=SOCK_S),
                          analyser=ReplayAnalyser(values[72:82]))
        report = finish(result, thread)
    assert sent.receiver_frames == 10
    assert any("packet timeout" in r.reason for r in report.sessions)


def test_a_trickled_header_is_dropped_at_the_header_deadline(wire, stream):
    with receiving(wire, header_s=0.6, timeout=5.0) as (rx, result, thread), client(rx) as c:
        started = time.monotonic()
        dropped = False
        for byte in stream["header_bytes"]:
            try:
                c.sendall(bytes([byte]))
                time.sleep(0.1)
            except OSError:
                dropped = True
                break
        if not dropped:
            c.settimeout(3.0)
            with pytest.raises(OSError):
                while c.recv(64):
                    pass
                raise ConnectionResetError
        assert time.monotonic() - started < 3.0
        rx.stop()
    assert any("header timeout" in r for r in rx.refused)


@pytest.mark.parametrize("pending", [64, 8])
def test_fifty_junk_connections_do_not_lock_out_a_real_sender(wire, stream, pending):
    """50 connections that send nothing (and, with 8 slots, push the pending queue over its size),
    then a real sender: its header is answered within 1 s."""
    with receiving(wire, max_pending=pending, timeout=5.0) as (rx, result, thread):
        junk = [client(rx) for _ in range(50)]
        try:
            time.sleep(0.2)
            started = time.monotonic()
            with client(rx) as c:
                c.sendall(stream["header_bytes"])
                reply = answer(c)
                waited = time.monotonic() - started
                assert reply.kind == ControlKind.HAVE_MODEL and waited < 1.0, waited
                c.sendall(b"".join(stream["packet_bytes"]) + stream["end"])
                assert answer(c).kind == ControlKind.BYE
            report = finish(result, thread)
        finally:
            for j in junk:
                j.close()
    assert report.sessions[0].completed and len(report.sessions[0].values) == 30
    if pending == 8:
        assert any("make room" in r for r in report.refused)


@pytest.mark.parametrize("fps, intra_period, frames_per_packet", [(30.0, 65535, 255), (4e9, 30, 10), (1e-6, 0, 1)])
def test_the_budget_holds_whatever_the_header_declares(fps, intra_period, frames_per_packet):
    from codec.live.budget import MAX_FPS, MAX_MARGIN_FRAMES, RESYNC_HOLD_S, ConcealBudget

    budget = ConcealBudget(fps, intra_period, frames_per_packet, started=0.0)
    granted = [budget.grant(1 << 31, now=1.0, received_frames=0) for _ in range(100)]  # a chain of jumps
    assert granted[0] <= round(RESYNC_HOLD_S * MAX_FPS) and budget.resyncs == 100
    assert sum(granted) <= MAX_MARGIN_FRAMES + (1.0 + SLACK_S) * MAX_FPS


def test_phase_deadlines_move_only_with_progress():
    from bitstream.format import MODEL_CHUNK_BYTES
    from codec.live.deadlines import MIN_MODEL_BYTES_PER_S, PhaseClock

    clock = PhaseClock(header_s=2.0, timeout_s=5.0, now=100.0)
    assert clock.deadline == 102.0 and clock.expired(102.1) and "header" in clock.reason(102.1)
    clock.enter("model", 101.0)
    first = clock.deadline
    assert first == 101.0 + 2.0 + MODEL_CHUNK_BYTES / MIN_MODEL_BYTES_PER_S
    clock.progress(103.0, model_bytes=0)  # no chunk completed: no more time
    assert clock.deadline == first
    clock.progress(103.0, model_bytes=MODEL_CHUNK_BYTES)  # one chunk: one chunk's time more, from the start
    assert clock.deadline == first + MODEL_CHUNK_BYTES / MIN_MODEL_BYTES_PER_S
    clock.enter("stream", 104.0)
    assert clock.deadline == 109.0
    clock.progress(108.0)
    assert clock.deadline == 113.0 and "packet timeout" in clock.reason(114.0)
