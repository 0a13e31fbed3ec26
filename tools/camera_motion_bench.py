"""Full-frame and face PSNR with the whole-picture layers (camera motion, surround), on held-out frames of two clips.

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

The same frames are also coded with the surround layer (`codec.surround`, ``sadm encode
--surround``) at the ``--quality`` values `SURROUND_QUALITIES`, one on each rung of its ladder
(`codec.surround.LADDER`: picture size, VP9 quality and period): the body, hair and scenery as
low-rate VP9, with the model's face composited on it. The row after them is the camera motion
with its refresh (`codec.motion.refresh`: coded boxes where the scene changes beyond the motion),
as ``sadm encode --camera-motion --refresh`` sends it (the "camera motion" row is without
``--refresh``). The last row is the stream ``sadm encode --whole-picture auto --refresh`` keeps at
the default quality
(`codec.whole_picture.decide`: the camera motion with its refresh or the surround at
`SHOWN_QUALITY`, the lower D + lambda*R); its panel is marked "(auto)" in the
figure and the video.

Clips (model trained with `sadm train`'s defaults on the first frames, tested on the rest):
carphone, train 0:72 / test 72:120, and /work/shared/data/single_face.mp4 (handheld), train 0:43 /
test 43:72 (skipped where absent).

Run ``python3 -m tools.camera_motion_bench [--frames-png docs/figures/camera_motion.png]
[--video docs/figures/whole_picture.mp4] [--record FILE]``: it prints one table per clip and
writes, per clip, one held-out frame as original | without the layers | camera motion | surround
(at `SHOWN_QUALITY` and at `HIGHER_QUALITY`), over the same five as absolute luma error (x4), and the held-out
frames of each clip as a video of the same five panels, one clip after the other.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from codec.bench import records
from tools.appearance_rd import CLIPS, ClipSpec, labelled_row, write_frames

ERROR_GAIN = 4
"""The error panels show |decoded - original| luma times this (grey levels)."""
SURROUND_QUALITIES = (10, 25, 40, 55, 70, 80, 90, 100)
"""The ``--quality`` of each surround row: one on each rung of the layer's ladder."""
SHOWN_QUALITY = 55
"""The surround row shown in the panels and the video: the default quality's..."""
HIGHER_QUALITY = 80
"""... and one higher up the ladder (full size at carphone's, a picture every 4th frame)."""
VIDEO_WIDTH = 1280
"""The video's panels are shrunk (area) to at most this width in all."""


def measure_clip(spec: ClipSpec, progress=None) -> tuple[dict, list[np.ndarray], list[np.ndarray]]:
    """The clip's rows (without, with the camera motion, with the surround at each period), its
    side-by-side panels and its video's frames (YCrCb)."""
    from bitstream.layout import BACKGROUND, REFRESH, SURROUND
    from bitstream.pipeline import decode_stream
    from codec.decoder import decode_bytes, iter_frames
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.model.face_model import TrainConfig, train
    from codec.motion.clip import motion_layers, refresh_layers
    from codec.surround.clip import surround_layer
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video
    from codec.whole_picture import SURROUND as CHOSE_SURROUND
    from codec.whole_picture import decide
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
    variants = [("without", None), ("camera motion", layers)]
    for quality in SURROUND_QUALITIES:
        around = surround_layer(frames, np.ones(n, bool), quality, clip.fps, settings.frames_per_packet)
        variants.append((f"surround q{quality} ({around.fmt.width}x{around.fmt.height} crf {around.fmt.quality} "
                         f"every {around.period})", {SURROUND: around.items}))
    shown_items = variants[2 + SURROUND_QUALITIES.index(SHOWN_QUALITY)][1]
    refresh, _ = refresh_layers(wire.model, frames, values, layers, report, settings.quality, clip.fps,
                                cuts=tracked.shot_change[spec.test])
    with_refresh = {**layers, **refresh}  # what `sadm encode --camera-motion --refresh` sends
    variants.append(("camera motion + refresh", with_refresh))
    whole = decide(wire, values, settings, clip.fps, frames, np.ones(n, bool), motion=with_refresh,
                   motion_note=" ".join(report.notices), surround=shown_items, quality=settings.quality)
    variants.append((f"whole picture auto: {whole.chosen.name}", whole.chosen.layers))
    for label, extra in variants:
        data, encoded, _ = encode_parameters(wire, values, settings, clip.fps, layers=extra)
        started = time.perf_counter()
        rebuilt = np.stack(list(iter_frames(decode_bytes(data, wire=wire))))
        decode_fps = n / (time.perf_counter() - started)
        scores = clip_scores(frames[found], rebuilt[found], points[found])
        face = scores["face_psnr"]
        by_layer = decode_stream(data).account.layer_bits_per_frame()
        layer_bits = {part: sum(by_layer.get(layer, {}).get(part, 0.0) for layer in (BACKGROUND, SURROUND, REFRESH))
                      for part in ("framing", "payload")}
        rows.append({"row": label, "kbps": 8.0 * (len(data) - encoded.account.model_bytes) * fps / n / 1000.0,
                     "face_psnr": float(face.mean()), "face_p5": float(np.percentile(face, 5.0)),
                     "head_psnr": float(scores["head_psnr"].mean()), "full_psnr": float(scores["full_psnr"].mean()),
                     "layer_framing_bits": float(layer_bits.get("framing", 0.0)),
                     "layer_payload_bits": float(layer_bits.get("payload", 0.0)), "decode_fps": decode_fps})
        decoded.append(rebuilt)
        if progress:
            progress(f"{spec.label}: {label}: full {rows[-1]['full_psnr']:.2f} dB, face {rows[-1]['face_psnr']:.2f} dB")
    shown = int(np.flatnonzero(found)[-1])  # the last frame: the camera has drifted furthest from training
    chosen = [decoded[0], decoded[1], decoded[2 + SURROUND_QUALITIES.index(SHOWN_QUALITY)],
              decoded[2 + SURROUND_QUALITIES.index(HIGHER_QUALITY)]]
    auto = " (auto)"
    names = ("original", "without", "camera motion" + ("" if whole.chosen.name == CHOSE_SURROUND else auto),
             f"surround q{SHOWN_QUALITY}" + (auto if whole.chosen.name == CHOSE_SURROUND else ""),
             f"surround q{HIGHER_QUALITY}")
    panels = [labelled_row([frames[shown]] + [d[shown] for d in chosen], names),
              labelled_row([error_image(frames[shown], d[shown]) for d in (frames, *chosen)],
                           ("", *[f"|error| x{ERROR_GAIN}"] * 4))]
    video = [labelled_row([frames[t]] + [d[t] for d in chosen], names) for t in range(n)]
    result = {"clip": os.path.basename(path), "train": f"{spec.train.start}:{spec.train.stop}",
              "test": f"{spec.test.start}:{spec.test.stop}", "fps": fps, "frames": n,
              "frames_with_face": int(np.count_nonzero(found)), "estimated": report.estimated,
              "body_estimated": report.body_estimated, "controls": report.controls,
              "estimate_ms_per_frame": estimate_ms, "side_frame": spec.test.start + shown, "rows": rows,
              "notices": report.notices,
              "auto": {"chosen": whole.chosen.name, "lambda": whole.lam, "line": whole.line()}}
    return result, panels, video


