"""The receiver under hostile or broken peers, the sender without a receiver, and Ctrl-C on both ends.

Real sockets on 127.0.0.1 (ephemeral ports), a timeout on every socket and on every join. The
second-sender policy tested here is *refuse*: a sender whose header arrives while a session is
active gets a BUSY message and is disconnected (see ``codec.live``).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from bitstream.format import encode_model_chunks
from bitstream.transport import ControlKind, ControlParser, recv_control
from codec.cli.main import main
from codec.errors import SadmError
from codec.live import ClipSource, OutputSink, ReplayAnalyser, SendOptions, run_sender
from codec.video import read_video
from tests.stream_helpers import JOIN_S, finish, receiving, stream_items

SOCK_S = 5.0


@pytest.fixture(scope="module")
def pieces(carphone, wire, values):
    """A 30-frame TCP stream cut into its items: header bytes, packet bytes (3), end marker bytes."""
    _, cut, reconstruction = stream_items(wire, values[72:102], carphone.fps)
    assert len(cut) == 5
    return {"header": cut[0], "packets": cut[1:4], "end": cut[4], "reconstruction": reconstruction}


class InterruptingSource(ClipSource):
    """Frames from memory that deliver a real Ctrl-C before frame ``interrupt_after``."""

    def __init__(self, frames, fps, interrupt_after=None):
        self.frames, self.fps, self.path, self.interrupt_after = frames, fps, "array", interrupt_after

    def __iter__(self):
        for i, frame in enumerate(self.frames):
            if i == self.interrupt_after:
                signal.raise_signal(signal.SIGINT)  # a real Ctrl-C, delivered to this (main) thread
            yield frame

def client(rx) -> socket.socket:
    return socket.create_connection(("127.0.0.1", rx.address[1]), timeout=SOCK_S)


def answer(sock):
    return recv_control(sock, ControlParser(), SOCK_S, "receiver")


def closed_by_peer(sock) -> bool:
    """True once the receiver closes the connection (bounded by the socket timeout)."""
    try:
        while True:
            data = sock.recv(4096)
            if not data:
                return True
    except ConnectionResetError:
        return True
    except OSError:
        return False


def good_session(wire, rx, carphone, values, n=20):
    opts = SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=SOCK_S)
    return run_sender(wire, InterruptingSource(carphone.frames[72 : 72 + n], carphone.fps), opts,
                      analyser=ReplayAnalyser(values[72 : 72 + n]))


def test_garbage_client_is_dropped_and_the_next_sender_is_served(wire, carphone, values):
    with receiving(wire) as (rx, result, thread):
        with client(rx) as bad:
            bad.sendall(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
            assert closed_by_peer(bad)
        sent = good_session(wire, rx, carphone, values)
        report = finish(result, thread)
    assert any("garbage" in r for r in report.refused)
    assert sent.receiver_frames == 20 and len(report.sessions) == 1 and report.sessions[0].completed


def test_absurd_length_field_is_skipped_without_allocating(wire, pieces):
    with receiving(wire) as (rx, result, thread), client(rx) as c:
        c.sendall(pieces["header"])
        assert answer(c).kind == ControlKind.HAVE_MODEL
        # A packet prefix claiming 2**21 - 1 payload bytes, then the real stream.
        c.sendall(b"\xa5\x52\x00\x00\xff\xff\x7f" + b"\x00" * 100)
        c.sendall(b"".join(pieces["packets"]) + pieces["end"])
        assert answer(c).kind == ControlKind.BYE
        report = finish(result, thread)
    s = report.sessions[0]
    assert s.completed and len(s.values) == 30 and s.received.all()
    np.testing.assert_array_equal(s.values, pieces["reconstruction"])
    assert any("exceeds bound" in e for e in s.events)
    assert s.max_buffered < 4096  # the bogus length was never waited for


def test_disconnect_mid_packet_keeps_the_frames_so_far(wire, carphone, values, pieces, tmp_path):
    out = str(tmp_path / "out.y4m")
    with receiving(wire, output=OutputSink(out)) as (rx, result, thread):
        with client(rx) as c:
            c.sendall(pieces["header"])
            assert answer(c).kind == ControlKind.HAVE_MODEL
            c.sendall(pieces["packets"][0] + pieces["packets"][1][:9])
        good_session(wire, rx, carphone, values)
        report = finish(result, thread)
    cut, good = report.sessions
    assert not cut.completed and "disconnected" in cut.reason and len(cut.values) == 10
    assert any("truncated" in e or "ends inside" in e for e in cut.events)
    assert good.completed and len(good.values) == 20
    rx.output.close()
    assert len(read_video(out).frames) == 30  # both sessions, in order, a valid file


def test_stalled_clients_time_out(wire, carphone, values, pieces):
    with receiving(wire, timeout=0.4) as (rx, result, thread):
        with client(rx) as half, client(rx) as mid:
            half.sendall(pieces["header"][:10])  # half a header, then silence
            mid.sendall(pieces["header"])
            assert answer(mid).kind == ControlKind.HAVE_MODEL
            mid.sendall(pieces["packets"][0])  # one packet, then silence
            started = time.monotonic()
            assert closed_by_peer(half) and closed_by_peer(mid)
            assert time.monotonic() - started < 3.0
        good_session(wire, rx, carphone, values, n=10)
        report = finish(result, thread)
    stalled, good = report.sessions
    assert "timeout" in stalled.reason and len(stalled.values) == 10 and good.completed
    assert any("header timeout" in r for r in report.refused)


def test_second_sender_is_refused_with_a_message(wire, pieces):
    with receiving(wire) as (rx, result, thread), client(rx) as first:
        first.sendall(pieces["header"])
        assert answer(first).kind == ControlKind.HAVE_MODEL
        with client(rx) as second:
            second.sendall(pieces["header"])
            busy = answer(second)
            assert busy.kind == ControlKind.BUSY and "busy with another sender" in busy.text
            assert closed_by_peer(second)
        first.sendall(b"".join(pieces["packets"]) + pieces["end"])  # the first session is unharmed
        assert answer(first).kind == ControlKind.BYE
        report = finish(result, thread)
    assert report.sessions[0].completed and report.sessions[0].received.all()


def test_sender_reports_a_busy_receiver_in_one_line(wire, carphone, values, pieces):
    with receiving(wire) as (rx, result, thread), client(rx) as first:
        first.sendall(pieces["header"])
        assert answer(first).kind == ControlKind.HAVE_MODEL
        with pytest.raises(SadmError, match="refused the session: busy") as err:
            good_session(wire, rx, carphone, values, n=10)
        assert "\n" not in str(err.value)


def test_udp_datagrams_before_the_source_message_are_kept_and_strangers_ignored(wire, pieces):
    from bitstream.transport import encode_control

    with receiving(wire, udp=True) as (rx, result, thread), client(rx) as c, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        c.sendall(pieces["header"])
        assert answer(c).kind == ControlKind.HAVE_MODEL
        udp.bind(("127.0.0.1", 0))
        target = ("127.0.0.1", rx.address[1])
        stranger.sendto(pieces["packets"][1], target)  # someone else's datagram: ignored
        for packet in pieces["packets"]:
            udp.sendto(packet, target)  # before the receiver knows this port: held
        time.sleep(0.2)
        c.sendall(encode_control(ControlKind.UDP_SOURCE, udp.getsockname()[1].to_bytes(2, "big")))
        c.sendall(encode_control(ControlKind.END, pieces["end"]))
        bye = answer(c)
        assert bye.kind == ControlKind.BYE and bye.text == "30"
        report = finish(result, thread)
    s = report.sessions[0]
    assert s.completed and s.received.all() and s.figures["packets"] == 3
    np.testing.assert_array_equal(s.values, pieces["reconstruction"])


def test_model_that_does_not_match_the_stream_is_refused(wire, carphone, values, pieces):
    with receiving(None) as (rx, result, thread):  # the receiver holds no model: it asks for one
        with client(rx) as c:
            c.sendall(pieces["header"])
            assert answer(c).kind == ControlKind.NEED_MODEL
            other = bytearray(wire.data)
            other[len(other) // 2] ^= 0xFF  # a different model: its fingerprint differs
            c.sendall(b"".join(encode_model_chunks(bytes(other))))
            refused = answer(c)
            assert refused.kind == ControlKind.REFUSED and "does not match" in refused.text
            assert closed_by_peer(c)
        sent = good_session(wire, rx, carphone, values, n=10)  # the receiver keeps serving
        report = finish(result, thread)
    assert sent.model_needed and report.sessions[0].completed
    assert any("does not match" in r for r in report.refused)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sender_without_a_receiver_fails_in_one_line(wire, carphone, values, capsys):
    port = _free_port()
    with pytest.raises(SadmError, match=f"nothing listens on 127.0.0.1:{port}"):
        run_sender(wire, InterruptingSource(carphone.frames[72:74], carphone.fps),
                   SendOptions("127.0.0.1", port, realtime=False, timeout=2.0), analyser=ReplayAnalyser(values[72:]))
    code = main(["stream", "send", carphone.path, "-m", carphone.model_path, "--to", f"127.0.0.1:{port}",
                 "--udp", "--frames", "72:74"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("sadm: error: nothing listens")


def test_cli_refuses_bad_flags_in_one_line(carphone, capsys):
    code = main(["stream", "send", carphone.path, "-m", carphone.model_path, "--to", "127.0.0.1:9", "--drop", "0.05"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == "sadm: error: --drop needs --udp (TCP does not lose packets)"
    code = main(["stream", "receive", "--listen", "localhost"])
    assert code == 2 and "expected HOST:PORT" in capsys.readouterr().err


@pytest.fixture
def sigint_raises():
    """Python's own SIGINT handler for the test: a CI shell that starts jobs in the background
    hands them SIGINT ignored, and then Ctrl-C could not be tested at all."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _sigint_default() -> None:
    """In the child, before exec: SIGINT back to the default, so Python installs its handler."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_on_the_sender_closes_the_stream_cleanly(wire, carphone, values, tmp_path, sigint_raises):
    out = str(tmp_path / "out.y4m")
    with receiving(wire, output=OutputSink(out)) as (rx, result, thread):
        with pytest.raises(KeyboardInterrupt) as stop:
            run_sender(wire, InterruptingSource(carphone.frames[72:120], carphone.fps, interrupt_after=15),
                       SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=SOCK_S),
                       analyser=ReplayAnalyser(values[72:120]))
        report = finish(result, thread)
    assert stop.value.report.interrupted and stop.value.report.receiver_frames == 15
    assert report.sessions[0].completed and len(report.sessions[0].values) == 15
    rx.output.close()
    assert len(read_video(out).frames) == 15


def test_ctrl_c_on_the_receiver_leaves_a_valid_file(wire, carphone, values, tmp_path):
    out = tmp_path / "out.y4m"
    proc = subprocess.Popen([sys.executable, "-m", "codec.cli", "stream", "receive", "--listen", "127.0.0.1:0",
                             "--json", "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    try:
        import json

        port = json.loads(proc.stdout.readline())["port"]  # the listening line comes first
        errors = []

        def stream():
            try:
                run_sender(wire, InterruptingSource(carphone.frames, carphone.fps),
                           SendOptions("127.0.0.1", port, realtime=True, timeout=SOCK_S),
                           analyser=ReplayAnalyser(values))
            except SadmError as exc:  # the receiver goes away mid-stream
                errors.append(str(exc))

        sender = threading.Thread(target=stream, daemon=True)
        sender.start()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # wait for some frames to be written
            partial = [n for n in os.listdir(tmp_path) if n.startswith(".out")]
            if partial and os.path.getsize(tmp_path / partial[0]) > 20 * 176 * 144 * 3:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=15)
        sender.join(JOIN_S)
        assert not sender.is_alive()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 130 and "interrupted" in err
    frames = read_video(str(out)).frames
    assert 20 <= len(frames) < 120
    assert all("\n" not in e for e in errors)  # the sender, if it noticed in time, says so in one line


def test_waiting_receiver_uses_no_cpu(wire):
    with receiving(wire, udp=True) as (rx, result, thread):
        time.sleep(0.1)
        clock = time.pthread_getcpuclockid(thread.ident)
        cpu0, wall0 = time.clock_gettime(clock), time.monotonic()
        time.sleep(1.0)
        share = (time.clock_gettime(clock) - cpu0) / (time.monotonic() - wall0)
    assert share < 0.01
