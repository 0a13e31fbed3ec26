"""The ``sadm`` command line: train, synth, demo (and the codec commands added beside them).

Every failure the user can cause (missing file, no face, bad range, bad model, bad flag) ends in
one line ``sadm: error: ...`` on stderr and a non-zero exit, never a traceback; with ``--json`` the
same error is also printed on stdout as a JSON object ``{"error": "..."}``, so a program reading
the JSON gets an answer either way. Outputs are written under temporary names and renamed only when
complete.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from threadpoolctl import threadpool_limits

from bitstream.errors import BitstreamError
from codec.cli.argtypes import add_fitter_option, real_number, whole_number
from codec.clip_checks import check_frame_size, warn_missing_faces
from codec.errors import SadmError

if TYPE_CHECKING:  # annotations only: the command line imports the heavy modules when a command runs
    from codec.model.face_model import FaceModel, TrainReport
    from codec.model.landmarks import TrackedLandmarks
    from codec.synthesis import SynthResult
    from codec.video import Clip

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
#: `sadm synth --landmarks`: fit the model to dlib's tracked landmarks (default), or use them as tracked.
LANDMARK_MODES = ("fitted", "tracked")

_positive_int = whole_number(1)
_fraction = real_number(0.0, 1.0, include_lo=False)
_non_negative = real_number(0.0)


def report_error(message: str, as_json: bool = False) -> None:
    """The one-line ``sadm: error: ...`` on stderr; with ``as_json`` also ``{"error": ...}`` on stdout."""
    sys.stderr.write(f"sadm: error: {message}\n")
    if as_json:
        sys.stdout.write(json.dumps({"error": message}) + "\n")


def _wants_json(argv: Sequence[str] | None) -> bool:
    return "--json" in (sys.argv[1:] if argv is None else argv)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line (plus a hint), not a usage dump."""

    json_errors = False  # set by `main` when the command line asks for --json

    def error(self, message: str) -> None:  # type: ignore[override]
        report_error(f"{message} (see '{self.prog} --help')", _Parser.json_errors)
        raise SystemExit(EXIT_ERROR)


