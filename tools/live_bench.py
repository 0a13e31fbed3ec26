"""The whole live call, sender and receiver as two ``sadm stream`` processes on 127.0.0.1, at
176x144, 640x360 and 1280x720: does the sender keep up with the camera, and how late is each frame?

Why: issue 16's bars are on the live sender as a whole ("≥ 30 frames/s sustained on one core with
fitting and refinement on; capture-to-display latency beyond the grouping delay ≤ 50 ms on
loopback"), not on its stages (``tools.speed_bench`` times those). Only the real commands, each in
its own process with one BLAS thread as ``sadm`` sets, measure what a user gets, so this starts
them as a user would and reads their ``--json`` records.

What runs, per clip: the model trained on the clip's training frames (carphone 0:72; single_face
0:43, and the same upscaled bicubic to 1280x720, as `tools.canonical_size` loads them) and saved;
the held-out frames played forwards and backwards to ``--seconds`` of video and written lossless
(.y4m) as the "camera"; ``sadm stream receive --listen 127.0.0.1:0 --json`` and then ``sadm
stream send CLIP -m MODEL --to ... --json`` with today's defaults (real-time pacing, TCP, the
fitter ``auto``, refinement where it picks Gauss-Newton, the conventional layer with its judgement
budget). From the sender's record: frames, the rate it kept (frames over the seconds the stream
took) against the clip's frame rate, and the CPU seconds per frame its process used beyond
start-up (the kernel's account of the reaped child, less that of the same call sending one frame:
imports, dlib's models and the model's compaction take a few CPU seconds before the first frame),
tracking and refinement ms/frame, and the capture-to-send delay beyond grouping (from a packet's
closing frame's capture to the packet leaving: issue 16 part 4); from the receiver's: the
capture-to-display latency, the grouping
delay (a frame waits for its packet's last frame), and beyond it the mean, 95th percentile and
maximum.

Figures move with the machine's load (a shared 2-core VM here): the CPU-seconds figure is the one
to compare across runs; the latency is wall-clock by nature. Run ``python3 -m tools.live_bench
[--seconds S] [--sizes WxH ...] [--record FILE]`` (about 2 minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from codec.bench import records

#: Issue 16's bars: the sender's frames/s (one core) and the latency beyond grouping (ms).
FPS_BAR = 30.0
LATENCY_BAR_MS = 50.0
DEFAULT_SECONDS = 10.0
START_TIMEOUT_S = 60.0


def camera_frames(frames: np.ndarray, fps: float, seconds: float) -> np.ndarray:
    """``seconds`` of video from ``frames`` played forwards and backwards (`tools.train_bench.ping_pong`)."""
    from tools.train_bench import ping_pong

    return ping_pong(frames, max(1, int(round(seconds * fps))))


def _sadm(*args: str) -> list[str]:
    return [sys.executable, "-m", "codec.cli", *args]


def _environment() -> dict[str, str]:
    """The children import this checkout's code, whatever is installed."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _records(text: str, kind: str) -> list[dict]:
    out = []
    for line in text.splitlines():
        try:
            item = json.loads(line)
        except ValueError:
            continue
        if item.get("type") == kind:
            out.append(item)
    return out


def run_call(model_path: str, clip_path: str, workdir: str, frames: str | None = None,
             flags: tuple[str, ...] = ()) -> dict:
    """One call: receiver, then sender (with ``flags`` beyond the defaults), both to the end; their
    closing records and the sender's CPU."""
    env = _environment()
    with open(os.path.join(workdir, "rx.jsonl"), "w+") as rx_out:
        return _call(model_path, clip_path, frames, env, rx_out, flags)


