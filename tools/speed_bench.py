"""Encoder and decoder speed at three frame sizes, frames/s on one core (issue 16 part 4).

Why: a live call needs the sender to track, fit, refine and code, and the receiver to decode and
render, faster than the camera delivers frames, at the sizes webcams deliver (640x360, 1280x720),
not only at carphone's 176x144. The bars (issues 16 and 17): model-based fitting and refinement
>= 30 frames/s at 640x360 and 1280x720; decoding >= 300 frames/s at 176x144 and >= 60 at 640x360;
all on one core.

Clips (as `tools.canonical_size` loads them): carphone 176x144 (train 0:72, timed on 72:120);
``single_face.mp4`` 640x360 (train 0:43, timed on 43:72) and the same upscaled bicubic to 1280x720
with its landmarks scaled (or, when single_face is absent, carphone alone). Each clip's model is
trained on its training frames with the default settings and used in its compact form (what the
decoder holds); every figure is timed on the held-out frames, in this one process, with one BLAS
thread (threadpoolctl) and one OpenCV thread (not pinned to a given core: on a shared machine the
scheduler then runs it on whichever core is free):

* **tracking** - `codec.synthesis.track_clip` (dlib's detector and the landmark tracker);
* **fit** - `codec.refine.fit_landmarks` with the search (the model-based landmark fit, default
  iterations), on the first ``--fit-frames`` held-out frames with a face;
* **refine** - `codec.refine.refine_clip` with the search (encoder refinement, `sadm encode
  --refine`'s default iterations) on the same frames;
* **fit, Gauss-Newton** and **refine, Gauss-Newton** - the same with `codec.canonical_fit` (the
  fast fitter, each frame from its tracked values or the previous frame's fit), on every held-out
  frame, with their speed-up over the search (per CPU second, in this process);
* **live analysis** - `codec.live.analyser.FrameAnalyser` with the Gauss-Newton fitter, frame by
  frame as the live sender runs it: tracking, then the refinement (every held-out frame);
* **held-out face PSNR** (untimed) - over every held-out frame with a face, the SADM render from
  the tracked values, from each method's refined values, and from each method's fitted landmarks
  (what `sadm synth` renders), scored on the tracked landmarks' hull (`codec.metrics`);
* **encode** - `codec.encoder.encode_parameters` of the tracked parameters (default quality);
* **decode** - `codec.decoder.decode_bytes` + `iter_frames` (parse, and render every frame);
* **motion** - `codec.motion.clip.motion_layers` (the encoder's camera-motion estimation, `sadm
  encode --camera-motion`), and **decode, camera motion** - decoding that stream with the plate
  moved by the layer;
* **decode, surround** - decoding the stream with the surround layer at the default quality's
  setting (`codec.surround.rung_for_quality`: a picture every 6th frame at the reduced size),
  each picture the backdrop of the frames after it (its plate filled once per picture), and the
  same at the ladder's top (``--quality`` 100: a picture every 2nd frame at the finer size, the
  most the layer decodes);
* **decode, whole picture auto** - decoding the stream `sadm encode --whole-picture auto` keeps
  (`codec.whole_picture.decide`: camera motion or surround, whichever costs less);
* **decode, appearance layer** - decoding the stream `sadm encode --appearance` writes at the
  default quality (`codec.appearance.clip.encode_with_appearance`): the decoder applies each
  correction and learns each innovation into its texture basis and SADM as it goes, the model
  growing (issue 15's bar: decoding stays >= 300 frames/s at 176x144 with it).

Each figure is the fastest of ``--repeats`` passes after a warm-up (`tools.synth_bench.timed`), with
frames per CPU second beside it (the one to trust when other work shares the machine: the process
runs one thread, so CPU time is its own work, without the waits for a busy core). The four
decoding stages instead run in `DECODE_ROUNDS` rounds of one pass each, interleaved
(`timed_together`): they are short, and on the shared machine the load moved back-to-back
figures of one stream by 20 %; interleaved, every stage sees the same load. Ratios use the
CPU-second figures: against the bar where one exists and against the 176x144 figure of the same
stage, both measured here, so the figures mean something on any machine.

Run ``python3 -m tools.speed_bench [--fit-frames N] [--repeats N] [--record FILE]`` (about 3 minutes
on the 2-core machine); :func:`markdown` renders the record for docs/results.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from codec.bench import records

#: Frames/s bars (issues 16 and 17): stage -> frame size -> frames/s on one core.
BARS: dict[str, dict[str, float]] = {
    "fit": {"640x360": 30.0, "1280x720": 30.0},
    "refine": {"640x360": 30.0, "1280x720": 30.0},
    "fit_gn": {"640x360": 30.0, "1280x720": 30.0},
    "refine_gn": {"640x360": 30.0, "1280x720": 30.0},
    "live_analysis": {"640x360": 30.0, "1280x720": 30.0},
    "decode": {"176x144": 300.0, "640x360": 60.0},
    "decode_motion": {"176x144": 300.0, "640x360": 60.0},
    "decode_surround": {"176x144": 300.0, "640x360": 60.0},
    "decode_surround_top": {"176x144": 300.0, "640x360": 60.0},
    "decode_auto": {"176x144": 300.0, "640x360": 60.0},
    "decode_appearance": {"176x144": 300.0},
}
#: The stages, in the order printed: record key -> label.
STAGES = {"tracking": "tracking (track_clip)", "fit": "landmark fit, search (fit_landmarks)",
          "fit_gn": "landmark fit, Gauss-Newton (fit_landmarks)", "refine": "refinement, search (refine_clip)",
          "refine_gn": "refinement, Gauss-Newton (refine_clip)",
          "live_analysis": "live analysis: tracking + Gauss-Newton (FrameAnalyser)",
          "encode": "encoding (encode_parameters)",
          "decode": "decoding + rendering", "motion": "camera-motion estimation (motion_layers)",
          "decode_motion": "decoding + rendering, camera motion",
          "decode_surround": "decoding + rendering, surround (default quality: half size, every 6th frame)",
          "decode_surround_top": "decoding + rendering, surround (quality 100: full size, every 2nd frame)",
          "decode_auto": "decoding + rendering, whole picture auto",
          "decode_appearance": "decoding + rendering, appearance layer (--appearance: the model learning)"}
#: Rounds of the interleaved decoding stages (`timed_together`).
DECODE_ROUNDS = 6
#: The decoding stages, timed together: stage -> the stream it decodes.
DECODE_STAGES = {"decode": "plain", "decode_motion": "motion", "decode_surround": "surround",
                 "decode_surround_top": "surround_top", "decode_auto": "auto", "decode_appearance": "appearance"}
#: Held-out frames timed by the search's fit and refinement by default (the slowest stages).
FIT_FRAMES = 6
#: The fast fitter's stages and the search's they are compared with.
AGAINST_SEARCH = {"fit_gn": "fit", "refine_gn": "refine"}
#: Held-out face PSNR rows: record key -> label.
PSNR_ROWS = {"tracked": "tracked values", "fit_search": "fitted landmarks, search",
             "fit_gn": "fitted landmarks, Gauss-Newton", "refine_search": "refined values, search",
             "refine_gn": "refined values, Gauss-Newton"}


def size_of(frames: np.ndarray) -> str:
    """'WxH' of (T, H, W, 3) frames."""
    return f"{frames.shape[2]}x{frames.shape[1]}"


def measure_clip(clip, fit_frames: int, repeats: int) -> dict:
    """Every stage's figures (`tools.synth_bench.timed`: fps, cpu_fps, ms) for one
    `tools.canonical_size.Clip`, its model trained on the training frames."""
    from codec.decoder import decode_bytes, iter_frames
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.model.face_model import TrainConfig, train
    from codec.motion.clip import motion_layers
    from codec.refine import GAUSS_NEWTON, SEARCH, fit_landmarks, refine_clip
    from codec.synthesis import track_clip
    from codec.wire import WireModel
    from tools.synth_bench import timed

    started = time.perf_counter()
    trained, _, _ = train(clip.frames[clip.train], clip.landmarks[clip.train], clip.fps, TrainConfig())
    train_s = time.perf_counter() - started
    wire = WireModel.for_stream(trained, False)
    model = wire.model
    frames = clip.frames[clip.test]
    landmarks, found = clip.landmarks[clip.test], clip.found[clip.test]
    fps = float(clip.fps)
    out: dict = {"frames": len(frames), "train_s": train_s}
    out["tracking"] = timed(lambda: track_clip(frames, fps, model=model), len(frames), repeats)

    values = analyse_frames(model, frames, landmarks, found, texture=False)
    few = np.flatnonzero(found)[:fit_frames]
    out["fit"] = timed(lambda: fit_landmarks(model, frames[few], landmarks[few], found[few], method=SEARCH),
                       len(few), repeats)
    out["refine"] = timed(lambda: refine_clip(model, frames[few], landmarks[few], found[few], values[few],
                                              method=SEARCH), len(few), repeats)
    out["fit_frames"] = len(few)
    faces = int(found.sum())
    out["fit_gn"] = timed(lambda: fit_landmarks(model, frames, landmarks, found, method=GAUSS_NEWTON), faces,
                          repeats)
    out["refine_gn"] = timed(lambda: refine_clip(model, frames, landmarks, found, values, method=GAUSS_NEWTON),
                             faces, repeats)
    out["live_analysis"] = timed(lambda: _live_analysis(model, frames, fps), len(frames), repeats)
    out["face_psnr"] = held_out_psnr(model, frames, landmarks, found, values)

    settings = EncoderSettings()
    streams = {}

    def encode(layers=None, key="plain"):
        streams[key] = encode_parameters(wire, values, settings, clip.fps, layers=layers)[0]

    out["encode"] = timed(encode, len(frames), repeats)
    layers = {}

    def estimate():
        layers["motion"], layers["report"] = motion_layers(model, frames, values, settings, clip.fps)

    out["motion"] = timed(estimate, len(frames), repeats)
    encode(layers["motion"], "motion")
    decoded = decode_bytes(streams["motion"], wire=wire)
    out["motion_applied"] = bool(decoded.has_motion)
    from bitstream.layout import SURROUND
    from codec.surround.clip import surround_layer
    from codec.whole_picture import decide

    around = surround_layer(frames, np.ones(len(frames), bool), settings.quality, clip.fps,
                            settings.frames_per_packet)
    encode({SURROUND: around.items}, "surround")
    top = surround_layer(frames, np.ones(len(frames), bool), 100, clip.fps, settings.frames_per_packet)
    encode({SURROUND: top.items}, "surround_top")
    whole = decide(wire, values, settings, clip.fps, frames, np.ones(len(frames), bool), motion=layers["motion"],
                   motion_note=" ".join(layers["report"].notices), surround={SURROUND: around.items},
                   quality=settings.quality)
    streams["auto"] = whole.chosen.data
    out["auto_choice"] = whole.chosen.name
    from codec.appearance.clip import encode_with_appearance
    from codec.appearance.coding import AppearanceSettings, lambda_for_quality

    learned = encode_with_appearance(wire, values, settings, clip.fps, frames, found,
                                     AppearanceSettings(lam=lambda_for_quality(settings.quality)))
    streams["appearance"] = learned.data
    out["appearance_updates"] = dict(learned.report.counts())

    def decoder(data: bytes):
        return lambda: list(iter_frames(decode_bytes(data, wire=wire)))

    out.update(timed_together({stage: decoder(streams[key]) for stage, key in DECODE_STAGES.items()}, len(frames),
                              DECODE_ROUNDS))
    out["bytes"] = {key: len(data) for key, data in streams.items()}
    return out


def timed_together(runs: dict, frames: int, rounds: int) -> dict[str, dict]:
    """`tools.synth_bench.timed`'s figures for each of ``runs`` (name -> a call that processes
    ``frames`` frames), timed in ``rounds`` rounds that call each once in turn, after one warm-up
    each: every run sees the same load on a shared machine."""
    for run in runs.values():
        run()
    walls: dict[str, list[float]] = {name: [] for name in runs}
    cpus: dict[str, float] = dict.fromkeys(runs, 0.0)
    for _ in range(rounds):
        for name, run in runs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            run()
            walls[name].append(time.perf_counter() - w0)
            cpus[name] += time.process_time() - c0
    return {name: {"fps": frames / min(walls[name]), "cpu_fps": frames * rounds / max(cpus[name], 1e-9),
                   "ms": 1e3 * min(walls[name]) / frames} for name in runs}


def _live_analysis(model, frames: np.ndarray, fps: float) -> None:
    """What the live sender computes per frame (`codec.live.analyser.FrameAnalyser` with the
    Gauss-Newton fitter): tracking, then the refinement."""
    from codec.live.analyser import FrameAnalyser
    from codec.refine import GAUSS_NEWTON

    analyser = FrameAnalyser(model, fps, fitter=GAUSS_NEWTON)
    for frame in frames:
        analyser(frame)


def held_out_psnr(model, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                  values: np.ndarray) -> dict[str, float]:
    """Mean face PSNR (dB) over the frames with a face of the SADM render from the tracked
    ``values``, from each method's refined values and from each method's fitted landmarks, all
    scored on the tracked landmarks' hull (see `PSNR_ROWS`)."""
    from codec.encoder import analyse_frames
    from codec.metrics import frame_scores
    from codec.refine import GAUSS_NEWTON, SEARCH, fit_landmarks, refine_clip

    def mean_face(rows: np.ndarray) -> float:
        return float(np.mean([frame_scores(frames[k], model.render(rows[k, :4], rows[k, 4:]), landmarks[k])["face_psnr"]
                              for k in np.flatnonzero(found)]))

    out = {"tracked": mean_face(values)}
    for name, method in (("search", SEARCH), ("gn", GAUSS_NEWTON)):
        points = fit_landmarks(model, frames, landmarks, found, method=method)
        out[f"fit_{name}"] = mean_face(analyse_frames(model, frames, points, found, texture=False))
        out[f"refine_{name}"] = mean_face(refine_clip(model, frames, landmarks, found, values, method=method))
    return out


