"""Packet loss on a live UDP stream: face PSNR, frames concealed and recovery time against the loss rate.

Why: the codec exists for calls over terrible links, and at one packet per 10 frames a single lost
datagram costs a third of a second of video, or up to a whole intra period when later inter packets
cannot be decoded without it. This measures what the receiver's concealment (hold the last
parameters, resume at the next intra frame) leaves of the picture, with the sender's UDP default
(an intra frame at the start of every packet) or another ``--intra-period`` (e.g. 30: one second).

What runs, all over real UDP sockets on 127.0.0.1: a `codec.live.Receiver` (UDP, handshake on
TCP) in a thread and `codec.live.run_sender` streaming carphone (frames 0:120 by default, at full
speed: ``--fast``) with the model trained on frames 0:72, ``--drop P`` with seeds 0..R-1 for each
P in 0, 1, 5, 10, 20 %. Only the first run tracks landmarks live; the later runs reuse its
parameters (the tracker is deterministic, so they are the same numbers) to keep the bench short.
Every frame the receiver shows is kept and scored.

Figures per P, over all R runs:

* face PSNR: luma PSNR (dB) over the convex hull of the landmarks tracked on the original frame,
  mean over every output frame whose original has a face (concealed frames included);
* concealed: output frames that held the last parameters, as a share of all output frames;
* recovery: time from the first concealed frame of a loss to the next decoded frame, in ms
  (mean and max over losses; the next intra frame is at most one intra period away; losses that
  run to the end of the clip are not counted);
* lost: datagrams dropped by the sender (packets and end marker; the end marker also travels on the
  TCP side channel, so its loss costs nothing).

Run ``python3 -m tools.loss_bench [-m MODEL] [--repeats R] [--record FILE]`` (a `codec.bench.records` record;
:func:`markdown` renders it for docs/results.md).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import numpy as np

DROPS = (0.0, 0.01, 0.05, 0.10, 0.20)


class _Recording:
    """The live tracker, keeping what it produced for the later runs."""

    def __init__(self, inner):
        self.inner, self.history = inner, []

    @property
    def seconds(self) -> float:
        return self.inner.seconds

    def __call__(self, frame):
        values = self.inner(frame)
        self.history.append(np.array(values))
        return values


def stream_once(wire, frames, fps, drop: float, seed: int, analyser, *, intra_period=None,
                frames_per_packet=10, timeout: float = 30.0):
    """One UDP session on loopback; returns (sender report, session report, output frames)."""
    from codec.live import ClipSource, ModelStore, ReceiveOptions, Receiver, SendOptions, run_sender

    shown: list[np.ndarray] = []
    rx = Receiver(ReceiveOptions("127.0.0.1", 0, udp=True, sessions=1, timeout=timeout), ModelStore(wire),
                  on_frame=lambda index, frame, received: shown.append(frame))
    result = {}

    def serve():
        try:
            result["report"] = rx.serve()
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            result["error"] = exc

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        options = SendOptions("127.0.0.1", rx.address[1], udp=True, realtime=False, drop=drop, seed=seed,
                              intra_period=intra_period, frames_per_packet=frames_per_packet, timeout=timeout)
        sent = run_sender(wire, ClipSource.from_frames(frames, fps, "carphone"), options, analyser=analyser)
        thread.join(timeout)
    finally:
        rx.stop()
        thread.join(timeout)
    if "error" in result:
        raise result["error"]
    return sent, result["report"].sessions[0], np.stack(shown)


def face_psnr(originals, outputs, landmarks, found) -> np.ndarray:
    """Per-frame face PSNR (dB) over frames whose original has a face."""
    from codec.metrics import frame_scores

    return np.array([frame_scores(o, r, lm)["face_psnr"]
                     for o, r, lm, ok in zip(originals, outputs, landmarks, found, strict=True) if ok])


def run(model_path: str | None, repeats: int, frame_range: str, intra_period: int | None,
        frames_per_packet: int, log=sys.stderr) -> dict:
    from codec.live import FrameAnalyser, ReplayAnalyser
    from codec.video import parse_frame_range
    from tools.carphone_call import carphone_call

    setup = carphone_call(model_path, log)
    clip, tracked, wire = setup.clip, setup.tracked, setup.wire
    start, stop = parse_frame_range(frame_range, len(clip.frames))
    frames = clip.frames[start:stop]
    landmarks, found = tracked.landmarks[start:stop], tracked.found[start:stop]
    recorded = None
    rows = []
    for drop in DROPS:
        psnrs, concealed, total, recoveries, lost, packets, kbps = [], 0, 0, [], 0, 0, []
        began = time.perf_counter()
        for seed in range(repeats if drop > 0 else 1):
            live = recorded is None
            analyser = _Recording(FrameAnalyser(wire.model, float(clip.fps))) if live else ReplayAnalyser(recorded)
            sent, session, shown = stream_once(wire, frames, clip.fps, drop, seed, analyser,
                                               intra_period=intra_period, frames_per_packet=frames_per_packet)
            if recorded is None:
                recorded = np.array(analyser.history)
                used = (sent.intra_period, sent.frames_per_packet)
            if len(shown) != len(frames):
                raise SystemExit(f"P={drop} seed {seed}: {len(shown)} frames out for {len(frames)} in")
            psnrs.append(face_psnr(frames, shown, landmarks, found))
            concealed += session.figures["concealed_frames"]
            total += len(shown)
            recoveries += [1000 * n / session.fps for n in session.recoveries_frames]
            lost += sent.figures["dropped_datagrams"]
            packets += sent.figures["packets"] + 1
            kbps.append((sent.figures["kbps_payload"], sent.figures["kbps_packets"], sent.figures["kbps_wire"]))
        row = {
            "drop": drop, "runs": repeats if drop > 0 else 1, "face_psnr_db": float(np.concatenate(psnrs).mean()),
            "concealed_frames": concealed, "frames": total, "concealed_share": concealed / total,
            "datagrams_lost": lost, "datagrams": packets,
            "recovery_ms_mean": float(np.mean(recoveries)) if recoveries else None,
            "recovery_ms_max": float(np.max(recoveries)) if recoveries else None, "losses": len(recoveries),
            "kbps_payload": float(np.mean([k[0] for k in kbps])), "kbps_packets": float(np.mean([k[1] for k in kbps])),
            "kbps_wire": float(np.mean([k[2] for k in kbps])), "seconds": time.perf_counter() - began,
        }
        rows.append(row)
        log.write(f"P={100 * drop:4.1f} %: {row['face_psnr_db']:.2f} dB, {concealed}/{total} concealed "
                  f"({row['seconds']:.1f} s)\n")
    base = rows[0]["face_psnr_db"]
    for row in rows:
        row["face_psnr_loss_db"] = base - row["face_psnr_db"]
    return {"clip": "carphone", "frames": frame_range, "model": model_path or "trained on 0:72",
            "intra_period": used[0], "frames_per_packet": used[1],
            "repeats": repeats, "rows": rows}


def table(result: dict) -> str:
    """The Markdown table for the README."""
    lines = ["| loss P | face PSNR (dB) | vs no loss | frames concealed | datagrams lost | recovery mean / max (ms) |",
             "|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        rec = "-" if r["recovery_ms_mean"] is None else f"{r['recovery_ms_mean']:.0f} / {r['recovery_ms_max']:.0f}"
        lines.append(f"| {100 * r['drop']:.0f} % | {r['face_psnr_db']:.2f} | {-r['face_psnr_loss_db']:+.2f} | "
                     f"{r['concealed_frames']} / {r['frames']} ({100 * r['concealed_share']:.1f} %) | "
                     f"{r['datagrams_lost']} / {r['datagrams']} | {rec} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-m", "--model", help="carphone model (.npz); default: train on frames 0:72")
    parser.add_argument("--repeats", type=int, default=20, help="runs (seeds) per loss rate (default 20)")
    parser.add_argument("--frames", default="0:120", help="frames streamed (default 0:120)")
    parser.add_argument("--intra-period", type=int,
                        help="frames between intra frames (default: the sender's UDP default, every packet)")
    parser.add_argument("--frames-per-packet", type=int, default=10)
    from codec.bench import records

    records.add_record_option(parser, json_alias=True)
    args = parser.parse_args(argv)
    result = run(args.model, args.repeats, args.frames, args.intra_period, args.frames_per_packet)
    print(f"carphone frames {result['frames']} over UDP on 127.0.0.1, {result['repeats']} seeded runs per loss "
          f"rate, intra every {result['intra_period']} frames, {result['frames_per_packet']} frames per packet; "
          f"payload {result['rows'][0]['kbps_payload']:.3f} kbit/s, packets {result['rows'][0]['kbps_packets']:.3f}, "
          f"+IP/UDP {result['rows'][0]['kbps_wire']:.3f} kbit/s")
    print(table(result))
    records.save(args.record, "loss_bench", result, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as the loss table, with the rates of the loss-free run."""
    f = record["figures"]
    first = f["rows"][0]
    return (table(f) + f"\n\ncarphone frames {f['frames']} over UDP on 127.0.0.1, model {f['model']}, "
            f"{f['repeats']} seeded runs per loss rate, intra every {f['intra_period']} frames, "
            f"{f['frames_per_packet']} frames per packet; payload {first['kbps_payload']:.3f} kbit/s, with sadm "
            f"framing {first['kbps_packets']:.3f}, with IP/UDP headers {first['kbps_wire']:.3f} kbit/s. Face PSNR "
            "covers every frame streamed, training frames included.\n")


if __name__ == "__main__":
    raise SystemExit(main())
