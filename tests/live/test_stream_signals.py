"""Signals to a real ``sadm stream receive -o call.y4m`` subprocess: SIGTERM and SIGHUP finish the
recording as SIGINT does; a second signal during that aborts and leaves nothing behind.

The stream is sent from the test over a real socket on 127.0.0.1: packets of 30 or 255 frames with
capture timestamps, so the receiver paces them out over seconds and holds many frames when the
signal comes (a second signal then lands while it is still finishing).
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from bitstream.format import encode_model_chunks
from bitstream.packetiser import Packetiser
from bitstream.stream import StreamWriter
from bitstream.transport import ControlKind, ControlParser, recv_control
from codec.encoder import EncoderSettings, make_header
from codec.live.clock import _wall_us
from codec.parameters import neutral_vector
from codec.video import read_video

SOCK_S = 5.0


def timed_stream(wire, values, fps, frames: int, frames_per_packet: int) -> tuple[bytes, bytes]:
    """(header bytes, packet bytes): ``frames`` frames stamped now, so the receiver paces them."""
    header = make_header(wire, EncoderSettings(frames_per_packet=frames_per_packet, intra_period=frames_per_packet),
                         fps)
    buf = io.BytesIO()
    writer = StreamWriter(buf)
    writer.write_header(header)
    head = buf.getvalue()
    encoder = Packetiser(header, writer, origin=neutral_vector(wire.model, header.n_texture))
    stamp = _wall_us()
    for i in range(frames):
        encoder.push(values[i % len(values)], stamp)
    encoder.flush()
    return head, buf.getvalue()[len(head):]


def start_receiver(out) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-m", "codec.cli", "stream", "receive", "--listen", "127.0.0.1:0",
                             "--json", "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, json.loads(proc.stdout.readline())["port"]


def call(port: int, wire, head: bytes, packets: bytes) -> socket.socket:
    """Handshake (sending the model if asked), then every packet; the connection stays open."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=SOCK_S)
    parser = ControlParser()
    sock.sendall(head)
    reply = recv_control(sock, parser, SOCK_S, "receiver")
    if reply.kind == ControlKind.NEED_MODEL:
        sock.sendall(b"".join(encode_model_chunks(wire.data)))
        reply = recv_control(sock, parser, SOCK_S, "receiver")
    assert reply.kind in (ControlKind.HAVE_MODEL, ControlKind.READY)
    sock.sendall(packets)
    return sock


def wait_for_partial(folder, name: str, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(n.startswith(f".{name}.partial") for n in os.listdir(folder)):
            return
        time.sleep(0.05)
    raise AssertionError("the receiver wrote no frame")


def finish(proc: subprocess.Popen) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_stop_signal_finishes_the_recording(wire, carphone, values, tmp_path, signum):
    out = tmp_path / "call.y4m"
    head, packets = timed_stream(wire, values, carphone.fps, 60, 30)  # 2 s of frames, paced
    proc, port = start_receiver(out)
    try:
        with call(port, wire, head, packets):
            wait_for_partial(tmp_path, "call.y4m")
            proc.send_signal(signum)
            stdout, stderr = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr
    records = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    session = next(r for r in records if r["type"] == "session")
    written = next(r for r in records if r["type"] == "output")
    assert session["frames"] == 60 and written["frames"] == 60 and written["interrupted"]
    assert len(read_video(str(out)).frames) == 60  # every frame received is in the file
    assert os.listdir(tmp_path) == ["call.y4m"]  # renamed, no hidden partial file left


def test_a_second_signal_aborts_and_leaves_nothing(wire, carphone, values, tmp_path):
    out = tmp_path / "call.y4m"
    head, packets = timed_stream(wire, values, carphone.fps, 1020, 255)  # ~1000 frames held at the signal
    proc, port = start_receiver(out)
    try:
        with call(port, wire, head, packets):
            wait_for_partial(tmp_path, "call.y4m")
            proc.send_signal(signal.SIGTERM)
            time.sleep(0.3)  # it is now rendering the ~1000 frames it holds (several seconds)
            proc.send_signal(signal.SIGTERM)
            stdout, stderr = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130 and "aborted by a second signal" in stderr and "Traceback" not in stderr
    assert os.listdir(tmp_path) == []  # neither call.y4m nor a hidden partial file
