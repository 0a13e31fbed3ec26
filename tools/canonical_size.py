"""What the canonical texture frame's size costs: held-out face PSNR and model bytes per size.

Run ``python3 -m tools.canonical_size`` (about 10 minutes on 2 cores; ``--sizes`` picks the
inter-ocular distances, ``--record FILE`` writes a `codec.bench.records` record). For each clip and
each canonical inter-ocular distance (texture pixels between the eye centres of the mean shape;
``camera``: the texture sampled at the camera's own scale, the layout before issue 16) it trains
the default model on the training frames, compacts it (what a receiver is sent) and scores the
compact model on the held-out frames from the tracked landmarks:

``before`` is the camera's scale with the compact settings of the main branch before issue 16
(every basis pixel, texture step 2, mean step 1, images at full size): today's model, the figure
the canonical frame must not fall below.

* SADM - face PSNR (luma, face hull) of the texture SADM predicts from the shape (`sadm synth`'s
  measure; from dlib's points as tracked, so below `sadm demo`'s fitted-landmark figure);
* true b_g - the frame's own texture projected on the basis (what texture updating and the
  appearance layer can reach);
* own - the frame's own texture pasted without the PCA: the ceiling the canonical grid's
  resolution sets by itself;
* frame - SADM's whole-frame PSNR (the background: the plate and the neutral frame's head, which the
  compact form stores at a bounded resolution);
* bytes - the compact model, its texture part (basis and mean), and the float ``.npz``.

Clips: carphone (176x144) 0:72 / 72:120; ``single_face.mp4`` beside the project root (640x360)
0:43 / 43:72, and the same upscaled to 1280x720 (bicubic; landmarks tracked at 640x360 and scaled,
so only the resolution differs). A clip that is absent is skipped.
"""

from __future__ import annotations

import argparse
import io
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from codec.metrics import frame_scores
from codec.model.compact import CompactConfig, from_compact_bytes, section_sizes, to_compact_bytes
from codec.model.compact_format import MAX_FRAME_SIDE
from codec.model.face_model import FaceModel, TrainConfig, train
from codec.model.texture import CANONICAL_IOD_PX
from codec.synthesis import track_clip
from codec.video import carphone_path, read_video

SINGLE_FACE = Path(__file__).resolve().parents[2] / "shared" / "data" / "single_face.mp4"
#: Canonical inter-ocular distances tried by default, texture pixels (None: the camera's scale).
SIZES: tuple[float | None, ...] = (None, 32.0, 48.0, 64.0, 80.0)
#: The compact settings before issue 16 (every basis pixel, finer steps, images at full size), for
#: the ``before`` row: the camera's scale coded as the main branch coded it (and no budget).
BEFORE = CompactConfig(basis_levels=0, texture_step=2.0, mean_step=1.0, image_side=MAX_FRAME_SIDE, max_bytes=None)
#: The budget the compact model must stay within at every resolution (issue 16), bytes.
BUDGET_BYTES = 64_000


@dataclass
class Clip:
    name: str
    frames: np.ndarray  # (N, H, W, 3) YCrCb
    landmarks: np.ndarray  # (N, 68, 2) pixels
    found: np.ndarray
    fps: object
    train: slice
    test: slice


def load_clips() -> list[Clip]:
    """carphone, single_face and single_face at 1280x720 (when the file is there)."""
    clip = read_video(carphone_path())
    tracked = track_clip(clip.frames[:120], float(clip.fps))
    clips = [Clip("carphone 176x144", clip.frames[:120], tracked.landmarks, tracked.found, clip.fps,
                  slice(0, 72), slice(72, 120))]
    if not SINGLE_FACE.is_file():
        print(f"({SINGLE_FACE} not found: only carphone)")
        return clips
    clip = read_video(SINGLE_FACE)
    frames = clip.frames[:72]
    tracked = track_clip(frames, float(clip.fps))
    h, w = frames.shape[1:3]
    clips.append(Clip(f"single_face {w}x{h}", frames, tracked.landmarks, tracked.found, clip.fps,
                      slice(0, 43), slice(43, 72)))
    big = np.stack([cv2.resize(f, (2 * w, 2 * h), interpolation=cv2.INTER_CUBIC) for f in frames])
    # Pixel centres: x at 640 sits at 2x + 0.5 at 1280.
    clips.append(Clip(f"single_face {2 * w}x{2 * h} (upscaled)", big, 2.0 * tracked.landmarks + 0.5,
                      tracked.found, clip.fps, slice(0, 43), slice(43, 72)))
    return clips