def build_parser() -> argparse.ArgumentParser:
    import codec
    from codec.model.compose import BACKGROUNDS, SEAMS
    from codec.model.sadm import CHOICES, DEFAULT_REGRESSOR

    parser = _Parser(prog="sadm", description="Model-based talking-head video codec (SADM).")
    parser.add_argument("--version", action="version", version=f"sadm {codec.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    train = sub.add_parser("train", help="train a person-specific model on a clip")
    train.add_argument("video", help="training clip (.mp4, .y4m, or a folder of PNG frames)")
    train.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    train.add_argument("--frames", help="half-open frame range A:B to train on (default: all)")
    group = train.add_mutually_exclusive_group()
    group.add_argument("--shape-components", type=_positive_int, help="shape components to keep (default 5)")
    group.add_argument("--shape-variance", type=_fraction, help="or keep this fraction of shape variance")
    group = train.add_mutually_exclusive_group()
    group.add_argument("--texture-components", type=_positive_int, help="texture components (default 30)")
    group.add_argument("--texture-variance", type=_fraction, help="or keep this fraction of texture variance")
    train.add_argument("--regressor", choices=CHOICES, default=DEFAULT_REGRESSOR,
                       help=f"SADM regressor (default {DEFAULT_REGRESSOR}; auto picks by cross-validation)")
    train.add_argument("--no-pose-input", action="store_true", help="feed SADM b_s only, not the pose")

    synth = sub.add_parser("synth", help="rebuild a clip from its landmarks alone")
    synth.add_argument("video")
    synth.add_argument("-m", "--model", required=True)
    synth.add_argument("-o", "--output", required=True, help=".y4m (lossless), .mp4, or a folder for PNGs")
    synth.add_argument("--frames", help="half-open frame range A:B (default: all)")
    synth.add_argument("--noise", type=_non_negative, default=0.0, help="landmark noise sigma in pixels")
    synth.add_argument("--regressor", choices=CHOICES, help="refit SADM with this regressor first")
    synth.add_argument("--side-by-side", help="also write original | rebuilt | error as this .mp4")
    synth.add_argument("--landmarks", choices=LANDMARK_MODES, default="fitted",
                       help="fitted (default): dlib's tracked landmarks, then fitted to the person's model "
                            "(appearance-model fitting, no SADM in it), every variant rendered on that geometry; "
                            "tracked: dlib's tracked landmarks as they are")
    add_fitter_option(synth, "how --landmarks fitted fits")
    synth.add_argument("--refine", action="store_true",
                       help="render from encoder-refined parameters, as sadm encode --refine sends them (searched "
                            "from the --landmarks points; SADM and the mean texture each searched on their own); not "
                            "from the landmarks alone")
    synth.add_argument("--seam", choices=SEAMS, default="feather")
    synth.add_argument("--background", choices=BACKGROUNDS, default="layered")

    demo = sub.add_parser("demo", help="the main job on the bundled carphone clip")
    demo.add_argument("--out", default="sadm-demo", help="folder for the demo's outputs (default sadm-demo)")

    _add_codec_commands(sub)
    return parser


def _add_codec_commands(sub) -> None:
    """The codec (encode, decode, info), streaming and benchmark commands, each in its own module."""
    from codec.cli import bench, coding, stream

    coding.add_commands(sub)
    stream.add_commands(sub)
    bench.add_commands(sub)


# ------------------------------------------------------------------------------------------ train
def cmd_train(args: argparse.Namespace) -> int:
    from codec.model.face_model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import read_video

    started = time.perf_counter()
    if not args.output.endswith(".npz"):
        raise SadmError(f"{args.output}: model files must end in .npz")
    clip = read_video(args.video, args.frames)
    tracked = track_clip(clip.frames, float(clip.fps))
    if not tracked.found.any():
        raise SadmError(f"{args.video}: no face found in frames {args.frames or 'all'}")
    config = TrainConfig(regressor=args.regressor, pose_input=not args.no_pose_input)
    # Each count/variance pair is mutually exclusive on the command line; unset keeps the default count.
    if args.shape_variance is not None:
        config.shape_components, config.shape_variance = None, args.shape_variance
    elif args.shape_components is not None:
        config.shape_components = args.shape_components
    if args.texture_variance is not None:
        config.texture_components, config.texture_variance = None, args.texture_variance
    elif args.texture_components is not None:
        config.texture_components = args.texture_components
    meta = {"source": os.path.basename(args.video), "frames": args.frames or ":"}
    model, report, _ = train(clip.frames, tracked.landmarks, clip.fps, config, meta=meta)
    size = model.save(args.output)
    print_train_report(report, model, size, args.output, time.perf_counter() - started,
                       skipped=int((~tracked.found).sum()))
    warn_missing_faces(tracked.found, clip.first, "were left out of training")
    return 0


def print_train_report(report: TrainReport, model: FaceModel, size: int, path: str, seconds: float,
                       skipped: int = 0) -> None:
    from codec.model.sadm import CV_BLOCKS

    print(f"trained on {report.frames} frames" + (f" ({skipped} without a face left out)" if skipped else ""))
    print(f"  shape:   {report.shape_components} components, {100 * report.shape_variance_kept:.1f}% of variance")
    print(f"  texture: {report.texture_components} components, {100 * report.texture_variance_kept:.1f}% of "
          f"variance, {model.texture.space.size} samples ({model.texture.space.n_luma} luma)")
    names = ("scale", "roll", "x", "y")
    inputs = f"b_s + pose {'/'.join(names[t] for t in model.sadm.pose_terms)}" if model.sadm.uses_pose else "b_s"
    print(f"  SADM:    {report.regressor} (inputs {inputs})")
    if report.selection is not None:
        size_g = model.texture.space.size
        print(f"  cross-validated on {CV_BLOCKS} contiguous blocks (texture PSNR of the predicted b_g, dB):")
        for kind, error in sorted(report.selection.scores.items(), key=lambda kv: kv[1]):
            psnr = 10 * np.log10(255.0**2 / max(error / size_g, 1e-12))
            mark = "  <- chosen" if kind == report.regressor and len(report.selection.scores) > 1 else ""
            print(f"    {kind:9s} {psnr:6.2f}{mark}")
    parts = model.size_report()
    split = ", ".join(f"{k} {v / 1000:.1f}" for k, v in sorted(parts.items(), key=lambda kv: -kv[1]))
    print(f"  model:   {path}: {size} bytes on disk (uncompressed kB by part: {split})")
    print(f"  time:    {seconds:.1f} s")


# ------------------------------------------------------------------------------------------ synth
def cmd_synth(args: argparse.Namespace) -> int:
    from codec.model.face_model import FaceModel
    from codec.synthesis import track_clip
    from codec.video import output_kind, read_video

    output_kind(args.output)
    if args.side_by_side and output_kind(args.side_by_side) != "mp4":
        raise SadmError(f"--side-by-side {args.side_by_side}: must be an .mp4 file")
    model = FaceModel.load(args.model)
    clip = read_video(args.video, args.frames)
    check_frame_size(model, clip, args.video)
    if args.regressor:
        model = model.refit_sadm(args.regressor, args.model)
    tracked = track_clip(clip.frames, float(clip.fps), model=model)
    if not tracked.found.any():
        raise SadmError(f"{args.video}: no face found in frames {args.frames or 'all'}")
    from codec.refine import DEFAULT_ITERATIONS, SEARCH, auto_method, fit_landmarks

    iterations = DEFAULT_ITERATIONS if args.refine else 0
    started = time.perf_counter()
    points = fit_landmarks(model, clip.frames, tracked.landmarks, tracked.found, method=args.fitter) \
        if args.landmarks == "fitted" else tracked.landmarks
    fit_ms = 1000 * (time.perf_counter() - started) / len(clip.frames)
    result = run_and_write(model, clip, tracked, args.output, args.side_by_side, noise=args.noise,
                           seam=args.seam, background=args.background, refine_iterations=iterations,
                           landmarks=points)
    print_synth_report(result, args.output, len(clip.frames))
    warn_missing_faces(tracked.found, clip.first, "held the last parameters")
    if args.landmarks == "fitted":
        how = (f"{DEFAULT_ITERATIONS} search iterations" if auto_method(model, args.fitter) == SEARCH
               else "Gauss-Newton in the canonical texture frame")
        print(f"  (landmarks tracked by dlib, then fitted to the model: {how}, "
              f"{fit_ms:.0f} ms a frame; --landmarks tracked skips the fit)")
    if args.refine:
        print(f"  (rendered from encoder-refined parameters, {iterations} search iterations a frame; SADM and the "
              "mean texture each refined on their own)")
    return 0


def run_and_write(model: FaceModel, clip: Clip, tracked: TrackedLandmarks, output: str, side_by_side_path: str | None,
                  *, noise: float = 0.0, seam: str = "feather", background: str = "layered",
                  refine_iterations: int = 0, landmarks: np.ndarray | None = None) -> SynthResult:
    """`synthesise` the clip and write it (and the side-by-side video). ``landmarks``: what to render
    from (default the tracked ones, which are always the scored face region)."""
    from codec.synthesis import side_by_side, synthesise
    from codec.video import write_video

    points = tracked.landmarks if landmarks is None else landmarks
    result = synthesise(model, clip.frames, points, tracked.found, noise_px=noise, seam=seam,
                        background=background, refine_iterations=refine_iterations,
                        score_landmarks=tracked.landmarks)
    write_video(output, result.frames, clip.fps)
    if side_by_side_path:
        write_video(side_by_side_path, (side_by_side(o, r) for o, r in zip(clip.frames, result.frames,
                                                                              strict=True)), clip.fps)
    return result


def print_synth_report(result: SynthResult, output: str, count: int) -> None:
    from codec.synthesis import score_rows

    missing = int(result.missing.sum())
    print(f"wrote {count} frames to {output}" + (f" ({missing} without a face held the last parameters)"
                                                 if missing else ""))
    print("mean luma PSNR, dB          face    head    full")
    print("\n".join(score_rows(result, describe=True)))


# ------------------------------------------------------------------------------------------- demo
def cmd_demo(args: argparse.Namespace) -> int:
    from codec.cli.demo import run_demo

    return run_demo(args.out)


# Every command runs with one BLAS thread: the codec's products are small (a 5,205 x 44 least
# squares per appearance decision on carphone), and OpenBLAS's worker threads spin against each
# other and against the video codecs' threads. Measured on the 2-core AMD EPYC VM under load: that
# least squares took 92 ms with 2 threads and 12 ms with one, and an appearance encode of 48
# frames took 37.6 s instead of 6.9 s (same bytes). Training already ran single-threaded.
COMMANDS = {"train": cmd_train, "synth": cmd_synth, "demo": cmd_demo}


def main(argv: Sequence[str] | None = None) -> int:
    _Parser.json_errors = _wants_json(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = COMMANDS.get(args.command) or getattr(args, "handler", None)
    try:
        with threadpool_limits(limits=1, user_api="blas"):  # one thread: see above
            return int(handler(args) or 0)
    except (SadmError, BitstreamError) as exc:  # bad input, from the face model or the bitstream layer
        report_error(str(exc), bool(getattr(args, "json", False)))
        return EXIT_ERROR
    except KeyboardInterrupt:
        sys.stderr.write("sadm: interrupted\n")
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_ERROR


if __name__ == "__main__":
    raise SystemExit(main())
