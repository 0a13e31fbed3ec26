"""How well, and at what rate, innovations repair the texture basis: the codec choice and an oracle.

Why (issue 15): the decoded face is only as good as the texture basis. On carphone (train 0:72, test
72:120) the face scores about 27.8 dB with the TRUE b_g, while each frame's own texture through the
same warp reaches about 36 dB. An innovation (`codec.appearance.innovation`) sends the part of a
frame's shape-normalised texture the basis cannot represent as a small picture; both ends add it
to their basis, so later frames reuse it through coefficients. This tool measures the two things
that design rests on, per clip (train a model on the training frames with `sadm train`'s defaults,
track the whole clip with dlib, fit the held-out frames' landmarks to the model as `sadm synth` does,
and sample each held-out frame's own texture on its fitted mesh):

1. Codecs: the residual (own texture minus its projection on the PCA basis) coded by each image
   codec (`codec.appearance.image_codecs`) over a ladder of qualities: payload bytes (the shared
   header, sent once, apart) against the texture-space PSNR of projection + decoded residual
   against the own texture, over the mesh's samples (luma and chroma together, and luma alone);
   encoding and decoding milliseconds per innovation; BD-rate of each codec against the default.
2. Oracle of the planned scheme: walking through the held-out frames in order, with a basis of
   the PCA components plus every innovation decoded so far (orthogonalised in float64), each frame
   is projected on the basis (least squares: the coefficients are free, no entropy coding) and an
   innovation is sent every N frames (N = 1, 2, 4, 8, 16) or whenever the projection's texture PSNR
   falls below a threshold. Figures: innovations sent, their payload rate in kbit/s at the clip's
   frame rate (header excluded), mean texture PSNR and mean face PSNR (luma, landmark hull of the
   tracked points, `codec.metrics`) of the frames rendered with that texture.

Run ``python3 -m tools.innovation_study [--clip PATH TRAIN TEST ...] [--quick] [--record FILE]``.
The default clips are carphone 0:72 / 72:120 and, if present, /work/shared/data/single_face.mp4
0:43 / 43:72. ``--quick`` codes every third held-out frame and fewer settings (a smoke run). All
PSNR figures are in dB, rates in bytes or kbit/s, times in milliseconds.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: (path, training frames, held-out frames); the carphone path is filled in at run time.
CARPHONE = ("carphone", "0:72", "72:120")
SINGLE_FACE = (str(Path(__file__).resolve().parents[2] / "shared" / "data" / "single_face.mp4"), "0:43", "43:72")
#: Quality ladders per codec, best first (each codec's own knob, see `codec.appearance.image_codecs`).
LADDERS = {
    "av1": (20, 28, 36, 44, 48, 52, 56, 60, 63),
    "hevc": (14, 20, 26, 30, 34, 38, 42, 46, 51),
    "webp": (95, 80, 60, 40, 20, 10, 5, 0),
    "jpeg": (95, 80, 60, 40, 20, 10, 5, 2),
}
#: Payload bytes up to which a ladder point counts as small (an innovation at 2-8 kbit/s).
SMALL_BYTES = 600
#: Settings of the default codec compared with its defaults (``--settings``): label -> `InnovationCodec` keywords.
VARIANTS = {
    "gain 0.5": {"gain": 0.5},
    "gain 2": {"gain": 2.0},
    "flat fill (128 outside the mesh)": {"fill": "flat"},
    "SVT-AV1 preset 1": {"options": {"preset": "1"}},
    "SVT-AV1 preset 4": {"options": {"preset": "4"}},
    "SVT-AV1 preset 4, random access": {"options": {"preset": "4", "svtav1-params": "lp=1:rc=0"}},
    "SVT-AV1 preset 6": {"options": {"preset": "6"}},
    "SVT-AV1 CDEF off": {"options": {"svtav1-params": "lp=1:rc=0:pred-struct=1:enable-cdef=0"}},
    "SVT-AV1 AQ off": {"options": {"svtav1-params": "lp=1:rc=0:pred-struct=1:aq-mode=0"}},
}
#: Innovation intervals (frames) and thresholds (dB above the PCA-only projection's mean) of the oracle.
INTERVALS = (1, 2, 4, 8, 16)
THRESHOLD_STEPS_DB = (1.0, 3.0, 6.0)
#: Default-codec qualities the oracle runs at.
ORACLE_QUALITIES = (44, 50, 56, 60, 63)


@dataclass
class StudyClip:
    """One clip's held-out frames with what the study needs: the model, each frame's own texture
    (float64, ``texture.space.size``), its pose and b_s (fitted), and the tracked landmarks scored on."""

    name: str
    model: object
    frames: np.ndarray
    own: np.ndarray
    poses: np.ndarray
    shapes: np.ndarray
    score_landmarks: np.ndarray
    fps: float

    @property
    def projection(self) -> np.ndarray:
        """Each own texture's least-squares projection on the PCA basis (unclamped)."""
        pca = self.model.texture.pca
        return pca.reconstruct(pca.project(self.own, clamp=False), clamp=False)


