"""The background refresh on held-out frames with a real change in the scene: without and with it.

Why: the camera-motion layer (`codec.motion`) warps the trained plate and never refreshes it, so
what changes in the scenery stays wrong; the refresh (`codec.motion.refresh`, ``--camera-motion
--refresh``) sends coded boxes of it. Our clips hold no walk-by, so the test clips are
made from real frames: single_face's held-out frames (43:72, the model trained on 0:43) with

* **walk-by**: a real picture (carphone frame 90, its man and car, shrunk to 1/5 of the frame's
  width) sliding right to left across the door behind him over frames 47:62, then gone;
* **light**: the background dimmed to 80 % luma from frame 55 on (outside the person: his head
  band and the body region, `codec.motion.body`, dilated and feathered);
* **object**: a real picture (carphone frame 20, shrunk likewise) that appears on the wall left
  of him at frame 50 and stays, fixed in the scene (moved with the camera's motion as estimated on
  the unmodified clip);

and the unmodified clips (single_face 43:72, carphone 72:120), where nothing must get worse.
Each clip's frames are tracked and coded with the camera motion (`codec.motion.clip`), without
and with the refresh, decoded as a receiver does (`codec.decoder`), and scored against the clip:
face-hull, head (1.6x hull) and full-frame luma PSNR (dB, mean over the frames with a face) and
kbit/s of the whole stream (model excluded), with the refresh layer's share.

Run ``python3 -m tools.refresh_bench [--png docs/figures/refresh.png] [--record FILE]``; the PNG
shows one frame of each made clip as source | without | with the refresh.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import cv2
import numpy as np

from codec.bench import records
from tools.appearance_rd import SINGLE_FACE, labelled_row, write_frames

TRAIN, TEST = slice(0, 43), slice(43, 72)
WALK = (47, 62)
"""Frames (source numbering, half-open) the walk-by patch crosses the door in."""
LIGHT_FROM = 55
"""The background is dimmed from this frame on ..."""
LIGHT_GAIN = 0.8
"""... to this share of its luma."""
OBJECT_FROM = 50
"""The object appears at this frame and stays."""
PATCH_WIDTH_SHARE = 0.2
"""The pasted pictures are this share of the frame's width."""
SHOWN = {"walk-by": 54, "light": 64, "object": 66}
"""The frame of each made clip in the PNG."""


def carphone_picture(index: int, width: int) -> np.ndarray:
    """Carphone's frame ``index`` (YCrCb) shrunk to ``width`` pixels wide (area)."""
    from codec.video import carphone_path, read_video

    frame = read_video(carphone_path(), f"{index}:{index + 1}").frames[0]
    height = round(width * frame.shape[0] / frame.shape[1])
    return cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)


def person_mask(model, values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """float32 (H, W): 1 on the person (the head band dilated 16 px, the body region), feathered."""
    from codec.model.compose import band_cover
    from codec.model.shape import apply_pose
    from codec.motion.body import body_weight
    from codec.parameters import ParameterLayout

    layout = ParameterLayout.of(model)
    band = apply_pose(model.frame_mesh.band_reference, values[layout.pose])
    person = band_cover(band, shape, 16).astype(np.float32)
    person = np.maximum(person, (body_weight(model) > 0.05).astype(np.float32))
    return cv2.GaussianBlur(person, (0, 0), 4.0)


def paste(frame: np.ndarray, picture: np.ndarray, x: int, y: int) -> np.ndarray:
    """``frame`` with ``picture`` over it at (x, y), cut to the frame."""
    out = frame.copy()
    h, w = picture.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, frame.shape[1]), min(y + h, frame.shape[0])
    if x1 > x0 and y1 > y0:
        out[y0:y1, x0:x1] = picture[y0 - y:y1 - y, x0 - x:x1 - x]
    return out


