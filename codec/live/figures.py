"""Live figures: running counts of one end of a call (kbit/s, latency), and where they are printed
(`FigurePrinter`: a rewritten terminal line, or JSON lines on stdout).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

from bitstream.accounting import LayerStats, PacketStats, StreamAccount
from bitstream.transport import (
    overhead_bytes,
)

FIGURES_PERIOD_S = 1.0


@dataclass
class LiveFigures:
    """Running counts of one end of a session, and the once-a-second window over them.

    Rates are kbit/s: ``payload`` is the range-coded symbols, ``packets`` adds the packet framing
    (sync, fields, timestamp, CRC), ``wire`` adds the IP and UDP/TCP headers of every packet
    (`bitstream.transport.overhead_bytes`). Latencies are seconds from capture to display.
    Packet bytes are kept in ``account`` (the session) and in the window's own `StreamAccount`.
    """

    side: str
    transport: str
    fps: float
    started: float = field(default_factory=time.monotonic)
    frames: int = 0
    lost_packets: int = 0
    dropped_datagrams: int = 0
    concealed_frames: int = 0
    seal_bytes: int = 0
    """Bytes each packet gains when the call is keyed (the Poly1305 tag), counted in the rates."""
    account: StreamAccount = field(default_factory=StreamAccount)
    """The packets of the session (sent, or placed by the receiver); ``packet_bytes`` includes the
    seal bytes."""
    layer_bytes: int = 0
    """Bytes of layer items (the conventional layer's pictures), seal included; not in ``account``."""
    layer_items: int = 0
    latencies: list[float] = field(default_factory=list)
    groupings: list[float] = field(default_factory=list)
    send_delays: list[float] = field(default_factory=list)
    """The sender's: seconds from the capture of each packet's closing frame to the packet leaving
    (analysis, coding, the layers): what the sender adds to the grouping delay."""
    _window: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._reset_window(self.started)

    def _reset_window(self, now: float) -> None:
        self._window = {"t": now, "frames": 0, "account": StreamAccount(), "lat": [], "grp": []}

    def packet(self, stats: PacketStats) -> None:
        """Count one packet: its sizes as the writer (or `Packet.stats`) gives them, plus the seal."""
        sealed = replace(stats, packet_bytes=stats.packet_bytes + self.seal_bytes)
        self.account.add_packet(sealed)
        self._window["account"].add_packet(sealed)

    def layer(self, stats: LayerStats) -> None:
        """Count one layer item (its whole bytes plus the seal), apart from the packets."""
        self.layer_bytes += stats.item_bytes + self.seal_bytes
        self.layer_items += 1

    def frame(self, latency_s: float | None = None, grouping_s: float | None = None, concealed: bool = False) -> None:
        self.frames += 1
        self.concealed_frames += bool(concealed)
        self._window["frames"] += 1
        if latency_s is not None:
            self.latencies.append(latency_s)
            self.groupings.append(grouping_s or 0.0)
            self._window["lat"].append(latency_s)
            self._window["grp"].append(grouping_s or 0.0)

    def sent(self, delay_s: float) -> None:
        """A packet left ``delay_s`` seconds after its closing frame was captured."""
        self.send_delays.append(delay_s)

    def _wire_bytes(self, account: StreamAccount) -> int:
        return account.packet_bytes + account.n_packets * overhead_bytes(self.transport)

    def _rates(self, account: StreamAccount, seconds: float) -> dict[str, float]:
        seconds = max(seconds, 1e-9)
        return {"kbps_payload": 8 * account.payload_bytes / seconds / 1000,
                "kbps_packets": 8 * account.packet_bytes / seconds / 1000,
                "kbps_wire": 8 * self._wire_bytes(account) / seconds / 1000}

    def window(self, now: float | None = None) -> dict:
        """Figures over the last window (about a second), then start a new window."""
        now = time.monotonic() if now is None else now
        w = self._window
        seconds = now - w["t"]
        out = {"type": "figures", "side": self.side, "transport": self.transport, "t": round(now - self.started, 3),
               "frames": self.frames, "fps": w["frames"] / max(seconds, 1e-9), **self._rates(w["account"], seconds),
               "lost_packets": self.lost_packets, "dropped_datagrams": self.dropped_datagrams,
               "concealed_frames": self.concealed_frames}
        out.update(_latency_fields(w["lat"], w["grp"]))
        self._reset_window(now)
        return out

    def totals(self, now: float | None = None) -> dict:
        """Figures over the whole session; rates over the video's duration (frames / fps)."""
        now = time.monotonic() if now is None else now
        seconds = self.frames / self.fps if self.fps else now - self.started
        a = self.account
        out = {"frames": self.frames, "packets": a.n_packets, "payload_bytes": a.payload_bytes,
               "packet_bytes": a.packet_bytes, "wire_bytes": self._wire_bytes(a),
               "seconds": round(now - self.started, 3), **self._rates(a, seconds),
               "lost_packets": self.lost_packets, "dropped_datagrams": self.dropped_datagrams,
               "concealed_frames": self.concealed_frames}
        if self.layer_items:  # a call with the conventional layer: its bytes and rate (absent otherwise)
            out.update(layer_items=self.layer_items, layer_bytes=self.layer_bytes,
                       kbps_layers=8 * self.layer_bytes / max(seconds, 1e-9) / 1000)
        out.update(_latency_fields(self.latencies, self.groupings))
        if self.send_delays:  # a real-time sender: capture to send, beyond the grouping delay
            d = np.asarray(self.send_delays) * 1000
            out.update(send_delay_ms=float(d.mean()), send_delay_p95_ms=float(np.percentile(d, 95)),
                       send_delay_max_ms=float(d.max()))
        return out


def _latency_fields(lat: list[float], grp: list[float]) -> dict:
    """Capture-to-display latency in ms: mean and max, the grouping delay part (mean), and what is
    beyond it (mean, 95th percentile, max)."""
    keys = ("latency_ms", "latency_max_ms", "grouping_ms", "beyond_grouping_ms", "beyond_grouping_p95_ms",
            "beyond_grouping_max_ms")
    if not lat:
        return dict.fromkeys(keys)
    a, g = np.asarray(lat) * 1000, np.asarray(grp) * 1000
    b = a - g
    values = (a.mean(), a.max(), g.mean(), b.mean(), np.percentile(b, 95), b.max())
    return {k: float(v) for k, v in zip(keys, values, strict=True)}


def format_figures(d: dict) -> str:
    """One human line of a figures dict (see LiveFigures.window)."""
    over = "IP/UDP" if d["transport"] == "udp" else "IP/TCP"
    text = (f"{d['side']} {d['t']:6.1f} s  {d['frames']:6d} frames {d['fps']:5.1f} fps  payload "
            f"{d['kbps_payload']:.2f} kbit/s, packets {d['kbps_packets']:.2f}, +{over} {d['kbps_wire']:.2f}")
    if d["side"] == "send":
        if d.get("dropped_datagrams"):
            text += f"  dropped {d['dropped_datagrams']}"
    else:
        text += f"  lost {d['lost_packets']} pkt, concealed {d['concealed_frames']}"
        if d.get("latency_ms") is not None:
            text += (f"  latency {d['latency_ms']:.0f} ms ({d['grouping_ms']:.0f} grouping + "
                     f"{d['beyond_grouping_ms']:.0f})")
    return text


class _NullStream:
    """A text stream that drops everything."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        """Nothing to flush."""

    def isatty(self) -> bool:
        return False


_NULL = _NullStream()


class FigurePrinter:
    """Where live figures, notices and results go.

    Figures: once a second on one rewritten line of stderr when it is a terminal, nothing when it
    is not; with ``json_lines`` one JSON object per line on stdout instead (also session results
    and the listening address), so stdout stays machine-readable. Notices (refused sessions,
    garbage, ...) always go to stderr, one line each.
    """

    def __init__(self, json_lines: bool = False, *, live: bool | None = None, out=None, err=None):
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self.json_lines = json_lines
        self.live = (self.err.isatty() if live is None else live) and not json_lines
        self._line_shown = False

    @classmethod
    def silent(cls) -> FigurePrinter:
        """A printer that prints nothing (library use: tests, benchmarks)."""
        return cls(False, live=False, out=_NULL, err=_NULL)

    def _clear(self) -> None:
        if self._line_shown:
            self.err.write("\r\033[K")
            self._line_shown = False

    def figures(self, d: dict) -> None:
        if self.json_lines:
            self.out.write(json.dumps(d) + "\n")
            self.out.flush()
        elif self.live:
            self.err.write("\r\033[K" + format_figures(d))
            self.err.flush()
            self._line_shown = True

    def status(self, text: str) -> None:
        """A progress line (enrolment): rewritten in place on a terminal, nothing when piped."""
        if self.live:
            self.err.write("\r\033[K" + text)
            self.err.flush()
            self._line_shown = True

    def progress(self, text: str, record: dict) -> None:
        """Enrolment's progress: ``record`` as a JSON line with ``json_lines``, else `status` ``text``."""
        if self.json_lines:
            self.out.write(json.dumps(record) + "\n")
            self.out.flush()
        else:
            self.status(text)

    def notice(self, text: str) -> None:
        self._clear()
        self.err.write(f"sadm: {text}\n")
        self.err.flush()

    def result(self, text: str, record: dict | None = None) -> None:
        """A result: human text on stdout, or ``record`` as a JSON line with ``json_lines``."""
        self._clear()
        if self.json_lines:
            if record is not None:
                self.out.write(json.dumps(record) + "\n")
        else:
            self.out.write(text + "\n")
        self.out.flush()

    def close(self) -> None:
        self._clear()
