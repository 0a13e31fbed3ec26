"""Coding the test frames: our methods in this process, the conventional codecs in worker processes."""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np

from codec.bench.methods import APPEARANCE, CONVENTIONAL, REFINED, SURROUND
from codec.bench.scoring import Point, rate_measures, score_frames
from codec.errors import SadmError

#: What the worker processes code and score against (set once per worker by `_init_worker`).
_CONTEXT: dict = {}


def _init_worker(context: dict) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _CONTEXT.clear()
    _CONTEXT.update(context)


def conventional_point(method: str, target: float | None) -> dict:
    """Code the test frames with ``method`` (``x265``, ``x265-crop`` ...) at its floor (``target``
    None) or by CRF search at ``target`` kbit/s; returns a `Point`'s fields, or ``skipped`` / ``error``."""
    from codec.bench.conventional import CodecUnavailable, encode_decode, lowest_reachable_rate
    from codec.video import bgr_to_ycc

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


def warn(message: str) -> None:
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
        if self.jobs == 1:
            _init_worker(self.context)
            for method in self.methods:
                if not self._take(conventional_point(method, None), None):
                    continue
                floor = self.points[-1].kbps
                for step in self.steps:
                    self._take(conventional_point(method, floor * step), floor * step)
            return
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = multiprocessing.get_context("spawn")  # no fork of a process running threads and BLAS
        with ProcessPoolExecutor(self.jobs, mp_context=ctx, initializer=_init_worker,
                                 initargs=(self.context,)) as pool:
            pending = {pool.submit(conventional_point, m, None): (m, None) for m in self.methods}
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
                            job = pool.submit(conventional_point, method, floor * step)
                            pending[job] = (method, floor * step)


def _write(path: str, data: bytes) -> None:
    with open(path, "wb") as handle:
        handle.write(data)


def run_ours(args, out: str, model_path: str, clip, tracked, track_seconds: float, progress: Progress,
             still_index: int) -> tuple[list[Point], dict]:
    """SADM, texture updating and the pixel methods on the test frames; streams written to ``out``."""
    from codec.appearance.clip import encode_with_appearance
    from codec.appearance.coding import AppearanceSettings
    from codec.bench import pixel_texture
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.model.face_model import FaceModel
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

    analysed: list = []  # the tracked pose + b_s rows and their ms/frame, once computed

    def base_values() -> tuple[np.ndarray, float]:
        """The pose + b_s rows the appearance, surround and pixel methods share (timed once)."""
        if not analysed:
            t0 = time.perf_counter()
            analysed.extend([analyse_frames(wire.model, frames, landmarks, found, texture=False),
                             1000.0 * (time.perf_counter() - t0) / n])
        return analysed[0], analysed[1]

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
    if APPEARANCE in args.methods:
        sadm_values, analyse_ms = base_values()
        for target in args.appearance_rates:
            t0 = time.perf_counter()
            layered = encode_with_appearance(wire, sadm_values, EncoderSettings(), fps, frames, found,
                                             AppearanceSettings(lam=1.0), rate_kbps=target)  # lam: rate control sets it
            name = f"{APPEARANCE}_{target:g}kbps.sadm"
            _write(os.path.join(streams, name), layered.data)
            encode_ms = track_ms + analyse_ms + 1000.0 * (time.perf_counter() - t0) / n  # all rate passes
            t0 = time.perf_counter()
            with open(os.path.join(streams, name), "rb") as handle:
                decoded = render_clip(decode_bytes(handle.read(), wire=wire, where=name))
            decode_ms = 1000.0 * (time.perf_counter() - t0) / n
            report = layered.report  # what the layer sent, per frame kind
            settings = {"target_kbps": target, "lambda": layered.lam, "rate_passes": layered.passes,
                        **{f"{kind}_frames": count for kind, count in report.counts().items()},
                        "innovation_bytes": int(report.bytes_by_part.get("innovations", 0)),
                        "stream_bytes": len(layered.data), "model_wire_bytes": len(compact.data)}
            account = layered.encoded.account
            steady = len(layered.data) - account.header_bytes - account.end_bytes
            measure(APPEARANCE, "appearance", f"<= {target:g} kbit/s", settings, [f"streams/{name}"],
                    os.path.getsize(os.path.join(streams, name)), steady, decoded, encode_ms, decode_ms)
    if SURROUND in args.methods:
        from bitstream.layout import SURROUND as SURROUND_LAYER
        from codec.surround.clip import surround_layer

        sadm_values, analyse_ms = base_values()
        for quality in args.surround_qualities:
            t0 = time.perf_counter()
            settings = EncoderSettings()  # the face at the default quality: the ladder sets the surround alone
            layer = surround_layer(frames, np.ones(n, bool), quality, fps, settings.frames_per_packet)
            period = layer.period
            data, encoded, _ = encode_parameters(wire, sadm_values, settings, fps, layers={SURROUND_LAYER: layer.items})
            name = f"{SURROUND}_q{quality}.sadm"
            _write(os.path.join(streams, name), data)
            encode_ms = track_ms + analyse_ms + 1000.0 * (time.perf_counter() - t0) / n
            t0 = time.perf_counter()
            with open(os.path.join(streams, name), "rb") as handle:
                decoded = render_clip(decode_bytes(handle.read(), wire=wire, where=name))
            decode_ms = 1000.0 * (time.perf_counter() - t0) / n
            account = encoded.account
            measure(SURROUND, "surround", f"q{quality} ({layer.fmt.width}x{layer.fmt.height} every {period})", {
                "quality": quality, "period": period, "codec_quality": layer.fmt.quality,
                "coded_size": [layer.fmt.width, layer.fmt.height],
                "pictures": len(layer.report.pictures), "surround_bytes": layer.report.packet_bytes
                + layer.report.field_bytes, "stream_bytes": len(data), "model_wire_bytes": len(compact.data)},
                [f"streams/{name}"], os.path.getsize(os.path.join(streams, name)),
                len(data) - account.header_bytes - account.end_bytes, decoded, encode_ms, decode_ms)
    if "texture" in args.methods:
        parametric("texture", wire, texture=True)
    for fmt in ("jpeg", "webp"):
        method = f"pixel-{fmt}"
        if method not in args.methods:
            continue
        sadm_values, analyse_ms = base_values()  # pose + b_s rows, shared by both image formats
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