def prepare_clip(path: str, train_range: str, test_range: str) -> StudyClip:
    """Track, train on ``train_range``, fit the held-out frames and sample their own textures."""
    from codec.model.face_model import TrainConfig, train
    from codec.refine import fit_landmarks
    from codec.synthesis import track_clip
    from codec.video import carphone_path, parse_frame_range, read_video

    name = "carphone" if path == "carphone" else os.path.splitext(os.path.basename(path))[0]
    clip = read_video(carphone_path() if path == "carphone" else path)
    tracked = track_clip(clip.frames, float(clip.fps))
    train_slice = slice(*parse_frame_range(train_range, len(clip.frames)))
    test_slice = slice(*parse_frame_range(test_range, len(clip.frames)))
    model, _, _ = train(clip.frames[train_slice], tracked.landmarks[train_slice], clip.fps, TrainConfig(),
                        meta={"frames": train_range})
    found = tracked.found[test_slice]
    frames, points = clip.frames[test_slice][found], tracked.landmarks[test_slice][found]
    fitted = fit_landmarks(model, frames, points, np.ones(len(frames), bool))
    analysed = [model.analyse(p) for p in fitted]
    poses = np.array([a[0] for a in analysed])
    shapes = np.array([a[1] for a in analysed])
    own = np.stack([model.texture.space.sample(f, model.face_points(p, s))
                    for f, p, s in zip(frames, poses, shapes, strict=True)]).astype(np.float64)
    return StudyClip(name=name, model=model, frames=frames, own=own, poses=poses, shapes=shapes,
                     score_landmarks=points, fps=float(clip.fps))


def texture_psnr(reference: np.ndarray, test: np.ndarray, n_luma: int | None = None) -> float:
    """PSNR (dB) of a texture vector against another over all its samples (or its first ``n_luma``),
    ``test`` clipped to grey levels 0..255 as the decoder's picture is."""
    diff = np.clip(test, 0.0, 255.0) - reference
    if n_luma is not None:
        diff = diff[:n_luma]
    return float(10.0 * np.log10(255.0**2 / max(float(np.mean(diff * diff)), 1e-12)))


# ------------------------------------------------------------------------------ 1. codecs
def codec_rows(clip: StudyClip, codec: str, qualities: tuple[int, ...], frames: list[int],
               **settings) -> list[dict]:
    """One row per quality: mean payload bytes, header bytes, texture PSNR (all, luma), times;
    ``settings``: `InnovationCodec` keywords (gain, fill, options)."""
    from codec.appearance.innovation import InnovationCodec

    space = clip.model.texture.space
    projection = clip.projection
    rows = []
    for quality in qualities:
        coder = InnovationCodec(space, codec=codec, quality=quality, **settings)
        header = coder.header
        sizes, psnr_all, psnr_luma, encode_s, decode_s = [], [], [], 0.0, 0.0
        for i in frames:
            started = time.perf_counter()
            payload = coder.encode(clip.own[i] - projection[i])
            encoded = time.perf_counter()
            levels = coder.decode(payload)
            encode_s, decode_s = encode_s + encoded - started, decode_s + time.perf_counter() - encoded
            texture = projection[i] + coder.residual(levels)
            sizes.append(len(payload))
            psnr_all.append(texture_psnr(clip.own[i], texture))
            psnr_luma.append(texture_psnr(clip.own[i], texture, space.n_luma))
        rows.append({"quality": quality, "header_bytes": len(header), "bytes": float(np.mean(sizes)),
                     "max_bytes": int(np.max(sizes)), "psnr": float(np.mean(psnr_all)),
                     "luma_psnr": float(np.mean(psnr_luma)), "encode_ms": 1000 * encode_s / len(frames),
                     "decode_ms": 1000 * decode_s / len(frames)})
    return rows


