"""Size and fidelity of the compact model form (codec/model/compact.py), printed as tables.

Run ``python3 -m tools.compact_bench`` (about a minute; ``--no-sweep`` skips the settings sweep;
``--record FILE`` writes every figure as a `codec.bench.records` record, which :func:`markdown` renders).
Models are trained on carphone frames 0:72 and scored on the held-out frames 72:120:

* sizes - the float model (``FaceModel.save``, with and without the training parameters) and the
  compact bytes, split by section;
* loss - face PSNR (luma, face hull; what ``sadm synth`` reports) of the SADM rebuild with the
  full model and with the compacted one, and their difference; beside it the PSNR between the two
  models' renders (face hull and whole frame), and the loss when the TRUE texture parameters are
  projected and rendered (texture updating: far more sensitive to the basis quantisation);
* sweep - the same for the default 5/30 model over texture-basis steps, JPEG qualities and SADM
  mantissa bits (one setting varied at a time, the others at their defaults).

The face PSNR loss is noisy at the 0.03 dB level (48 frames; coarser steps can even score better,
as zeroing the weak components' fine detail removes some of SADM's held-out error); the PSNR
between the two models' renders is the monotone measure of what the compaction changes.

Models: the default (5 shape / 30 texture components, ``auto`` regressor), 5/15, and 5/30 with the
ensemble regressor (mlp + svr + krr, the largest SADM) unless ``auto`` already chose it.
"""

from __future__ import annotations

import argparse
import io
import os
import tempfile
import time

import numpy as np

from codec.metrics import hull_mask
from codec.model.compact import CompactConfig, from_compact_bytes, section_sizes, to_compact_bytes
from codec.model.face_model import FaceModel, TrainConfig, train
from codec.synthesis import synthesise, track_clip
from codec.video import carphone_path, read_video

TRAIN, TEST = slice(0, 72), slice(72, 120)
TARGET_BYTES = CompactConfig().max_bytes
"""The compact model's budget (`codec.model.compact_format.CompactConfig.max_bytes`, issue 16's 64 kB):
the size the model must come within. (This tool's own target was 40 000 bytes at 176x144 before the
budget existed.)"""
TARGET_DB = 0.1
SWEEP_STEPS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)
SWEEP_JPEG = ((95, 90), (90, 80), (85, 70), (75, 60))
SWEEP_MANTISSA = (10, 6, 4)


def float_sizes(model: FaceModel) -> tuple[int, int]:
    """Bytes of the model file as saved (with training parameters) and of the decoder arrays alone."""
    with tempfile.TemporaryDirectory() as tmp:
        saved = model.save(os.path.join(tmp, "model.npz"))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **model.decoder_arrays())
    return saved, buffer.tell()


def _psnr(mse: float) -> float:
    return float("inf") if mse <= 0 else float(10 * np.log10(255.0**2 / mse))


class Scorer:
    """Scores models on the held-out frames against one full model's renders."""

    def __init__(self, clip, tracked, full: FaceModel):
        self.frames = clip.frames[TEST]
        self.landmarks, self.found = tracked.landmarks[TEST], tracked.found[TEST]
        self.masks = np.stack([hull_mask(p, self.frames.shape[1:3]) for p in self.landmarks])
        self.full_scores, self.full_renders = self.run(full)

    def run(self, model: FaceModel) -> tuple[dict[str, float], dict[str, np.ndarray]]:
        res = synthesise(model, self.frames, self.landmarks, self.found, references=True, keep_variants=True)
        scores = {"sadm": res.mean("sadm", "face_psnr"), "true": res.mean("true_texture", "face_psnr"),
                  "frame": res.mean("sadm", "full_psnr")}
        return scores, {k: res.variants[k].astype(np.float64) for k in ("sadm", "true_texture")}

    def compare(self, model: FaceModel) -> dict[str, float]:
        scores, renders = self.run(model)
        a, b = self.full_renders["sadm"][..., 0], renders["sadm"][..., 0]
        ta, tb = self.full_renders["true_texture"][..., 0], renders["true_texture"][..., 0]
        return {
            "psnr": scores["sadm"], "loss": self.full_scores["sadm"] - scores["sadm"],
            "loss_true": self.full_scores["true"] - scores["true"],
            "loss_frame": self.full_scores["frame"] - scores["frame"],
            "render_face": _psnr(float(((a - b) ** 2)[self.masks].mean())),
            "render_frame": _psnr(float(((a - b) ** 2).mean())),
            "render_face_true": _psnr(float(((ta - tb) ** 2)[self.masks].mean())),
        }


