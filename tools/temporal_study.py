"""Would a temporal enhancement layer do better? SADM's texture residual coded as a low-delay AV1 video.

Why (issue 15): an innovation (`codec.appearance.innovation`) lifts its own frame by about 6 dB,
and the lift decays within about four frames as the face moves, so the next step considered was to
code the residual *temporally*: in the shape-normalised texture space the shape model has already
done the motion compensation, so each frame's residual (its own texture minus SADM's prediction
from its b_s) should be well predicted by the previous decoded residual, and a real video codec's
inter frames could code it cheaply. This tool measures that idea before anything is built on it.

Per clip (the same preparation as ``tools.innovation_study``: train on the training frames, track,
fit the held-out frames, sample their own textures), the residuals of every ``stride``-th held-out
frame are coded as one SVT-AV1 video (low delay, ``pred-struct=1``, one key frame, constant rate
factor; the same plane mapping as the innovations, `InnovationCodec.to_planes`) and decoded with
dav1d; frames in between hold the last decoded residual. Each frame is rendered with SADM's texture
plus the decoded residual, and scored against the source (face PSNR, luma, dB, landmark hull of the
tracked points, `codec.metrics`): the mean and the 5th percentile over the frames. The rate is the
residual video's bytes at the clip's frame rate (kbit/s), on top of SADM's own ~1 kbit/s; the
parameters are the fitted ones, unquantised, so SADM's figure here is the encoder's ceiling.

Run ``python3 -m tools.temporal_study [--clip PATH TRAIN TEST ...] [--record FILE]``. Defaults:
carphone 0:72 / 72:120 and, if present, single_face 0:43 / 43:72.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from fractions import Fraction

import numpy as np

from tools.innovation_study import CARPHONE, SINGLE_FACE, StudyClip, prepare_clip

#: Constant rate factors (SVT-AV1: 63 is the coarsest) and strides (code every N-th frame's residual).
CRFS = (63, 56, 50)
STRIDES = (1, 2, 4)
#: SVT-AV1 preset: 6 is within a few per cent of preset 2's bytes for these tiny pictures, and fast.
PRESET = "6"


def _face_scores(clip: StudyClip, textures: list[np.ndarray]) -> np.ndarray:
    from codec.metrics import frame_scores

    model = clip.model
    return np.array([frame_scores(clip.frames[i], model.render(clip.poses[i], clip.shapes[i],
                                                               texture_vector=np.clip(textures[i], 0, 255)),
                                  clip.score_landmarks[i])["face_psnr"] for i in range(len(textures))])


def sadm_textures(clip: StudyClip) -> list[np.ndarray]:
    """SADM's texture prediction (grey levels, ``space.size``) of each held-out frame, from its b_s."""
    model = clip.model
    return [model.texture.pca.reconstruct(model.texture_params(s, p)) for p, s in zip(clip.poses, clip.shapes,
                                                                                      strict=True)]


