"""Training time and memory on 10 s of 640x360 video (issue 16: "training on 10 s of 640x360 video
<= 30 s"), and on carphone for scale.

Why a benchmark: enrolment in a call (issue 16 part 3) trains while the call runs, so the seconds
training takes are seconds the receiver waits for the model. The bar is checked here, where the
figure is printed with the machine, not in a timed unit test.

Clips: there is no native 10 s 640x360 clip in the repository's data, so the 72 frames of
``single_face.mp4`` (a real handheld webcam clip, beside the project root) are played forwards and
backwards to 300 frames (10 s at 30 frames/s): the frames are real, their variety is that of 2.4 s.
Carphone 176x144 is trained on 0:72 as everywhere else. Each clip: frames read, dlib landmarks
tracked (`codec.synthesis.track_clip`) and the model trained (`codec.model.face_model.train`,
what ``sadm train`` does), on one BLAS and one OpenCV thread; wall and CPU seconds of each stage,
and the process's peak resident memory after training.

Baseline in the same process: the background plate as it was computed before (``np.nanmedian``
over a NaN-masked float32 stack) on the same frames and head bands, against
`codec.model.compose.visible_median`, which gives the same values; the ratio is printed.

Run: ``python3 -m tools.train_bench [--record]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from codec.bench import records

#: Issue 16's bar: seconds to train on 10 s of 640x360 video.
BAR_S = 30.0
#: Frames of the 640x360 training clip (10 s at 30 frames/s).
LONG_FRAMES = 300
SINGLE_FACE = Path(__file__).resolve().parents[2] / "shared" / "data" / "single_face.mp4"


def ping_pong(frames: np.ndarray, count: int) -> np.ndarray:
    """``count`` frames from ``frames`` played forwards, backwards, forwards... (no jump at the turns)."""
    order = np.concatenate([np.arange(len(frames)), np.arange(len(frames) - 2, 0, -1)])
    return frames[np.resize(order, count)]


def timed(call):
    """(result, wall seconds, CPU seconds) of ``call()``."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = call()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def peak_rss_mb() -> float:
    """The process's peak resident set so far (MB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def old_plate(frames: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """The plate's median as computed before `visible_median` (the baseline)."""
    stack = frames.astype(np.float32)
    stack[covered] = np.nan
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(stack, axis=0)


def measure(name: str, frames: np.ndarray, fps, baseline: bool) -> dict:
    """Tracking and training figures of one clip (and the plate baseline when asked)."""
    from codec.model.compose import band_cover, visible_median
    from codec.model.face_model import TrainConfig, train
    from codec.model.shape import apply_pose
    from codec.synthesis import track_clip

    print(f"{name}: {len(frames)} frames of {frames.shape[2]}x{frames.shape[1]} ...", flush=True)
    tracked, track_wall, track_cpu = timed(lambda: track_clip(frames, float(fps)))
    (model, report, data), train_wall, train_cpu = timed(lambda: train(frames, tracked.landmarks, fps, TrainConfig()))
    row = {"frames": int(len(frames)), "size": f"{frames.shape[2]}x{frames.shape[1]}",
           "track_s": track_wall, "track_cpu_s": track_cpu, "train_s": train_wall, "train_cpu_s": train_cpu,
           "total_s": track_wall + train_wall, "total_cpu_s": track_cpu + train_cpu, "peak_rss_mb": peak_rss_mb(),
           "regressor": report.regressor}
    if baseline:
        used = frames[np.isfinite(tracked.landmarks).all(axis=(1, 2))]
        bands = [apply_pose(model.frame_mesh.band_reference, pose) for pose in data.poses]
        covered = np.stack([band_cover(band, used.shape[1:3]) for band in bands])
        new, _, new_cpu = timed(lambda: visible_median(used, covered))
        old, _, old_cpu = timed(lambda: old_plate(used, covered))
        row.update(plate_cpu_s=new_cpu, plate_old_cpu_s=old_cpu,
                   plate_same=bool(np.array_equal(new, old, equal_nan=True)))
    return row


