"""What the receiver reports: per session (`SessionReport`) and per run (`ReceiveReport`), as text
and as JSON records.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SessionReport:
    """One session as the receiver saw it (``values``/``received``: per output frame)."""

    peer: str
    transport: str
    completed: bool
    reason: str
    model_bytes: int
    model_held: bool
    figures: dict
    values: np.ndarray
    received: np.ndarray
    recoveries_frames: list[int]
    fps: float
    events: list[str] = field(default_factory=list)
    max_buffered: int = 0
    cpu_render_s: float = 0.0
    """Seconds (wall) spent rendering, showing and writing frames."""
    render_cpu_s: float = 0.0
    """CPU seconds of the same (the receiving thread's)."""
    cpu_s: float = 0.0
    """CPU seconds of the whole receiving process during the session (all threads)."""
    wall_s: float = 0.0
    model_cpu_s: float = 0.0
    """CPU seconds spent rebuilding a received model."""
    wakeups: int = 0
    """Times the event loop woke up during the session (sockets, due frames, figures)."""
    made_ahead: int = 0
    """Frames rendered ahead of their time, in the wait before they fell due (`Receiver._prepare`)."""
    conventional: object | None = None
    """The conventional layer's counts (`codec.live.conventional.ConventionalCounts`), None without it."""
    appearance: object | None = None
    """The appearance layer's receiver (`codec.live.appearance.AppearanceReceiver`: counts, notices,
    digests when recorded), None when the call did not run it."""
    motion: object | None = None
    """The camera-motion layer's receiver (`codec.live.motion.MotionReceiver`: items, the groups
    whose controls decoded), None when the call did not send it."""
    enrolment: dict | None = None
    """A call that began with enrolment: its pictures, bytes and model transfer
    (`codec.live.enrol_receiver.Enrolment.summary`); ``figures`` and ``values`` cover the frames after it."""


@dataclass
class ReceiveReport:
    """What `Receiver.serve` did."""

    sessions: list[SessionReport]
    output_frames: int
    refused: list[str]


def _session_record(r: SessionReport) -> dict:
    return {"peer": r.peer, "transport": r.transport, "completed": r.completed, "reason": r.reason,
            "model_bytes": r.model_bytes, "model_held": r.model_held, **r.figures,
            "recovery_ms": [1000 * f / r.fps for f in r.recoveries_frames], "events": r.events[:20],
            "cpu_s": r.cpu_s, "render_s": r.cpu_render_s, "render_cpu_s": r.render_cpu_s, "wall_s": r.wall_s,
            "model_cpu_s": r.model_cpu_s, "wakeups": r.wakeups, "made_ahead": r.made_ahead,
            **({} if r.conventional is None else {"conventional": vars(r.conventional)}),
            **({} if r.motion is None else {"motion_items": r.motion.items, "motion_decoded": len(r.motion.keys)}),
            **({} if r.appearance is None else {"appearance": vars(r.appearance.finish()),
                                                 "appearance_notices": r.appearance.notices[:10]}),
            **({} if r.enrolment is None else {"enrolment": r.enrolment})}


def _session_text(r: SessionReport) -> str:
    f = r.figures
    over = "IP/UDP" if r.transport == "udp" else "IP/TCP"
    model = "already held, 0 bytes" if r.model_held else f"{r.model_bytes} bytes received"
    early = "" if r.completed else f"; ended early: {r.reason}"
    lines = [f"session from {r.peer} ({r.transport.upper()}): {f['frames']} frames ({f['concealed_frames']} "
             f"concealed), {f['packets']} packets ({f['lost_packets']} lost){early}",
             f"  per-frame bytes: payload {f['payload_bytes']}, packets {f['packet_bytes']}, with {over} headers "
             f"{f['wire_bytes']}; model: {model}",
             f"  rate: payload {f['kbps_payload']:.3f} kbit/s, packets {f['kbps_packets']:.3f}, +{over} "
             f"{f['kbps_wire']:.3f} kbit/s"]
    if f.get("latency_ms") is not None:
        lines.append(f"  latency capture->display: mean {f['latency_ms']:.1f} ms, max {f['latency_max_ms']:.1f} ms "
                     f"(grouping delay {f['grouping_ms']:.1f} ms + {f['beyond_grouping_ms']:.1f} ms mean, "
                     f"{f['beyond_grouping_p95_ms']:.1f} ms 95th percentile, {f['beyond_grouping_max_ms']:.1f} ms max)")
    c = r.conventional
    if c is not None and (c.frames or c.key_requests):
        lines.append(f"  conventional layer: {c.frames} frames ({c.held} held), {c.segments} key frames, "
                     f"{c.key_requests} key pictures asked for, {f.get('layer_bytes', 0)} bytes")
    m = r.motion
    if m is not None:
        lines.append(f"  camera motion: {m.items} items, {len(m.keys)} decoded (the plate moved with the camera and "
                     "the body)" + ("" if not m.walk.problems else f"; {len(m.walk.problems)} problems, the first: "
                                                                   f"{m.walk.problems[0]}"))
    a = r.appearance
    if a is not None:
        n = a.finish()
        lines.append(f"  appearance layer: {n.items} items, {n.updates} updates applied, state {n.slots} learned "
                     f"slots and {n.entries} expressions ({n.state_bytes} bytes); {n.stops} stops "
                     f"({n.frames_stopped} frames drawn as SADM's face), {n.reset_requests} resets asked for, "
                     f"{n.resets} applied")
        lines.extend(f"  {line}" for line in a.notices[:3])
    e = r.enrolment
    if e is not None:
        lines.insert(0, f"enrolment from {r.peer}: {e['frames']} frames as conventional pictures over "
                        f"{e['seconds']:.1f} s ({e['kbps']:.1f} kbit/s with the model), then the model "
                        f"({e['model_bytes']} bytes in {e['model_s']:.1f} s); then, from frame {e['frames']}:")
    if r.recoveries_frames:
        ms = [1000 * n / r.fps for n in r.recoveries_frames]
        lines.append(f"  recovery after loss: mean {np.mean(ms):.0f} ms, max {max(ms):.0f} ms over {len(ms)} losses")
    return "\n".join(lines)
