"""`sadm demo`: the main job on the bundled carphone clip, right after install.

Trains on frames 0:72, rebuilds the held-out frames 72:120 from their landmarks alone (tracked, then
fitted to the model, as `sadm synth` does; the figures with dlib's landmarks as tracked are printed
too), writes the model, the rebuilt clip and an original | rebuilt | error video into the output
folder, and prints the figures (held-out, and for comparison the flattering train = test figure).
``side_by_side.png`` holds three of those frames (`STILL_FRAMES`), original | rebuilt | 4x error,
one per row. `demo` returns what it printed and its figures as data, for the tools that record them.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from codec.errors import SadmError
from codec.model.face_model import TrainConfig, train
from codec.refine import fit_landmarks
from codec.synthesis import SynthResult, score_rows, side_by_side, synthesise, track_clip
from codec.video import read_video, write_png, write_video

TRAIN = (0, 72)
TEST = (72, 120)
#: Held-out frames shown in side_by_side.png (clip frame numbers).
STILL_FRAMES = (77, 97, 117)


@dataclass
class DemoReport:
    """What `demo` printed (``text``) and its figures: dB, bytes, bits/frame, milliseconds, seconds."""

    figures: dict = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)

    def say(self, line: str) -> None:
        """Print ``line`` and keep it."""
        print(line)
        self.lines.append(line)

    @property
    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def run_demo(out_dir: str) -> int:
    demo(out_dir)
    return 0


def demo(out_dir: str) -> DemoReport:
    """Run the demo into ``out_dir``, printing as it goes; its printed text and figures."""
    from codec.video import carphone_path

    result = DemoReport()
    say, figures = result.say, result.figures
    started = time.perf_counter()
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise SadmError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None
    path = carphone_path()
    clip = read_video(path)
    say(f"carphone: {clip.width}x{clip.height}, {len(clip.frames)} frames at {float(clip.fps):.2f} fps")
    tracked = track_clip(clip.frames, float(clip.fps))
    train_slice, test_slice = slice(*TRAIN), slice(*TEST)
    model, report, _ = train(clip.frames[train_slice], tracked.landmarks[train_slice], clip.fps, TrainConfig(),
                             meta={"source": "carphone", "frames": f"{TRAIN[0]}:{TRAIN[1]}"})
    model_path = os.path.join(out_dir, "carphone.npz")
    size = model.save(model_path)
    say(f"trained on frames {TRAIN[0]}:{TRAIN[1]}: {report.shape_components} shape / {report.texture_components} "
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
    say(f"rebuilt held-out frames {TEST[0]}:{TEST[1]} from landmarks alone (tracked, then fitted to the model: "
        f"{fit_ms:.0f} ms a frame); mean luma PSNR, dB:")
    say("                          face    head    full")
    say("\n".join(score_rows(held_out)))
    say(f"  SADM gain over the mean texture: {_gain(held_out):+.2f} dB (face)")
    sadm_db, mean_db = as_tracked.mean("sadm", "face_psnr"), as_tracked.mean("mean_texture", "face_psnr")
    say(f"  with dlib's landmarks as tracked (sadm synth --landmarks tracked): SADM face {sadm_db:.2f} dB, "
        f"mean texture {mean_db:.2f} dB, gain {_gain(as_tracked):+.2f} dB")
    say(f"  train = test (frames {TRAIN[0]}:{TRAIN[1]}, flatters the method): SADM face "
        f"{seen.mean('sadm', 'face_psnr'):.2f} dB")
    figures.update(
        frames=len(clip.frames), width=clip.width, height=clip.height, fps=float(clip.fps),
        train=f"{TRAIN[0]}:{TRAIN[1]}", test=f"{TEST[0]}:{TEST[1]}", shape_components=report.shape_components,
        texture_components=report.texture_components, regressor=report.regressor, model_bytes=size,
        train_seconds=report.seconds, fit_ms_per_frame=fit_ms,
        held_out={name: {region: held_out.mean(name, f"{region}_psnr") for region in ("face", "head", "full")}
                  for name in held_out.scores},
        gain_db=_gain(held_out), tracked={"sadm": sadm_db, "mean_texture": mean_db, "gain_db": _gain(as_tracked)},
        train_eq_test_sadm_face=seen.mean("sadm", "face_psnr"))
    figures["stream"] = _codec_figures(model, clip, tracked, test_slice, out_dir, say)
    figures["seconds"] = time.perf_counter() - started
    say(f"wrote {out_dir}/carphone.npz, rebuilt.y4m, side_by_side.mp4, side_by_side.png in "
        f"{figures['seconds']:.1f} s")
    return result


def _gain(result: SynthResult) -> float:
    """SADM's face PSNR above the mean texture's (dB)."""
    return result.mean("sadm", "face_psnr") - result.mean("mean_texture", "face_psnr")


def _codec_figures(model, clip, tracked, test_slice, out_dir: str, say) -> dict:
    """Encode and decode the held-out frames as a real stream and print its rate and quality, then
    the same from encoder-refined parameters (`sadm encode --refine`)."""
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.model.compact import to_compact_bytes
    from codec.refine import refine_clip
    from codec.wire import WireModel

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
    compact_bytes = len(to_compact_bytes(model))
    say(f"coded as a stream ({stream_path}, quality {settings.quality}): {len(data)} bytes, "
        f"{bits['total']:.1f} bits/frame = {bits['total'] * fps / 1000:.2f} kbit/s (packets only: "
        f"{packets:.1f} bits/frame = {packets * fps / 1000:.2f} kbit/s), model excluded "
        f"({compact_bytes} bytes compact); decoded face PSNR {face:.2f} dB")
    started = time.perf_counter()
    refined = refine_clip(wire.model, frames, landmarks, found, values)
    refine_ms = 1000 * (time.perf_counter() - started) / len(frames)
    refined_path, _, refined_bits, refined_face = code(refined, "held_out_refined.sadm")
    say(f"with encoder-side refinement (sadm encode --refine, {refined_path}): "
        f"{refined_bits['total']:.1f} bits/frame, decoded face PSNR {refined_face:.2f} dB "
        f"({refined_face - face:+.2f} dB); the search took {refine_ms:.0f} ms a frame")
    return {"quality": settings.quality, "bytes": len(data), "bits_per_frame": bits, "kbps": bits["total"] * fps / 1000,
            "compact_model_bytes": compact_bytes, "face_psnr": face, "refined_bits_per_frame": refined_bits["total"],
            "refined_face_psnr": refined_face, "refine_ms_per_frame": refine_ms}
