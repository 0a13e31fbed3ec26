"""The whole `sadm bench` run: frames, model, every method, and the output folder written atomically."""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import time

import numpy as np

from codec.bench.methods import (
    APPEARANCE,
    CALL_SECONDS,
    CONVENTIONAL,
    DEFAULT_APPEARANCE_RATES,
    DEFAULT_IMAGE_QUALITIES,
    DEFAULT_QUALITIES,
    DEFAULT_RATE_STEPS,
    DEFAULT_SURROUND_QUALITIES,
    METHODS,
    OURS,
    OVERLAP_LABEL,
    REFINED,
    SURROUND,
    display_name,
)
from codec.bench.plotting import plot_per_frame, plot_rd, reference_point, side_by_side_still
from codec.bench.report import summary, table_markdown, write_csv
from codec.bench.running import ConventionalRunner, Progress, run_ours, warn
from codec.bench.scoring import bar_check, bd_table, curves, jsonable, texture_payoff
from codec.encoder import DEFAULT_QUALITY
from codec.errors import SadmError


def _prepare_out(path: str, force: bool) -> None:
    """Refuse an existing output folder unless ``force`` (and then only one a bench wrote, or an empty one)."""
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise SadmError(f"{path}: folder {parent} does not exist")
    if not os.path.exists(path):
        return
    if not force:
        raise SadmError(f"{path}: already exists; pass --force to replace it")
    if not os.path.isdir(path):
        raise SadmError(f"{path}: exists and is not a folder; not replacing it")
    entries = os.listdir(path)
    if entries and "results.json" not in entries:
        raise SadmError(f"{path}: exists and is not a previous bench output (no results.json); not replacing it")


def _video_path(video: str) -> str:
    if video == "carphone" and not os.path.exists(video):
        from codec.video import carphone_path

        return carphone_path()
    return video


#: Rate (kbit/s) of the appearance layer's point shown in the side-by-side still.
APPEARANCE_STILL_KBPS = 4.0


