"""What encoder-side refinement (`sadm encode --refine`, `codec.refine`) buys, on held-out splits.

Why: refinement changes which (pose, b_s) the encoder sends, not what the decoder does, so its worth
is the decoded face at the rate it costs, and its price is encoder time. Per split (by default
train 0:72 / test 72:120 and train 48:120 / test 0:48 of carphone), as `sadm train` and
`sadm encode` run (training and test frames tracked separately), this prints for the tracked and the
refined parameters: the face, head and full-frame luma PSNR (dB) rendered unquantised, then coded at
``--quality`` (bits/frame all in, decoded face dB). The mean texture (b_g = 0) is refined the same
way, on its own, so that SADM's gain over it is measured like for like. Encoder time is wall-clock
milliseconds per frame of the refinement alone, on this machine, beside the tracking time of the same
frames in the same process. Flicker: the mean frame-to-frame luma change over the face (`face_flicker`)
of both coded clips beside the original's, since a per-frame search could make a clip shimmer.

Run ``python3 -m tools.refine_bench [CLIP] [--splits 0:72/72:120 48:120/0:48] [--iterations N]
[--quality Q] [--record FILE] [--png FILE]``; ``--png`` writes original | decoded tracked | decoded
refined for three test frames of the first split; the record (`codec.bench.records`) holds every figure,
which :func:`markdown` renders as the table in docs/results.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from codec.bench import records
from codec.encoder import DEFAULT_QUALITY
from codec.refine import DEFAULT_ITERATIONS
from tools.quant_sweep import add_clip_and_splits


def _scores(model, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray, values: np.ndarray,
            mean_texture: bool = False) -> dict[str, float]:
    """Mean face, head and full-frame PSNR (dB) over the frames with a face of the frames rendered
    (unquantised) from (pose, b_s) ``values``: SADM's texture, or the mean texture (b_g = 0)."""
    from codec.metrics import clip_scores
    from codec.parameters import render_parameters

    if mean_texture:
        values = np.hstack([values, np.zeros((len(values), model.texture.n_components))])
    rendered = render_parameters(model, values[found], texture=mean_texture)
    scores = clip_scores(frames[found], rendered, landmarks[found])
    return {key: float(scores[key].mean()) for key in ("face_psnr", "head_psnr", "full_psnr")}


#: Test frames (indices into the first split's test range) shown by ``--png``.
FIGURE_FRAMES = (10, 25, 40)


