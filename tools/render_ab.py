"""The receiver's render and the live sender's judgement, this checkout against an earlier commit,
in one process; and the live analysis with one OpenCV thread against OpenCV's default.

Why: the live call at 1280x720 (issue 16) spent about 30 CPU ms a frame rendering at the receiver,
and the sender's conventional layer as much again on each frame it judged (a render, `frame_fit`,
`texture_residual`: `codec.live.conventional`). On the shared 2-core VM two benchmark runs differ by
30 % or more with the load, so here both versions run on the same frames in interleaved rounds
after a warm-up round (as `tools.live_analysis_ab`): ``FaceModel.render`` with the compositor
(`codec/model/compose.py`, `codec/model/mesh.py`) of ``--base`` loaded from git and with this
checkout's, which must give the same bytes (checked on every frame); ``frame_fit``
(`codec/conventional/decide.py`) of each; and `codec.live.analyser.FrameAnalyser` (the
Gauss-Newton fitter) with ``cv2.setNumThreads(1)`` and with OpenCV's default (all cores), which
``sadm stream`` keeps (the two measured within the run-to-run noise: docs/experiments.md). Clips
as `tools.canonical_size` loads them, models trained on their training frames, the held-out frames
rendered from their tracked landmarks; one BLAS thread. CPU time is the process's (all threads).

Run ``python3 -m tools.render_ab [--base COMMIT] [--rounds N] [--sizes WxH ...]`` (about 2
minutes); it prints CPU ms a frame before and after and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

#: The commit before the render and the judgement were made cheaper (issue 16, branch h16-hd).
DEFAULT_BASE = "4cc6be2"


def _interleaved(variants: dict, items: list, rounds: int) -> dict[str, float]:
    """CPU ms per item of each variant (name -> function of one item), interleaved rounds after a
    warm-up round."""
    cpu = dict.fromkeys(variants, 0.0)
    for r in range(rounds + 1):
        for name, run in variants.items():
            started = time.process_time()
            for item in items:
                run(item)
            if r:
                cpu[name] += time.process_time() - started
    return {name: 1000 * total / (rounds * len(items)) for name, total in cpu.items()}


def base_modules(commit: str):
    """The compositor and the judgement's scores as they were at ``commit``."""
    from tools.live_analysis_ab import module_at

    mesh = module_at(commit, "codec/model/mesh.py", "_base_mesh")
    compose = module_at(commit, "codec/model/compose.py", "_base_compose")
    compose.sample_maps, compose.rasterise = mesh.sample_maps, mesh.rasterise
    decide = module_at(commit, "codec/conventional/decide.py", "_base_decide")
    return compose, decide


def measure(clip, base_compose, base_decide, rounds: int) -> dict:
    import cv2

    import codec.model.face_model as face_model
    from codec.conventional.decide import frame_fit
    from codec.live.analyser import FrameAnalyser
    from codec.model.face_model import TrainConfig, train
    from codec.refine import GAUSS_NEWTON

    model, _, _ = train(clip.frames[clip.train], clip.landmarks[clip.train], clip.fps, TrainConfig())
    test = [t for t in range(clip.test.start, clip.test.stop) if clip.found[t]]
    params = [model.analyse(clip.landmarks[t]) for t in test]
    ours = {"compose_background": face_model.compose_background, "paste_face": face_model.paste_face}
    def base_paste(*args, in_place: bool = False, **kwargs):  # the base copies the canvas itself
        return base_compose.paste_face(*args, **kwargs)

    theirs = {"compose_background": base_compose.compose_background, "paste_face": base_paste}

    def with_compositor(functions):
        def render(item):
            for name, function in functions.items():
                setattr(face_model, name, function)
            return model.render(*item)
        return render

    renders = {"base": with_compositor(theirs), "this": with_compositor(ours)}
    same = all(np.array_equal(renders["base"](p), renders["this"](p)) for p in params)
    render_ms = _interleaved(renders, params, rounds)
    with_compositor(ours)(params[0])
    scored = [(clip.frames[t], model.render(*p), clip.landmarks[t]) for t, p in zip(test, params, strict=True)]
    fits = {"base": lambda s: base_decide.frame_fit(*s), "this": lambda s: frame_fit(*s)}
    fit_same = all(vars(fits["base"](s)) == vars(fits["this"](s)) for s in scored)
    fit_ms = _interleaved(fits, scored, rounds)

    frames = clip.frames[clip.test]
    fps = float(clip.fps)

    def analysis(threads: int):
        def run(_):
            cv2.setNumThreads(threads)
            analyser = FrameAnalyser(model, fps, fitter=GAUSS_NEWTON)
            analyser(frames[0])
            for frame in frames[1:]:
                analyser(frame)
        return run

    default_threads = cv2.getNumThreads()
    analysis_ms = _interleaved({"default": analysis(default_threads), "one": analysis(1)}, [None], rounds)
    cv2.setNumThreads(default_threads)
    per_frame = {k: v / (len(frames) - 1) for k, v in analysis_ms.items()}
    return {"render_ms": render_ms, "render_same_bytes": bool(same), "frame_fit_ms": fit_ms,
            "frame_fit_same": bool(fit_same), "analysis_ms": per_frame, "opencv_default_threads": default_threads,
            "frames": len(params)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.render_ab", description=__doc__.splitlines()[0])
    parser.add_argument("--base", default=DEFAULT_BASE, help=f"the commit to compare with (default {DEFAULT_BASE})")
    parser.add_argument("--rounds", type=int, default=3, help="measured rounds (default 3)")
    parser.add_argument("--sizes", nargs="+", metavar="WxH", help="only these frame sizes (default: all three)")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    import os

    from threadpoolctl import threadpool_limits

    from tools.canonical_size import load_clips

    base_compose, base_decide = base_modules(args.base)
    with threadpool_limits(limits=1):
        for clip in load_clips():
            size = f"{clip.frames.shape[2]}x{clip.frames.shape[1]}"
            if args.sizes and size not in args.sizes:
                continue
            r = measure(clip, base_compose, base_decide, args.rounds)
            rm, fm, am = r["render_ms"], r["frame_fit_ms"], r["analysis_ms"]
            print(f"{clip.name}: render {rm['base']:.2f} -> {rm['this']:.2f} CPU ms/frame "
                  f"({rm['base'] / rm['this']:.2f}x; same bytes: {r['render_same_bytes']}); frame_fit "
                  f"{fm['base']:.2f} -> {fm['this']:.2f} ({fm['base'] / fm['this']:.1f}x; same figures: "
                  f"{r['frame_fit_same']}); analysis {am['default']:.2f} with {r['opencv_default_threads']} "
                  f"OpenCV threads -> {am['one']:.2f} with one ({r['frames']} frames)", flush=True)
    print(f"--base {args.base}, {args.rounds} rounds; load average {[round(v, 2) for v in os.getloadavg()]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