def ratios(sizes: dict[str, dict]) -> dict[str, dict[str, dict[str, float]]]:
    """size -> stage -> {'vs_base': frames per CPU second / the first size's, 'vs_bar': the same / the
    bar (if any), 'vs_search': the same / the search's (the fast fitter's stages)}."""
    base = sizes[next(iter(sizes))]
    out: dict[str, dict[str, dict[str, float]]] = {}
    for size, row in sizes.items():
        out[size] = {}
        for stage in STAGES:
            cell = {"vs_base": row[stage]["cpu_fps"] / base[stage]["cpu_fps"]}
            bar = BARS.get(stage, {}).get(size)
            if bar:
                cell["vs_bar"] = row[stage]["cpu_fps"] / bar
            if stage in AGAINST_SEARCH:
                cell["vs_search"] = row[stage]["cpu_fps"] / row[AGAINST_SEARCH[stage]]["cpu_fps"]
            out[size][stage] = cell
    return out


def report(figures: dict) -> str:
    """The table printed to stdout (the same figures as `markdown`)."""
    sizes = figures["sizes"]
    base = next(iter(sizes))
    lines = [f"one thread: BLAS threads 1, OpenCV threads {figures['cv2_threads']}; "
             f"load average {figures['load_average']}"]
    for size, row in sizes.items():
        lines.append(f"\n{row['clip']}: train {row['train']}, timed on {row['test']} ({row['frames']} frames; fit "
                     f"and refinement on {row['fit_frames']}); training took {row['train_s']:.1f} s")
        lines.append(f"  {'stage':42s} {'frames/s':>9s} {'[per CPU s]':>11s} {'ms/frame':>9s} "
                     f"{'vs ' + base:>11s} {'vs bar':>14s}")
        for stage, label in STAGES.items():
            t, r = row[stage], figures["ratios"][size][stage]
            bar = BARS.get(stage, {}).get(size)
            against = f"{r['vs_bar']:5.2f}x of {bar:g}" if bar else ""
            faster = f"  {r['vs_search']:.1f}x the search" if "vs_search" in r else ""
            lines.append(f"  {label:42s} {t['fps']:9.1f} {t['cpu_fps']:11.1f} {t['ms']:9.2f} "
                         f"{r['vs_base']:10.3f}x {against:>14s}{faster}")
        psnr = row.get("face_psnr")
        if psnr:
            lines.append("  held-out face PSNR (dB), SADM rendered from: "
                         + "; ".join(f"{label} {psnr[key]:.2f}" for key, label in PSNR_ROWS.items()))
        if not row["motion_applied"]:
            lines.append("  (the camera-motion layer fell back: the motion decode is the plain one)")
        if "auto_choice" in row:
            lines.append(f"  whole picture auto chose: {row['auto_choice']}")
    lines.append(f"\n{figures['seconds']:.0f} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.speed_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--fit-frames", type=int, default=FIT_FRAMES,
                        help=f"held-out frames the fit and the refinement are timed on (default {FIT_FRAMES})")
    parser.add_argument("--repeats", type=int, default=2, help="timed passes after the warm-up (default 2)")
    parser.add_argument("--sizes", nargs="+", metavar="WxH",
                        help="only these frame sizes (default: every clip tools.canonical_size loads)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    if args.fit_frames < 1 or args.repeats < 1:
        parser.error("--fit-frames and --repeats must be >= 1")

    import cv2
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    # Load every BLAS the timed code may call (numpy's, OpenCV's, SciPy's) before limiting them:
    # threadpoolctl only limits the libraries already loaded.
    import codec.canonical_fit  # noqa: F401
    import codec.decoder  # noqa: F401
    import codec.motion.clip  # noqa: F401
    import codec.refine  # noqa: F401
    import codec.whole_picture  # noqa: F401
    import tools.canonical_size  # noqa: F401

    cv2.setNumThreads(1)
    with threadpool_limits(limits=1):  # the record's machine section then shows the one BLAS thread timed
        return _run(args, parser, argv)


def _run(args: argparse.Namespace, parser: argparse.ArgumentParser, argv: list[str] | None) -> int:
    """Time every clip, print the table and write the record (under `main`'s thread limits)."""
    import cv2

    from codec.errors import SadmError
    from tools.canonical_size import load_clips

    started = time.perf_counter()
    sizes: dict[str, dict] = {}
    try:
        for clip in load_clips():
            size = size_of(clip.frames)
            if args.sizes and size not in args.sizes:
                continue
            print(f"timing {clip.name} ...", flush=True)
            row = measure_clip(clip, args.fit_frames, args.repeats)
            sizes[size] = {"clip": clip.name, "train": f"{clip.train.start}:{clip.train.stop}",
                           "test": f"{clip.test.start}:{clip.test.stop}", **row}
    except SadmError as exc:
        sys.stderr.write(f"speed_bench: error: {exc}\n")
        return 1
    if not sizes:
        parser.error(f"--sizes: no clip of size {' '.join(args.sizes)}")
    figures = {"cv2_threads": cv2.getNumThreads(),
               "load_average": [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None,
               "bars": BARS, "sizes": sizes, "ratios": ratios(sizes), "seconds": time.perf_counter() - started}
    print(report(figures))
    records.save(args.record, "speed_bench", figures, argv)
    return 0


def markdown(record: dict) -> str:
    """One table: a row per stage, per frame size frames/s [per CPU second] and the ratio to the bar."""
    f = record["figures"]
    sizes = f["sizes"]
    names = list(sizes)
    base = names[0]
    lines = ["| frames/s [per CPU second] | " + " | ".join(sizes[s]["clip"] for s in names) + " |",
             "|---" + "|---:" * len(names) + "|"]
    for stage, label in STAGES.items():
        if any(stage not in sizes[s] for s in names):
            continue  # a stage added after the record was made
        cells = []
        for size in names:
            t, r = sizes[size][stage], f["ratios"][size][stage]
            cell = f"{t['fps']:.1f} [{t['cpu_fps']:.1f}]"
            if size != base:
                cell += f", {r['vs_base']:.2f}x {base}"
            bar = f["bars"].get(stage, {}).get(size)
            if bar:
                cell += f", **{r['vs_bar']:.2f}x the bar** ({bar:g})"
            cells.append(cell)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for key, label in PSNR_ROWS.items():
        if all("face_psnr" in sizes[s] for s in names):
            lines.append(f"| held-out face PSNR (dB), SADM from {label} | "
                         + " | ".join(f"{sizes[s]['face_psnr'][key]:.2f}" for s in names) + " |")
    lines.append("| Gauss-Newton per CPU second against the search: fit / refinement | " + " | ".join(
        f"{f['ratios'][s]['fit_gn']['vs_search']:.1f}x / {f['ratios'][s]['refine_gn']['vs_search']:.1f}x"
        for s in names) + " |")
    lines.append("| ms/frame: fit / refinement, search; the same, Gauss-Newton; decoding | " + " | ".join(
        f"{sizes[s]['fit']['ms']:.1f} / {sizes[s]['refine']['ms']:.1f}; {sizes[s]['fit_gn']['ms']:.1f} / "
        f"{sizes[s]['refine_gn']['ms']:.1f}; {sizes[s]['decode']['ms']:.2f}" for s in names) + " |")
    fell_back = [sizes[s]["clip"] for s in names if not sizes[s]["motion_applied"]]
    lines += ["", "One core (one BLAS and one OpenCV thread); each model trained on the clip's "
              "first frames and timed on held-out ones (the search's fit and refinement on the first "
              f"{', '.join(str(sizes[s]['fit_frames']) for s in names)} of them, Gauss-Newton's on all). Face "
              "PSNR: every held-out frame with a face, scored on the tracked landmarks' hull. Ratios: against the bar "
              "(issue 16: fit and refinement >= 30 frames/s; issue 17: decoding >= 300 at 176x144, >= 60 at "
              f"640x360) and against {base}, measured in the same process, both from the CPU-second figures."]
    if all("decode_surround" in sizes[s] for s in names):
        keys = [k for k in ("decode_motion", "decode_surround", "decode_surround_top", "decode_auto",
                            "decode_appearance") if all(k in sizes[s] for s in names)]
        what = {"decode_motion": "camera motion", "decode_surround": "surround",
                "decode_surround_top": "surround's top", "decode_auto": "whole picture auto",
                "decode_appearance": "appearance layer"}
        lines.append("Decoding per CPU second against plain decoding in the same rounds: "
                     + " / ".join(what[k] for k in keys) + ": " + "; ".join(
                         f"{sizes[s]['clip']} " + " / ".join(
                             f"{sizes[s][k]['cpu_fps'] / sizes[s]['decode']['cpu_fps']:.2f}x"
                             for k in keys) for s in names) + ".")
    chose = [f"{sizes[s]['clip']} {sizes[s]['auto_choice']}" for s in names if "auto_choice" in sizes[s]]
    if chose:
        lines.append("The whole picture auto stream is the one `sadm encode --whole-picture auto` keeps: "
                     + ", ".join(chose) + ".")
    learned = [f"{sizes[s]['clip']} " + ", ".join(f"{n} {kind}" for kind, n in sizes[s]["appearance_updates"].items())
               for s in names if "appearance_updates" in sizes[s]]
    if learned:
        lines.append("What the appearance layer's stream sends (frames by kind): " + "; ".join(learned) + ".")
    if fell_back:
        lines.append(f"The camera-motion layer fell back (not applied) on: {', '.join(fell_back)}.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
