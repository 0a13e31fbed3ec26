"""The live view (MJPEG over HTTP) under many viewers: bounded in clients, one thread for all of
them, slow and silent viewers dropped. Real sockets on 127.0.0.1, every one with a timeout."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from codec.live import view as view_module
from codec.live.view import LiveView

SOCK_S = 5.0


def frame(seed: int) -> np.ndarray:
    """A noisy QCIF frame (YCrCb): its JPEG is tens of kilobytes, so slow viewers fall behind."""
    return np.random.default_rng(seed).integers(0, 256, (144, 176, 3), dtype=np.uint8)


def viewer(view: LiveView, path: str = "/stream.mjpg", rcvbuf: int | None = None) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(SOCK_S)
    sock.connect(("127.0.0.1", view.port))
    sock.sendall(f"GET {path} HTTP/1.0\r\n\r\n".encode())
    return sock


def read_head(sock: socket.socket, n: int = 160) -> bytes:
    data = b""
    while len(data) < n:
        try:
            chunk = sock.recv(n - len(data))
        except OSError:
            break
        if not chunk:
            break
        data += chunk
    return data


def test_fifty_mjpeg_viewers_share_one_thread_and_the_excess_is_refused():
    before = threading.active_count()
    view = LiveView(0, max_clients=32).start()
    socks = []
    try:
        view.publish(frame(0))
        socks = [viewer(view) for _ in range(50)]
        heads = [read_head(s) for s in socks]
        streaming = [h for h in heads if b"200 OK" in h and b"multipart/x-mixed-replace" in h]
        busy = [h for h in heads if b"503" in h]
        assert len(streaming) == 32 and len(busy) == 18
        assert threading.active_count() <= before + 1  # the view's one thread, not one per viewer
        assert all(b"--sadmframe" in h for h in streaming)  # the latest frame is sent at once
        view.publish(frame(1))
        part = read_head(socks[heads.index(streaming[0])], 64)
        assert b"Content-Type: image/jpeg" in part or b"\xff\xd8" in part
    finally:
        for s in socks:
            s.close()
        started = time.monotonic()
        view.close()
        assert time.monotonic() - started < 5.0 and not view._thread.is_alive()


def test_silent_and_slow_viewers_are_dropped(monkeypatch):
    monkeypatch.setattr(view_module, "REQUEST_S", 0.3)
    monkeypatch.setattr(view_module, "SLOW_CLIENT_S", 0.5)
    view = LiveView(0).start()
    try:
        silent = socket.create_connection(("127.0.0.1", view.port), timeout=SOCK_S)  # never asks anything
        slow = viewer(view, rcvbuf=4096)  # asks for the stream, then reads nothing
        deadline = time.monotonic() + 8.0
        seed = 0
        while len(view.clients) > 0 and time.monotonic() < deadline:
            seed += 1
            view.publish(frame(seed))
            time.sleep(0.02)
        assert view.clients == [], "a silent or a slow viewer is still held"
        assert silent.recv(16) == b""  # closed by the view
        silent.close()
        slow.close()
    finally:
        view.close()


@pytest.mark.parametrize("path, status", [("/", b"200 OK"), ("/figures.json", b"200 OK"),
                                          ("/frame.jpg", b"503"), ("/nothing", b"404")])
def test_plain_pages(path, status):
    view = LiveView(0).start()
    try:
        with viewer(view, path) as s:
            assert status in read_head(s, 64)
    finally:
        view.close()
