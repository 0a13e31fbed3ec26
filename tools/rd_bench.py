"""`sadm bench`: rate-distortion benchmark of SADM against texture updating and conventional codecs.

Why: the question a user asks is "how many bits does this save, at what quality, against what I
would use otherwise?". One command answers it on one clip, honestly: a person-specific model is
trained on the ``--train`` frames, and the ``--test`` frames (never seen in training unless
``--allow-overlap``) are coded by every method at several operating points and scored on exactly
the same frames and pixels.

Methods (curve names in the outputs):

* ``sadm``: `sadm encode` (pose + b_s per frame, the texture predicted by SADM) at ``--qualities``;
  with ``--regressors`` also ``sadm-<regressor>`` (the same model with SADM refitted).
* ``sadm-refined``: the same, from the parameters the encoder refines (`sadm encode --refine`:
  `codec.refine`, the search for the pose and b_s that the decoder renders closest to each frame);
  its encode time includes the search.
* ``texture``: texture updating by parameters, `sadm encode --texture` (b_g sent every frame).
* ``pixel-jpeg``, ``pixel-webp``: raw texture updating by pixels (`codec.pixel_texture`): the
  shape-normalised face texture sent every frame as a JPEG / WebP image, plus the pose + b_s stream
  (at ``--shape-quality``), at ``--image-qualities``.
* ``x264``, ``x265``, ``av1`` (SVT-AV1), ``vp9`` on the full frame, and ``<codec>-crop`` on a
  fixed window around the face (`tools.conventional.face_crop_box` of the test landmarks): low
  delay, one pass, IPPP, no lookahead, tuned for PSNR, slow presets (`tools.conventional` says
  which options). First the codec's floor (`lowest_reachable_rate`: the fewest bytes its coarsest
  settings give), then targets of floor x ``--rate-steps`` met by CRF search (the best one-pass
  constant-quality run at or under the target; the codecs' own ABR misses badly at these rates).

Measures per point (all in the outputs):

* rate from the actual bytes: kbit/s (1000 bit/s) over the test clip's duration and bits/frame.
  Ours: every byte of the files written (``streams/``), model excluded; beside it the model (its
  wire form, what ``--embed-model`` would send) amortised over the test clip and over a 10-minute
  call. Conventional: the codec payload (`tools.conventional`: NAL units / OBUs / frames without
  per-frame framing). ``kbps_steady``: the rate without the one-time start-up cost (our stream
  headers; a conventional codec's first, key frame) - context for short clips, not the headline.
* luma PSNR (dB) over the face (convex hull of the landmarks found on the ORIGINAL frame), the head
  (1.6x hull), the full frame, and colour PSNR (Y, Cb, Cr MSE weighted 6:1:1), averaged over the test
  frames where a face was found. Crop runs only code the window: their full-frame, head and colour
  PSNR are not defined (empty).
* encode and decode time per frame (ms, wall clock). Ours: encode includes landmark tracking and
  analysis, decode includes rendering; conventional: the chosen run only (not the CRF search's
  other runs), single-threaded. With ``--jobs`` > 1 the runs share the machine.

Outputs in ``--out``: results.csv, results.json, rd_face.png, rd_full.png, per_frame.png,
table.md, side_by_side.png, model.npz and streams/. BD-rate and BD-PSNR of SADM against every other
curve (face PSNR; `tools.bdrate`, PCHIP) where the curves overlap, saying so where they do not.

Also runnable as ``python3 -m tools.rd_bench VIDEO --train A:B --test C:D --out DIR``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import sys
import threading
import time
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from codec.argtypes import whole_number
from codec.encoder import DEFAULT_QUALITY
from codec.errors import SadmError

#: The "10-minute call" the model is amortised over, seconds.
CALL_SECONDS = 600.0
DEFAULT_QUALITIES = (0, 25, DEFAULT_QUALITY, 75, 100)
DEFAULT_IMAGE_QUALITIES = (5, 10, 20, 40, 70)
#: Conventional targets, as multiples of the codec's floor (the floor itself is always a point).
DEFAULT_RATE_STEPS = (1.5, 2.5, 4.0, 6.5, 10.0)
#: Short curve name -> PyAV encoder.
CONVENTIONAL = {"x264": "libx264", "x265": "libx265", "av1": "libsvtav1", "vp9": "libvpx-vp9"}
#: SADM coded from the encoder-refined parameters (`sadm encode --refine`).
REFINED = "sadm-refined"
OURS = ("sadm", REFINED, "texture", "pixel-jpeg", "pixel-webp")
METHODS = OURS + tuple(f"{name}{suffix}" for name in CONVENTIONAL for suffix in ("", "-crop"))
ALIASES = {
    "all": METHODS,
    "ours": OURS,
    "pixel": ("pixel-jpeg", "pixel-webp"),
    "conventional": METHODS[len(OURS):],
    **{codec: (name, f"{name}-crop") for name, codec in CONVENTIONAL.items()},
}
#: What every table and plot says when test frames are also training frames.
OVERLAP_LABEL = "train = test"
#: Upscaling of the side-by-side still (nearest neighbour: the pixels as decoded).
STILL_SCALE = 3
#: The SADM quality the still, the per-frame plot and the payoff statement use (the nearest given).
REFERENCE_QUALITY = DEFAULT_QUALITY


# ----------------------------------------------------------------------------------------------
# Command line


def _int_list(low: int, high: int):
    def parse(text: str) -> list[int]:
        try:
            values = [int(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected whole numbers separated by commas") from None
        if not values or any(not low <= v <= high for v in values):
            raise argparse.ArgumentTypeError(f"{text!r}: each value must be in {low}..{high}")
        return sorted(set(values))
    return parse


def _steps(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers separated by commas") from None
    if any(not (v > 1.0 and math.isfinite(v)) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: each multiple of the floor must be > 1")
    return sorted(set(values))


def _methods(text: str) -> list[str]:
    chosen: list[str] = []
    for name in (v.strip() for v in text.split(",") if v.strip()):
        expanded = ALIASES.get(name, (name,) if name in METHODS else None)
        if expanded is None:
            raise argparse.ArgumentTypeError(
                f"unknown method {name!r}; choose from {', '.join(METHODS)} or {', '.join(ALIASES)}")
        chosen += [m for m in expanded if m not in chosen]
    if not chosen:
        raise argparse.ArgumentTypeError("no method given")
    return chosen


def _regressors(text: str) -> list[str]:
    from codec.sadm import REGRESSORS

    known = (*REGRESSORS, "ensemble")
    names = list(known) if text == "all" else [v.strip() for v in text.split(",") if v.strip()]
    bad = [n for n in names if n not in known]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown regressor {bad[0]!r}; choose from {', '.join(known)} or all")
    return names

_jobs = whole_number(1)


def default_jobs() -> int:
    """Cores this process may use (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from codec.sadm import CHOICES, DEFAULT_REGRESSOR

    parser.add_argument("video", help="clip (.mp4, .y4m, PNG folder), or 'carphone' for the bundled clip")
    parser.add_argument("--train", required=True, help="half-open frame range A:B to train the model on")
    parser.add_argument("--test", required=True, help="half-open frame range C:D to code and score")
    parser.add_argument("--out", required=True, help="output folder (refused if it exists, unless --force)")
    parser.add_argument("--methods", type=_methods, default=list(METHODS),
                        help=f"comma list of {', '.join(METHODS)}, or {', '.join(ALIASES)} (default all)")
    parser.add_argument("--qualities", type=_int_list(0, 100), default=list(DEFAULT_QUALITIES),
                        help="sadm/texture qualities 0..100 (default " + ",".join(map(str, DEFAULT_QUALITIES)) + ")")
    parser.add_argument("--image-qualities", type=_int_list(1, 100), default=list(DEFAULT_IMAGE_QUALITIES),
                        help="JPEG/WebP qualities of the pixel methods (default "
                             + ",".join(map(str, DEFAULT_IMAGE_QUALITIES)) + ")")
    parser.add_argument("--shape-quality", type=int, default=DEFAULT_QUALITY, choices=range(0, 101),
                        metavar="0..100", help="quality of the pose + b_s stream beside the pixel methods' images "
                                               f"(default {DEFAULT_QUALITY}, the codec's default)")
    parser.add_argument("--rate-steps", type=_steps, default=list(DEFAULT_RATE_STEPS),
                        help="conventional targets as multiples of each codec's floor (default "
                             + ",".join(f"{v:g}" for v in DEFAULT_RATE_STEPS) + ")")
    parser.add_argument("--regressor", choices=CHOICES, default=DEFAULT_REGRESSOR,
                        help=f"SADM regressor to train (default {DEFAULT_REGRESSOR})")
    parser.add_argument("--texture-components", type=_jobs, default=None,
                        help="texture components of the model (default 30; fewer than the training frames)")
    parser.add_argument("--regressors", type=_regressors, default=[],
                        help="also a sadm-<name> curve per listed regressor (comma list or 'all')")
    parser.add_argument("--jobs", type=_jobs, default=None,
                        help="parallel processes for the conventional codecs (default: the usable cores)")
    parser.add_argument("--force", action="store_true", help="replace an existing output folder of a previous bench")
    parser.add_argument("--allow-overlap", action="store_true",
                        help=f"allow test frames that are also training frames (reported as '{OVERLAP_LABEL}')")
    from tools import records

    records.add_record_option(parser)


def add_commands(sub) -> None:
    """Register ``sadm bench`` on the main parser's sub-command set."""
    bench = sub.add_parser("bench", help="rate-distortion benchmark: SADM vs texture updating vs x264/x265/AV1/VP9")
    add_arguments(bench)
    bench.set_defaults(handler=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    result = run_bench(args)
    print(result["summary"])
    if args.record:
        from tools import records

        figures = {k: v for k, v in _jsonable(result).items() if k != "summary"}
        figures["points"] = [{k: v for k, v in p.items() if k != "per_frame"} for p in figures["points"]]
        records.save(args.record, "rd_bench", figures, [], prefix=command_line(args))
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python3 -m tools.rd_bench ...`` is ``sadm bench ...``."""
    from codec.cli import main as sadm_main

    return sadm_main(["bench", *(sys.argv[1:] if argv is None else argv)])


# ----------------------------------------------------------------------------------------------
# Measures


def rate_measures(n_bytes: int, n_frames: int, fps: float | Fraction, model_bytes: int = 0) -> dict[str, float]:
    """Rates from a byte count: kbit/s over ``n_frames / fps`` seconds and bits per frame, plus the
    same with ``model_bytes`` (sent once) amortised over the clip and over a 10-minute call."""
    seconds = n_frames / float(fps)
    kbps = 8.0 * n_bytes / seconds / 1000.0
    return {
        "bytes": int(n_bytes),
        "kbps": kbps,
        "bits_per_frame": 8.0 * n_bytes / n_frames,
        "kbps_with_model_clip": 8.0 * (n_bytes + model_bytes) / seconds / 1000.0,
        "kbps_with_model_10min": kbps + 8.0 * model_bytes / CALL_SECONDS / 1000.0,
        "model_bytes": int(model_bytes),
    }


def score_frames(references: np.ndarray, decoded: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                 *, crop: tuple[int, int, int, int] | None = None) -> dict:
    """Mean and per-frame PSNR (dB) of decoded YCrCb frames, over the frames with a face found.

    With ``crop`` (x, y, w, h), ``decoded`` holds frames whose pixels outside the window are the
    original's (nothing was coded there); only the face PSNR is defined, and the face hull must lie
    inside the window.
    """
    from codec.metrics import frame_scores, hull_mask

    keys = ("face_psnr", "head_psnr", "full_psnr", "colour_psnr")
    per_frame = {k: np.full(len(references), np.nan) for k in keys}
    outside = 0
    for i in np.flatnonzero(found):
        scores = frame_scores(references[i], decoded[i], landmarks[i])
        for k in keys:
            per_frame[k][i] = scores[k]
        if crop is not None:
            x, y, w, h = crop
            mask = hull_mask(landmarks[i], references[i].shape)
            inside = np.zeros_like(mask)
            inside[y:y + h, x:x + w] = True
            outside += int((mask & ~inside).sum())
    if crop is not None:
        if outside:
            raise SadmError(f"face crop {crop} leaves {outside} face pixels outside the coded window")
        for k in ("head_psnr", "full_psnr", "colour_psnr"):
            per_frame[k][:] = np.nan
    means = {k: (float(np.nanmean(v)) if np.isfinite(v).any() else None) for k, v in per_frame.items()}
    return {"means": means, "per_frame_face": per_frame["face_psnr"]}


@dataclass
class Point:
    """One operating point of one method."""

    method: str
    family: str  # "sadm", "texture", "pixel" or "conventional"
    label: str  # short setting for tables ("q50", "floor (crf51)" ...)
    settings: dict
    rates: dict  # `rate_measures` + kbps_steady
    psnr: dict  # face/head/full/colour means (dB or None)
    per_frame_face: np.ndarray
    encode_ms: float
    decode_ms: float
    files: list[str] = field(default_factory=list)
    floor: bool = False
    still: np.ndarray | None = None  # the decoded still frame (YCrCb), for the side-by-side

    @property
    def kbps(self) -> float:
        return float(self.rates["kbps"])

    @property
    def face(self) -> float:
        return float(self.psnr["face_psnr"])

    def record(self, overlap: bool) -> dict:
        return {
            "method": self.method, "family": self.family, "label": self.label, "floor": self.floor,
            "settings": _jsonable(self.settings), "files": self.files, "train_eq_test": overlap,
            "measures": _jsonable({**self.rates, **self.psnr, "encode_ms_per_frame": self.encode_ms,
                                   "decode_ms_per_frame": self.decode_ms}),
            "per_frame": {"face_psnr": _jsonable(self.per_frame_face)},
        }


def _jsonable(value):
    """JSON-ready copy: numpy scalars/arrays to Python, tuples to lists, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, Fraction):
        return f"{value.numerator}/{value.denominator}"
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ----------------------------------------------------------------------------------------------
# Conventional codecs (run in worker processes)

_CONTEXT: dict = {}


def _init_worker(context: dict) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _CONTEXT.clear()
    _CONTEXT.update(context)


def conventional_point(method: str, target: float | None) -> dict:
    """Code the test frames with ``method`` (``x265``, ``x265-crop`` ...) at its floor (``target``
    None) or by CRF search at ``target`` kbit/s; returns a `Point`'s fields, or ``skipped`` / ``error``."""
    from codec.video import bgr_to_ycc
    from tools.conventional import CodecUnavailable, encode_decode, lowest_reachable_rate

    ctx = _CONTEXT
    name = method.removesuffix("-crop")
    codec = CONVENTIONAL[name]
    crop = ctx["box"] if method.endswith("-crop") else None
    try:
        if target is None:
            clip = lowest_reachable_rate(ctx["bgr"], ctx["fps"], codec, crop=crop)
        else:
            clip = encode_decode(ctx["bgr"], ctx["fps"], codec, target, crop=crop, rate_control="crf-search")
    except CodecUnavailable as exc:
        return {"method": method, "skipped": str(exc)}
    except (SadmError, ValueError) as exc:
        return {"method": method, "error": str(exc)}
    if crop is None:
        decoded_bgr = clip.frames
    else:
        x, y, w, h = clip.box
        decoded_bgr = ctx["bgr"].copy()
        decoded_bgr[:, y:y + h, x:x + w] = clip.frames
    decoded = bgr_to_ycc(decoded_bgr)
    scores = score_frames(ctx["frames"], decoded, ctx["landmarks"], ctx["found"], crop=crop)
    n = len(clip.frames)
    rates = rate_measures(clip.bytes, n, ctx["fps"])
    rates["kbps_steady"] = (8.0 * float(clip.frame_bytes[1:].sum()) / ((n - 1) / float(ctx["fps"])) / 1000.0
                            if n > 1 else None)
    settings = {"codec": codec, "crop": list(crop) if crop else None, "target_kbps": target,
                "floor": target is None, "key_frame_bytes": int(clip.frame_bytes[0]), **clip.settings}
    used = clip.settings.get("label", "")
    label = f"floor ({used})" if target is None else f"<= {target:.1f} -> {used}"
    return {"method": method, "family": "conventional", "label": label, "settings": settings, "rates": rates,
            "psnr": scores["means"], "per_frame_face": scores["per_frame_face"],
            "encode_ms": clip.encode_ms_per_frame, "decode_ms": clip.decode_ms_per_frame, "floor": target is None,
            "still": None if crop else decoded[ctx["still_index"]]}


class Progress:
    """A tqdm bar on a terminal; one line per finished step on stderr otherwise (logs stay readable)."""

    def __init__(self, total: int):
        self.total, self.done, self.started = total, 0, time.perf_counter()
        self.lock = threading.Lock()
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="bench", unit="point")

    def add(self, extra: int) -> None:
        with self.lock:
            self.total += extra
            if self.bar is not None:
                self.bar.total = self.total
                self.bar.refresh()

    def step(self, what: str) -> None:
        with self.lock:
            self.done += 1
            if self.bar is not None:
                self.bar.set_postfix_str(what[:40])
                self.bar.update(1)
            else:
                sys.stderr.write(f"bench: [{self.done}/{self.total}] {what} "
                                 f"({time.perf_counter() - self.started:.0f} s)\n")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _warn(message: str) -> None:
    sys.stderr.write(f"sadm: warning: {message}\n")


