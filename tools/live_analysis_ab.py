"""The live sender's per-frame analysis, this checkout against an earlier commit, in one process.

Why: on the shared 2-core VM the load moves CPU-time figures by 30 % between runs (other jobs'
caches and the sibling core), so a speed-up measured as two benchmark runs says little. Here
`codec.live.analyser.FrameAnalyser` with the Gauss-Newton fitter runs on the same held-out frames
with the fitter (`codec/canonical_fit.py`) and the tracker's exact warp
(`codec/model/exact_image.py`) of ``--base`` (loaded from git) and with this checkout's, in
interleaved rounds after a warm-up round, so both see the same load; each pass's first frame
(dlib's detector) is left out. Clips as `tools.canonical_size` loads them (single_face at 640x360,
train 0:43, analysed 43:72, and the same upscaled to 1280x720); one BLAS and one OpenCV thread.

Run ``python3 -m tools.live_analysis_ab [--base COMMIT] [--rounds N]`` (about 3 minutes); it prints
CPU ms a frame before and after and their ratio.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: The commit before the live analysis was made faster (issue 16, branch h16-speed).
DEFAULT_BASE = "cd59e87"
FILES = {"fitter": "codec/canonical_fit.py", "warp": "codec/model/exact_image.py"}


def module_at(commit: str, path: str, name: str) -> types.ModuleType:
    """The module ``path`` as it was at ``commit`` (git show), imported under ``name``."""
    try:
        source = subprocess.run(["git", "show", f"{commit}:{path}"], capture_output=True, text=True, check=True,
                                cwd=ROOT).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(f"live_analysis_ab: error: cannot read {path} at {commit} ({exc})") from None
    module = types.ModuleType(name)
    module.__file__ = f"{commit}:{path}"
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(source, module.__file__, "exec"), module.__dict__)  # noqa: S102 - the project's own history
    return module


def measure(model, frames, fps: float, variants: dict, rounds: int) -> dict[str, float]:
    """CPU ms a frame of each variant (name -> (fitter module, warp module)), interleaved."""
    import codec.model.landmarks as landmarks
    from codec.live.analyser import FrameAnalyser
    from codec.refine import GAUSS_NEWTON

    cpu = dict.fromkeys(variants, 0.0)
    for r in range(rounds + 1):
        for name, (fitter, warp) in variants.items():
            landmarks.warp_affine_u8 = warp.warp_affine_u8
            analyser = FrameAnalyser(model, fps, fitter=GAUSS_NEWTON)
            analyser._fast = fitter.CanonicalFitter(model)
            analyser(frames[0])
            started = time.process_time()
            for frame in frames[1:]:
                analyser(frame)
            if r:
                cpu[name] += time.process_time() - started
    return {name: 1e3 * seconds / (rounds * (len(frames) - 1)) for name, seconds in cpu.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.live_analysis_ab", description=__doc__.splitlines()[0])
    parser.add_argument("--base", default=DEFAULT_BASE, help=f"the commit to compare with (default {DEFAULT_BASE})")
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds (default 3)")
    args = parser.parse_args(argv)
    import cv2
    from threadpoolctl import threadpool_limits

    import codec.canonical_fit as fitter_now
    import codec.model.exact_image as warp_now
    from codec.model.face_model import TrainConfig, train
    from codec.wire import WireModel
    from tools.canonical_size import load_clips

    variants = {"before": (module_at(args.base, FILES["fitter"], "base_canonical_fit"),
                           module_at(args.base, FILES["warp"], "base_exact_image")),
                "after": (fitter_now, warp_now)}
    cv2.setNumThreads(1)
    clips = [c for c in load_clips() if not c.name.startswith("carphone")]
    if not clips:
        raise SystemExit("live_analysis_ab: error: single_face.mp4 not found")
    with threadpool_limits(1):
        for clip in clips:
            trained, _, _ = train(clip.frames[clip.train], clip.landmarks[clip.train], clip.fps, TrainConfig())
            model = WireModel.for_stream(trained, False).model
            ms = measure(model, clip.frames[clip.test], float(clip.fps), variants, args.rounds)
            print(f"{clip.name}: live analysis {ms['before']:.1f} CPU ms a frame at {args.base}, {ms['after']:.1f} "
                  f"now: {ms['before'] / ms['after']:.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