def _call(model_path: str, clip_path: str, frames: str | None, env: dict[str, str], rx_out,
          flags: tuple[str, ...] = ()) -> dict:
    """`run_call` with the receiver's output file open."""
    receiver = subprocess.Popen(_sadm("stream", "receive", "--listen", "127.0.0.1:0", "--json"), stdout=rx_out,
                                stderr=subprocess.PIPE, env=env, text=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        port = None
        while port is None:
            if time.monotonic() > deadline or receiver.poll() is not None:
                raise RuntimeError("the receiver did not start listening")
            time.sleep(0.05)
            rx_out.seek(0)
            listening = _records(rx_out.read(), "listening")
            port = listening[0]["port"] if listening else None
        command = _sadm("stream", "send", clip_path, "-m", model_path, "--to", f"127.0.0.1:{port}", "--json",
                        *flags)
        if frames is not None:
            command += ["--frames", frames]
        sender = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
        before = _children_cpu_s()
        out, err = sender.communicate(timeout=600)
        sender_cpu = _children_cpu_s() - before  # the receiver is still running: only the sender's
        if sender.returncode != 0:
            raise RuntimeError(f"sadm stream send failed: {err.strip().splitlines()[-1] if err.strip() else '?'}")
        receiver.wait(timeout=60)
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    rx_out.seek(0)
    sessions = _records(rx_out.read(), "session")
    sent = _records(out, "sent")
    if not sessions or not sent:
        raise RuntimeError("a process gave no closing record")
    return {"sent": sent[-1], "session": sessions[-1], "sender_cpu_s": sender_cpu}


def _children_cpu_s() -> float:
    """CPU seconds (user + system) of every child reaped so far (the kernel's account)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(clip, seconds: float, workdir: str, variants: tuple[tuple[str, ...], ...] = ((),)) -> dict[tuple, dict]:
    """Train, write the camera clip, run the call with each of ``variants`` (the sender's extra
    flags); per variant the figures of the call."""
    from codec.model.face_model import TrainConfig, train
    from codec.video import write_video

    model, _, _ = train(clip.frames[clip.train], clip.landmarks[clip.train], clip.fps, TrainConfig())
    model_path = os.path.join(workdir, "model.npz")
    model.save(model_path)
    fps = float(clip.fps)
    camera = camera_frames(clip.frames[clip.test], fps, seconds)
    clip_path = os.path.join(workdir, "camera.y4m")
    write_video(clip_path, camera, clip.fps)
    print(f"{clip.name}: {len(camera)} frames ({len(camera) / fps:.1f} s) ...", flush=True)
    return {flags: _figures(run_call(model_path, clip_path, workdir, flags=flags),
                            run_call(model_path, clip_path, workdir, frames="0:1", flags=flags)["sender_cpu_s"], fps)
            for flags in variants}


def _figures(call: dict, start_up: float, fps: float) -> dict:
    """One call's figures (``start_up``: CPU seconds of the same call sending one frame)."""
    sent, session = call["sent"], call["session"]
    frames = int(sent["frames"])
    per_frame = 1000 * (call["sender_cpu_s"] - start_up) / max(frames - 1, 1)
    motion = sent.get("motion")
    return {"frames": frames, "clip_fps": fps, "kept_fps": frames / max(sent["seconds"], 1e-9),
            "sender_cpu_ms_per_frame": per_frame, "sender_fps_per_cpu_s": 1000 / max(per_frame, 1e-9),
            "sender_cpu_s": call["sender_cpu_s"], "sender_start_up_cpu_s": start_up,
            "track_ms_per_frame": sent["track_ms_per_frame"],
            "decide_ms_per_frame": sent.get("decide_ms_per_frame"), "received": session["frames"],
            "send_delay_ms": sent.get("send_delay_ms"), "send_delay_p95_ms": sent.get("send_delay_p95_ms"),
            "completed": session["completed"], **{k: session[k] for k in (
                "latency_ms", "grouping_ms", "beyond_grouping_ms", "beyond_grouping_p95_ms",
                "beyond_grouping_max_ms", "kbps_wire")},
            **({} if motion is None else {"motion_wait_ms_per_frame": 1000 * motion["wait_s"] / max(frames, 1),
                                          "motion_items_decoded": session.get("motion_decoded", 0),
                                          "motion_kbps": 8 * motion["item_bytes"] / max(sent["seconds"], 1e-9) / 1000,
                                          "motion_items": motion["items"]})}


def report(figures: dict) -> str:
    lines = [f"{'clip':34s} {'frames':>6s} {'kept/clip fps':>14s} {'sender CPU ms/frame':>20s} "
             f"{'beyond grouping ms: mean p95 max':>33s} {'capture to send ms: mean p95':>29s}"]
    for name, r in figures["clips"].items():
        lines.append(f"{name:34s} {r['frames']:6d} {r['kept_fps']:6.1f}/{r['clip_fps']:<6.1f} "
                     f"{r['sender_cpu_ms_per_frame']:20.1f} {r['beyond_grouping_ms']:12.1f} "
                     f"{r['beyond_grouping_p95_ms']:8.1f} {r['beyond_grouping_max_ms']:8.1f} "
                     f"{_send_delay(r):>29s}")
    lines.append(f"bars (issue 16): the sender's CPU per frame <= {1000 / FPS_BAR:.1f} ms ({FPS_BAR:g} frames/s on "
                 f"one core); latency beyond grouping <= {LATENCY_BAR_MS:g} ms")
    lines.extend(_motion_lines(figures["clips"]))
    return "\n".join(lines)


def _motion_lines(clips: dict) -> list[str]:
    """Per clip run with --camera-motion: its cost against the same call without, and its rate."""
    out = []
    for name, r in clips.items():
        base = clips.get(name.removesuffix(" --camera-motion"))
        if "motion_items" not in r or base is None or base is r:
            continue
        ratio = r["sender_cpu_ms_per_frame"] / max(base["sender_cpu_ms_per_frame"], 1e-9)
        out.append(f"{name}: sender CPU {ratio:.2f}x "
                   f"the call without it, its items {r.get('motion_kbps', float('nan')):.2f} kbit/s (framing in), "
                   f"{r['motion_items_decoded']} of {r['motion_items']} items decoded, waiting for the fits "
                   f"{r['motion_wait_ms_per_frame']:.1f} ms/frame")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.live_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS,
                        help=f"seconds of video each call sends (default {DEFAULT_SECONDS:g})")
    parser.add_argument("--sizes", nargs="+", metavar="WxH", help="only these frame sizes (default: all three)")
    parser.add_argument("--camera-motion", action="store_true",
                        help="each call also with --camera-motion (the camera-motion layer in the call, issue 17), "
                             "beside the same call without it")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    if args.seconds <= 0:
        parser.error("--seconds must be > 0")

    from threadpoolctl import threadpool_limits

    from tools.canonical_size import load_clips

    started = time.perf_counter()
    clips: dict[str, dict] = {}
    with threadpool_limits(limits=1), tempfile.TemporaryDirectory(prefix="sadm-live-bench-") as workdir:
        for clip in load_clips():
            size = f"{clip.frames.shape[2]}x{clip.frames.shape[1]}"
            if args.sizes and size not in args.sizes:
                continue
            variants = ((), ("--camera-motion",)) if args.camera_motion else ((),)
            try:
                for flags, row in measure(clip, args.seconds, workdir, variants).items():
                    clips[" ".join((clip.name, *flags))] = {"size": size, **row}
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                sys.stderr.write(f"live_bench: {clip.name}: {exc}\n")
                return 1
    if not clips:
        parser.error(f"--sizes: no clip of size {' '.join(args.sizes)}")
    figures = {"seconds": args.seconds, "fps_bar": FPS_BAR, "latency_bar_ms": LATENCY_BAR_MS, "clips": clips,
               "load_average": [round(v, 2) for v in os.getloadavg()], "wall_s": time.perf_counter() - started}
    print(report(figures))
    records.save(args.record, "live_bench", figures, argv)
    return 0


