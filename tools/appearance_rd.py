"""Rate against face PSNR of the appearance layer, beside SADM alone, on held-out frames of two clips.

Why: the appearance layer (`codec.appearance`) spends bits on texture corrections and innovations
that SADM's prediction from the shape cannot give; what it buys is a curve, not one point. This
codes the held-out frames of each clip with SADM alone (`codec.encoder.encode_parameters`) and with
the layer at a few target rates (`codec.appearance.clip.encode_with_appearance(rate_kbps=...)`),
decodes every stream as a receiver does (`codec.decoder.decode_bytes`) and scores it against the
original frames: face-hull luma PSNR (mean and 5th percentile over the frames with a tracked face)
and full-frame luma PSNR, in dB (`codec.metrics.frame_scores`).

Clips (the model trained with `sadm train`'s defaults on the first frames, tested on the rest; the
whole clip tracked once by `codec.synthesis.track_clip`): carphone, train 0:72 / test 72:120, and
/work/shared/data/single_face.mp4, train 0:43 / test 43:72. Rates are kbit/s of the whole stream
(header, packets, layer items, end marker; the model excluded), as `stream_kbps` counts them.

Run ``python3 -m tools.appearance_rd [--rates 2 4 8 16] [--plot docs/appearance_rd.png]
[--frames-png docs/appearance_frames.png] [--record FILE]``: it prints one table per clip, draws face
PSNR against kbit/s for both clips, and writes one held-out frame per clip as original | SADM alone |
layer at ``--frame-rate`` kbit/s. :func:`markdown` renders the record as the same tables.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codec.bench import records

SINGLE_FACE = str(Path(__file__).resolve().parents[2] / "shared" / "data" / "single_face.mp4")
"""The second development clip, beside the project root (skipped where it is absent)."""
DEFAULT_RATES = (2.0, 4.0, 8.0, 16.0)
SIDE_RATE = 4.0
"""The layer's rate (kbit/s) shown in the side-by-side frames."""
LOW_PERCENTILE = 5.0


@dataclass(frozen=True)
class ClipSpec:
    """One clip to measure: a label, its path (None: the bundled carphone) and its frame split."""

    label: str
    path: str | None
    train: slice
    test: slice


CLIPS = (ClipSpec("carphone", None, slice(0, 72), slice(72, 120)),
         ClipSpec("single_face", SINGLE_FACE, slice(0, 43), slice(43, 72)))


def score_frames(original: np.ndarray, decoded: np.ndarray, landmarks: np.ndarray,
                 found: np.ndarray) -> dict[str, float]:
    """Mean and 5th-percentile face PSNR over the frames with a face, and mean full-frame PSNR (dB)."""
    from codec.metrics import clip_scores

    scores = clip_scores(original, decoded, landmarks)
    face = scores["face_psnr"][np.asarray(found, bool)]
    return {"face_psnr": float(face.mean()), "face_p5": float(np.percentile(face, LOW_PERCENTILE)),
            "full_psnr": float(scores["full_psnr"].mean())}


