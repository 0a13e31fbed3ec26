"""Speed, jitter and lag of the landmark tracker (codec/model/landmarks.py), printed as figures.

Run ``python3 -m tools.landmark_bench [--record FILE]`` (``--record``: every figure as a
`codec.bench.records` record, which :func:`markdown` renders for docs/results.md).
Everything is measured in this one process on one core:

* speed - frames/s of tracking on carphone (176x144) and on carphone upscaled to 720x528 (cubic),
  against the detect-every-frame baseline, with the number of frames that ran the detector;
* jitter - :func:`codec.model.landmark_geometry.jitter` (white-noise-equivalent px) with and without smoothing,
  on carphone's stillest second, on all of carphone, and on a still synthetic clip (one frame
  repeated with sensor noise added, where any landmark motion is jitter);
* lag - a carphone frame translated along a known fast trajectory (:func:`fast_trajectory`);
  error of the tracked landmark centroid against the truth, and its delay (frames), with and
  without smoothing.

The helpers here (clip loading, synthetic clips, delay) are shared with tests/model/test_landmarks.py.
"""

from __future__ import annotations

import os
import time

import cv2
import numpy as np

from codec.video import carphone_path

CLIP_FPS = 30000 / 1001


def load_lumas(path: str | None = None, size: tuple[int, int] | None = None) -> np.ndarray:
    """All frames of a clip as (N, H, W) uint8 luma (Y of YCrCb), optionally resized to ``size``
    = (width, height) with cubic interpolation."""
    cap = cv2.VideoCapture(path or carphone_path())
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        y = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)[..., 0]
        if size is not None:
            y = cv2.resize(y, size, interpolation=cv2.INTER_CUBIC)
        frames.append(y)
    cap.release()
    if not frames:
        raise FileNotFoundError(f"no frames decoded from {path or carphone_path()}")
    return np.stack(frames)


def fast_trajectory(n: int, fps: float, amplitude: float, *, still: int = 15, freq: float = 1.5) -> np.ndarray:
    """(n, 2) translation in pixels: ``still`` frames at rest, then a Lissajous path of
    ``amplitude`` px (x) and half that (y) at ``freq`` Hz (y at 1.3 times ``freq``). With the
    defaults and amplitude 25 px the peak speed is ~240 px/s, 8 px a frame at 30 fps, 15% of
    carphone's face width per frame."""
    t = np.maximum(np.arange(n) - still, 0) / fps
    w = 2 * np.pi * freq
    return np.stack([amplitude * np.sin(w * t), 0.5 * amplitude * np.sin(1.3 * w * t)], axis=1)