def bd_rates(reference: list[dict], rows: list[dict]) -> dict:
    """BD-rate (%) of ``rows`` against ``reference`` over the whole ladders and over their rows of at
    most `SMALL_BYTES` (the sizes an innovation has at 2-8 kbit/s); None where they do not overlap."""
    from codec.bench.bdrate import bd_rate

    out = {}
    for name, limit in (("all", float("inf")), ("small", SMALL_BYTES)):
        a = [r for r in reference if r["bytes"] <= limit]
        b = [r for r in rows if r["bytes"] <= limit]
        result = bd_rate([r["bytes"] for r in a], [r["psnr"] for r in a], [r["bytes"] for r in b],
                         [r["psnr"] for r in b]) if len(a) >= 2 and len(b) >= 2 else None
        out[name] = None if result is None or result.value is None else {"percent": result.value,
                                                                          "interval_db": result.interval}
    return out


def codec_study(clip: StudyClip, codecs: list[str], frames: list[int], quick: bool, settings: bool) -> dict:
    """`codec_rows` of every codec, the projection-only baseline, BD-rates against the default codec,
    and (``settings``) the default codec with other gains, fill and encoder options."""
    from codec.appearance.innovation import DEFAULT_CODEC

    space = clip.model.texture.space
    projection = clip.projection
    baseline = {"psnr": float(np.mean([texture_psnr(clip.own[i], projection[i]) for i in frames])),
                "luma_psnr": float(np.mean([texture_psnr(clip.own[i], projection[i], space.n_luma) for i in frames]))}
    ladder = {codec: LADDERS[codec][::2] if quick else LADDERS[codec] for codec in LADDERS}
    table = {codec: codec_rows(clip, codec, ladder[codec], frames) for codec in codecs}
    reference = table.get(DEFAULT_CODEC) or codec_rows(clip, DEFAULT_CODEC, ladder[DEFAULT_CODEC], frames)
    bd = {codec: bd_rates(reference, rows) for codec, rows in table.items() if codec != DEFAULT_CODEC}
    variants = {}
    for label, keywords in (VARIANTS.items() if settings else ()):
        rows = codec_rows(clip, DEFAULT_CODEC, ladder[DEFAULT_CODEC], frames, **keywords)
        variants[label] = {"bd_rate": bd_rates(reference, rows),
                           "encode_ms": float(np.mean([r["encode_ms"] for r in rows]))}
    return {"baseline": baseline, "codecs": table, "bd_rate_vs_default": bd, "variants": variants,
            "default_encode_ms": float(np.mean([r["encode_ms"] for r in reference]))}


def _bd_text(bd: dict) -> str:
    parts = []
    for name, text in (("all", "whole ladder"), ("small", f"payloads <= {SMALL_BYTES} B")):
        value = bd[name]
        parts.append(f"{text}: " + ("no overlap" if value is None else f"{value['percent']:+.1f}% over "
                                    f"{value['interval_db'][0]:.1f}-{value['interval_db'][1]:.1f} dB"))
    return "; ".join(parts)


