"""A live call in which the model keeps learning (the appearance layer, issue 16 part 3 / issue 15):
what it buys in face PSNR, what it costs in rate and sender CPU, and how large the learned state is.

Why: the layer exists for files (``tools.appearance_rd``); a live call runs it frame by frame with
no look-ahead, its rate held by a leaky bucket, so its figures must be measured on a call.

What runs, per clip (carphone: model trained on 0:72, streamed 72:120; single_face 640x360: 0:43,
43:72): the held-out frames played forwards and backwards to ``--seconds`` of video (a longer call
in which expressions come back, which is where learning pays), streamed over TCP on 127.0.0.1 by
`codec.live.run_sender` with the live tracker (the fitter ``auto``) as fast as it goes (the layer
is slower than real time, see the CPU figure) to a receiver in a thread, today's defaults otherwise
(the conventional layer on). The calls: without the layer, ``--appearance`` at the default
quality, ``--rate`` at each of ``--rates``, all deciding every frame, and the first rate again in
real time (paced at the clip's frame rate) with the layer's time budget
(`codec.live.appearance.BUDGET_MS`: frames beyond it walk the state with no update), which is
what `sadm stream send --rate` does by default. Per call: the receiver's shown frames against the
camera's, face PSNR (luma over the landmark hull, frames with a face) mean, 5th percentile, and
over the first and the last third of the call (does it get better as it learns?); the rate per
layer from the sender's account (packets = pose and shape, then each layer's items with their
framing); the learned state's bytes, slots and remembered expressions at the end; the layer's CPU
per frame on the sender. Run ``python3 -m tools.live_learn_bench [--seconds S] [--rates K ...]
[--record FILE]`` (about 5 minutes on a shared 2-core machine).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import numpy as np

from codec.bench import records

DEFAULT_SECONDS = 8.0
DEFAULT_RATES = (4.0, 8.0)
JOIN_S = 60.0


def _call(wire, camera: np.ndarray, fps, **options) -> tuple[object, object, np.ndarray]:
    """One TCP call on 127.0.0.1 with the live tracker: (sender report, session report, shown frames)."""
    from codec.live import ClipSource, ModelStore, ReceiveOptions, Receiver, SendOptions, run_sender

    shown: dict[int, np.ndarray] = {}
    rx = Receiver(ReceiveOptions("127.0.0.1", 0, timeout=30.0), ModelStore(wire, None),
                  on_frame=lambda i, f, r: shown.__setitem__(i, f))
    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault("report", rx.serve()), daemon=True)
    thread.start()
    try:
        send = SendOptions("127.0.0.1", rx.address[1], timeout=30.0, conventional="vp9", **options)
        sent = run_sender(wire, ClipSource.from_frames(camera, fps), send)
        thread.join(JOIN_S)
    finally:
        rx.stop()
        thread.join(JOIN_S)
    if "report" not in result or len(shown) != len(camera):
        raise RuntimeError(f"the receiver showed {len(shown)} of {len(camera)} frames")
    return sent, result["report"].sessions[0], np.stack([shown[t] for t in range(len(camera))])


def _scores(camera: np.ndarray, shown: np.ndarray, landmarks: np.ndarray, found: np.ndarray) -> dict:
    from codec.metrics import clip_scores

    face = clip_scores(camera, shown, landmarks)["face_psnr"]
    found = np.asarray(found, bool)
    third = len(face) // 3
    first, last = face[:third][found[:third]], face[-third:][found[-third:]]
    face = face[found]
    return {"face_psnr": float(face.mean()), "face_p5": float(np.percentile(face, 5)),
            "face_first_third": float(first.mean()), "face_last_third": float(last.mean())}


def _rates(sent, fps: float) -> dict:
    f = sent.figures
    per_kbps = 8 * fps / 1000 / max(sent.frames, 1)
    appearance = 0 if sent.appearance is None else sent.appearance.counts.item_bytes
    layers = f.get("layer_bytes", 0)
    return {"kbps_all": (f["packet_bytes"] + layers) * per_kbps, "kbps_parameters": f["packet_bytes"] * per_kbps,
            "kbps_appearance": appearance * per_kbps, "kbps_conventional": (layers - appearance) * per_kbps}


def measure(clip, seconds: float, rates: list[float]) -> dict:
    from codec.live.appearance import BUDGET_MS
    from codec.model.face_model import TrainConfig, train
    from codec.wire import WireModel
    from tools.train_bench import ping_pong

    model, _, _ = train(clip.frames[clip.train], clip.landmarks[clip.train], clip.fps, TrainConfig())
    wire = WireModel.of(model)
    fps = float(clip.fps)
    count = max(1, int(round(seconds * fps)))
    test = np.arange(clip.test.start, clip.test.stop)
    order = ping_pong(test, count)
    camera, landmarks, found = clip.frames[order], clip.landmarks[order], clip.found[order]
    calls = [("SADM alone", {}), ("--appearance", {"appearance": True}),
             *((f"--rate {r:g}", {"rate_kbps": r}) for r in rates),
             (f"--rate {rates[0]:g}, real time", {"rate_kbps": rates[0], "realtime": True,
                                                   "appearance_budget_ms": BUDGET_MS})]
    rows = {}
    for name, options in calls:
        started = time.process_time()
        sent, session, shown = _call(wire, camera, clip.fps, **{"realtime": False, **options})
        cpu = time.process_time() - started
        row = {**_scores(camera, shown, landmarks, found), **_rates(sent, fps), "frames": len(camera),
               "cpu_s": cpu, "completed": session.completed}
        a = sent.appearance
        if a is not None:
            c = a.finish()
            r = session.appearance
            row.update(layer_ms_per_frame=1000 * a.code_s / max(sent.frames, 1), state_bytes=c.state_bytes,
                       slots=c.slots, entries=c.entries, innovations=c.innovations, corrections=c.corrections,
                       lambda_end=c.lam, decided=c.decided, receiver_stops=0 if r is None else r.counts.stops,
                       receiver_updates=0 if r is None else r.counts.updates)
        rows[name] = row
        print(f"  {name:14s} face {row['face_psnr']:.2f} dB (p5 {row['face_p5']:.2f}; first third "
              f"{row['face_first_third']:.2f}, last {row['face_last_third']:.2f}) at {row['kbps_all']:.2f} kbit/s "
              f"(appearance {row['kbps_appearance']:.2f})", flush=True)
    return {"frames": len(camera), "fps": fps, "calls": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.live_learn_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS,
                        help=f"seconds of video per call (default {DEFAULT_SECONDS:g})")
    parser.add_argument("--rates", type=float, nargs="+", default=list(DEFAULT_RATES),
                        help="--rate targets to run (kbit/s; default "
                             + " ".join(f"{r:g}" for r in DEFAULT_RATES) + ")")
    parser.add_argument("--clips", nargs="+", help="only clips whose name starts with one of these")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    if args.seconds <= 0 or any(r <= 0 for r in args.rates):
        parser.error("--seconds and --rates must be > 0")

    from threadpoolctl import threadpool_limits

    from tools.canonical_size import load_clips

    started = time.perf_counter()
    clips = {}
    with threadpool_limits(limits=1):
        for clip in load_clips():
            if "upscaled" in clip.name or (args.clips and not any(clip.name.startswith(c) for c in args.clips)):
                continue
            print(f"{clip.name}:", flush=True)
            clips[clip.name] = measure(clip, args.seconds, args.rates)
    figures = {"seconds": args.seconds, "rates": args.rates, "clips": clips,
               "load_average": [round(v, 2) for v in os.getloadavg()], "wall_s": time.perf_counter() - started}
    print(markdown({"figures": figures}))
    records.save(args.record, "live_learn_bench", figures, argv)
    return 0


def markdown(record: dict) -> str:
    f = record["figures"]
    lines = ["| clip | call | face PSNR dB: mean / p5 | first third -> last third | kbit/s all in | of it "
             "appearance | learned state: bytes, slots, expressions | layer ms/frame (sender) | frames decided |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, clip in f["clips"].items():
        for call, r in clip["calls"].items():
            state = (f"{r['state_bytes']}, {r['slots']}, {r['entries']}" if "state_bytes" in r else "")
            ms = f"{r['layer_ms_per_frame']:.1f}" if "layer_ms_per_frame" in r else ""
            lines.append(f"| {name} | {call} | **{r['face_psnr']:.2f}** / {r['face_p5']:.2f} | "
                         f"{r['face_first_third']:.2f} -> {r['face_last_third']:.2f} | {r['kbps_all']:.2f} | "
                         f"{r['kbps_appearance']:.2f} | {state} | {ms} | "
                         f"{r.get('decided', '')}{'' if 'decided' not in r else ' / ' + str(r['frames'])} |")
    lines += ["", f"Each call streams {f['seconds']:g} s of held-out frames (played back and forth) over TCP on "
              "127.0.0.1 with the live tracker, as fast as it goes except the real-time row (paced, the layer within "
              "its time budget per frame); rates count the packets and every layer "
              f"item with its framing (the model excluded). Load average at the end: {f['load_average']}."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
