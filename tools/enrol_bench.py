"""Enrolment in the call (issue 16 part 3): a sender with no model, in real time, on 127.0.0.1.

For carphone (176x144, the first 72 frames as the window, as ``sadm demo`` trains on) and
single_face.mp4 (640x360, the first 43 frames; and the default 8 s window, 240 frames) standing in
for the camera: the clip is played
forwards and backwards for as long as the call needs (a camera does not stop), paced at its
frame rate (``--fast`` off), by `codec.live.enrol_sender.run_enrolled` in this process, to a
``sadm stream receive --json`` process. The call ends ``--tail`` frames after the switch.
Printed per clip: the window, training time (wall and CPU of the training process), model bytes,
its parts and transfer time, the enrolment's length, frames and kbit/s, the sender's frame rate
and CPU per frame during enrolment, the receiver's interval between shown pictures and at the
switch, and whether the receiver showed every frame the sender sent (its session report and BYE).

Run: ``python3 -m tools.enrol_bench [--tail N] [--record FILE]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

from codec.bench import records

ROOT = Path(__file__).resolve().parent.parent
SINGLE_FACE = ROOT.parent / "shared" / "data" / "single_face.mp4"
CLIPS = (("carphone", None, 72), ("single_face", SINGLE_FACE, 43), ("single_face_8s", SINGLE_FACE, 240))
"""(name, path (None: carphone), training window in frames): the splits' training frames, and the
default 8 s window at 640x360 (single_face's 72 frames forwards and backwards: a measure of the
training time on 8 s, not of what the model learns)."""


class PingPong:
    """A camera stand-in: a clip's frames forwards then backwards, over and over, until ``stop_at``
    frames (set once the call has switched to the model), YCrCb."""

    realtime_capable = False

    def __init__(self, frames: np.ndarray, fps: Fraction, name: str):
        self.frames, self.fps, self.path = frames, fps, name
        self.size = (int(frames.shape[2]), int(frames.shape[1]))
        self.stop_at: int | None = None
        self.limit = 100_000

    def __iter__(self):
        order = np.concatenate([np.arange(len(self.frames)), np.arange(len(self.frames))[::-1]])
        index = 0
        while index < self.limit and (self.stop_at is None or index < self.stop_at):
            yield self.frames[order[index % len(order)]]
            index += 1

    def close(self) -> None:
        """Nothing to release."""


def _printer(source: PingPong, tail: int):
    from codec.live import FigurePrinter

    class Watch(FigurePrinter):
        """Silent, but ends the call ``tail`` frames after the switch (the sender says where it is)."""

        def notice(self, text: str) -> None:
            found = re.search(r"switching to the model at frame (\d+)", text)
            if found:
                source.stop_at = int(found[1]) + tail

    return Watch(False, live=False, out=open(os.devnull, "w"), err=open(os.devnull, "w"))


def run_clip(name: str, path, window: int, tail: int) -> dict:
    from codec.live import SendOptions
    from codec.live.enrol_sender import EnrolOptions, run_enrolled
    from codec.video import carphone_path, read_video

    clip = read_video(str(path) if path is not None else carphone_path())
    source = PingPong(clip.frames, Fraction(clip.fps), name)
    # No -o: a long training at 640x360 would write gigabytes of .y4m, and the disk's writeback then
    # stalls the receiver; the frames it gives are counted by its session report and its BYE.
    rx = subprocess.Popen([sys.executable, "-m", "codec.cli", "stream", "receive", "--listen", "127.0.0.1:0",
                           "--json", "--timeout", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        port = json.loads(rx.stdout.readline())["port"]
        seconds = window / float(clip.fps)
        started = time.perf_counter()
        sent = run_enrolled(source, SendOptions("127.0.0.1", port, timeout=30.0, conventional="vp9"),
                            EnrolOptions(seconds=seconds), printer=_printer(source, tail))
        wall = time.perf_counter() - started
        stdout, _ = rx.communicate(timeout=60)
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()
    lines = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    session = next(r for r in lines if r.get("type") == "session")
    e, r = session["enrolment"], sent.enrolment
    size = f"{source.size[0]}x{source.size[1]}"
    return {"clip": name, "size": size, "fps": float(clip.fps), "window": window, "enrol_s": seconds,
            "train_wall_s": r.train_wall_s, "train_cpu_s": r.train_cpu_s, "track_cpu_s": r.track_cpu_s,
            "faces": r.faces,
            "model_bytes": r.model_bytes, "model_parts": r.model_parts, "transfer_s": r.transfer_s,
            "enrol_frames": r.frames, "enrol_seconds": r.seconds, "enrol_kbps": r.kbps,
            "picture_kbps": 8 * r.picture_bytes / max(r.seconds, 1e-9) / 1000,
            "sender_fps": r.frames / max(r.seconds, 1e-9), "loop_cpu_ms": r.loop_cpu_ms,
            "sender_max_gap_ms": r.max_gap_ms, "sender_max_gap_frame": r.max_gap_frame,
            "shown_interval_ms": e["interval_mean_ms"], "shown_interval_max_ms": e["interval_max_ms"],
            "switch_gap_ms": e["switch_gap_ms"], "model_frames": sent.frames,
            "sent_frames": r.frames + sent.frames, "receiver_frames": sent.receiver_frames,
            "output_frames": e["frames"] + session["frames"],
            "fingerprints_equal": e["fingerprint"] == r.fingerprint,
            "call_wall_s": wall}


def report(figures: dict) -> str:
    lines = []
    for f in figures["clips"]:
        every = f["output_frames"] == f["sent_frames"] == f["receiver_frames"]
        same = "equal" if f["fingerprints_equal"] else "DIFFER"
        lines += [f"{f['clip']} {f['size']}: window {f['window']} frames ({f['enrol_s']:.2f} s), trained in "
                  f"{f['train_wall_s']:.1f} s wall, {f['train_cpu_s']:.1f} CPU s ({f.get('track_cpu_s', 0.0):.1f} "
                  f"tracking); model {f['model_bytes']} bytes in "
                  f"{f['model_parts']} parts over {f['transfer_s']:.2f} s",
                  f"  enrolment {f['enrol_seconds']:.1f} s: {f['enrol_frames']} frames as pictures, "
                  f"{f['enrol_kbps']:.1f} kbit/s ({f['picture_kbps']:.1f} pictures), sender at {f['sender_fps']:.1f} "
                  f"frames/s, {f['loop_cpu_ms']:.1f} CPU ms/frame",
                  f"  shown every {f['shown_interval_ms']:.1f} ms (max {f['shown_interval_max_ms']:.0f}); switch "
                  f"after {f['switch_gap_ms']:.1f} ms; {f['output_frames']} of {f['sent_frames']} frames shown by the "
                  f"receiver ({'all' if every else 'NOT all'}), fingerprints {same}"]
    return "\n".join(lines)


def markdown(record: dict) -> str:
    figures = record["figures"]
    load = figures.get("load_average")
    lines = ([f"Load average at the end of the run: {', '.join(f'{v:g}' for v in load)} (a shared 2-core machine: "
              "wall-clock times are long, CPU times are the figures to compare)", ""] if load else [])
    lines += ["| camera | window | training, s wall / CPU (tracking CPU) | model bytes, parts, transfer s | "
              "enrolment s, frames | "
              "kbit/s (pictures) | sender frames/s, CPU ms/frame | shown every ms (max) | switch gap ms | "
              "frames shown / sent |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for f in figures["clips"]:
        lines.append(f"| {f['clip']} {f['size']} | {f['window']} ({f['enrol_s']:.2f} s) | {f['train_wall_s']:.1f} / "
                     f"{f['train_cpu_s']:.1f} ({f.get('track_cpu_s', 0.0):.1f}) | {f['model_bytes']}, "
                     f"{f['model_parts']}, {f['transfer_s']:.2f} | "
                     f"{f['enrol_seconds']:.1f}, {f['enrol_frames']} | {f['enrol_kbps']:.1f} ({f['picture_kbps']:.1f}) "
                     f"| {f['sender_fps']:.1f}, {f['loop_cpu_ms']:.1f} | {f['shown_interval_ms']:.1f} "
                     f"({f['shown_interval_max_ms']:.0f}) | {f['switch_gap_ms']:.1f} | {f['output_frames']} / "
                     f"{f['sent_frames']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.enrol_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--tail", type=int, default=60, help="frames sent after the switch (default 60)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    rows = []
    for name, path, window in CLIPS:
        if path is not None and not Path(path).is_file():
            print(f"({path} not found: skipped)")
            continue
        print(f"enrolling on {name} ...", flush=True)
        rows.append(run_clip(name, path, window, args.tail))
    figures = {"clips": rows, "seconds": time.perf_counter() - started,
               "load_average": [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None}
    print(report(figures))
    records.save(args.record, "enrol_bench", figures, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