class ConventionalRunner:
    """Floors first, then each codec's targets once its floor is known, on ``jobs`` processes.

    Runs in a background thread of the main process, so our own codec is measured meanwhile.
    """

    def __init__(self, methods: list[str], steps: list[float], context: dict, jobs: int, progress: Progress):
        self.methods, self.steps, self.context, self.jobs, self.progress = methods, steps, context, jobs, progress
        self.points: list[Point] = []
        self.skipped: dict[str, str] = {}
        self.errors: list[str] = []
        self.thread: threading.Thread | None = None
        self.failure: BaseException | None = None
        self.cancelled = threading.Event()

    def stop(self) -> None:
        """Drop the runs not yet started (after a failure in the main thread)."""
        self.cancelled.set()

    def start(self) -> None:
        self.progress.add(len(self.methods) * (1 + len(self.steps)))
        if self.jobs == 1:
            return  # run in `join`, after our codec
        self.thread = threading.Thread(target=self._guarded, name="conventional", daemon=True)
        self.thread.start()

    def join(self) -> None:
        if self.thread is None:
            self._guarded()
        else:
            self.thread.join()
        if self.failure is not None:
            raise self.failure

    def _guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the main thread by `join`
            self.failure = exc

    def _take(self, result: dict, target: float | None) -> bool:
        method = result["method"]
        if "skipped" in result:
            self.skipped[method] = result["skipped"]
            self.progress.add(-len(self.steps))
            self.progress.step(f"{method} skipped")
            return False
        if "error" in result:
            self.errors.append(f"{method} at {'floor' if target is None else f'{target:.1f} kbit/s'}: "
                               f"{result['error']}")
            if target is None:
                self.progress.add(-len(self.steps))
            self.progress.step(f"{method} failed")
            return False
        point = Point(**{k: v for k, v in result.items()})
        if not any(p.method == method and p.rates["bytes"] == point.rates["bytes"] for p in self.points):
            self.points.append(point)
        self.progress.step(f"{method} {point.label}: {point.kbps:.1f} kbit/s, face {point.face:.2f} dB")
        return True

    def _run(self) -> None:
        import tools.rd_bench as module  # the importable copy, also under ``python3 -m``

        if self.jobs == 1:
            _init_worker(self.context)
            for method in self.methods:
                if not self._take(module.conventional_point(method, None), None):
                    continue
                floor = self.points[-1].kbps
                for step in self.steps:
                    self._take(module.conventional_point(method, floor * step), floor * step)
            return
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = multiprocessing.get_context("spawn")  # no fork of a process running threads and BLAS
        with ProcessPoolExecutor(self.jobs, mp_context=ctx, initializer=_init_worker,
                                 initargs=(self.context,)) as pool:
            pending = {pool.submit(module.conventional_point, m, None): (m, None) for m in self.methods}
            while pending:
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                if self.cancelled.is_set():
                    pool.shutdown(wait=False, cancel_futures=True)
                    return
                for future in done:
                    method, target = pending.pop(future)
                    if self._take(future.result(), target) and target is None:
                        floor = next(p.kbps for p in self.points if p.method == method and p.floor)
                        for step in self.steps:
                            job = pool.submit(module.conventional_point, method, floor * step)
                            pending[job] = (method, floor * step)


