"""What SADM gains over the mean texture, per regressor and SADM input, on held-out splits of a clip.

Why: the face model's bar is a gain (SADM's face PSNR minus the mean-texture-only line), and with a
few dozen training frames that gain depends on the regressor and on which pose entries SADM takes
far more than on anything else. One split is a noisy judge, so this measures two (by default
train 0:72 / test 72:120 and train 48:120 / test 0:48 of carphone), each the way `sadm train` and
`sadm synth` run: the training and the test frames are read and tracked separately, the model is
trained with the defaults, and the test frames are rebuilt from their landmarks alone: tracked, then
fitted to the model (`codec.refine.fit_landmarks`, one fit per split, shared by every row), or with
``--landmarks tracked`` dlib's landmarks as they are. Faces are scored on the tracked landmarks' hull.

Rows: the mean texture (b_g = 0) and the true b_g (the texture model's ceiling) as references;
SADM with each regressor (`codec.model.sadm.REGRESSORS`), the ensemble (the default), ``auto`` (which
names what its cross-validation picked), the ensemble with the full pose including the roll as
input, and the ensemble on b_s alone. Every figure is mean face-region luma PSNR in dB (see
`codec.metrics`) over the test frames; "gain" is against the mean texture of the same model.

Run ``python3 -m tools.sadm_gain [CLIP] [--splits 0:72/72:120 48:120/0:48] [--landmarks fitted|tracked]
[--shape-components N] [--texture-components N] [--record FILE]``; the record (`codec.bench.records`) holds
every figure, and :func:`markdown` renders it as the table in docs/results.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from codec.bench import records
from codec.model.face_model import TrainConfig
from codec.model.sadm import POSE_TERMS, REGRESSORS
from tools.quant_sweep import add_clip_and_splits

#: (row label, regressor, pose entries as input or None for b_s only), beside the model as trained.
VARIANTS: list[tuple[str, str, tuple[int, ...] | None]] = [
    *((kind, kind, POSE_TERMS) for kind in REGRESSORS),
    ("auto", "auto", POSE_TERMS),
    ("ensemble + roll input", "ensemble", (0, 1, 2, 3)),
    ("ensemble, b_s only", "ensemble", None),
]


def measure_split(path: str, train_range: str, test_range: str, config: TrainConfig | None = None,
                  *, fitted: bool = True) -> dict[str, float | str]:
    """Face PSNR (dB) of every row for one split; ``auto_choice`` names auto's pick.

    ``config``: what to train (default: `sadm train`'s defaults), e.g. more shape components.
    ``fitted``: render from the landmarks fitted to the model (as `sadm synth`), else as tracked.
    """
    from codec.model.face_model import train
    from codec.refine import fit_landmarks
    from codec.synthesis import synthesise, track_clip
    from codec.video import read_video

    clip = read_video(path, train_range)
    tracked = track_clip(clip.frames, float(clip.fps))
    model, _, _ = train(clip.frames, tracked.landmarks, clip.fps, config or TrainConfig(), meta={"frames": train_range})
    test = read_video(path, test_range)
    seen = track_clip(test.frames, float(test.fps), model=model)
    points = fit_landmarks(model, test.frames, seen.landmarks, seen.found) if fitted else seen.landmarks
    full = synthesise(model, test.frames, points, seen.found, score_landmarks=seen.landmarks)
    out: dict[str, float | str] = {
        "mean texture": full.mean("mean_texture", "face_psnr"),
        "true b_g (ceiling)": full.mean("true_texture", "face_psnr"),
        f"{model.sadm.kind} (default)": full.mean("sadm", "face_psnr"),
    }
    for label, kind, terms in VARIANTS:
        refit = model.refit_sadm(kind, pose_input=terms is not None, pose_terms=terms or POSE_TERMS)
        result = synthesise(refit, test.frames, points, seen.found, references=False,
                            score_landmarks=seen.landmarks)
        out[label] = result.mean("sadm", "face_psnr")
        if kind == "auto":
            out["auto_choice"] = refit.sadm.kind
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.sadm_gain", description=__doc__.splitlines()[0])
    add_clip_and_splits(parser)
    parser.add_argument("--shape-components", type=int, default=TrainConfig.shape_components,
                        help=f"shape components to train (default {TrainConfig.shape_components}, as sadm train)")
    parser.add_argument("--texture-components", type=int, default=TrainConfig.texture_components,
                        help=f"texture components to train (default {TrainConfig.texture_components}, as sadm train)")
    parser.add_argument("--landmarks", choices=("fitted", "tracked"), default="fitted",
                        help="render from the landmarks fitted to the model (default, as sadm synth) or as tracked")
    records.add_record_option(parser, json_alias=True)
    args = parser.parse_args(argv)
    config = TrainConfig(shape_components=args.shape_components, texture_components=args.texture_components)
    from codec.errors import SadmError
    from codec.video import carphone_path

    started = time.perf_counter()
    try:
        path = args.clip or carphone_path()
        results = {f"{a}/{b}": measure_split(path, a, b, config, fitted=args.landmarks == "fitted")
                   for a, b in args.splits}
    except SadmError as exc:
        sys.stderr.write(f"sadm_gain: error: {exc}\n")
        return 1
    splits = list(results)
    print(f"# SADM gain over the mean texture on {os.path.basename(path)} ({config.shape_components} shape, "
          f"{config.texture_components} texture components; landmarks {args.landmarks}): face PSNR, dB (gain)")
    print(f"{'':28s}" + "".join(f"{'train ' + s.replace('/', ' / test '):>30s}" for s in splits))
    for row in results[splits[0]]:
        if row == "auto_choice":
            continue
        label = f"auto (picked {results[splits[0]]['auto_choice']}" + "".join(
            f", {results[s]['auto_choice']}" for s in splits[1:]) + ")" if row == "auto" else row
        cells = []
        for s in splits:
            value, mean = results[s][row], results[s]["mean texture"]
            cells.append(f"{value:7.2f}" + ("" if row == "mean texture" else f" ({value - mean:+.2f})"))
        print(f"{label:28s}" + "".join(f"{c:>30s}" for c in cells))
    print(f"bar: the default >= 0.7 dB above the mean texture on train 0:72 / test 72:120; "
          f"{time.perf_counter() - started:.0f} s")
    records.save(args.record, "sadm_gain", {
        "clip": os.path.basename(path), "landmarks": args.landmarks, "shape_components": config.shape_components,
        "texture_components": config.texture_components, "splits": results,
        "seconds": time.perf_counter() - started}, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as a table: face PSNR (dB) and gain over the mean texture, one column per split."""
    f = record["figures"]
    splits = f["splits"]
    names = list(splits)
    lines = [f"| face dB (gain over the mean texture), landmarks {f['landmarks']} | "
             + " | ".join(f"train {s.replace('/', ' / test ')}" for s in names) + " |",
             "|---" + "|---" * len(names) + "|"]
    for row in splits[names[0]]:
        if row == "auto_choice":
            continue
        label = f"auto (picked {' / '.join(splits[s]['auto_choice'] for s in names)})" if row == "auto" else row
        cells = []
        for s in names:
            value, mean = splits[s][row], splits[s]["mean texture"]
            cells.append(f"{value:.2f}" + ("" if row == "mean texture" else f" ({value - mean:+.2f})"))
        if row.endswith("(default)"):
            label, cells = f"**{label}**", [f"**{c}**" for c in cells]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"{f['clip']}, {f['shape_components']} shape / {f['texture_components']} texture components; "
                 f"the training and test frames tracked separately; {f['seconds']:.0f} s.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