def report_model(name: str, model: FaceModel, scorer: Scorer, config: CompactConfig) -> dict:
    saved, decoder_only = float_sizes(model)
    started = time.perf_counter()
    blob = to_compact_bytes(model, config)
    encode_s = time.perf_counter() - started
    started = time.perf_counter()
    compact = from_compact_bytes(blob)
    decode_s = time.perf_counter() - started
    result = scorer.compare(compact)
    sizes = section_sizes(blob)
    print(f"\n== {name}: {model.shape.n_components} shape / {model.texture.n_components} texture components, "
          f"SADM {model.sadm.kind}")
    print(f"float model: {saved:,} B saved (.npz with training parameters), {decoder_only:,} B decoder arrays only")
    met = "met" if len(blob) <= TARGET_BYTES else "NOT met"
    print(f"compact: {len(blob):,} B ({len(blob) / decoder_only:.1%} of the decoder arrays; "
          f"target <= {TARGET_BYTES:,}: {met}); encode {encode_s * 1e3:.0f} ms, "
          f"decode {decode_s * 1e3:.0f} ms")
    print("  " + "  ".join(f"{k} {v:,}" for k, v in sizes.items()))
    print(f"face PSNR 72:120: full {scorer.full_scores['sadm']:.3f} dB, compact {result['psnr']:.3f} dB, "
          f"loss {result['loss']:+.4f} dB (target < {TARGET_DB}: {'met' if result['loss'] < TARGET_DB else 'NOT met'})")
    print(f"whole-frame PSNR loss {result['loss_frame']:+.4f} dB; renders full vs compact: "
          f"{result['render_face']:.1f} dB face, {result['render_frame']:.1f} dB frame (luma)")
    print(f"true-texture rebuild (texture layer) loss {result['loss_true']:+.3f} dB "
          f"(renders {result['render_face_true']:.1f} dB face)")
    return {"name": name, "shape_components": model.shape.n_components,
            "texture_components": model.texture.n_components, "sadm": model.sadm.kind, "saved_bytes": saved,
            "decoder_bytes": decoder_only, "compact_bytes": len(blob), "sections": sizes,
            "encode_ms": encode_s * 1e3, "decode_ms": decode_s * 1e3, "full_face_psnr": scorer.full_scores["sadm"],
            **result}