# ----------------------------------------------------------------------------------------------
# Our codec


def _write(path: str, data: bytes) -> None:
    with open(path, "wb") as handle:
        handle.write(data)


def _nearest(values: list[int], target: int) -> int:
    return min(values, key=lambda v: (abs(v - target), v))


def run_ours(args, out: str, model_path: str, clip, tracked, track_seconds: float, progress: Progress,
             still_index: int) -> tuple[list[Point], dict]:
    """SADM, texture updating and the pixel methods on the test frames; streams written to ``out``."""
    from codec import pixel_texture
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.model import FaceModel
    from codec.refine import DEFAULT_ITERATIONS, refine_clip
    from codec.wire import WireModel

    frames, landmarks, found = clip.frames, tracked.landmarks, tracked.found
    n, fps = len(frames), clip.fps
    loaded = FaceModel.load(model_path)  # exactly what `sadm encode -m model.npz` would use
    compact = WireModel.of(loaded)  # what --embed-model would send: its size is amortised below
    wire = WireModel.exact_of(loaded)  # what `sadm encode -m model.npz` codes against
    streams = os.path.join(out, "streams")
    os.makedirs(streams, exist_ok=True)
    _write(os.path.join(streams, "model.wire"), compact.data)
    info = {"model_file_bytes": os.path.getsize(model_path), "model_wire_bytes": len(compact.data),
            "regressor": loaded.sadm.kind, "shape_components": loaded.shape.n_components,
            "texture_components": loaded.texture.n_components,
            "texture_grid": [loaded.texture.space.layout.width, loaded.texture.space.layout.height]}
    track_ms = 1000.0 * track_seconds / n
    points: list[Point] = []

    def measure(method, family, label, settings, files, n_bytes, steady_bytes, decoded, encode_ms, decode_ms):
        scores = score_frames(frames, decoded, landmarks, found)
        rates = rate_measures(n_bytes, n, fps, len(compact.data))
        rates["kbps_steady"] = 8.0 * steady_bytes / (n / float(fps)) / 1000.0
        point = Point(method=method, family=family, label=label, settings=settings, rates=rates,
                      psnr=scores["means"], per_frame_face=scores["per_frame_face"], encode_ms=encode_ms,
                      decode_ms=decode_ms, files=files, still=decoded[still_index])
        points.append(point)
        progress.step(f"{method} {label}: {point.kbps:.2f} kbit/s, face {point.face:.2f} dB")
        return point

    def parametric(method: str, wire_model: WireModel, texture: bool, refine: bool = False) -> None:
        t0 = time.perf_counter()
        values = analyse_frames(wire_model.model, frames, landmarks, found, texture)
        if refine:
            values = refine_clip(wire_model.model, frames, landmarks, found, values, iterations=DEFAULT_ITERATIONS)
        analyse_ms = 1000.0 * (time.perf_counter() - t0) / n
        for quality in args.qualities:
            t0 = time.perf_counter()
            data, encoded, header = encode_parameters(wire_model, values, EncoderSettings(quality=quality,
                                                                                         texture=texture), fps)
            name = f"{method}_q{quality}.sadm"
            _write(os.path.join(streams, name), data)
            encode_ms = track_ms + analyse_ms + 1000.0 * (time.perf_counter() - t0) / n
            t0 = time.perf_counter()
            with open(os.path.join(streams, name), "rb") as handle:
                decoded = render_clip(decode_bytes(handle.read(), wire=wire_model, where=name))
            decode_ms = 1000.0 * (time.perf_counter() - t0) / n
            settings = {"quality": quality, "texture": texture, "regressor": wire_model.model.sadm.kind,
                        "refine_iterations": DEFAULT_ITERATIONS if refine else 0,
                        "intra_period": header.intra_period, "frames_per_packet": header.frames_per_packet,
                        "stream_bytes": len(data), "header_and_end_bytes": encoded.account.header_bytes
                        + encoded.account.end_bytes, "model_wire_bytes": len(compact.data)}
            measure(method, "texture" if texture else "sadm", f"q{quality}", settings, [f"streams/{name}"],
                    os.path.getsize(os.path.join(streams, name)), encoded.account.packet_bytes, decoded,
                    encode_ms, decode_ms)

    sadm_values, analyse_ms = None, 0.0
    if "sadm" in args.methods:
        parametric("sadm", wire, texture=False)
        for kind in args.regressors:
            if kind == loaded.sadm.kind:
                info.setdefault("notes", []).append(f"sadm-{kind} is the default curve 'sadm' (not repeated)")
                progress.add(-len(args.qualities))
                continue
            parametric(f"sadm-{kind}", WireModel.exact_of(loaded.refit_sadm(kind, model_path)), texture=False)
    if REFINED in args.methods:
        parametric(REFINED, wire, texture=False, refine=True)
    if "texture" in args.methods:
        parametric("texture", wire, texture=True)
    for fmt in ("jpeg", "webp"):
        method = f"pixel-{fmt}"
        if method not in args.methods:
            continue
        if sadm_values is None:  # pose + b_s rows, shared by both image formats (timed once)
            t0 = time.perf_counter()
            sadm_values = analyse_frames(wire.model, frames, landmarks, found, texture=False)
            analyse_ms = 1000.0 * (time.perf_counter() - t0) / n
        for quality in args.image_qualities:
            t0 = time.perf_counter()
            coded = pixel_texture.encode_clip(wire, frames, landmarks, found, fps, fmt, quality,
                                              shape_quality=args.shape_quality, values=sadm_values)
            base = f"{method}_q{quality}"
            _write(os.path.join(streams, base + ".sadm"), coded.shape_stream)
            _write(os.path.join(streams, base + ".pxt"), coded.images.data)
            encode_ms = track_ms + analyse_ms + 1000.0 * (time.perf_counter() - t0) / n
            t0 = time.perf_counter()
            with open(os.path.join(streams, base + ".sadm"), "rb") as a, open(os.path.join(streams, base + ".pxt"),
                                                                             "rb") as b:
                decoded = pixel_texture.decode_clip(wire, a.read(), b.read())
            decode_ms = 1000.0 * (time.perf_counter() - t0) / n
            files = [f"streams/{base}.sadm", f"streams/{base}.pxt"]
            n_bytes = sum(os.path.getsize(os.path.join(out, f)) for f in files)
            steady = coded.shape_packet_bytes + len(coded.images.data) - coded.images.header_bytes
            settings = {"format": fmt, "image_quality": quality, "shape_quality": args.shape_quality,
                        "texture_grid": info["texture_grid"], "shared_header_bytes": coded.images.header_bytes,
                        "image_bytes_per_frame": float(coded.images.frame_bytes.mean()),
                        "image_framing_bytes": coded.images.framing_bytes,
                        "shape_stream_bytes": len(coded.shape_stream)}
            measure(method, "pixel", f"q{quality}", settings, files, n_bytes, steady, decoded, encode_ms, decode_ms)
    return points, info


