"""`sadm demo`: the main job on the bundled carphone clip, right after install.

Trains on frames 0:72, rebuilds the held-out frames 72:120 from their landmarks alone (tracked, then
fitted to the model, as `sadm synth` does; the figures with dlib's landmarks as tracked are printed
too), writes the model, the rebuilt clip and an original | rebuilt | error video into the output
folder, and prints the figures (held-out, and for comparison the flattering train = test figure).
``side_by_side.png`` holds three of those frames (`STILL_FRAMES`), original | rebuilt | 4x error,
one per row.
"""

from __future__ import annotations

import os
import time

import numpy as np

from codec.errors import SadmError
from codec.model import TrainConfig, train
from codec.refine import fit_landmarks
from codec.synthesis import SynthResult, score_rows, side_by_side, synthesise, track_clip
from codec.video import read_video, write_png, write_video

TRAIN = (0, 72)
TEST = (72, 120)
#: Held-out frames shown in side_by_side.png (clip frame numbers).
STILL_FRAMES = (77, 97, 117)


def run_demo(out_dir: str) -> int:
    from codec.video import carphone_path

    started = time.perf_counter()
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise SadmError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    path = carphone_path()
    clip = read_video(path)
    print(f"carphone: {clip.width}x{clip.height}, {len(clip.frames)} frames at {float(clip.fps):.2f} fps")
    tracked = track_clip(clip.frames, float(clip.fps))
    train_slice, test_slice = slice(*TRAIN), slice(*TEST)
    model, report, _ = train(clip.frames[train_slice], tracked.landmarks[train_slice], clip.fps, TrainConfig(),
                             meta={"source": "carphone", "frames": f"{TRAIN[0]}:{TRAIN[1]}"})
    model_path = os.path.join(out_dir, "carphone.npz")
    size = model.save(model_path)
    print(f"trained on frames {TRAIN[0]}:{TRAIN[1]}: {report.shape_components} shape / {report.texture_components} "
          f"texture components, SADM {report.regressor}, model {size} bytes, {report.seconds:.1f} s")
    test_frames, test_points, test_found = (clip.frames[test_slice], tracked.landmarks[test_slice],
                                            tracked.found[test_slice])
    fit_started = time.perf_counter()
    fitted = fit_landmarks(model, test_frames, test_points, test_found)
    fit_ms = 1000 * (time.perf_counter() - fit_started) / len(test_frames)
    held_out = synthesise(model, test_frames, fitted, test_found, score_landmarks=test_points)
    as_tracked = synthesise(model, test_frames, test_points, test_found)
    train_points = fit_landmarks(model, clip.frames[train_slice], tracked.landmarks[train_slice],
                                 tracked.found[train_slice])
    seen = synthesise(model, clip.frames[train_slice], train_points, tracked.found[train_slice],
                      references=False, score_landmarks=tracked.landmarks[train_slice])
    write_video(os.path.join(out_dir, "rebuilt.y4m"), held_out.frames, clip.fps)
    write_video(os.path.join(out_dir, "side_by_side.mp4"),
                (side_by_side(o, r) for o, r in zip(clip.frames[test_slice], held_out.frames, strict=True)), clip.fps)
    stills = [side_by_side(clip.frames[i], held_out.frames[i - TEST[0]]) for i in STILL_FRAMES]
    write_png(os.path.join(out_dir, "side_by_side.png"), np.vstack(stills))
    print(f"rebuilt held-out frames {TEST[0]}:{TEST[1]} from landmarks alone (tracked, then fitted to the model: "
          f"{fit_ms:.0f} ms a frame); mean luma PSNR, dB:")
    print("                          face    head    full")
    print("\n".join(score_rows(held_out)))
    print(f"  SADM gain over the mean texture: {_gain(held_out):+.2f} dB (face)")
    sadm_db, mean_db = as_tracked.mean("sadm", "face_psnr"), as_tracked.mean("mean_texture", "face_psnr")
    print(f"  with dlib's landmarks as tracked (sadm synth --landmarks tracked): SADM face {sadm_db:.2f} dB, "
          f"mean texture {mean_db:.2f} dB, gain {_gain(as_tracked):+.2f} dB")
    print(f"  train = test (frames {TRAIN[0]}:{TRAIN[1]}, flatters the method): SADM face "
          f"{seen.mean('sadm', 'face_psnr'):.2f} dB")
    _codec_figures(model, clip, tracked, test_slice, out_dir)
    print(f"wrote {out_dir}/carphone.npz, rebuilt.y4m, side_by_side.mp4, side_by_side.png in "
          f"{time.perf_counter() - started:.1f} s")
    return 0


def _gain(result: SynthResult) -> float:
    """SADM's face PSNR above the mean texture's (dB)."""
    return result.mean("sadm", "face_psnr") - result.mean("mean_texture", "face_psnr")


def _codec_figures(model, clip, tracked, test_slice, out_dir: str) -> None:
    """Encode and decode the held-out frames as a real stream and print its rate and quality, then
    the same from encoder-refined parameters (`sadm encode --refine`)."""
    from codec.compact import to_compact_bytes
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, WireModel, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.refine import refine_clip

    wire = WireModel.exact_of(model)  # as `sadm encode -m model.npz`: the receiver holds the model file
    frames, landmarks, found = clip.frames[test_slice], tracked.landmarks[test_slice], tracked.found[test_slice]
    settings = EncoderSettings()

    def code(values: np.ndarray, name: str) -> tuple[str, bytes, dict[str, float], float]:
        """Write the stream of ``values`` as ``name``; (its path, bytes, bits/frame split, decoded face dB)."""
        data, encoded, _ = encode_parameters(wire, values, settings, clip.fps)
        path = os.path.join(out_dir, name)
        with open(path, "wb") as handle:
            handle.write(data)
        decoded = render_clip(decode_bytes(data, where=path, wire=wire))
        face = float(np.mean(clip_scores(frames[found], decoded[found], landmarks[found])["face_psnr"]))
        return path, data, encoded.account.bits_per_frame(), face

    values = analyse_frames(wire.model, frames, landmarks, found, texture=False)
    stream_path, data, bits, face = code(values, "held_out.sadm")
    fps = float(clip.fps)
    packets = bits["symbols"] + bits["framing"]
    print(f"coded as a stream ({stream_path}, quality {settings.quality}): {len(data)} bytes, "
          f"{bits['total']:.1f} bits/frame = {bits['total'] * fps / 1000:.2f} kbit/s (packets only: "
          f"{packets:.1f} bits/frame = {packets * fps / 1000:.2f} kbit/s), model excluded "
          f"({len(to_compact_bytes(model))} bytes compact); decoded face PSNR {face:.2f} dB")
    started = time.perf_counter()
    refined = refine_clip(wire.model, frames, landmarks, found, values)
    refine_ms = 1000 * (time.perf_counter() - started) / len(frames)
    refined_path, _, refined_bits, refined_face = code(refined, "held_out_refined.sadm")
    print(f"with encoder-side refinement (sadm encode --refine, {refined_path}): "
          f"{refined_bits['total']:.1f} bits/frame, decoded face PSNR {refined_face:.2f} dB "
          f"({refined_face - face:+.2f} dB); the search took {refine_ms:.0f} ms a frame")