def print_codec_study(clip: StudyClip, study: dict, frames: list[int]) -> None:
    from codec.appearance.image_codecs import CODECS
    from codec.appearance.innovation import DEFAULT_CODEC, PlaneLayout

    space = clip.model.texture.space
    layout = PlaneLayout.of(space)
    base = study["baseline"]
    print(f"\n# {clip.name}: residual coding, {len(frames)} held-out frames; texture grid {layout.width}x"
          f"{layout.height} ({space.n_luma} luma + 2 x {space.n_chroma} chroma samples)")
    print(f"  projection on the {clip.model.texture.n_components}-component PCA basis alone: texture PSNR "
          f"{base['psnr']:.2f} dB (luma {base['luma_psnr']:.2f})")
    print("  codec  quality  header B  payload B (max)  texture dB  luma dB  encode ms  decode ms")
    for codec, rows in study["codecs"].items():
        for r in rows:
            print(f"  {codec:5s}  {r['quality']:7d}  {r['header_bytes']:8d}  {r['bytes']:9.0f} ({r['max_bytes']:5d})"
                  f"  {r['psnr']:10.2f}  {r['luma_psnr']:7.2f}  {r['encode_ms']:9.1f}  {r['decode_ms']:9.2f}")
    print(f"  BD-rate (payload bytes at equal texture PSNR) against {DEFAULT_CODEC}:")
    for codec, bd in study["bd_rate_vs_default"].items():
        print(f"    {codec} ({CODECS[codec].description}): {_bd_text(bd)}")
    if study["variants"]:
        print(f"  {DEFAULT_CODEC} with other settings, BD-rate against the default "
              f"(encoding {study['default_encode_ms']:.0f} ms an innovation):")
    for label, variant in study["variants"].items():
        print(f"    {label}: {_bd_text(variant['bd_rate'])}; encoding {variant['encode_ms']:.0f} ms")


# ------------------------------------------------------------------------------ 2. oracle
def oracle_run(clip: StudyClip, coder, frames: list[int], *, interval: int | None = None,
               threshold_db: float | None = None) -> dict:
    """The planned scheme with free coefficients: innovations every ``interval`` frames (from the
    first) or when the projection's texture PSNR is below ``threshold_db``; neither: PCA alone."""
    from codec.metrics import frame_scores

    model = clip.model
    mean = model.texture.pca.mean
    basis = model.texture.pca.basis.copy()
    sent, payload_bytes, psnrs, faces = 0, 0, [], []
    for step, i in enumerate(frames):
        own = clip.own[i]
        texture = mean + basis @ (basis.T @ (own - mean))
        due = (interval is not None and step % interval == 0) or (
            threshold_db is not None and texture_psnr(own, texture) < threshold_db)
        if due:
            payload = coder.encode(own - texture)
            decoded = coder.residual(coder.decode(payload)).astype(np.float64)
            sent, payload_bytes = sent + 1, payload_bytes + len(payload)
            texture = texture + decoded
            direction = decoded - basis @ (basis.T @ decoded)
            norm = float(np.linalg.norm(direction))
            if norm > 1e-6 * max(float(np.linalg.norm(decoded)), 1e-12):
                basis = np.column_stack([basis, direction / norm])
        psnrs.append(texture_psnr(own, texture))
        rendered = model.render(clip.poses[i], clip.shapes[i], texture_vector=np.clip(texture, 0, 255))
        faces.append(frame_scores(clip.frames[i], rendered, clip.score_landmarks[i])["face_psnr"])
    seconds = len(frames) / clip.fps
    return {"innovations": sent, "payload_bytes": payload_bytes, "kbps": payload_bytes * 8 / seconds / 1000,
            "texture_psnr": float(np.mean(psnrs)), "min_texture_psnr": float(np.min(psnrs)),
            "face_psnr": float(np.mean(faces)), "basis_size": int(basis.shape[1])}


def own_texture_face(clip: StudyClip, frames: list[int]) -> float:
    """Mean face PSNR (dB) with each frame's own texture (the ceiling of warp + paste)."""
    from codec.metrics import frame_scores

    return float(np.mean([frame_scores(clip.frames[i], clip.model.render(clip.poses[i], clip.shapes[i],
                                                                         texture_vector=clip.own[i]),
                                       clip.score_landmarks[i])["face_psnr"] for i in frames]))