# ----------------------------------------------------------------------------------------------
# Analysis


def curves(points: list[Point]) -> dict[str, list[Point]]:
    """Points per method, sorted by rate."""
    out: dict[str, list[Point]] = {}
    for p in points:
        out.setdefault(p.method, []).append(p)
    return {m: sorted(ps, key=lambda p: p.kbps) for m, ps in out.items()}


def bd_table(by_method: dict[str, list[Point]], reference: str = "sadm") -> list[dict]:
    """BD-rate and BD-PSNR (face PSNR) of ``reference`` relative to every other curve.

    BD-rate < 0: SADM needs fewer bits for the same face PSNR; BD-PSNR > 0: SADM is better at the
    same rate. Computed only over the interval both curves cover, reported as no overlap otherwise.
    """
    from tools.bdrate import bd_psnr, bd_rate

    ref = by_method.get(reference, [])
    rows = []
    for method, pts in by_method.items():
        if method == reference:
            continue
        row = {"method": method, "reference": reference}
        try:
            rate = bd_rate([p.kbps for p in pts], [p.face for p in pts], [p.kbps for p in ref], [p.face for p in ref])
            psnr = bd_psnr([p.kbps for p in pts], [p.face for p in pts], [p.kbps for p in ref], [p.face for p in ref])
        except ValueError as exc:
            row.update(bd_rate=None, bd_psnr=None, note=str(exc))
            rows.append(row)
            continue
        row.update(
            bd_rate=rate.value, bd_rate_overlap=rate.overlap, bd_rate_interval_db=rate.interval,
            bd_rate_overlap_fraction=rate.overlap_fraction, bd_psnr=psnr.value, bd_psnr_overlap=psnr.overlap,
            bd_psnr_interval_kbps=psnr.interval, psnr_range_other=rate.range_a, psnr_range_sadm=rate.range_b,
            rate_range_other=psnr.range_a, rate_range_sadm=psnr.range_b, notes=list(rate.notes + psnr.notes),
            text_rate=str(rate), text_psnr=str(psnr),
        )
        rows.append(row)
    return rows


