"""Full-frame and face PSNR with and without the camera-motion layer, on held-out frames of two clips.

Why: the decoder draws the scenery from the model's plate; when the camera drifts (a handheld
webcam) the plate stays where the training frames had it and the whole background is off by a few
pixels, which costs full-frame PSNR though the face is right. The camera-motion layer
(`codec.motion`, `sadm encode --camera-motion`) estimates the plate-to-frame affine per frame and
codes it in the stream's BACKGROUND layer with a translation of the body region (the shoulders,
`codec.motion.body`); the decoder moves the plate with both. This codes each
clip's held-out frames without and with the layer (`codec.encoder.encode_parameters`), decodes both
as a receiver does (`codec.decoder.decode_bytes`) and scores them against the original frames:
face-hull luma PSNR (mean and 5th percentile over the frames with a face), head (1.6x hull) and
full-frame luma PSNR (dB, `codec.metrics.clip_scores`), kbit/s of the whole stream (model
excluded) and the layer's bits per frame (item framing and payload).

Clips (model trained with `sadm train`'s defaults on the first frames, tested on the rest):
carphone, train 0:72 / test 72:120, and /work/shared/data/single_face.mp4 (handheld), train 0:43 /
test 43:72 (skipped where absent).

Run ``python3 -m tools.camera_motion_bench [--frames-png docs/figures/camera_motion.png]
[--record FILE]``: it prints one table per clip and writes, per clip, one held-out frame as
original | without the layer | with it, over the same three as absolute luma error (x4).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from codec.bench import records
from tools.appearance_rd import CLIPS, ClipSpec, three_panel, write_frames

ERROR_GAIN = 4
"""The error panels show |decoded - original| luma times this (grey levels)."""


def measure_clip(spec: ClipSpec, progress=None) -> tuple[dict, list[np.ndarray]]:
    """The clip's two rows (without, with the layer) and its side-by-side panels (YCrCb)."""
    from bitstream.layout import BACKGROUND
    from bitstream.pipeline import decode_stream
    from codec.decoder import decode_bytes, iter_frames
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.model.face_model import TrainConfig, train
    from codec.motion.clip import motion_layers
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
    settings = EncoderSettings()
    started = time.perf_counter()
    layers, report = motion_layers(wire.model, frames, values, settings, clip.fps)
    estimate_ms = 1000.0 * (time.perf_counter() - started) / n
    rows, decoded = [], []
    for label, extra in (("without", None), ("camera motion", layers)):
        data, encoded, _ = encode_parameters(wire, values, settings, clip.fps, layers=extra)
        started = time.perf_counter()
        rebuilt = np.stack(list(iter_frames(decode_bytes(data, wire=wire))))
        decode_fps = n / (time.perf_counter() - started)
        scores = clip_scores(frames[found], rebuilt[found], points[found])
        face = scores["face_psnr"]
        layer_bits = decode_stream(data).account.layer_bits_per_frame().get(BACKGROUND, {})
        rows.append({"row": label, "kbps": 8.0 * (len(data) - encoded.account.model_bytes) * fps / n / 1000.0,
                     "face_psnr": float(face.mean()), "face_p5": float(np.percentile(face, 5.0)),
                     "head_psnr": float(scores["head_psnr"].mean()), "full_psnr": float(scores["full_psnr"].mean()),
                     "layer_framing_bits": float(layer_bits.get("framing", 0.0)),
                     "layer_payload_bits": float(layer_bits.get("payload", 0.0)), "decode_fps": decode_fps})
        decoded.append(rebuilt)
        if progress:
            progress(f"{spec.label}: {label}: full {rows[-1]['full_psnr']:.2f} dB, face {rows[-1]['face_psnr']:.2f} dB")
    shown = int(np.flatnonzero(found)[-1])  # the last frame: the camera has drifted furthest from training
    panels = [three_panel(frames[shown], decoded[0][shown], decoded[1][shown],
                          ("original", "without", "camera motion")),
              three_panel(*(error_image(frames[shown], d[shown]) for d in (frames, *decoded)),
                          ("", f"|error| x{ERROR_GAIN}", f"|error| x{ERROR_GAIN}"))]
    result = {"clip": os.path.basename(path), "train": f"{spec.train.start}:{spec.train.stop}",
              "test": f"{spec.test.start}:{spec.test.stop}", "fps": fps, "frames": n,
              "frames_with_face": int(np.count_nonzero(found)), "estimated": report.estimated,
              "body_estimated": report.body_estimated,
              "estimate_ms_per_frame": estimate_ms, "side_frame": spec.test.start + shown, "rows": rows,
              "notices": report.notices}
    return result, panels


def error_image(original: np.ndarray, decoded: np.ndarray) -> np.ndarray:
    """|decoded - original| luma times `ERROR_GAIN` as a grey YCrCb frame."""
    error = np.abs(decoded[..., 0].astype(np.int16) - original[..., 0]) * ERROR_GAIN
    out = np.full_like(original, 128)
    out[..., 0] = np.clip(error, 0, 255)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.camera_motion_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--frames-png", default="docs/figures/camera_motion.png",
                        help="side-by-side PNG to write (original | without | with, and their errors)")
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
            clips[spec.label], shown = measure_clip(spec, progress=lambda text: print(text, file=sys.stderr,
                                                                                      flush=True))
            panels.extend(shown)
    except SadmError as exc:
        sys.stderr.write(f"camera_motion_bench: error: {exc}\n")
        return 1
    figures = {"clips": clips, "seconds": time.perf_counter() - started}
    print(markdown({"figures": figures}), end="")
    write_frames(args.frames_png, panels)
    print(f"wrote {args.frames_png}; {figures['seconds']:.0f} s")
    records.save(args.record, "camera_motion_bench", figures, argv)
    return 0


HEADER = ("| row | kbit/s | face dB | face dB, 5th pct | head dB | full dB | layer bits/frame (framing + payload) "
          "| decode frames/s |",
          "|---|---|---|---|---|---|---|---|")


def markdown(record: dict) -> str:
    """The record as one table per clip: without the layer, then with it."""
    f = record["figures"]
    out = []
    for label, result in f["clips"].items():
        out.append(f"### {label} ({result['clip']}): train {result['train']}, test {result['test']} "
                   f"({result['frames']} frames; camera motion estimated on {result['estimated']}, the body's "
                   f"shift on {result.get('body_estimated', 0)}, {result['estimate_ms_per_frame']:.0f} ms a frame)")
        out.append("")
        out.extend(HEADER)
        for r in result["rows"]:
            bits = r["layer_framing_bits"] + r["layer_payload_bits"]
            layer = f"{bits:.1f} ({r['layer_framing_bits']:.1f} + {r['layer_payload_bits']:.1f})" if bits else "-"
            out.append(f"| {r['row']} | {r['kbps']:.2f} | {r['face_psnr']:.2f} | {r['face_p5']:.2f} | "
                       f"{r['head_psnr']:.2f} | {r['full_psnr']:.2f} | {layer} | {r['decode_fps']:.0f} |")
        out.append("")
    out.append("Luma PSNR in dB over the face hull of the tracked landmarks (mean and 5th percentile over the "
               "frames with a face), the 1.6x head hull and the full frame; kbit/s of the whole stream without the "
               "model; decode frames/s rendered by one process on the loaded machine"
               + (f"; {f['seconds']:.0f} s." if "seconds" in f else "."))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