def default_jobs() -> int:
    """Cores this process may use (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_bench(args: argparse.Namespace) -> dict:
    """Everything `sadm bench` does; returns the JSON-ready result (with a printable ``summary``)."""
    from codec.bench.conventional import available_codecs, face_crop_box
    from codec.model.face_model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import AtomicPath, Clip, parse_frame_range, read_video, ycc_to_bgr

    started = time.perf_counter()
    _prepare_out(args.out, args.force)
    video = _video_path(args.video)
    clip = read_video(video)
    total = len(clip.frames)
    train_range = parse_frame_range(args.train, total, what="--train")
    test_range = parse_frame_range(args.test, total, what="--test")
    overlap = max(train_range[0], test_range[0]) < min(train_range[1], test_range[1])
    if overlap and not args.allow_overlap:
        raise SadmError(f"--test {args.test} overlaps --train {args.train}: the model would be scored on frames it "
                        f"was trained on; pass --allow-overlap to do it anyway (reported as '{OVERLAP_LABEL}')")
    jobs = args.jobs or default_jobs()
    notes: list[str] = []
    if test_range[1] - test_range[0] < 2:
        raise SadmError(f"--test {args.test}: need at least 2 test frames")
    train_clip = Clip(clip.frames[slice(*train_range)], clip.fps, video)
    test_clip = Clip(clip.frames[slice(*test_range)], clip.fps, video)

    # Tracked separately, as `sadm train --frames A:B` and `sadm encode --frames C:D` would.
    t0 = time.perf_counter()
    test_tracked = track_clip(test_clip.frames, float(clip.fps))
    track_seconds = time.perf_counter() - t0
    if not test_tracked.found.any():
        raise SadmError(f"{video}: no face found in the test frames {args.test}")
    train_tracked = track_clip(train_clip.frames, float(clip.fps))
    if not train_tracked.found.any():
        raise SadmError(f"{video}: no face found in the training frames {args.train}")
    found = test_tracked.found
    if not found.all():
        notes.append(f"no face found on {int((~found).sum())} test frames: they are coded but not scored")
    found_idx = np.flatnonzero(found)
    still_index = int(found_idx[len(found_idx) // 2])

    conventional = [m for m in args.methods if m not in OURS]
    available = set(available_codecs()) if conventional else set()
    skipped: dict[str, str] = {}
    for method in list(conventional):
        codec = CONVENTIONAL[method.removesuffix("-crop")]
        if codec not in available:
            skipped[method] = f"{codec} is not available in this PyAV"
            warn(f"{codec} is not available in this PyAV (encoder or decoder missing); {method} skipped")
            conventional.remove(method)
    box = face_crop_box(test_tracked.landmarks[found], test_clip.frames.shape[1:])
    ours = [m for m in args.methods if m in OURS]
    n_ours = (len(args.qualities) * (("sadm" in ours) * (1 + len(args.regressors)) + (REFINED in ours)
                                     + ("texture" in ours))
              + len(args.image_qualities) * sum(m.startswith("pixel-") for m in ours)
              + len(args.appearance_rates) * (APPEARANCE in ours) + len(args.surround_qualities) * (SURROUND in ours))
    progress = Progress(n_ours)
    context = {"frames": test_clip.frames, "bgr": ycc_to_bgr(test_clip.frames), "landmarks": test_tracked.landmarks,
               "found": found, "fps": clip.fps, "box": box, "still_index": still_index}
    runner = ConventionalRunner(conventional, args.rate_steps, context, jobs, progress)
    runner.start()

    try:
        with AtomicPath(args.out, directory=True) as tmp:
            out = tmp.path
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(out, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary folder
            t0 = time.perf_counter()
            components = {} if args.texture_components is None else {"texture_components": args.texture_components}
            model, report, _ = train(train_clip.frames, train_tracked.landmarks, clip.fps,
                                     TrainConfig(regressor=args.regressor, **components),
                                     meta={"source": os.path.basename(video), "frames": args.train})
            model_path = os.path.join(out, "model.npz")
            model.save(model_path)
            os.chmod(model_path, 0o666 & ~umask)
            train_seconds = time.perf_counter() - t0
            points, info = run_ours(args, out, model_path, test_clip, test_tracked, track_seconds, progress,
                                    still_index)
            runner.join()
            progress.close()
            points += runner.points
            skipped.update(runner.skipped)
            notes += info.pop("notes", [])
            notes += [f"failed: {e}" for e in runner.errors]
            for method, reason in runner.skipped.items():
                warn(f"{method} skipped: {reason}")
            result = assemble(args, points, skipped, notes, overlap, video, train_range, test_range, test_clip,
                              found, box, still_index, info, report, train_seconds, jobs, started)
            write_outputs(out, result, test_clip, still_index, test_range[0], started)
    except BaseException:
        runner.stop()
        progress.close()
        raise
    return result


def assemble(args, points, skipped, notes, overlap, video, train_range, test_range, test_clip, found, box,
             still_index, info, report, train_seconds, jobs, started) -> dict:
    by_method = curves(points)
    order = [m for m in ("sadm", *[f"sadm-{k}" for k in args.regressors], *METHODS) if m in by_method]
    by_method = {m: by_method[m] for m in order}
    floors = []
    for method, pts in by_method.items():
        floor = next((p for p in pts if p.floor), None)
        if floor is not None:
            floors.append({"method": method, "codec": floor.settings["codec"], "kbps": floor.kbps,
                           "bits_per_frame": floor.rates["bits_per_frame"], "face_psnr": floor.face,
                           "label": floor.settings.get("label"),
                           "key_frame_bytes": int(floor.settings.get("key_frame_bytes", 0)),
                           "candidates_kbps": floor.settings.get("floor_candidates")})
    n = len(test_clip.frames)
    command = command_line(args)
    meta = {
        "command": command, "video": video, "video_name": os.path.basename(video),
        "train": f"{train_range[0]}:{train_range[1]}", "test": f"{test_range[0]}:{test_range[1]}",
        "train_eq_test": overlap, "label": OVERLAP_LABEL if overlap else None, "test_frames": n,
        "frames_scored": int(found.sum()), "fps": float(test_clip.fps),
        "fps_fraction": f"{test_clip.fps.numerator}/{test_clip.fps.denominator}",
        "test_seconds": n / float(test_clip.fps), "width": test_clip.width, "height": test_clip.height,
        "face_crop_box": list(box), "still_frame": test_range[0] + still_index, "jobs": jobs,
        "methods": args.methods, "qualities": args.qualities, "image_qualities": args.image_qualities,
        "rate_steps": args.rate_steps, "appearance_rates": args.appearance_rates,
        "surround_qualities": args.surround_qualities,
        "shape_quality": args.shape_quality, "train_seconds": train_seconds,
        "train_regressor": report.regressor, **info, "call_seconds": CALL_SECONDS,
        "conventional_rate_control": "floor = lowest_reachable_rate; targets = floor x rate steps by crf-search",
        "seconds": time.perf_counter() - started,
    }
    # The scalable curve against every other curve too: what the appearance layer buys over them.
    bd_appearance = bd_table(by_method, reference=APPEARANCE) if by_method.get(APPEARANCE) else []
    # The surround layer is about the whole picture: against every full-frame curve, in full-frame PSNR.
    bd_surround = bd_table(by_method, reference=SURROUND, metric="full_psnr") if by_method.get(SURROUND) else []
    result = {"meta": meta, "floors": floors, "skipped": skipped, "bd": bd_table(by_method),
              "bd_appearance": bd_appearance, "bd_surround": bd_surround,
              "bar": bar_check(by_method), "payoff": texture_payoff(by_method), "notes": notes}
    result["by_method"] = by_method
    return result


def write_outputs(out: str, result: dict, test_clip, still_index: int, first_frame: int, started: float) -> None:
    """Plots, still, CSV, table.md and results.json into ``out``; sets ``result['summary']``."""
    by_method = result.pop("by_method")
    meta = result["meta"]
    tag = f" — {OVERLAP_LABEL}" if meta["train_eq_test"] else ""
    base_title = f"{meta['video_name']}: train {meta['train']}, test {meta['test']} ({meta['test_frames']} frames){tag}"
    plot_rd(by_method, "face_psnr", os.path.join(out, "rd_face.png"), "Face-region PSNR vs rate — " + base_title,
            result["bar"])
    plot_rd({m: p for m, p in by_method.items() if not m.endswith("-crop")}, "full_psnr",
            os.path.join(out, "rd_full.png"), "Full-frame PSNR vs rate (crop runs omitted) — " + base_title, None)
    plot_per_frame(by_method, first_frame, os.path.join(out, "per_frame.png"), "Face PSNR per frame — " + base_title)
    panels = []
    sadm_ref = reference_point(by_method.get("sadm", []))
    for method in ("sadm", "texture"):
        p = reference_point(by_method.get(method, []))
        caption = (f"{display_name(method)} {p.label}{tag}\n{p.kbps:.2f} kbit/s, face "
                   f"{p.per_frame_face[still_index]:.1f} dB") if p else f"{display_name(method)}: not run"
        panels.append((caption, p.still if p else None))
    layered = by_method.get(APPEARANCE)
    if layered:  # the scalable curve's point nearest the 4 kbit/s
        p = min(layered, key=lambda q: abs(math.log(q.kbps / APPEARANCE_STILL_KBPS)))
        panels.append((f"{display_name(APPEARANCE)} {p.label}{tag}\n{p.kbps:.2f} kbit/s, face "
                       f"{p.per_frame_face[still_index]:.1f} dB", p.still))
    around = by_method.get(SURROUND)
    if around:  # the whole-picture curve's point nearest 4 kbit/s (issue 17's bar)
        p = min(around, key=lambda q: abs(math.log(q.kbps / APPEARANCE_STILL_KBPS)))
        panels.append((f"{display_name(SURROUND)} {p.label}{tag}\n{p.kbps:.2f} kbit/s, full "
                       f"{p.psnr['full_psnr']:.1f} dB (clip mean)", p.still))
    # x265 on the full frame at the rate nearest SADM's; another full-frame codec if x265 did not run.
    codec = next((m for m in ("x265", "x264", "av1", "vp9") if by_method.get(m)), None)
    if codec is not None:
        pts = by_method[codec]
        anchor = sadm_ref.kbps if sadm_ref else pts[0].kbps
        p = min(pts, key=lambda q: abs(math.log(q.kbps / anchor)))
        caption = (f"{display_name(codec)} {p.label.split(' ->')[0]} (nearest rate)\n{p.kbps:.2f} kbit/s, face "
                   f"{p.per_frame_face[still_index]:.1f} dB")
        panels.append((caption, p.still))
    else:
        panels.append(("x265: not run", None))
    side_by_side_still(test_clip.frames[still_index], panels, os.path.join(out, "side_by_side.png"),
                       f"original, frame {meta['still_frame']}{tag}")
    records = [p.record(meta["train_eq_test"]) for m in by_method for p in by_method[m]]
    result["points"] = records
    write_csv(os.path.join(out, "results.csv"), records)
    meta["seconds"] = time.perf_counter() - started
    table = table_markdown(result, by_method)
    with open(os.path.join(out, "table.md"), "w") as handle:
        handle.write(table)
    with open(os.path.join(out, "results.json"), "w") as handle:
        json.dump(jsonable(result), handle, indent=1, allow_nan=False)
    result["summary"] = summary(result)


def command_line(args: argparse.Namespace) -> str:
    """The ``sadm bench`` command that reproduces this run (defaults left out)."""
    from codec.model.sadm import DEFAULT_REGRESSOR

    parts = ["sadm", "bench", args.video, "--train", args.train, "--test", args.test, "--out", args.out]
    lists = (("--methods", args.methods, list(METHODS)), ("--qualities", args.qualities, list(DEFAULT_QUALITIES)),
             ("--image-qualities", args.image_qualities, list(DEFAULT_IMAGE_QUALITIES)),
             ("--rate-steps", args.rate_steps, list(DEFAULT_RATE_STEPS)), ("--regressors", args.regressors, []),
             ("--appearance-rates", args.appearance_rates, list(DEFAULT_APPEARANCE_RATES)),
             ("--surround-qualities", args.surround_qualities, list(DEFAULT_SURROUND_QUALITIES)))
    for flag, value, default in lists:
        if list(value) != default:
            parts += [flag, ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)]
    if args.shape_quality != DEFAULT_QUALITY:
        parts += ["--shape-quality", str(args.shape_quality)]
    if args.texture_components is not None:
        parts += ["--texture-components", str(args.texture_components)]
    if args.regressor != DEFAULT_REGRESSOR:
        parts += ["--regressor", args.regressor]
    if args.jobs:
        parts += ["--jobs", str(args.jobs)]
    parts += [flag for flag, on in (("--force", args.force), ("--allow-overlap", args.allow_overlap)) if on]
    return " ".join(shlex.quote(p) for p in parts)