def _interp_face(pts: list[Point], kbps: float) -> float | None:
    """Face PSNR of a curve at ``kbps`` (linear in log rate between its points); None outside it."""
    rates = np.log10([p.kbps for p in pts])
    if not rates[0] <= math.log10(kbps) <= rates[-1]:
        return None
    return float(np.interp(math.log10(kbps), rates, [p.face for p in pts]))


def bar_check(by_method: dict[str, list[Point]]) -> dict:
    """The project's bar: at <= 1/5 of the x265 floor rate, SADM's face PSNR >= x265's at its floor."""
    sadm = by_method.get("sadm", [])
    out: dict = {"rule": "at <= 1/5 of the x265 floor rate, SADM face PSNR >= x265 face PSNR at its floor",
                 "variants": []}
    for method in ("x265", "x265-crop"):
        floor = next((p for p in by_method.get(method, []) if p.floor), None)
        if floor is None or not sadm:
            continue
        limit = floor.kbps / 5.0
        under = [p for p in sadm if p.kbps <= limit]
        best = max(under, key=lambda p: p.face) if under else None
        lowest = min(sadm, key=lambda p: p.kbps)
        steady_limit = (floor.rates.get("kbps_steady") or math.nan) / 5.0
        steady_under = [p for p in sadm if p.rates["kbps_steady"] <= steady_limit]
        out["variants"].append({
            "x265": method, "floor_kbps": floor.kbps, "floor_face_psnr": floor.face, "limit_kbps": limit,
            "sadm_points_under_limit": [p.label for p in under],
            "sadm_best_under_limit": None if best is None else {"label": best.label, "kbps": best.kbps,
                                                                "face_psnr": best.face},
            "met": best is not None and best.face >= floor.face,
            "sadm_lowest": {"label": lowest.label, "kbps": lowest.kbps, "face_psnr": lowest.face,
                            "fraction_of_floor": lowest.kbps / floor.kbps},
            "steady_state": {"x265_floor_kbps_steady": floor.rates.get("kbps_steady"),
                             "sadm_best_under_limit": max((p.face for p in steady_under), default=None),
                             "met": bool(steady_under) and max(p.face for p in steady_under) >= floor.face},
        })
    out["met"] = bool(out["variants"]) and all(v["met"] for v in out["variants"])
    return out


def texture_payoff(by_method: dict[str, list[Point]]) -> list[dict]:
    """Where each texture-updating method starts paying off: the lowest rate at which its face PSNR
    exceeds the best SADM reaches at any of its rates, and what x265 gives at that rate."""
    sadm = by_method.get("sadm", [])
    if not sadm:
        return []
    ceiling = max(p.face for p in sadm)
    x265 = [by_method[m] for m in ("x265", "x265-crop") if m in by_method]
    rows = []
    for method in ("texture", "pixel-jpeg", "pixel-webp"):
        pts = by_method.get(method)
        if not pts:
            continue
        first = next((p for p in pts if p.face > ceiling), None)
        row = {"method": method, "sadm_ceiling_db": ceiling, "range_kbps": [pts[0].kbps, pts[-1].kbps],
               "range_db": [min(p.face for p in pts), max(p.face for p in pts)]}
        if first is None:
            row["pays_off_from_kbps"] = None
        else:
            at = [v for v in (_interp_face(c, first.kbps) for c in x265) if v is not None]
            row.update(pays_off_from_kbps=first.kbps, at_face_psnr=first.face, label=first.label,
                       margin_db=first.face - ceiling,
                       x265_best_at_that_rate=max(at) if at else None)
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------------------------
# Outputs


_COLOURS = {"sadm": "#d62728", REFINED: "#7b0f10",
            "texture": "#ff7f0e", "pixel-jpeg": "#8c564b", "pixel-webp": "#9467bd",
            "x264": "#1f77b4", "x265": "#2ca02c", "av1": "#17becf", "vp9": "#7f7f7f"}
_MARKERS = {"sadm": "o", REFINED: "*",
            "texture": "s", "pixel-jpeg": "^", "pixel-webp": "v", "x264": "D", "x265": "P",
            "av1": "X", "vp9": "h"}


_REGRESSOR_COLOURS = {"linear": "#f4a6a6", "poly2": "#e7b37a", "mlp": "#c9a0dc", "svr": "#a6cee3",
                      "krr": "#b2df8a", "ensemble": "#fb9a99"}


def _style(method: str) -> dict:
    base = method.removesuffix("-crop")
    if base.startswith("sadm-") and base != REFINED:
        return {"color": _REGRESSOR_COLOURS.get(base[5:], "#cccccc"), "marker": ".", "linestyle": "-",
                "linewidth": 1.0}
    style = {"color": _COLOURS.get(base, "k"), "marker": _MARKERS.get(base, "o"), "linewidth": 1.6,
             "linestyle": "--" if method.endswith("-crop") else "-"}
    if method in ("sadm", REFINED):
        style["linewidth"] = 2.4
    return style