def score(model: FaceModel, clip: Clip) -> dict[str, float]:
    """Mean held-out face PSNR (dB) of SADM, the true b_g and the own texture (see the docstring)."""
    rows: dict[str, list[float]] = {"sadm": [], "true": [], "own": [], "frame": []}
    for index in range(clip.test.start, clip.test.stop):
        if not clip.found[index]:
            continue
        frame, points = clip.frames[index], clip.landmarks[index]
        pose, b_s = model.analyse(points)
        own = model.texture.space.sample(frame, model.face_points(pose, b_s))
        renders = {"sadm": model.render(pose, b_s), "true": model.render(pose, b_s, model.texture.pca.project(own)),
                   "own": model.render(pose, b_s, texture_vector=own)}
        for name, image in renders.items():
            scores = frame_scores(frame, image, points)
            rows[name].append(scores["face_psnr"])
            if name == "sadm":
                rows["frame"].append(scores["full_psnr"])
    return {name: float(np.mean(values)) for name, values in rows.items()}


def measure(clip: Clip, iod: float | None, before: bool = False) -> dict:
    started = time.perf_counter()
    model, _, _ = train(clip.frames[clip.train], clip.landmarks[clip.train], clip.fps, TrainConfig(canonical_iod=iod))
    train_s = time.perf_counter() - started
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **model.to_arrays())
    blob = to_compact_bytes(model, BEFORE if before else None)
    sections = section_sizes(blob)
    layout = model.texture.space.layout
    row = {"iod": iod, "before": before, "grid": [layout.width, layout.height], "samples": model.texture.space.size,
           "npz_bytes": buffer.tell(), "compact_bytes": len(blob),
           "texture_bytes": sections["tbasis"] + sections["tmean"],
           "image_bytes": sections["neutral"] + sections["plate"], "sections": sections, "train_s": train_s,
           **score(from_compact_bytes(blob), clip)}
    label = _label(row)
    print(f"{label:>7} {layout.width:>4}x{layout.height:<4} {row['samples']:>7,} {row['sadm']:7.2f} {row['true']:8.2f} "
          f"{row['own']:7.2f} {row['frame']:7.2f} {len(blob):9,} {row['texture_bytes']:9,} {row['image_bytes']:8,} "
          f"{row['npz_bytes']:11,} {train_s:6.1f}", flush=True)
    return row


def _label(row: dict) -> str:
    return "before" if row.get("before") else "camera" if row["iod"] is None else f"{row['iod']:g}"


def main(argv: list[str] | None = None) -> None:
    from codec.bench import records

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", default=None, metavar="IOD",
                        help="canonical inter-ocular distances in texture pixels, or 'camera' (default: "
                             + " ".join("camera" if s is None else f"{s:g}" for s in SIZES) + ")")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    sizes = SIZES if args.sizes is None else tuple(None if s == "camera" else float(s) for s in args.sizes)
    results = {}
    for clip in load_clips():
        print(f"\n== {clip.name}: train {clip.train.start}:{clip.train.stop}, test {clip.test.start}:{clip.test.stop}; "
              "face PSNR (dB, compact model, tracked landmarks) and bytes")
        print(f"{'IOD px':>7} {'grid':>9} {'samples':>7} {'SADM':>7} {'true b_g':>8} {'own':>7} {'frame':>7} "
              f"{'compact':>9} {'texture':>9} {'images':>8} {'.npz':>11} {'train s':>6}")
        results[clip.name] = [measure(clip, None, before=True)] + [measure(clip, iod) for iod in sizes]
    print(f"\n(default canonical inter-ocular distance: {CANONICAL_IOD_PX:g} px; budget {BUDGET_BYTES:,} B compact)")
    records.save(args.record, "canonical_size", {"clips": results, "default_iod": CANONICAL_IOD_PX,
                                                 "budget_bytes": BUDGET_BYTES}, argv)


def markdown(record: dict) -> str:
    """One table per clip: size, face PSNR (SADM, true b_g, own texture), bytes."""
    f = record["figures"]
    lines = []
    for name, rows in f["clips"].items():
        lines += [f"**{name}**", "", "| IOD, texture px | grid | SADM face dB | true b_g dB | own texture dB | "
                  "frame dB | compact B | texture B | images B | .npz B |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            label = _label(r)
            if r["iod"] == f["default_iod"]:
                label += " (default)"
            lines.append(f"| {label} | {r['grid'][0]}x{r['grid'][1]} | {r['sadm']:.2f} | {r['true']:.2f} | "
                         f"{r['own']:.2f} | {r['frame']:.2f} | {r['compact_bytes']} | {r['texture_bytes']} | "
                         f"{r['image_bytes']} | {r['npz_bytes']} |")
        lines.append("")
    lines.append(f"Compact budget {f['budget_bytes']} bytes. Face PSNR of the compact model on held-out frames "
                 "from the tracked landmarks.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