def made_clips(frames: np.ndarray, model, values: np.ndarray, affines: list) -> dict[str, np.ndarray]:
    """The three made clips of the module docstring from single_face's frames (all 72: ``values``
    and ``affines`` (plate-to-frame, None where not estimated) are per frame)."""
    height, width = frames.shape[1:3]
    size = round(PATCH_WIDTH_SHARE * width)
    walker, thing = carphone_picture(90, size), carphone_picture(20, size)
    walk, light, obj = frames.copy(), frames.copy(), frames.copy()
    start, stop = WALK
    for t in range(start, stop):  # from just past the right edge to the door's left half
        x = round(width - (t - start + 1) * (width * 0.45) / (stop - start))
        walk[t] = paste(frames[t], walker, x, round(0.08 * height))
    for t in range(LIGHT_FROM, len(frames)):
        keep = person_mask(model, values[t], (height, width))
        gain = (LIGHT_GAIN + (1.0 - LIGHT_GAIN) * keep)
        luma = frames[t][..., 0].astype(np.float32) * gain
        light[t][..., 0] = np.clip(np.rint(luma), 0, 255).astype(np.uint8)
    layer = np.zeros((height, width, 3), np.uint8)
    layer[:thing.shape[0], :thing.shape[1]] = thing
    mask = np.zeros((height, width), np.float32)
    mask[:thing.shape[0], :thing.shape[1]] = 1.0
    at = np.array([[1.0, 0.0, 0.02 * width], [0.0, 1.0, 0.45 * height]])  # on the wall left of him
    for t in range(OBJECT_FROM, len(frames)):
        move = at if affines[t] is None else _compose(affines[t], at)
        placed = cv2.warpAffine(layer, move, (width, height), flags=cv2.INTER_LINEAR)
        alpha = cv2.warpAffine(mask, move, (width, height), flags=cv2.INTER_LINEAR)[..., None]
        obj[t] = np.clip(np.rint(alpha * placed + (1.0 - alpha) * frames[t]), 0, 255).astype(np.uint8)
    return {"walk-by": walk, "light": light, "object": obj}