def _display(method: str) -> str:
    names = {"sadm": "SADM", REFINED: "SADM, encoder-refined",
             "texture": "texture updating (b_g)", "pixel-jpeg": "pixel texture (JPEG)",
             "pixel-webp": "pixel texture (WebP)", "x264": "x264", "x265": "x265", "av1": "SVT-AV1", "vp9": "VP9"}
    if method.startswith("sadm-") and method != REFINED:
        return f"SADM ({method[5:]})"
    base = method.removesuffix("-crop")
    return names.get(base, base) + (" face crop" if method.endswith("-crop") else "")


def plot_rd(by_method: dict[str, list[Point]], measure: str, path: str, title: str, bar: dict | None) -> None:
    """PSNR (dB) against kbit/s on a log axis, one curve per method; conventional floors ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11.5, 6.0), dpi=110)
    for method, pts in by_method.items():
        pts = [p for p in pts if p.psnr.get(measure) is not None]
        if not pts:
            continue
        style = _style(method)
        ax.plot([p.kbps for p in pts], [p.psnr[measure] for p in pts], label=_display(method), markersize=5,
                **style)
        for p in pts:
            if p.floor:
                ax.plot(p.kbps, p.psnr[measure], marker="o", markersize=11, markerfacecolor="none",
                        markeredgecolor=style["color"], linestyle="none")
    if bar and measure == "face_psnr":
        for v in bar.get("variants", []):
            ax.axvline(v["limit_kbps"], color=_COLOURS["x265"], linestyle=":" if v["x265"] == "x265" else "-.",
                       linewidth=1.0, alpha=0.8)
            ax.annotate(f"{_display(v['x265'])} floor / 5", (v["limit_kbps"], 0.02), xycoords=("data", "axes fraction"),
                        rotation=90, fontsize=7, color=_COLOURS["x265"], ha="right", va="bottom")
    ax.set_xscale("log")
    ax.set_xlabel("rate, kbit/s (log; model excluded; rings = each codec's floor)")
    ax.set_ylabel({"face_psnr": "face-region luma PSNR, dB", "full_psnr": "full-frame luma PSNR, dB"}[measure])
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _reference_point(pts: list[Point], quality: int = REFERENCE_QUALITY) -> Point | None:
    if not pts:
        return None
    qualities = [p.settings.get("quality", p.settings.get("image_quality")) for p in pts]
    if None in qualities:
        return pts[len(pts) // 2]
    want = _nearest(qualities, quality)
    return pts[qualities.index(want)]


def plot_per_frame(by_method: dict[str, list[Point]], first_frame: int, path: str, title: str) -> None:
    """Face PSNR per test frame (as the paper's Fig. 3): ours at the reference quality, each
    conventional curve at its floor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.0, 6.5), dpi=110)
    for method, pts in by_method.items():
        if method.startswith("sadm-") and method != REFINED:
            continue
        point = next((p for p in pts if p.floor), None) if pts[0].family == "conventional" else \
            _reference_point(pts, 20 if pts[0].family == "pixel" else REFERENCE_QUALITY)
        if point is None:
            continue
        style = _style(method)
        y = point.per_frame_face
        x = np.arange(first_frame, first_frame + len(y))
        ax.plot(x, y, color=style["color"], linestyle=style["linestyle"],
                linewidth=2.2 if method == "sadm" else 1.1,
                label=f"{_display(method)} {point.label}: {point.kbps:.1f} kbit/s, mean {point.face:.2f} dB")
    ax.set_xlabel("frame")
    ax.set_ylabel("face-region luma PSNR, dB")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def side_by_side_still(original: np.ndarray, panels: list[tuple[str, np.ndarray | None]], path: str,
                       caption: str = "original") -> None:
    """PNG of original | SADM | texture updating | x265 (YCrCb frames), each upscaled ``STILL_SCALE``x
    nearest-neighbour, with a caption strip above each panel."""
    import cv2

    from codec.video import ycc_to_bgr

    tiles = []
    for text_lines, frame in [(caption, original), *panels]:
        h, w = original.shape[:2]
        image = np.full((h, w, 3), 64, np.uint8) if frame is None else ycc_to_bgr(frame)
        image = cv2.resize(image, (w * STILL_SCALE, h * STILL_SCALE), interpolation=cv2.INTER_NEAREST)
        strip = np.full((44, image.shape[1], 3), 255, np.uint8)
        for row, text in enumerate(text_lines.split("\n")[:2]):
            cv2.putText(strip, text, (6, 17 + 20 * row), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([strip, image]))
        tiles.append(np.full((tiles[-1].shape[0], 4, 3), 255, np.uint8))
    cv2.imwrite(path, np.hstack(tiles[:-1]))


def _fmt(value, digits: int = 2, empty: str = "—") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return empty
    return f"{value:.{digits}f}"


def table_markdown(result: dict, by_method: dict[str, list[Point]]) -> str:
    """table.md: every point, the floors, BD numbers, the bar and the texture-updating payoff."""
    meta = result["meta"]
    tag = f" — **{OVERLAP_LABEL}**" if meta["train_eq_test"] else ""
    lines = [f"# Rate-distortion benchmark: {meta['video_name']}, train {meta['train']}, test {meta['test']}{tag}", "",
             f"Command: `{meta['command']}`  ", f"Test: {meta['test_frames']} frames at {meta['fps']:.3f} fps "
             f"({meta['test_seconds']:.2f} s), {meta['frames_scored']} with a face found (scored); "
             f"{meta['width']}x{meta['height']}. Run time {meta['seconds']:.0f} s, {meta['jobs']} job(s).", "",
             "Rates from the bytes (kbit/s = 1000 bit/s over the test clip); ours without the model, `+model` "
             f"columns add the {meta['model_wire_bytes']}-byte model (wire form) amortised over this clip / a "
             "10-minute call; `steady` leaves out one-time start-up bytes (our stream headers; the codecs' key "
             "frame). PSNR: luma, dB; face = hull of the landmarks found on the original frame; colour = YCbCr "
             "6:1:1. Crop runs code only the face window (no full/colour PSNR).", ""]
    if meta["train_eq_test"]:
        lines += [f"**{OVERLAP_LABEL}**: the test frames overlap the training frames, so the model has seen them.", ""]
    lines += ["| method | setting | kbit/s | bits/frame | +model clip | +model 10 min | steady kbit/s | face dB | "
              "full dB | colour dB | enc ms/f | dec ms/f |", "|" + "---|" * 12]
    for method, pts in by_method.items():
        for p in pts:
            r = p.rates
            lines.append(f"| {_display(method)} | {p.label} | {_fmt(r['kbps'])} | {_fmt(r['bits_per_frame'], 0)} | "
                         f"{_fmt(r['kbps_with_model_clip'], 1)} | {_fmt(r['kbps_with_model_10min'])} | "
                         f"{_fmt(r.get('kbps_steady'))} | {_fmt(p.psnr['face_psnr'])} | {_fmt(p.psnr['full_psnr'])} | "
                         f"{_fmt(p.psnr['colour_psnr'])} | {_fmt(p.encode_ms, 1)} | {_fmt(p.decode_ms, 1)} |")
    return "\n".join(lines + _analysis_lines(result, tag, "##")) + "\n"


