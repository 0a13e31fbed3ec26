"""The receiver's live view: an HTTP page with the decoded video (MJPEG) and the live figures.

``LiveView(port).start()`` serves, on 127.0.0.1 unless another host is given:

    /              the page: the video (an ``<img>`` on the MJPEG stream, scaled up, pixels kept
                   sharp) and a table of the figures, refreshed once a second from /figures.json
    /stream.mjpg   ``multipart/x-mixed-replace`` JPEG frames as they are decoded (any browser)
    /frame.jpg     the latest frame
    /figures.json  the latest figures (what the terminal line shows), as JSON

MJPEG needs no script and no library in the browser. Each viewer has its own thread, blocked on a
condition variable until the next frame (woken at least once a second to notice shutdown), so an
idle view costs no CPU. A frame is JPEG-encoded once, when a viewer first asks for it.
"""

from __future__ import annotations

import contextlib
import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

from codec.errors import SadmError

JPEG_QUALITY = 90
BOUNDARY = "sadmframe"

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
  ["beyond_grouping_ms", "beyond grouping ms", 1], ["transport", "transport", -1]];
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


class LiveView:
    """The HTTP view (see the module docstring). ``publish(frame)`` from the decoding thread;
    ``update_figures(d)`` with each figures dict; ``close()`` stops the server and its threads."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1"):
        self.host = host
        self.port = int(port)
        self._cond = threading.Condition()
        self._frame: np.ndarray | None = None
        self._jpeg: bytes | None = None
        self._seq = 0
        self._figures: dict = {}
        self._closing = False
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> LiveView:
        view = self

        class Handler(_Handler):
            owner = view

        try:
            self._server = ThreadingHTTPServer((self.host, self.port), Handler)
        except OSError as exc:
            raise SadmError(f"--view {self.host}:{self.port}: cannot serve the live view ({exc.strerror})") from None
        self._server.daemon_threads = True
        self.port = self._server.server_address[1]
        self._thread = threading.Thread(target=self._server.serve_forever, name="sadm-view", daemon=True)
        self._thread.start()
        return self

    def publish(self, frame: np.ndarray) -> None:
        """A new decoded frame (H, W, 3) uint8 YCrCb; viewers get it as soon as they are free."""
        with self._cond:
            self._frame = frame
            self._jpeg = None
            self._seq += 1
            self._cond.notify_all()

    def update_figures(self, figures: dict) -> None:
        with self._cond:
            self._figures = dict(figures)

    def figures(self) -> dict:
        with self._cond:
            return dict(self._figures)

    def latest_jpeg(self) -> tuple[int, bytes | None]:
        """(sequence number, JPEG bytes) of the latest frame; (0, None) before the first."""
        with self._cond:
            if self._frame is None:
                return 0, None
            if self._jpeg is None:
                bgr = cv2.cvtColor(self._frame, cv2.COLOR_YCrCb2BGR)
                ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                self._jpeg = data.tobytes() if ok else b""
            return self._seq, self._jpeg

    def wait_frame(self, after: int, timeout: float) -> bool:
        """Block until a frame newer than ``after`` exists (True) or ``timeout`` s pass / closing."""
        with self._cond:
            return self._cond.wait_for(lambda: self._seq > after or self._closing, timeout) and not self._closing

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    @property
    def closing(self) -> bool:
        return self._closing


class _Handler(BaseHTTPRequestHandler):
    owner: LiveView
    protocol_version = "HTTP/1.0"
    timeout = 10

    def log_message(self, format, *args) -> None:  # noqa: A002 - quiet: the terminal shows the figures
        pass

    def _send(self, status: int, content_type: str, body: bytes) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.OK, "text/html; charset=utf-8", _PAGE.encode())
        elif path == "/figures.json":
            self._send(HTTPStatus.OK, "application/json", json.dumps(self.owner.figures()).encode())
        elif path == "/frame.jpg":
            _, jpeg = self.owner.latest_jpeg()
            if jpeg is None:
                self._send(HTTPStatus.SERVICE_UNAVAILABLE, "text/plain", b"no frame yet\n")
            else:
                self._send(HTTPStatus.OK, "image/jpeg", jpeg)
        elif path == "/stream.mjpg":
            self._stream()
        else:
            self._send(HTTPStatus.NOT_FOUND, "text/plain", b"not found\n")

    def _stream(self) -> None:
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        seen = 0
        with contextlib.suppress(OSError):  # the viewer went away
            while not self.owner.closing:
                if not self.owner.wait_frame(seen, timeout=1.0):
                    continue
                seen, jpeg = self.owner.latest_jpeg()
                if not jpeg:
                    continue
                self.wfile.write(f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                                 .encode() + jpeg + b"\r\n")
                self.wfile.flush()