def comparison_figure(original: np.ndarray, tracked: np.ndarray, refined: np.ndarray, indices: tuple[int, ...],
                      path: str) -> None:
    """PNG: one row per frame index, original | decoded from tracked | decoded from refined, 2x."""
    import cv2

    from codec.video import write_png

    rows = []
    for index in (i for i in indices if i < len(original)):
        tiles = []
        for label, frames in (("original", original), ("tracked", tracked), ("refined", refined)):
            tile = cv2.resize(frames[index], None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
            cv2.putText(tile, f"{label} {index}", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (235, 128, 128), 2,
                        cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
    write_png(path, np.vstack(rows))


def face_flicker(frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray) -> float:
    """Mean absolute frame-to-frame luma change (8-bit levels) over the face hull of the later frame,
    for consecutive frames that both have a face: how much a clip moves, or flickers."""
    from codec.metrics import hull_mask

    changes = [np.abs(frames[i, ..., 0].astype(np.float64) - frames[i - 1, ..., 0])[
        hull_mask(landmarks[i], frames.shape[1:3])].mean() for i in range(1, len(frames)) if found[i] and found[i - 1]]
    return float(np.mean(changes)) if changes else float("nan")


def measure_split(path: str, train_range: str, test_range: str, iterations: int, quality: int) -> dict:
    """Every figure of one split (see the module docstring); ``frames`` holds the test frames and
    both decoded clips, for the figure."""
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.model.face_model import TrainConfig, train
    from codec.parameters import render_parameters
    from codec.refine import refine_clip
    from codec.synthesis import track_clip
    from codec.video import read_video
    from codec.wire import WireModel

    clip = read_video(path, train_range)
    tracked = track_clip(clip.frames, float(clip.fps))
    trained, _, _ = train(clip.frames, tracked.landmarks, clip.fps, TrainConfig(), meta={"frames": train_range})
    wire = WireModel.for_stream(trained, False)
    model = wire.model
    test = read_video(path, test_range)
    started = time.perf_counter()
    seen = track_clip(test.frames, float(test.fps), model=model)
    track_ms = 1000 * (time.perf_counter() - started) / len(test.frames)
    frames, landmarks, found = test.frames, seen.landmarks, seen.found
    tracked_values = analyse_frames(model, frames, landmarks, found, texture=False)
    started = time.perf_counter()
    refined_values = refine_clip(model, frames, landmarks, found, tracked_values, iterations=iterations)
    refine_ms = 1000 * (time.perf_counter() - started) / len(frames)
    zeros = np.zeros(model.texture.n_components)
    refined_mean = refine_clip(model, frames, landmarks, found, tracked_values, iterations=iterations,
                               texture_params=zeros)
    out: dict = {"track_ms_per_frame": track_ms, "refine_ms_per_frame": refine_ms,
                 "original_flicker": face_flicker(frames, landmarks, found)}
    for label, values in (("tracked", tracked_values), ("refined", refined_values)):
        row = _scores(model, frames, landmarks, found, values)
        data, encoded, _ = encode_parameters(wire, values, EncoderSettings(quality=quality), test.fps)
        decoded = render_parameters(model, encoded.reconstruction, False)
        row["coded_face_psnr"] = float(clip_scores(frames[found], decoded[found], landmarks[found])["face_psnr"].mean())
        row["bits_per_frame"] = 8 * len(data) / len(frames)
        row["coded_flicker"] = face_flicker(decoded, landmarks, found)
        out[label] = row
        out.setdefault("frames", {"original": frames})[label] = decoded
    out["mean texture, tracked"] = _scores(model, frames, landmarks, found, tracked_values, mean_texture=True)
    out["mean texture, refined"] = _scores(model, frames, landmarks, found, refined_mean, mean_texture=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.refine_bench", description=__doc__.splitlines()[0])
    add_clip_and_splits(parser)
    parser.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS,
                        help=f"search iterations per frame (default {DEFAULT_ITERATIONS}, as sadm encode --refine)")
    parser.add_argument("--quality", type=int, default=DEFAULT_QUALITY,
                        help=f"coding quality (default {DEFAULT_QUALITY})")
    records.add_record_option(parser, json_alias=True)
    parser.add_argument("--png", help="also write original | tracked | refined frames of the first split here")
    args = parser.parse_args(argv)
    if args.iterations < 1 or not 0 <= args.quality <= 100:
        parser.error("--iterations must be >= 1 and --quality in 0..100")
    from codec.errors import SadmError
    from codec.video import carphone_path

    started = time.perf_counter()
    try:
        path = args.clip or carphone_path()
        results = {f"{a}/{b}": measure_split(path, a, b, args.iterations, args.quality) for a, b in args.splits}
    except SadmError as exc:
        sys.stderr.write(f"refine_bench: error: {exc}\n")
        return 1
    print(f"# encoder-side refinement on {os.path.basename(path)} ({args.iterations} iterations/frame, coded at "
          f"quality {args.quality}): luma PSNR dB")
    for split, r in results.items():
        print(f"train {split.replace('/', ' / test ')}:")
        print(f"  {'':24s} {'face':>6s} {'head':>6s} {'full':>6s}   {'coded: bits/frame':>17s} {'face':>6s}")
        for label in ("tracked", "refined"):
            row = r[label]
            print(f"  {'SADM, ' + label:24s} {row['face_psnr']:6.2f} {row['head_psnr']:6.2f} {row['full_psnr']:6.2f}"
                  f"   {row['bits_per_frame']:17.1f} {row['coded_face_psnr']:6.2f}")
        for label in ("tracked", "refined"):
            row = r[f"mean texture, {label}"]
            print(f"  {'mean texture, ' + label:24s} {row['face_psnr']:6.2f} {row['head_psnr']:6.2f} "
                  f"{row['full_psnr']:6.2f}")
        gain_tracked = r["tracked"]["face_psnr"] - r["mean texture, tracked"]["face_psnr"]
        gain_refined = r["refined"]["face_psnr"] - r["mean texture, refined"]["face_psnr"]
        print(f"  SADM gain over the mean texture: {gain_tracked:+.2f} dB tracked, {gain_refined:+.2f} dB both refined")
        print(f"  face frame-to-frame luma change, coded: tracked {r['tracked']['coded_flicker']:.2f}, refined "
              f"{r['refined']['coded_flicker']:.2f}, original {r['original_flicker']:.2f} levels")
        print(f"  encoder time: refinement {r['refine_ms_per_frame']:.0f} ms/frame, tracking "
              f"{r['track_ms_per_frame']:.1f} ms/frame ({r['refine_ms_per_frame'] / r['track_ms_per_frame']:.0f}x)")
    print(f"{time.perf_counter() - started:.0f} s")
    first = results[next(iter(results))].get("frames")
    if args.png and first:
        comparison_figure(first["original"], first["tracked"], first["refined"], FIGURE_FRAMES, args.png)
        print(f"wrote {args.png}")
    records.save(args.record, "refine_bench", {
        "clip": os.path.basename(path), "iterations": args.iterations, "quality": args.quality,
        "splits": {split: {k: v for k, v in r.items() if k != "frames"} for split, r in results.items()}}, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as a table: unquantised and coded face dB (head dB), gains, flicker and encoder time."""
    f = record["figures"]
    splits = f["splits"]
    names = list(splits)

    def row(label: str, cell) -> str:
        return f"| {label} | " + " | ".join(cell(splits[s]) for s in names) + " |"

    def gain(r: dict, which: str) -> float:
        return r[which]["face_psnr"] - r[f"mean texture, {which}"]["face_psnr"]

    q = f["quality"]
    lines = ["| face dB (head dB) | " + " | ".join(f"train {s.replace('/', ' / test ')}" for s in names) + " |",
             "|---" + "|---" * len(names) + "|",
             row("SADM, tracked", lambda r: f"{r['tracked']['face_psnr']:.2f} ({r['tracked']['head_psnr']:.2f})"),
             row("SADM, refined", lambda r: f"**{r['refined']['face_psnr']:.2f}** ({r['refined']['head_psnr']:.2f})"),
             row("mean texture, tracked / refined", lambda r: f"{r['mean texture, tracked']['face_psnr']:.2f} / "
                 f"{r['mean texture, refined']['face_psnr']:.2f}"),
             row("SADM gain over the mean texture, tracked / both refined",
                 lambda r: f"{gain(r, 'tracked'):+.2f} / **{gain(r, 'refined'):+.2f}**"),
             row(f"coded at quality {q}, tracked: bits/frame, decoded face dB",
                 lambda r: f"{r['tracked']['bits_per_frame']:.1f}, {r['tracked']['coded_face_psnr']:.2f}"),
             row(f"coded at quality {q}, refined: bits/frame, decoded face dB",
                 lambda r: f"{r['refined']['bits_per_frame']:.1f}, **{r['refined']['coded_face_psnr']:.2f}**"),
             row("face frame-to-frame luma change, coded: tracked / refined / original (levels)",
                 lambda r: f"{r['tracked']['coded_flicker']:.2f} / {r['refined']['coded_flicker']:.2f} / "
                 f"{r['original_flicker']:.2f}"),
             row("encoder time, refinement / tracking (ms/frame)",
                 lambda r: f"{r['refine_ms_per_frame']:.0f} / {r['track_ms_per_frame']:.1f}"),
             "", f"{f['clip']}, {f['iterations']} iterations a frame."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