def _analysis_lines(result: dict, tag: str, level: str) -> list[str]:
    """The floors, BD numbers, the bar and the texture-updating payoff, as markdown lines."""
    lines = ["", f"{level} Conventional floors (lowest reachable rate, low delay){tag}", "",
              "| codec | floor kbit/s | bits/frame | of which key frame, bytes | how | face dB |",
              "|---|---|---|---|---|---|"]
    for f in result["floors"]:
        lines.append(f"| {_display(f['method'])} | {_fmt(f['kbps'])} | {_fmt(f['bits_per_frame'], 0)} | "
                     f"{f['key_frame_bytes']} | {f['label']} | {_fmt(f['face_psnr'])} |")
    for method, reason in result["skipped"].items():
        lines.append(f"| {_display(method)} | skipped: {reason} | | | | |")
    lines += ["", f"{level} BD-rate / BD-PSNR of SADM against each method (face PSNR, PCHIP){tag}", "",
              "BD-rate < 0: SADM needs that much fewer bits at equal face PSNR; BD-PSNR > 0: SADM's face PSNR is "
              "that much higher at equal rate. Only where the curves overlap.", "",
              "| vs | BD-rate | over face PSNR | BD-PSNR | over rate |", "|---|---|---|---|---|"]
    for row in result["bd"]:
        if row.get("bd_rate_overlap") is None:
            lines.append(f"| {_display(row['method'])} | — | {row.get('note', '')} | — | |")
            continue
        rate = f"{row['bd_rate']:+.1f} %" if row["bd_rate_overlap"] else "no overlap"
        over_r = ("{:.2f}–{:.2f} dB".format(*row["bd_rate_interval_db"]) if row["bd_rate_overlap"] else
                  "SADM {:.2f}–{:.2f} dB vs {:.2f}–{:.2f} dB".format(*row["psnr_range_sadm"], *row["psnr_range_other"]))
        psnr = f"{row['bd_psnr']:+.2f} dB" if row["bd_psnr_overlap"] else "no overlap"
        over_p = ("{:.2f}–{:.2f} kbit/s".format(*row["bd_psnr_interval_kbps"]) if row["bd_psnr_overlap"] else
                  "SADM {:.2f}–{:.2f} vs {:.2f}–{:.2f} kbit/s".format(*row["rate_range_sadm"],
                                                                      *row["rate_range_other"]))
        lines.append(f"| {_display(row['method'])} | {rate} | {over_r} | {psnr} | {over_p} |")
    lines += ["", f"{level} The bar{tag}", "", f"Rule: {result['bar']['rule']}.", ""]
    for v in result["bar"]["variants"]:
        best = v["sadm_best_under_limit"]
        low = v["sadm_lowest"]
        verdict = "**met**" if v["met"] else "**not met**"
        if best is None:
            detail = (f"no SADM point is at or under {v['limit_kbps']:.2f} kbit/s; SADM's lowest ({low['label']}) is "
                      f"{low['kbps']:.2f} kbit/s = 1/{1 / low['fraction_of_floor']:.1f} of the floor, at "
                      f"{low['face_psnr']:.2f} dB")
        else:
            detail = f"SADM {best['label']} at {best['kbps']:.2f} kbit/s gives {best['face_psnr']:.2f} dB"
        steady = v["steady_state"]
        lines.append(f"- vs {_display(v['x265'])}: floor {v['floor_kbps']:.2f} kbit/s at "
                     f"{v['floor_face_psnr']:.2f} dB, "
                     f"limit {v['limit_kbps']:.2f} kbit/s: {detail} — {verdict}. Without one-time start-up bytes "
                     f"(x265 floor {_fmt(steady['x265_floor_kbps_steady'])} kbit/s steady): "
                     f"{'met' if steady['met'] else 'not met'}.")
    if not result["bar"]["variants"]:
        lines.append("- not evaluated (needs the sadm and x265 curves).")
    lines += ["", f"{level} Where texture updating starts paying off{tag}", ""]
    for row in result["payoff"]:
        if row["pays_off_from_kbps"] is None:
            lines.append(f"- {_display(row['method'])}: never exceeds SADM's best face PSNR "
                         f"({row['sadm_ceiling_db']:.2f} dB) in its range "
                         f"{row['range_kbps'][0]:.1f}–{row['range_kbps'][1]:.1f} kbit/s "
                         f"({row['range_db'][0]:.2f}–{row['range_db'][1]:.2f} dB).")
        else:
            x265 = row["x265_best_at_that_rate"]
            x265 = f"{x265:.2f} dB" if x265 is not None else "not measured (outside its curve)"
            lines.append(f"- {_display(row['method'])}: first beats SADM's best ({row['sadm_ceiling_db']:.2f} dB) at "
                         f"{row['pays_off_from_kbps']:.1f} kbit/s ({row['label']}, {row['at_face_psnr']:.2f} dB, "
                         f"{row['margin_db']:+.2f} dB); x265 "
                         f"(best of full frame and crop) at that rate: {x265}.")
    if not result["payoff"]:
        lines.append("- not evaluated (needs sadm and a texture-updating method).")
    notes = result.get("notes", [])
    if notes:
        lines += ["", f"{level} Notes", ""] + [f"- {n}" for n in notes]
    return lines


def headline(record: dict, *, every_regressor: bool = False) -> str:
    """One row per curve of a `sadm bench` record: its rate and face PSNR from the lowest to the highest
    point (SADM's default quality beside it), model excluded, and SADM's BD-rate against it.
    ``every_regressor``: also the curves of SADM refitted with each regressor (``--regressors``)."""
    f = record["figures"]
    by_method: dict[str, list[dict]] = {}
    for p in f["points"]:
        if every_regressor or not p["method"].startswith("sadm-") or p["method"] == REFINED:
            by_method.setdefault(p["method"], []).append(p)
    bd = {row["method"]: row for row in f["bd"]}
    lines = ["| method | rate, kbit/s (model excluded) | face PSNR, dB | SADM's BD-rate against it |",
             "|---|---|---|---|"]
    for method, pts in by_method.items():
        pts = sorted(pts, key=lambda p: p["measures"]["kbps"])
        low, high = pts[0]["measures"], pts[-1]["measures"]
        name = _display(method)
        default = next((p for p in pts if p["label"] == f"q{DEFAULT_QUALITY}"), None)
        if default is not None and method.startswith("sadm"):
            m = default["measures"]
            name += f" {pts[0]['label']} … {pts[-1]['label']} (q{DEFAULT_QUALITY}: {m['kbps']:.2f} kbit/s, " \
                    f"{m['face_psnr']:.2f} dB)"
        elif any(p["floor"] for p in pts):
            name += f" (floor and {len(pts) - 1} higher rates)"
        elif len(pts) > 1:
            name += f" {pts[0]['label']} … {pts[-1]['label']}"
        row = bd.get(method, {})
        rate = ("(the reference)" if method == "sadm" else f"{row['bd_rate']:+.1f} %" if row.get("bd_rate_overlap")
                else "no overlap")
        if len(pts) == 1:
            lines.append(f"| {name} | {low['kbps']:.2f} | {_fmt(low['face_psnr'])} | {rate} |")
        else:
            lines.append(f"| {name} | {low['kbps']:.2f} … {high['kbps']:.2f} | {_fmt(low['face_psnr'])} … "
                         f"{_fmt(high['face_psnr'])} | {rate} |")
    meta = f["meta"]
    lines += ["", f"{meta['video_name']}: model trained on frames {meta['train']}, frames {meta['test']} coded "
              f"({meta['test_frames']} frames, never seen in training); face PSNR is luma over the landmarks' hull."]
    return "\n".join(lines) + "\n"