def oracle_study(clip: StudyClip, frames: list[int], qualities: tuple[int, ...], baseline_db: float,
                 intervals: tuple[int, ...]) -> dict:
    """`oracle_run` without innovations, then per quality for every interval and threshold."""
    from codec.appearance.innovation import InnovationCodec

    rows = [{"rule": "none", "quality": None, **oracle_run(clip, None, frames)}]
    for quality in qualities:
        coder = InnovationCodec(clip.model.texture.space, quality=quality)
        for interval in intervals:
            rows.append({"rule": f"every {interval}", "quality": quality,
                         **oracle_run(clip, coder, frames, interval=interval)})
        for step in THRESHOLD_STEPS_DB:
            threshold = round(baseline_db + step, 1)
            rows.append({"rule": f"below {threshold:.1f} dB", "quality": quality,
                         **oracle_run(clip, coder, frames, threshold_db=threshold)})
    return {"rows": rows, "own_texture_face_psnr": own_texture_face(clip, frames),
            "header_bytes": InnovationCodec(clip.model.texture.space).header.__len__()}


def print_oracle_study(clip: StudyClip, study: dict, frames: list[int]) -> None:
    from codec.appearance.innovation import DEFAULT_CODEC

    print(f"\n# {clip.name}: oracle of the scheme ({DEFAULT_CODEC} innovations, free least-squares coefficients, "
          f"{len(frames)} frames at {clip.fps:.2f} frames/s; header {study['header_bytes']} bytes once, not counted)")
    print(f"  each frame's own texture (ceiling of warp + paste): face {study['own_texture_face_psnr']:.2f} dB")
    print("  rule             quality  innovations  kbit/s  texture dB (min)  face dB  basis")
    for r in study["rows"]:
        quality = "-" if r["quality"] is None else str(r["quality"])
        print(f"  {r['rule']:15s}  {quality:>7s}  {r['innovations']:11d}  {r['kbps']:6.2f}  {r['texture_psnr']:10.2f}"
              f" ({r['min_texture_psnr']:5.2f})  {r['face_psnr']:7.2f}  {r['basis_size']:5d}")


# ------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    from codec.bench import records

    parser = argparse.ArgumentParser(prog="python3 -m tools.innovation_study", description=__doc__.splitlines()[0])
    parser.add_argument("--clip", nargs=3, action="append", metavar=("PATH", "TRAIN", "TEST"),
                        help="a clip ('carphone' for the bundled one) and its training and held-out frame ranges; "
                             "repeatable (default: carphone 0:72 72:120, and single_face 0:43 43:72 if present)")
    parser.add_argument("--codecs", nargs="+", default=list(LADDERS), choices=list(LADDERS),
                        help="image codecs to compare (default: all)")
    parser.add_argument("--quick", action="store_true",
                        help="codecs on every third held-out frame at half the qualities; the oracle at half the "
                             "qualities and intervals 1, 4, 16 (a smoke run)")
    parser.add_argument("--settings", action="store_true",
                        help="also compare the default codec's gain, fill and encoder options (slower)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.errors import SadmError

    clips = args.clip or [CARPHONE] + ([SINGLE_FACE] if os.path.isfile(SINGLE_FACE[0]) else [])
    started = time.perf_counter()
    figures: dict = {"clips": {}}
    try:
        for path, train_range, test_range in clips:
            clip = prepare_clip(path, train_range, test_range)
            frames = list(range(0, len(clip.own), 3 if args.quick else 1))
            study = codec_study(clip, args.codecs, frames, args.quick, args.settings)
            print_codec_study(clip, study, frames)
            every = list(range(len(clip.own)))  # the oracle walks every frame: its rates need them all
            oracle = oracle_study(clip, every, ORACLE_QUALITIES[::2] if args.quick else ORACLE_QUALITIES,
                                  study["baseline"]["psnr"], (1, 4, 16) if args.quick else INTERVALS)
            print_oracle_study(clip, oracle, every)
            figures["clips"][clip.name] = {"train": train_range, "test": test_range, "frames": len(frames),
                                           "fps": clip.fps, "codecs": study, "oracle": oracle}
            sys.stdout.flush()
    except SadmError as exc:
        sys.stderr.write(f"innovation_study: error: {exc}\n")
        return 1
    figures["seconds"] = time.perf_counter() - started
    print(f"\n{figures['seconds']:.0f} s")
    records.save(args.record, "innovation_study", figures, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