def _compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The (2, 3) affine ``outer`` after ``inner``."""
    full = lambda a: np.vstack([a, [0.0, 0.0, 1.0]])  # noqa: E731
    return (full(outer) @ full(inner))[:2]


def code_clip(wire, frames: np.ndarray, fps, quality: int) -> tuple[dict, dict]:
    """The clip tracked and coded with the camera motion, without and with the refresh: per variant
    its scores, and the decoded frames."""
    from bitstream.layout import REFRESH
    from bitstream.pipeline import decode_stream
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.motion.clip import motion_layers, refresh_layers
    from codec.synthesis import track_clip

    tracked = track_clip(frames, float(fps), model=wire.model)
    values = analyse_frames(wire.model, frames, tracked.landmarks, tracked.found, texture=False)
    settings = EncoderSettings(quality=quality)
    motion, report = motion_layers(wire.model, frames, values, settings, fps)
    started = time.perf_counter()
    refresh, sent = refresh_layers(wire.model, frames, values, motion, report, quality, fps,
                                   cuts=tracked.shot_change)
    refresh_ms = 1000.0 * (time.perf_counter() - started) / len(frames)
    rows, decoded = {}, {}
    n, found = len(frames), tracked.found
    for label, layers in (("without", motion), ("with refresh", {**motion, **refresh})):
        data, encoded, _ = encode_parameters(wire, values, settings, fps, layers=layers)
        rebuilt = render_clip(decode_bytes(data, wire=wire), strict=True)
        scores = clip_scores(frames[found], rebuilt[found], tracked.landmarks[found])
        bits = decode_stream(data).account.layer_bits_per_frame().get(REFRESH, {})
        rows[label] = {"kbps": 8.0 * (len(data) - encoded.account.model_bytes) * float(fps) / n / 1000.0,
                       "refresh_kbps": (bits.get("framing", 0.0) + bits.get("payload", 0.0)) * float(fps) / 1000.0,
                       "face_psnr": float(scores["face_psnr"].mean()), "head_psnr": float(scores["head_psnr"].mean()),
                       "full_psnr": float(scores["full_psnr"].mean())}
        decoded[label] = rebuilt
    rows["with refresh"].update({"persistent": sent.persistent, "runs": sent.runs,
                                 "detected": sent.detected, "boxes": sent.boxes,
                                 "ms_per_frame": refresh_ms})
    return rows, decoded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.refresh_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--png", default="docs/figures/refresh.png",
                        help="side-by-side PNG to write (source | without | with the refresh, per made clip)")
    parser.add_argument("--qualities", type=int, nargs="+", default=[55, 10],
                        help="the --quality of each pair of rows (parameters, refresh knob and lambda alike)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.encoder import analyse_frames
    from codec.model.face_model import TrainConfig, train
    from codec.motion.clip import estimate_clip
    from codec.motion.coding import displacements_to_affine
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video
    from codec.wire import WireModel

    if not os.path.exists(SINGLE_FACE):
        print(f"refresh_bench: error: {SINGLE_FACE} not found", file=sys.stderr)
        return 1
    started = time.perf_counter()
    clips, panels = {}, []
    for name, path, train_range, test_range in (("single_face", SINGLE_FACE, TRAIN, TEST),
                                                ("carphone", carphone_path(), slice(0, 72), slice(72, 120))):
        clip = read_video(path)
        tracked = track_clip(clip.frames, float(clip.fps))
        model, _, _ = train(clip.frames[train_range], tracked.landmarks[train_range], clip.fps, TrainConfig(),
                            meta={"source": name, "frames": f"{train_range.start}:{train_range.stop}"})
        wire = WireModel.of(model)
        tests = {"unmodified": clip.frames[test_range]}
        if name == "single_face":
            values = analyse_frames(wire.model, clip.frames, tracked.landmarks, tracked.found, texture=False)
            displacements, valid = estimate_clip(wire.model, clip.frames, values)
            h, w = clip.frames.shape[1:3]
            affines = [displacements_to_affine(d, w, h) if ok else None for d, ok in zip(displacements, valid,
                                                                                         strict=True)]
            for label, made in made_clips(clip.frames, wire.model, values, affines).items():
                tests[label] = made[test_range]
        for label, frames in tests.items():
            rows, shown_rows = {}, {}
            for quality in args.qualities:
                coded, decoded = code_clip(wire, frames, clip.fps, quality)
                rows.update({f"{k} q{quality}": r for k, r in coded.items()})
                shown_rows.setdefault("decoded", decoded)  # the panels show the first quality
            decoded = shown_rows["decoded"]
            key = f"{name} {label}"
            clips[key] = {"clip": os.path.basename(path), "test": f"{test_range.start}:{test_range.stop}",
                          "rows": rows}
            print(f"{key}: " + "; ".join(f"{k} full {r['full_psnr']:.2f} head {r['head_psnr']:.2f} face "
                                        f"{r['face_psnr']:.2f} dB {r['kbps']:.2f} kbit/s" for k, r in rows.items())
                  + "; boxes " + str([r["boxes"] for r in rows.values() if "boxes" in r]),
                  file=sys.stderr, flush=True)
            if label in SHOWN:
                t = SHOWN[label] - test_range.start
                panels.append(labelled_row([frames[t], decoded["without"][t], decoded["with refresh"][t]],
                                           (f"{label}: source, frame {SHOWN[label]}", "camera motion",
                                            "camera motion + refresh")))
    figures = {"clips": clips, "qualities": args.qualities, "seconds": time.perf_counter() - started}
    print(markdown({"figures": figures}), end="")
    if panels:
        write_frames(args.png, panels)
        print(f"wrote {args.png}")
    records.save(args.record, "refresh_bench", figures, argv)
    return 0


def _runs(spans: list) -> str:
    """Segments and the frames they cover, e.g. "2 (5 frames)"."""
    return f"{len(spans)} ({sum(b - a for a, b in spans)} frames)"


def markdown(record: dict) -> str:
    """The record as one table: per clip, without and with the refresh."""
    f = record["figures"]
    out = ["| clip | coded | kbit/s (refresh) | face dB | head dB | full dB | persistent / transient runs |",
           "|---|---|---|---|---|---|---|"]
    for key, result in f["clips"].items():
        for label, r in result["rows"].items():
            sent = (f"{_runs(r['persistent'])} / {_runs(r['runs'])}" if "persistent" in r else "-")
            out.append(f"| {key} ({result['test']}) | {label} | {r['kbps']:.2f} ({r['refresh_kbps']:.2f}) | "
                       f"{r['face_psnr']:.2f} | {r['head_psnr']:.2f} | {r['full_psnr']:.2f} | {sent} |")
    out.append("")
    out.append(f"Luma PSNR over the face hull, the 1.6x head hull and the full frame (mean over the frames with a "
               f"face); kbit/s of the whole stream without the model, the refresh layer's share in brackets; "
               f"qN: `sadm encode --camera-motion --refresh --quality N` (without: no `--refresh`); "
               f"{f['seconds']:.0f} s.")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