def markdown(record: dict) -> str:
    """The record for docs/results.md: the headline table, then floors, BD numbers, bar and payoff."""
    f = record["figures"]
    tag = f" — **{OVERLAP_LABEL}**" if f["meta"]["train_eq_test"] else ""
    return headline(record, every_regressor=True) + "\n".join(_analysis_lines(f, tag, "####")) + "\n"


def write_csv(path: str, records: list[dict]) -> None:
    columns = ["method", "family", "label", "floor", "train_eq_test", "bytes", "kbps", "bits_per_frame",
               "kbps_with_model_clip", "kbps_with_model_10min", "kbps_steady", "model_bytes", "face_psnr",
               "head_psnr", "full_psnr", "colour_psnr", "encode_ms_per_frame", "decode_ms_per_frame", "files",
               "settings"]
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for r in records:
            m = r["measures"]
            row = [r["method"], r["family"], r["label"], r["floor"], r["train_eq_test"]]
            row += [m.get(c) for c in columns[5:18]]
            row += [";".join(r["files"]), json.dumps(r["settings"], sort_keys=True)]
            writer.writerow(["" if v is None else v for v in row])


# ----------------------------------------------------------------------------------------------
# The run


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


def run_bench(args: argparse.Namespace) -> dict:
    """Everything `sadm bench` does; returns the JSON-ready result (with a printable ``summary``)."""
    from codec.model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import AtomicPath, Clip, parse_frame_range, read_video, ycc_to_bgr
    from tools.conventional import available_codecs, face_crop_box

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
            _warn(f"{codec} is not available in this PyAV (encoder or decoder missing); {method} skipped")
            conventional.remove(method)
    box = face_crop_box(test_tracked.landmarks[found], test_clip.frames.shape[1:])
    ours = [m for m in args.methods if m in OURS]
    n_ours = (len(args.qualities) * (("sadm" in ours) * (1 + len(args.regressors)) + (REFINED in ours)
                                     + ("texture" in ours))
              + len(args.image_qualities) * sum(m.startswith("pixel-") for m in ours))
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
                _warn(f"{method} skipped: {reason}")
            result = assemble(args, points, skipped, notes, overlap, video, train_range, test_range, test_clip,
                              found, box, still_index, info, report, train_seconds, jobs, started)
            write_outputs(out, result, test_clip, still_index, test_range[0], started)
    except BaseException:
        runner.stop()
        progress.close()
        raise
    return result


def command_line(args: argparse.Namespace) -> str:
    """The ``sadm bench`` command that reproduces this run (defaults left out)."""
    from codec.sadm import DEFAULT_REGRESSOR

    parts = ["sadm", "bench", args.video, "--train", args.train, "--test", args.test, "--out", args.out]
    lists = (("--methods", args.methods, list(METHODS)), ("--qualities", args.qualities, list(DEFAULT_QUALITIES)),
             ("--image-qualities", args.image_qualities, list(DEFAULT_IMAGE_QUALITIES)),
             ("--rate-steps", args.rate_steps, list(DEFAULT_RATE_STEPS)), ("--regressors", args.regressors, []))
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
        "rate_steps": args.rate_steps, "shape_quality": args.shape_quality, "train_seconds": train_seconds,
        "train_regressor": report.regressor, **info, "call_seconds": CALL_SECONDS,
        "conventional_rate_control": "floor = lowest_reachable_rate; targets = floor x rate steps by crf-search",
        "seconds": time.perf_counter() - started,
    }
    result = {"meta": meta, "floors": floors, "skipped": skipped, "bd": bd_table(by_method),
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
    sadm_ref = _reference_point(by_method.get("sadm", []))
    for method in ("sadm", "texture"):
        p = _reference_point(by_method.get(method, []))
        caption = (f"{_display(method)} {p.label}{tag}\n{p.kbps:.2f} kbit/s, face "
                   f"{p.per_frame_face[still_index]:.1f} dB") if p else f"{_display(method)}: not run"
        panels.append((caption, p.still if p else None))
    # x265 on the full frame at the rate nearest SADM's; another full-frame codec if x265 did not run.
    codec = next((m for m in ("x265", "x264", "av1", "vp9") if by_method.get(m)), None)
    if codec is not None:
        pts = by_method[codec]
        anchor = sadm_ref.kbps if sadm_ref else pts[0].kbps
        p = min(pts, key=lambda q: abs(math.log(q.kbps / anchor)))
        caption = (f"{_display(codec)} {p.label.split(' ->')[0]} (nearest rate)\n{p.kbps:.2f} kbit/s, face "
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
        json.dump(_jsonable(result), handle, indent=1, allow_nan=False)
    result["summary"] = summary(result)


def summary(result: dict) -> str:
    """The lines `sadm bench` prints at the end."""
    meta = result["meta"]
    tag = f" [{OVERLAP_LABEL}]" if meta["train_eq_test"] else ""
    lines = [f"bench{tag}: {meta['video_name']} train {meta['train']} test {meta['test']}: "
             f"{len(result['points'])} points in {meta['seconds']:.0f} s"]
    for f in result["floors"]:
        lines.append(f"  floor {_display(f['method']):18s} {f['kbps']:7.2f} kbit/s  face {f['face_psnr']:.2f} dB")
    for row in result["bd"]:
        if row.get("bd_rate_overlap") is None:
            continue
        rate = f"{row['bd_rate']:+.1f} %" if row["bd_rate_overlap"] else "no overlap"
        psnr = f"{row['bd_psnr']:+.2f} dB" if row["bd_psnr_overlap"] else "no overlap"
        lines.append(f"  SADM vs {_display(row['method']):22s} BD-rate {rate:>12s}   BD-PSNR {psnr:>12s}")
    bar = result["bar"]
    if bar["variants"]:
        lines.append("  bar (" + bar["rule"] + "): " + ", ".join(
            f"vs {_display(v['x265'])} {'met' if v['met'] else 'not met'}" for v in bar["variants"]))
    for method, reason in result["skipped"].items():
        lines.append(f"  skipped {method}: {reason}")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
