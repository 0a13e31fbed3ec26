"""The receiver's live view: an HTTP page with the decoded video (MJPEG) and the live figures.

``LiveView(port).start()`` serves, on 127.0.0.1 unless another host is given:

    /              the page: the video (an ``<img>`` on the MJPEG stream, scaled up, pixels kept
                   sharp) and a table of the figures, refreshed once a second from /figures.json
    /stream.mjpg   ``multipart/x-mixed-replace`` JPEG frames as they are decoded (any browser)
    /frame.jpg     the latest frame
    /figures.json  the latest figures (what the terminal line shows), as JSON

MJPEG needs no script and no library in the browser. One thread serves every viewer with one
``selectors`` loop (no thread per client): a request must arrive within REQUEST_S, at most
MAX_CLIENTS viewers are served at once (others get 503), and a viewer gets a new frame only once it
has taken the last one, so a slow viewer skips frames instead of growing a buffer; one that takes
nothing for SLOW_CLIENT_S is dropped. A frame is JPEG-encoded once, when a viewer first needs it,
and an idle view sleeps in the kernel (no CPU).
"""

from __future__ import annotations

import contextlib
import json
import selectors
import socket
import threading
import time

import cv2
import numpy as np

from codec.errors import SadmError

JPEG_QUALITY = 90
BOUNDARY = "sadmframe"
MAX_CLIENTS = 32
"""Most viewers connected at once; more get "503 busy" and are closed."""
REQUEST_S = 5.0
"""Seconds a client has to send its request line and headers."""
MAX_REQUEST_BYTES = 8192
SLOW_CLIENT_S = 10.0
"""A viewer that takes no byte of a pending frame for this long is dropped (seconds)."""