def write_panel_video(path: str, clips: list[list[np.ndarray]], fps: float) -> None:
    """The clips' panel frames one clip after the other, each shrunk to at most `VIDEO_WIDTH`
    wide and padded to the widest, as one video (YCrCb frames; the container from the name)."""
    import cv2

    from codec.video import write_video

    sized = []
    for frames in clips:
        factor = min(1.0, VIDEO_WIDTH / frames[0].shape[1])
        sized.append([cv2.resize(f, None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA) if factor < 1 else f
                      for f in frames])
    width = max(f[0].shape[1] for f in sized) // 2 * 2
    height = max(f[0].shape[0] for f in sized) // 2 * 2
    out = []
    for frames in sized:
        for f in frames:
            canvas = np.zeros((height, width, 3), np.uint8)
            canvas[..., 1:] = 128
            h, w = min(height, f.shape[0]), min(width, f.shape[1])
            canvas[:h, :w] = f[:h, :w]
            out.append(canvas)
    write_video(path, out, fps)


def error_image(original: np.ndarray, decoded: np.ndarray) -> np.ndarray:
    """|decoded - original| luma times `ERROR_GAIN` as a grey YCrCb frame."""
    error = np.abs(decoded[..., 0].astype(np.int16) - original[..., 0]) * ERROR_GAIN
    out = np.full_like(original, 128)
    out[..., 0] = np.clip(error, 0, 255)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.camera_motion_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--frames-png", default="docs/figures/camera_motion.png",
                        help="side-by-side PNG to write (original | without | camera motion | surround, and "
                             "their errors)")
    parser.add_argument("--video", default="docs/figures/whole_picture.mp4",
                        help="side-by-side video of the held-out frames to write (the same five panels)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.errors import SadmError

    started = time.perf_counter()
    clips: dict[str, dict] = {}
    panels, video, fps = [], [], 30.0
    try:
        for spec in CLIPS:
            if spec.path and not os.path.exists(spec.path):
                print(f"sadm: {spec.label} skipped: {spec.path} not found", file=sys.stderr)
                continue
            clips[spec.label], shown, moving = measure_clip(spec, progress=lambda text: print(text, file=sys.stderr,
                                                                                              flush=True))
            panels.extend(shown)
            video.append(moving)
            fps = clips[spec.label]["fps"]
    except SadmError as exc:
        sys.stderr.write(f"camera_motion_bench: error: {exc}\n")
        return 1
    figures = {"clips": clips, "seconds": time.perf_counter() - started}
    print(markdown({"figures": figures}), end="")
    write_frames(args.frames_png, panels)
    write_panel_video(args.video, video, fps)
    print(f"wrote {args.frames_png} and {args.video}; {figures['seconds']:.0f} s")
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
                   f"({result['frames']} frames; camera motion estimated on {result['estimated']} of "
                   f"{result.get('controls', result['frames'])} control frames, the body's motion on "
                   f"{result.get('body_estimated', 0)}, {result['estimate_ms_per_frame']:.0f} ms a frame of the clip)")
        out.append("")
        out.extend(HEADER)
        for r in result["rows"]:
            bits = r["layer_framing_bits"] + r["layer_payload_bits"]
            layer = f"{bits:.1f} ({r['layer_framing_bits']:.1f} + {r['layer_payload_bits']:.1f})" if bits else "-"
            out.append(f"| {r['row']} | {r['kbps']:.2f} | {r['face_psnr']:.2f} | {r['face_p5']:.2f} | "
                       f"{r['head_psnr']:.2f} | {r['full_psnr']:.2f} | {layer} | {r['decode_fps']:.0f} |")
        if "auto" in result:
            out.append("")
            out.append(f"`sadm encode --whole-picture auto`: {result['auto']['line']}.")
        out.append("")
    out.append("Luma PSNR in dB over the face hull of the tracked landmarks (mean and 5th percentile over the "
               "frames with a face), the 1.6x head hull and the full frame; kbit/s of the whole stream without the "
               "model; decode frames/s rendered by one process on the loaded machine"
               + (f"; {f['seconds']:.0f} s." if "seconds" in f else "."))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