def _send_delay(row: dict) -> str:
    """The sender's capture-to-send delay cell ('-' in records made before the sender measured it)."""
    if row.get("send_delay_ms") is None:
        return "-"
    return f"{row['send_delay_ms']:.1f} / {row['send_delay_p95_ms']:.1f}"


def markdown(record: dict) -> str:
    f = record["figures"]
    lines = ["| clip | frames sent | rate kept / clip's (frames/s) | sender CPU ms/frame beyond start-up | "
             "tracking + refinement ms/frame (wall) | capture to send ms beyond grouping (mean / p95) | "
             "latency ms: grouping + beyond (mean / p95 / max) |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for name, r in f["clips"].items():
        lines.append(f"| {name} | {r['frames']} | {r['kept_fps']:.1f} / {r['clip_fps']:.1f} | "
                     f"**{r['sender_cpu_ms_per_frame']:.1f}** ({r['sender_fps_per_cpu_s']:.1f} frames per CPU s) | "
                     f"{r['track_ms_per_frame']:.1f} | {_send_delay(r)} | "
                     f"{r['grouping_ms']:.0f} + **{r['beyond_grouping_ms']:.1f}** / {r['beyond_grouping_p95_ms']:.1f} "
                     f"/ {r['beyond_grouping_max_ms']:.1f} |")
    motion = _motion_lines(f["clips"])
    lines += [""] + [f"* {line}" for line in motion] if motion else []
    lines += ["", f"Each call sends {f['seconds']:g} s of held-out frames (played back and forth) in real time from "
              "`sadm stream send` to `sadm stream receive` on 127.0.0.1, both processes with today's defaults. "
              f"Bars (issue 16): {f['fps_bar']:g} frames/s on one core, i.e. the sender's CPU per frame at most "
              f"{1000 / f['fps_bar']:.1f} ms, and at most {f['latency_bar_ms']:g} ms beyond the grouping delay. "
              f"Load average at the end: {f['load_average']}."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