_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>sadm live</title>
<style>
 body { font: 14px system-ui, sans-serif; background: #111; color: #ddd; margin: 24px; }
 .row { display: flex; gap: 24px; align-items: flex-start; }
 img { width: 528px; image-rendering: pixelated; background: #000; border: 1px solid #333; }
 table { border-collapse: collapse; } td { padding: 3px 10px; border-bottom: 1px solid #333; }
 td.v { text-align: right; font-variant-numeric: tabular-nums; color: #fff; }
 .note { color: #888; max-width: 28em; margin-top: 12px; }
</style></head>
<body><h2>sadm &mdash; live talking head at about one kilobit per second</h2>
<div class="row"><img src="/stream.mjpg" alt="decoded video">
<div><table id="fig"><tr><td>waiting for a sender&hellip;</td></tr></table>
<p class="note">payload: range-coded parameters; packets: with sadm framing; +IP/UDP or +IP/TCP: with
20 + 8 or 20 + 20 header bytes per packet. Latency: capture to display, including the grouping delay
(the time the sender waits for a packet's last frame).</p></div></div>
<script>
const rows = [["frames", "frames", 0], ["fps", "frames/s", 1], ["kbps_payload", "payload kbit/s", 3],
  ["kbps_packets", "packets kbit/s", 3], ["kbps_wire", "with IP headers kbit/s", 3],
  ["lost_packets", "packets lost", 0], ["concealed_frames", "frames concealed", 0],
  ["latency_ms", "latency ms", 1], ["grouping_ms", "of which grouping ms", 1],
  ["beyond_grouping_ms", "beyond grouping ms", 1], ["transport", "transport", -1], ["enrolment", "enrolment", -1]];
async function refresh() {
  try {
    const d = await (await fetch("/figures.json", {cache: "no-store"})).json();
    if (d && d.frames !== undefined) {
      document.getElementById("fig").innerHTML = rows.map(([k, label, digits]) => {
        const v = d[k];
        const text = v === null || v === undefined ? "&ndash;" : digits < 0 ? v : Number(v).toFixed(digits);
        return `<tr><td>${label}</td><td class="v">${text}</td></tr>`;
      }).join("");
    }
  } catch (e) {}
}
setInterval(refresh, 1000); refresh();
</script></body></html>
"""


class _Client:
    """One viewer connection: its request bytes, what is left to send, and its state."""

    def __init__(self, sock: socket.socket, now: float):
        self.sock = sock
        self.request = bytearray()
        self.out = bytearray()
        self.deadline = now + REQUEST_S
        self.streaming = False  # /stream.mjpg: frames follow as they are decoded
        self.closing = False  # close once ``out`` is sent
        self.seen = 0  # sequence number of the last frame queued to it
        self.stalled_since: float | None = None


def _response(status: str, content_type: str, body: bytes) -> bytes:
    head = (f"HTTP/1.0 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {len(body)}\r\n"
            "Cache-Control: no-store\r\nConnection: close\r\n\r\n")
    return head.encode("ascii") + body


class LiveView:
    """The HTTP view (see the module docstring). ``publish(frame)`` from the decoding thread;
    ``update_figures(d)`` with each figures dict; ``close()`` stops the server and its thread."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1", *, max_clients: int = MAX_CLIENTS):
        self.host = host
        self.port = int(port)
        self.max_clients = int(max_clients)
        self._lock = threading.Lock()
        self._frame: np.ndarray | None = None
        self._jpeg: bytes | None = None
        self._seq = 0
        self._figures: dict = {}
        self._closing = False
        self._listener: socket.socket | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._thread: threading.Thread | None = None
        self.clients: list[_Client] = []
        self.refused = 0

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def address(self) -> tuple[str, int]:
        return self._listener.getsockname()[:2]

    def start(self) -> LiveView:
        try:
            family = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM)[0][0]
            self._listener = socket.socket(family, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind((self.host, self.port))
            self._listener.listen(64)
        except OSError as exc:
            if self._listener is not None:
                self._listener.close()
            raise SadmError(f"--view {self.host}:{self.port}: cannot serve the live view ({exc.strerror})") from None
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self._thread = threading.Thread(target=self._loop, name="sadm-view", daemon=True)
        self._thread.start()
        return self

    # ------------------------------------------------------------------ the decoding thread's side
    def publish(self, frame: np.ndarray) -> None:
        """A new decoded frame (H, W, 3) uint8 YCrCb; viewers get it as soon as they are free."""
        with self._lock:
            self._frame = frame
            self._jpeg = None
            self._seq += 1
        self._wake()

    def update_figures(self, figures: dict) -> None:
        with self._lock:
            self._figures = dict(figures)

    def figures(self) -> dict:
        with self._lock:
            return dict(self._figures)

    def latest_jpeg(self) -> tuple[int, bytes | None]:
        """(sequence number, JPEG bytes) of the latest frame; (0, None) before the first."""
        with self._lock:
            frame, jpeg, seq = self._frame, self._jpeg, self._seq
        if frame is None:
            return 0, None
        if jpeg is None:
            bgr = cv2.cvtColor(frame, cv2.COLOR_YCrCb2BGR)
            ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            jpeg = data.tobytes() if ok else b""
            with self._lock:
                if self._seq == seq:
                    self._jpeg = jpeg
        return seq, jpeg

    def close(self) -> None:
        self._closing = True
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for sock in (self._wake_r, self._wake_w):
            sock.close()

    @property
    def closing(self) -> bool:
        return self._closing

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    # ------------------------------------------------------------------ the view's thread
    def _loop(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ, "listen")
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._sel = sel
        try:
            while not self._closing:
                now = time.monotonic()
                deadlines = [c.deadline for c in self.clients if not c.streaming]
                deadlines += [c.stalled_since + SLOW_CLIENT_S for c in self.clients if c.stalled_since is not None]
                timeout = max(0.0, min(deadlines) - now) if deadlines else None
                for key, mask in sel.select(timeout):
                    if key.data == "listen":
                        self._accept()
                    elif key.data == "wake":
                        with contextlib.suppress(OSError):
                            self._wake_r.recv(4096)
                    elif key.data in self.clients:
                        self._serve(key.data, mask)
                self._frames()
                self._expire(time.monotonic())
        finally:
            for client in list(self.clients):
                self._drop(client)
            sel.close()
            self._listener.close()

    def _accept(self) -> None:
        for _ in range(64):
            try:
                sock, _ = self._listener.accept()
            except OSError:
                return
            sock.setblocking(False)
            if len(self.clients) >= self.max_clients:
                self.refused += 1
                with contextlib.suppress(OSError):
                    sock.send(_response("503 Service Unavailable", "text/plain", b"too many viewers\n"))
                sock.close()
                continue
            client = _Client(sock, time.monotonic())
            self.clients.append(client)
            self._sel.register(sock, selectors.EVENT_READ, client)

    def _drop(self, client: _Client) -> None:
        if client in self.clients:
            self.clients.remove(client)
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(client.sock)
        client.sock.close()

    def _serve(self, client: _Client, mask: int) -> None:
        if mask & selectors.EVENT_READ:
            try:
                data = client.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                data = None
            except OSError:
                self._drop(client)
                return
            if data == b"":
                self._drop(client)  # the viewer went away
                return
            if data and not client.streaming and not client.out:
                client.request += data
                if b"\r\n\r\n" in client.request or b"\n\n" in client.request:
                    self._respond(client)
                elif len(client.request) > MAX_REQUEST_BYTES:
                    client.out += _response("431 Request Header Fields Too Large", "text/plain", b"")
                    client.closing = True
        if client in self.clients and (mask & selectors.EVENT_WRITE or client.out):
            self._flush(client)

    def _respond(self, client: _Client) -> None:
        line = bytes(client.request.split(b"\n", 1)[0]).decode("latin-1").split()
        path = line[1].split("?", 1)[0] if len(line) >= 2 and line[0] == "GET" else None
        client.closing = True
        if path in ("/", "/index.html"):
            client.out += _response("200 OK", "text/html; charset=utf-8", _PAGE.encode())
        elif path == "/figures.json":
            client.out += _response("200 OK", "application/json", json.dumps(self.figures()).encode())
        elif path == "/frame.jpg":
            _, jpeg = self.latest_jpeg()
            client.out += (_response("503 Service Unavailable", "text/plain", b"no frame yet\n") if jpeg is None
                           else _response("200 OK", "image/jpeg", jpeg))
        elif path == "/stream.mjpg":
            client.out += (f"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\n"
                           "Cache-Control: no-store\r\n\r\n").encode("ascii")
            client.streaming, client.closing = True, False
        elif path is None:
            client.out += _response("400 Bad Request", "text/plain", b"bad request\n")
        else:
            client.out += _response("404 Not Found", "text/plain", b"not found\n")

    def _frames(self) -> None:
        """Queue the latest frame to every streaming viewer that has taken the previous one."""
        with self._lock:
            seq = self._seq
        ready = [c for c in self.clients if c.streaming and not c.out and c.seen < seq]
        if not ready:
            return
        seq, jpeg = self.latest_jpeg()
        if not jpeg:
            return
        part = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode()
                + jpeg + b"\r\n")
        for client in ready:
            client.out += part
            client.seen = seq
            self._flush(client)

    def _flush(self, client: _Client) -> None:
        """Send what the kernel takes now; watch for writability while something is left."""
        if client.out:
            try:
                sent = client.sock.send(client.out)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError:
                self._drop(client)
                return
            del client.out[:sent]
            now = time.monotonic()
            if sent:
                client.stalled_since = now if client.out else None
            elif client.stalled_since is None:
                client.stalled_since = now
        if not client.out and client.closing:
            self._drop(client)
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.out else 0)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.modify(client.sock, events, client)

    def _expire(self, now: float) -> None:
        for client in list(self.clients):
            if not client.streaming and not client.out and now > client.deadline:
                self._drop(client)  # no request in time
            elif client.stalled_since is not None and now - client.stalled_since > SLOW_CLIENT_S:
                self._drop(client)  # takes nothing: a slow or stuck viewer