def measure_clip(spec: ClipSpec, rates: list[float], side_rate: float,
                 progress=None) -> tuple[dict, np.ndarray]:
    """The clip's rows (SADM alone, then the layer at each rate) and its side-by-side frame (YCrCb)."""
    from codec.appearance.clip import encode_with_appearance, stream_kbps
    from codec.appearance.coding import AppearanceSettings
    from codec.decoder import decode_bytes, iter_frames
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.model.face_model import TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video
    from codec.wire import WireModel

    path = spec.path or carphone_path()
    clip = read_video(path)
    fps = float(clip.fps)
    tracked = track_clip(clip.frames, fps)
    model, _, _ = train(clip.frames[spec.train], tracked.landmarks[spec.train], clip.fps, TrainConfig(),
                        meta={"source": spec.label, "frames": f"{spec.train.start}:{spec.train.stop}"})
    wire = WireModel.of(model)
    frames, points, found = clip.frames[spec.test], tracked.landmarks[spec.test], tracked.found[spec.test]
    values = analyse_frames(wire.model, frames, points, found, texture=False)
    n = len(values)

    def decoded(data: bytes) -> np.ndarray:
        return np.stack(list(iter_frames(decode_bytes(data, wire=wire))))

    plain, encoded, _ = encode_parameters(wire, values, EncoderSettings(), clip.fps)
    sadm = decoded(plain)
    sadm_kbps = 8.0 * (len(plain) - encoded.account.model_bytes) * fps / n / 1000.0
    rows = [{"row": "SADM alone", "target_kbps": None, "kbps": sadm_kbps,
             **score_frames(frames, sadm, points, found)}]
    layered_side = None
    for target in rates:
        stream = encode_with_appearance(wire, values, EncoderSettings(), clip.fps, frames, found,
                                        AppearanceSettings(lam=1.0), rate_kbps=target,
                                        progress=(lambda text: progress(f"{spec.label}: {text}")) if progress else None)
        rebuilt = decoded(stream.data)
        counts = stream.report.counts()
        rows.append({"row": "layer", "target_kbps": target, "kbps": stream_kbps(stream, fps, n),
                     **score_frames(frames, rebuilt, points, found), "lambda": stream.lam,
                     "corrections": counts.get("correction", 0), "innovations": counts.get("innovation", 0),
                     "innovation_bytes": int(stream.report.bytes_by_part["innovations"])})
        if target == side_rate:
            layered_side = rebuilt
        if progress:
            progress(f"{spec.label}: target {target:g} -> {rows[-1]['kbps']:.2f} kbit/s, "
                     f"face {rows[-1]['face_psnr']:.2f} dB")
    if layered_side is None:
        stream = encode_with_appearance(wire, values, EncoderSettings(), clip.fps, frames, found,
                                        AppearanceSettings(lam=1.0), rate_kbps=side_rate)
        layered_side = decoded(stream.data)
    shown = int(np.flatnonzero(found)[len(np.flatnonzero(found)) // 2])
    panel = three_panel(frames[shown], sadm[shown], layered_side[shown],
                        ("original", "SADM alone", f"layer {side_rate:g} kbit/s"))
    result = {"clip": os.path.basename(path), "train": f"{spec.train.start}:{spec.train.stop}",
              "test": f"{spec.test.start}:{spec.test.stop}", "fps": fps, "frames": n,
              "frames_with_face": int(np.count_nonzero(found)), "side_frame": spec.test.start + shown, "rows": rows}
    return result, panel


def three_panel(original: np.ndarray, first: np.ndarray, second: np.ndarray,
                labels: tuple[str, str, str]) -> np.ndarray:
    """Three YCrCb frames side by side, each labelled at its bottom left."""
    return labelled_row([original, first, second], labels)


def labelled_row(images: list[np.ndarray], labels) -> np.ndarray:
    """YCrCb frames of one size side by side, each labelled at its bottom left."""
    import cv2

    panel = np.hstack(images)
    h, w = images[0].shape[:2]
    scale = max(0.3, w / 450)
    for i, text in enumerate(labels):
        cv2.putText(panel, text, (i * w + 3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (235, 128, 128), 1, cv2.LINE_AA)
    return panel


def write_plot(path: str, clips: dict[str, dict]) -> None:
    """Mean face PSNR (dB) against kbit/s: the layer's curve and SADM alone's point, per clip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for (label, result), colour in zip(clips.items(), ("tab:blue", "tab:orange", "tab:green"), strict=False):
        layer = [r for r in result["rows"] if r["row"] == "layer"]
        sadm = result["rows"][0]
        ax.plot([r["kbps"] for r in layer], [r["face_psnr"] for r in layer], "o-", color=colour,
                label=f"{label}: appearance layer")
        ax.plot([sadm["kbps"]], [sadm["face_psnr"]], "s", color=colour, markerfacecolor="none", markersize=9,
                label=f"{label}: SADM alone")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("stream rate, kbit/s (model excluded)")
    ax.set_ylabel("mean face luma PSNR, dB")
    ax.set_title("Appearance layer: held-out frames")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_frames(path: str, panels: list[np.ndarray]) -> None:
    """The clips' side-by-side panels stacked, narrower ones enlarged by a whole factor (nearest
    neighbour, so no pixel is invented) and padded black, as a BGR PNG."""
    import cv2

    from codec.video import ycc_to_bgr

    width = max(p.shape[1] for p in panels)
    bgr = []
    for p in panels:
        factor = max(1, width // p.shape[1])
        bgr.append(cv2.resize(ycc_to_bgr(p), None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST))
    padded = [np.pad(p, ((0, 4), (0, width - p.shape[1]), (0, 0))) for p in bgr]
    if not cv2.imwrite(path, np.vstack(padded)):
        raise OSError(f"could not write {path}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.appearance_rd", description=__doc__.splitlines()[0])
    parser.add_argument("--rates", nargs="+", type=float, default=list(DEFAULT_RATES),
                        help="the layer's target rates, kbit/s (default: 2 4 8 16)")
    parser.add_argument("--frame-rate", type=float, default=SIDE_RATE,
                        help=f"the layer's rate in the side-by-side frames, kbit/s (default {SIDE_RATE:g})")
    parser.add_argument("--plot", default="docs/figures/appearance_rd.png", help="face PSNR vs rate PNG to write")
    parser.add_argument("--frames-png", default="docs/figures/appearance_frames.png",
                        help="side-by-side PNG to write (original | SADM alone | layer)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.errors import SadmError

    started = time.perf_counter()
    clips: dict[str, dict] = {}
    panels = []
    try:
        for spec in CLIPS:
            if spec.path and not os.path.exists(spec.path):
                print(f"sadm: {spec.label} skipped: {spec.path} not found", file=sys.stderr)
                continue
            clips[spec.label], panel = measure_clip(spec, args.rates, args.frame_rate,
                                                    progress=lambda text: print(text, file=sys.stderr, flush=True))
            panels.append(panel)
    except SadmError as exc:
        sys.stderr.write(f"appearance_rd: error: {exc}\n")
        return 1
    figures = {"clips": clips, "frame_rate": args.frame_rate, "seconds": time.perf_counter() - started}
    print(markdown({"figures": figures}), end="")
    write_plot(args.plot, clips)
    write_frames(args.frames_png, panels)
    print(f"wrote {args.plot} and {args.frames_png}; {figures['seconds']:.0f} s")
    records.save(args.record, "appearance_rd", figures, argv)
    return 0


HEADER = ("| row | kbit/s | face dB | face dB, 5th pct | full dB | corrections | innovations | innovation bytes |",
          "|---|---|---|---|---|---|---|---|")


def markdown(record: dict) -> str:
    """The record as one table per clip: SADM alone, then the layer at each target rate."""
    f = record["figures"]
    out = []
    for label, result in f["clips"].items():
        out.append(f"### {label} ({result['clip']}): train {result['train']}, test {result['test']} "
                   f"({result['frames']} frames, {result['frames_with_face']} with a face)")
        out.append("")
        out.extend(HEADER)
        for r in result["rows"]:
            if r["row"] == "layer":
                name = f"layer @ {r['target_kbps']:g} kbit/s"
                extra = f"{r['corrections']} | {r['innovations']} | {r['innovation_bytes']}"
            else:
                name, extra = r["row"], "- | - | -"
            out.append(f"| {name} | {r['kbps']:.2f} | {r['face_psnr']:.2f} | {r['face_p5']:.2f} | "
                       f"{r['full_psnr']:.2f} | {extra} |")
        out.append("")
    out.append("Luma PSNR in dB over the face hull of the tracked landmarks (mean and 5th percentile over the "
               "frames with a face) and the full frame; kbit/s of the whole stream without the model. "
               f"Side-by-side frames: layer at {f['frame_rate']:g} kbit/s"
               + (f"; {f['seconds']:.0f} s." if "seconds" in f else "."))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