def residual_video(clip: StudyClip, sadm: list[np.ndarray], crf: int, stride: int) -> dict:
    """Code every ``stride``-th residual as one low-delay AV1 video; score the frames it repairs."""
    import av

    from codec.appearance.innovation import InnovationCodec

    coder = InnovationCodec(clip.model.texture.space)
    width, height = coder.layout.size
    shapes = ((height, width), (height // 2, width // 2), (height // 2, width // 2))
    encoder = av.CodecContext.create("libsvtav1", "w")
    encoder.width, encoder.height, encoder.pix_fmt = width, height, "yuv420p"
    encoder.time_base, encoder.framerate = Fraction(1, 30), Fraction(30)
    encoder.thread_count = 1
    encoder.options = {"preset": PRESET, "svtav1-params": f"lp=1:rc=0:pred-struct=1:crf={crf}:keyint=100000"}
    encoder.open()
    decoder = av.CodecContext.create("libdav1d", "r")
    decoder.thread_count = 1
    held = np.zeros(clip.model.texture.space.size, np.float32)
    sizes, textures = [], []
    started = time.process_time()
    for i in range(len(sadm)):
        if i % stride == 0:
            frame = av.VideoFrame(width, height, "yuv420p")
            for plane, values in zip(frame.planes, coder.to_planes(clip.own[i] - sadm[i]), strict=True):
                rows = np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)
                rows[: values.shape[0], : values.shape[1]] = values
            frame.pts = i
            packets = list(encoder.encode(frame))  # low delay: each picture's packet comes out at once
            sizes.append(sum(packet.size for packet in packets))
            for packet in packets:
                for picture in decoder.decode(packet):
                    planes = tuple(np.frombuffer(p, np.uint8).reshape(-1, p.line_size)[:h, :w]
                                   for p, (h, w) in zip(picture.planes, shapes, strict=True))
                    held = coder.residual(coder.levels_of(planes))
        textures.append(sadm[i] + held)
    list(encoder.encode(None))
    seconds = time.process_time() - started
    faces = _face_scores(clip, textures)
    return {"crf": crf, "stride": stride, "kbps": sum(sizes) * 8 * clip.fps / len(sadm) / 1000,
            "first_bytes": sizes[0], "median_bytes": float(np.median(sizes[1:])) if len(sizes) > 1 else 0.0,
            "face_psnr": float(faces.mean()), "face_psnr_p5": float(np.percentile(faces, 5)),
            "codec_ms_per_frame": 1000 * seconds / len(sizes)}


def study(clip: StudyClip) -> dict:
    sadm = sadm_textures(clip)
    base = _face_scores(clip, sadm)
    rows = [residual_video(clip, sadm, crf, stride) for stride in STRIDES for crf in CRFS]
    return {"sadm_face_psnr": float(base.mean()), "sadm_face_psnr_p5": float(np.percentile(base, 5)), "rows": rows}


def markdown(record: dict) -> str:
    lines = []
    for name, clip in record["figures"]["clips"].items():
        lines += [f"**{name}** (train {clip['train']}, test {clip['test']}): SADM alone face "
                  f"{clip['sadm_face_psnr']:.2f} dB (5th percentile {clip['sadm_face_psnr_p5']:.2f})", "",
                  "| stride | CRF | residual kbit/s | first / median bytes | face dB | 5th pct dB |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['stride']} | {r['crf']} | {r['kbps']:.2f} | {r['first_bytes']} / {r['median_bytes']:.0f} | "
                  f"{r['face_psnr']:.2f} | {r['face_psnr_p5']:.2f} |" for r in clip["rows"]]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from codec.bench import records
    from codec.errors import SadmError

    parser = argparse.ArgumentParser(prog="python3 -m tools.temporal_study", description=__doc__.splitlines()[0])
    parser.add_argument("--clip", nargs=3, action="append", metavar=("PATH", "TRAIN", "TEST"),
                        help="a clip ('carphone' for the bundled one) and its training and held-out frame ranges; "
                             "repeatable (default: carphone 0:72 72:120, and single_face 0:43 43:72 if present)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    clips = args.clip or [CARPHONE] + ([SINGLE_FACE] if os.path.isfile(SINGLE_FACE[0]) else [])
    figures: dict = {"clips": {}}
    try:
        for path, train_range, test_range in clips:
            clip = prepare_clip(path, train_range, test_range)
            result = study(clip)
            print(f"\n# {clip.name}: SADM alone face {result['sadm_face_psnr']:.2f} dB "
                  f"(5th percentile {result['sadm_face_psnr_p5']:.2f}); residual as a low-delay AV1 video:")
            print("  stride  CRF  kbit/s  first/median bytes  face dB  5th pct  codec ms/frame")
            for r in result["rows"]:
                print(f"  {r['stride']:6d}  {r['crf']:3d}  {r['kbps']:6.2f}  {r['first_bytes']:5d} / "
                      f"{r['median_bytes']:4.0f}      {r['face_psnr']:7.2f}  {r['face_psnr_p5']:7.2f}  "
                      f"{r['codec_ms_per_frame']:8.1f}")
            figures["clips"][clip.name] = {"train": train_range, "test": test_range, **result}
            sys.stdout.flush()
    except SadmError as exc:
        sys.stderr.write(f"temporal_study: error: {exc}\n")
        return 1
    records.save(args.record, "temporal_study", figures, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