def sweep(model: FaceModel, scorer: Scorer) -> list[dict]:
    default = CompactConfig()
    print(f"\n== sweep on the default model (5/{model.texture.n_components}): size and loss per setting "
          "(renders: PSNR between the full and compact models' renders)")
    print(f"{'setting':>22} {'bytes':>7} {'tbasis':>7} {'images':>7} {'sadm':>6} {'loss dB':>8} "
          f"{'frame loss':>10} {'render face':>11} {'render frame':>12} {'true loss':>9}")
    settings = ([(f"texture_step {step:g}", {"texture_step": step}) for step in SWEEP_STEPS]
                + [(f"jpeg {luma}/{chroma}", {"jpeg_luma": luma, "jpeg_chroma": chroma}) for luma, chroma in SWEEP_JPEG]
                + [("uncropped neutral", {"crop_neutral": False})]
                + [(f"sadm mantissa {bits}", {"sadm_mantissa_bits": bits}) for bits in SWEEP_MANTISSA])
    rows = []
    for label, change in settings:
        config = CompactConfig(**{**default.__dict__, **change})
        blob = to_compact_bytes(model, config)
        sizes = section_sizes(blob)
        r = scorer.compare(from_compact_bytes(blob))
        mark = "*" if config == default else " "
        print(f"{label:>21}{mark} {len(blob):7,} {sizes['tbasis']:7,} {sizes['neutral'] + sizes['plate']:7,} "
              f"{sizes['sadm']:6,} {r['loss']:+8.4f} {r['loss_frame']:+10.4f} {r['render_face']:11.1f} "
              f"{r['render_frame']:12.1f} {r['loss_true']:+9.3f}")
        rows.append({"setting": label, "default": config == default, "bytes": len(blob), "sections": sizes, **r})
    print("(* the default)")
    return rows


def main(argv: list[str] | None = None) -> None:
    from codec.bench import records

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--no-sweep", action="store_true", help="skip the sweep over quantisation settings")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    clip = read_video(carphone_path())
    tracked = track_clip(clip.frames, float(clip.fps))
    config = CompactConfig()
    print(f"compact settings: texture step {config.texture_step} grey levels, mean step {config.mean_step}, "
          f"JPEG luma {config.jpeg_luma} / chroma {config.jpeg_chroma}")
    default = None
    models = []
    for name, train_config in (("default", TrainConfig()), ("15 components", TrainConfig(texture_components=15)),
                               ("ensemble", TrainConfig(regressor="ensemble"))):
        if name == "ensemble" and default is not None and default[0].sadm.kind == "ensemble":
            continue  # the default already chose it
        model, _, _ = train(clip.frames[TRAIN], tracked.landmarks[TRAIN], clip.fps, train_config)
        scorer = Scorer(clip, tracked, model)
        models.append(report_model(name, model, scorer, config))
        if default is None:
            default = (model, scorer)
    rows = [] if args.no_sweep else sweep(*default)
    records.save(args.record, "compact_bench", {"config": dict(config.__dict__), "models": models, "sweep": rows,
                                                "target_bytes": TARGET_BYTES, "target_db": TARGET_DB}, argv)


def markdown(record: dict) -> str:
    """The record as two tables: each model's float and compact sizes and loss; the settings sweep."""
    f = record["figures"]
    lines = ["| model | float .npz, bytes | compact, bytes | face dB, full / compact | loss, dB | "
             "renders full vs compact, face dB | true-texture loss, dB |", "|---|---:|---:|---:|---:|---:|---:|"]
    for m in f["models"]:
        lines.append(f"| {m['name']}: {m['shape_components']} shape / {m['texture_components']} texture, "
                     f"SADM {m['sadm']} | {m['saved_bytes']} | **{m['compact_bytes']}** | "
                     f"{m['full_face_psnr']:.2f} / {m['psnr']:.2f} | {m['loss']:+.3f} | {m['render_face']:.1f} | "
                     f"{m['loss_true']:+.3f} |")
    c = f["config"]
    lines += ["", f"Compact settings: texture step {c['texture_step']} grey levels, JPEG luma {c['jpeg_luma']} / "
              f"chroma {c['jpeg_chroma']}; targets: at most {f['target_bytes']} bytes, under {f['target_db']} dB "
              "loss. Face PSNR on carphone 72:120, model trained on 0:72."]
    if f["sweep"]:
        lines += ["", "| setting (default model) | bytes | loss, dB | renders, face dB | true-texture loss, dB |",
                  "|---|---:|---:|---:|---:|"]
        lines += [f"| {r['setting']}{' (default)' if r['default'] else ''} | {r['bytes']} | {r['loss']:+.3f} | "
                  f"{r['render_face']:.1f} | {r['loss_true']:+.3f} |" for r in f["sweep"]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