def report(figures: dict) -> str:
    lines = [f"{'clip':24s} {'frames':>6s} {'tracking s [CPU]':>17s} {'training s [CPU]':>17s} "
             f"{'total s [CPU]':>14s} {'peak MB':>8s}"]
    for name, r in figures["clips"].items():
        lines.append(f"{name:24s} {r['frames']:6d} {r['track_s']:8.1f} [{r['track_cpu_s']:6.1f}] "
                     f"{r['train_s']:8.1f} [{r['train_cpu_s']:6.1f}] {r['total_s']:6.1f} [{r['total_cpu_s']:5.1f}] "
                     f"{r['peak_rss_mb']:8.0f}")
        if "plate_cpu_s" in r:
            lines.append(f"  plate median: {r['plate_cpu_s']:.1f} CPU s against {r['plate_old_cpu_s']:.1f} for "
                         f"nanmedian in this process ({r['plate_old_cpu_s'] / max(r['plate_cpu_s'], 1e-9):.1f}x), "
                         f"values {'identical' if r['plate_same'] else 'DIFFERENT'}")
    long = figures["clips"].get("single_face 10 s")
    if long is not None:
        lines.append(f"bar (issue 16): training on 10 s of 640x360 <= {BAR_S:g} s: tracking + training "
                     f"{long['total_s']:.1f} s wall, {long['total_cpu_s']:.1f} CPU s "
                     f"({long['total_cpu_s'] / BAR_S:.2f}x the bar)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.train_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--no-baseline", action="store_true", help="skip the old plate median (saves ~30 s)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)

    import cv2
    from threadpoolctl import threadpool_limits

    import codec.model.face_model  # noqa: F401  (load the BLAS before limiting it)
    import codec.synthesis  # noqa: F401

    cv2.setNumThreads(1)
    with threadpool_limits(limits=1):
        return _run(args, argv)


def _run(args: argparse.Namespace, argv: list[str] | None) -> int:
    from codec.errors import SadmError
    from codec.video import carphone_path, read_video

    started = time.perf_counter()
    clips: dict[str, dict] = {}
    try:
        carphone = read_video(str(carphone_path()), "0:72")
        clips["carphone 0:72"] = measure("carphone 0:72", carphone.frames, carphone.fps, baseline=False)
        if SINGLE_FACE.exists():
            single = read_video(str(SINGLE_FACE))
            frames = ping_pong(single.frames, LONG_FRAMES)
            clips["single_face 10 s"] = measure("single_face 10 s", frames, single.fps, not args.no_baseline)
        else:
            print(f"train_bench: {SINGLE_FACE} is absent: the 640x360 bar is not measured", file=sys.stderr)
    except SadmError as exc:
        sys.stderr.write(f"train_bench: error: {exc}\n")
        return 1
    figures = {"bar_s": BAR_S, "clips": clips, "seconds": time.perf_counter() - started,
               "load_average": [round(v, 2) for v in os.getloadavg()]}
    print(report(figures))
    records.save(args.record, "train_bench", figures, argv)
    return 0


def markdown(record: dict) -> str:
    """One row per clip: frames, tracking and training seconds (wall [CPU]), peak memory."""
    f = record["figures"]
    lines = ["| clip | frames | tracking s [CPU] | training s [CPU] | total s [CPU] | peak memory MB |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, r in f["clips"].items():
        lines.append(f"| {name} ({r['size']}) | {r['frames']} | {r['track_s']:.1f} [{r['track_cpu_s']:.1f}] | "
                     f"{r['train_s']:.1f} [{r['train_cpu_s']:.1f}] | **{r['total_s']:.1f}** [{r['total_cpu_s']:.1f}] | "
                     f"{r['peak_rss_mb']:.0f} |")
    notes = ["", f"Bar (issue 16): training on 10 s of 640x360 video <= {f['bar_s']:g} s (tracking included). "
             "The 10 s clip is single_face.mp4's 72 frames played forwards and backwards to 300. One BLAS and "
             f"one OpenCV thread; load average at the end {f['load_average']}."]
    for name, r in f["clips"].items():
        if "plate_cpu_s" in r:
            notes.append(f"Background plate on {name}: {r['plate_cpu_s']:.1f} CPU s against "
                         f"{r['plate_old_cpu_s']:.1f} for the former nanmedian in the same process, values "
                         f"{'identical' if r['plate_same'] else 'different'}.")
    return "\n".join(lines + notes) + "\n"


if __name__ == "__main__":
    sys.exit(main())