def translate(frame: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """(len(shifts), H, W) copies of ``frame`` moved by each (dx, dy) pixels (bilinear, edges
    replicated, so no black border enters the picture)."""
    h, w = frame.shape
    return np.stack([
        cv2.warpAffine(frame, np.float32([[1, 0, dx], [0, 1, dy]]), (w, h), flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
        for dx, dy in shifts
    ])


def still_clip(frame: np.ndarray, n: int, noise: float = 2.0, seed: int = 0) -> np.ndarray:
    """``n`` copies of ``frame`` with independent Gaussian noise of ``noise`` grey levels added:
    a face that does not move, so every landmark motion on it is jitter."""
    rng = np.random.default_rng(seed)
    out = frame[None].astype(np.float64) + rng.normal(0.0, noise, (n, *frame.shape))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def delay_frames(tracked: np.ndarray, truth: np.ndarray, max_lag: float = 5.0) -> float:
    """Delay (frames, may be fractional or negative) that best aligns an (N, 2) ``tracked``
    path with the ``truth`` path: argmin over d of the RMS of tracked(t) - truth(t - d), with
    truth linearly interpolated. Frames with NaN are ignored."""
    t = np.arange(len(truth), dtype=np.float64)
    ok = np.isfinite(tracked).all(axis=1)
    best, best_err = 0.0, np.inf
    for d in np.arange(-max_lag, max_lag + 1e-9, 0.05):
        shifted = np.stack([np.interp(t - d, t, truth[:, k]) for k in range(2)], axis=1)
        err = np.sqrt(np.mean((tracked[ok] - shifted[ok]) ** 2))
        if err < best_err:
            best, best_err = float(d), err
    return best


def stillest_segment(landmarks: np.ndarray, length: int) -> slice:
    """The ``length``-frame window in which the landmark centroid travels least."""
    c = landmarks.mean(axis=1)
    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
    step = np.where(np.isfinite(step), step, 1e9)
    sums = np.convolve(step, np.ones(length - 1), mode="valid")
    start = int(np.argmin(sums))
    return slice(start, start + length)


def lag_figures(frames: np.ndarray, shifts: np.ndarray, fps: float, smooth: bool, start: int = 0) -> dict:
    """Track translated ``frames`` and compare the landmark centroid with the known ``shifts``.

    The truth is the centroid of the raw fit on the first (unmoved) frame plus each shift. Returns
    RMS and max error (px) and the delay (frames) over frames ``start`` onwards, plus how often
    the detector ran and whether every frame was found."""
    from codec.model.landmarks import track_frames

    res = track_frames(frames, fps, smooth=smooth)
    centre = res.landmarks.mean(axis=1)
    truth = res.raw_landmarks[0].mean(axis=0) + shifts - shifts[0]
    err = np.linalg.norm(centre - truth, axis=1)[start:]
    return {
        "rms": float(np.sqrt(np.nanmean(err**2))),
        "max": float(np.nanmax(err)),
        "delay": delay_frames(centre[start:], truth[start:]),
        "detector_runs": int(res.detected.sum()),
        "all_found": bool(res.found.all()),
    }


def _timed(frames: np.ndarray, **kwargs) -> tuple[float, float, object]:
    """Track ``frames``: (frames per wall-clock second, frames per CPU second, result). The CPU
    figure is the one to trust when other processes share the core."""
    from codec.model.landmarks import track_frames

    t0, c0 = time.perf_counter(), time.process_time()
    res = track_frames(frames, CLIP_FPS, **kwargs)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return len(frames) / wall, len(frames) / max(cpu, 1e-9), res


def main(argv: list[str] | None = None) -> None:
    import argparse

    from codec.bench import records

    parser = argparse.ArgumentParser(prog="python3 -m tools.landmark_bench", description=__doc__.splitlines()[0])
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.model.landmark_geometry import jitter
    from codec.model.landmarks import (
        BOX_CALIBRATION,
        DEFAULT_BETA,
        DEFAULT_D_CUTOFF,
        DEFAULT_MIN_CUTOFF,
        DEFAULT_TRANSLATION_BETA,
        LandmarkTracker,
        detector_box_calibration,
        detector_plan,
    )

    # One core: pin the process and keep OpenCV from starting worker threads.
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cv2.setNumThreads(1)
    LandmarkTracker()  # load the models before any timing
    small = load_lumas()
    big = load_lumas(size=(720, 528))
    print(f"One-Euro: min_cutoff {DEFAULT_MIN_CUTOFF} Hz, d_cutoff {DEFAULT_D_CUTOFF} Hz, beta {DEFAULT_BETA} "
          f"(shape) / {DEFAULT_TRANSLATION_BETA} (centroid) Hz per px/s for a 50 px face")
    print("speed (one core; frames/s wall clock [per CPU second]; baseline = detector + predictor on "
          "every frame)")
    results = {}
    figures: dict = {"one_euro": {"min_cutoff_hz": DEFAULT_MIN_CUTOFF, "d_cutoff_hz": DEFAULT_D_CUTOFF,
                                  "beta": DEFAULT_BETA, "translation_beta": DEFAULT_TRANSLATION_BETA},
                     "speed": {}, "box_calibration": {}, "jitter": {}, "lag": []}
    for name, frames in (("176x144", small), ("720x528", big)):
        h, w = frames.shape[1:]
        fps, cpu_fps, res = _timed(frames)
        base_fps, base_cpu, base = _timed(frames, smooth=False, detect_every_frame=True)
        results[name] = res
        factor, up = detector_plan(h, w)
        print(f"  {name}: tracking {fps:6.1f} [{cpu_fps:6.1f}]  baseline {base_fps:5.1f} [{base_cpu:5.1f}]  "
              f"ratio {fps / base_fps:4.1f}x [{cpu_fps / base_cpu:4.1f}x]  "
              f"detector ran on {int(res.detected.sum())}/{len(frames)} frames  "
              f"found {int(res.found.sum())} (baseline {int(base.found.sum())})  "
              f"[detector input x{factor:.3f}, upsample {up}]")
        ok = res.found & base.found
        diff = np.linalg.norm(res.raw_landmarks[ok] - base.landmarks[ok], axis=2)
        print(f"      tracked vs baseline landmarks: mean {diff.mean():.2f} px, 95th pct "
              f"{np.percentile(diff, 95):.2f} px, min quality {res.quality[~res.detected].min():.3f}")
        figures["speed"][name] = {
            "fps": fps, "cpu_fps": cpu_fps, "baseline_fps": base_fps, "baseline_cpu_fps": base_cpu,
            "detector_runs": int(res.detected.sum()), "frames": len(frames), "found": int(res.found.sum()),
            "baseline_found": int(base.found.sum()), "vs_baseline_mean_px": float(diff.mean()),
            "vs_baseline_p95_px": float(np.percentile(diff, 95))}

    print("detector box relative to its landmarks (median over the clip; offset x, y and size in RMS "
          f"landmark radii; the tracker uses {BOX_CALIBRATION.offset[0]:.2f}, {BOX_CALIBRATION.offset[1]:.2f}, "
          f"{BOX_CALIBRATION.size:.2f})")
    for name, frames in (("176x144", small), ("720x528", big)):
        for mirrored in (False, True):
            boxes = [detector_box_calibration(f[:, ::-1] if mirrored else f) for f in frames]
            values = np.array([[*b.offset, b.size] for b in boxes if b is not None])
            med, spread = np.median(values, axis=0), values.std(axis=0)
            print(f"  {name}{' mirrored' if mirrored else '         '}: x {med[0]:+.3f}  y {med[1]:+.3f}  "
                  f"size {med[2]:.3f}  (single detections: SD {spread[0]:.3f}, {spread[1]:.3f}, {spread[2]:.3f}; "
                  f"{len(values)} faces)")
            figures["box_calibration"][f"{name}{' mirrored' if mirrored else ''}"] = {
                "offset_x": med[0], "offset_y": med[1], "size": med[2], "faces": len(values)}

    print("jitter (px, white-noise equivalent: RMS second difference / sqrt 6)")
    res = results["176x144"]
    seg = stillest_segment(res.raw_landmarks, 30)
    print(f"  carphone stillest second (frames {seg.start}-{seg.stop - 1}): raw "
          f"{jitter(res.raw_landmarks[seg]):.3f}  smoothed {jitter(res.landmarks[seg]):.3f}")
    print(f"  carphone, all 120 frames: raw {jitter(res.raw_landmarks):.3f}  "
          f"smoothed {jitter(res.landmarks):.3f}")
    base = _timed(small, smooth=False, detect_every_frame=True)[2]
    print(f"  carphone, detect-every-frame baseline: {jitter(base.landmarks):.3f}")
    figures["jitter"] = {
        "stillest_second": {"frames": [seg.start, seg.stop], "raw": jitter(res.raw_landmarks[seg]),
                            "smoothed": jitter(res.landmarks[seg])},
        "all_frames": {"raw": jitter(res.raw_landmarks), "smoothed": jitter(res.landmarks)},
        "detect_every_frame": jitter(base.landmarks), "still": {}}
    for name, frame in (("176x144", small[0]), ("720x528", big[0])):
        clip = still_clip(frame, 60)
        st = _timed(clip)[2]
        sd_raw = np.sqrt(np.mean(np.var(st.raw_landmarks[10:], axis=0)))
        sd_sm = np.sqrt(np.mean(np.var(st.landmarks[10:], axis=0)))
        print(f"  still {name} frame + noise 2 grey levels: jitter raw {jitter(st.raw_landmarks):.3f}  "
              f"smoothed {jitter(st.landmarks):.3f}; SD about the mean raw {sd_raw:.3f}  smoothed {sd_sm:.3f}")
        figures["jitter"]["still"][name] = {"raw": jitter(st.raw_landmarks), "smoothed": jitter(st.landmarks),
                                            "sd_raw": sd_raw, "sd_smoothed": sd_sm}

    print("lag: carphone frame 0 translated on a Lissajous path (errors of the landmark centroid)")
    for name, frame, scale in (("176x144", small[0], 1.0), ("720x528", big[0], 720 / 176)):
        for amp, freq in ((25.0, 1.5), (15.0, 3.0)):
            shifts = fast_trajectory(105, CLIP_FPS, amp * scale, freq=freq)
            speed = np.abs(np.diff(shifts, axis=0)).max()
            frames = translate(frame, shifts)
            for smooth in (False, True):
                f = lag_figures(frames, shifts, CLIP_FPS, smooth, start=15)
                print(f"  {name} amplitude {amp * scale:5.1f} px, {freq} Hz (peak {speed:4.1f} px/frame), "
                      f"{'smoothed' if smooth else 'raw     '}: RMS {f['rms']:.2f} px  max {f['max']:.2f} px  "
                      f"delay {f['delay']:+.2f} frames  detector runs {f['detector_runs']}")
                figures["lag"].append({"size": name, "amplitude_px": amp * scale, "hz": freq,
                                       "peak_px_per_frame": speed, "smoothed": smooth, **f})
    records.save(args.record, "landmark_bench", figures, argv)


def markdown(record: dict) -> str:
    """The record as three tables: tracking speed, jitter with and without smoothing, lag on a fast path."""
    f = record["figures"]
    lines = ["| frame size | tracking, frames/s [per CPU second] | detect every frame | ratio | detector ran |",
             "|---|---:|---:|---:|---:|"]
    lines += [f"| {size} | {r['fps']:.0f} [{r['cpu_fps']:.0f}] | {r['baseline_fps']:.0f} [{r['baseline_cpu_fps']:.0f}]"
              f" | {r['fps'] / r['baseline_fps']:.1f}x | {r['detector_runs']}/{r['frames']} |"
              for size, r in f["speed"].items()]
    j = f["jitter"]
    s = j["stillest_second"]
    lines += ["", "| landmark jitter (px, white-noise equivalent) | raw | One-Euro smoothed |", "|---|---:|---:|",
              f"| carphone, stillest second (frames {s['frames'][0]}:{s['frames'][1]}) | {s['raw']:.3f} | "
              f"{s['smoothed']:.3f} |",
              f"| carphone, all frames | {j['all_frames']['raw']:.3f} | {j['all_frames']['smoothed']:.3f} |",
              f"| carphone, detecting every frame | {j['detect_every_frame']:.3f} | |"]
    lines += [f"| still {size} frame + noise of 2 grey levels | {r['raw']:.3f} | {r['smoothed']:.3f} |"
              for size, r in j["still"].items()]
    lines += ["", "| fast path (landmark centroid) | RMS error, px | max, px | delay, frames |", "|---|---:|---:|---:|"]
    lines += [f"| {r['size']}, {r['amplitude_px']:.1f} px at {r['hz']:g} Hz (peak {r['peak_px_per_frame']:.1f} "
              f"px/frame), {'smoothed' if r['smoothed'] else 'raw'} | {r['rms']:.2f} | {r['max']:.2f} | "
              f"{r['delay']:+.2f} |" for r in f["lag"]]
    lines += ["", "One core (pinned); speeds are wall clock, the CPU-second figure is the one to trust when "
              "other work shares the core."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
