"""Quantiser sweep: bits per frame (headers included) and face-PSNR loss against `sadm synth`.

Why: the bitstream issue's bar is one operating point with two numbers, <= 36 bits/frame with every
byte of the stream counted (header, packets, CRCs, flushes, intra frames, end marker; model
excluded) AND a decoded face PSNR within 0.15 dB of what `sadm synth` makes from the unquantised
parameters. One held-out split of 48 frames is a noisy judge of a quantiser (a step change can move
its face PSNR by +-0.03 dB either way), so this sweeps two held-out splits of the same clip.

Per split (train on the first range, code the second, which the model never saw): train and save
a model as ``sadm train`` does, track the test frames as ``sadm encode`` does, then for every
quality and dead-zone rounding offset encode (without ``--embed-model``: the receiver holds the
``.npz``, so no compaction loss), decode, and score the decoded frames against the originals.
The reference is the same model rendering the same tracked parameters unquantised (what
``sadm synth`` prints for these frames). Prints one row per setting; nothing is asserted.

Run ``python3 -m tools.quant_sweep [CLIP] [--splits 0:72/72:120 48:120/0:48] [--qualities 0,50,52]
[--roundings 0.5,0.35] [--record FILE]``. CLIP defaults to the bundled carphone; the record
(`codec.bench.records`) holds every row, which :func:`markdown` renders as the table in docs/results.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def split_ranges(text: str) -> tuple[str, str]:
    """argparse type: "TRAIN/TEST" frame ranges, e.g. "0:72/72:120" -> ("0:72", "72:120")."""
    train, sep, test = text.partition("/")
    if not sep or not train or not test:
        raise argparse.ArgumentTypeError(f"split {text!r}: expected TRAIN/TEST, e.g. 0:72/72:120")
    return train, test


#: The held-out splits the tools measure by default: train on the first 60 % / test on the rest,
#: and train on the last 60 % / test on the first 40 % (carphone's 120 frames).
DEFAULT_SPLITS = (("0:72", "72:120"), ("48:120", "0:48"))


def add_clip_and_splits(parser: argparse.ArgumentParser) -> None:
    """The ``CLIP`` argument and ``--splits TRAIN/TEST ...`` shared by the held-out-split tools."""
    parser.add_argument("clip", nargs="?", help="video file (default: the bundled carphone clip)")
    parser.add_argument("--splits", nargs="+", type=split_ranges, default=DEFAULT_SPLITS,
                        help="TRAIN/TEST frame ranges (default: " + " ".join(f"{a}/{b}" for a, b in DEFAULT_SPLITS)
                        + ")")


def sweep_split(path: str, train_range: str, test_range: str, qualities: list[int], roundings: list[float],
                workdir: str) -> list[dict]:
    """Rows (one per quality x rounding) for one train/test split of the clip at ``path``."""
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters
    from codec.metrics import clip_scores
    from codec.model.face_model import FaceModel, TrainConfig, train
    from codec.parameters import render_parameters
    from codec.synthesis import track_clip
    from codec.video import read_video
    from codec.wire import WireModel

    clip = read_video(path, train_range)
    tracked = track_clip(clip.frames, float(clip.fps))
    trained, _, _ = train(clip.frames, tracked.landmarks, clip.fps, TrainConfig(), meta={"frames": train_range})
    model_path = os.path.join(workdir, f"model_{train_range.replace(':', '-')}.npz")
    trained.save(model_path)
    model = FaceModel.load(model_path)  # what `sadm encode -m` works with
    test = read_video(path, test_range)
    tracked = track_clip(test.frames, float(test.fps), model=model)
    found = tracked.found
    wire = WireModel.exact_of(model)
    values = analyse_frames(model, test.frames, tracked.landmarks, found, texture=False)
    reference = render_parameters(model, values, texture=False)
    synth = float(clip_scores(test.frames[found], reference[found], tracked.landmarks[found])["face_psnr"].mean())
    rows = []
    for quality in qualities:
        for rounding in roundings:
            settings = EncoderSettings(quality=quality, rounding=rounding)
            data, encoded, _ = encode_parameters(wire, values, settings, test.fps, shot_changes=tracked.shot_change)
            decoded = render_clip(decode_bytes(data, wire=wire, where="sweep"))
            face = float(clip_scores(test.frames[found], decoded[found], tracked.landmarks[found])["face_psnr"].mean())
            bits = encoded.account.bits_per_frame()
            rows.append({"split": f"{train_range}/{test_range}", "quality": quality, "rounding": rounding,
                         "frames": len(values), "bytes": len(data), "packets_bits": bits["symbols"] + bits["framing"],
                         "header_end_bits": bits["stream"], "total_bits": bits["total"],
                         "kbps": bits["total"] * float(test.fps) / 1000.0, "face_db": face, "synth_db": synth,
                         "loss_db": synth - face})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.quant_sweep", description=__doc__.splitlines()[0])
    add_clip_and_splits(parser)
    parser.add_argument("--qualities", type=_ints, default=[0, 40, 50, 52, 55, 60, 100])
    parser.add_argument("--roundings", type=_floats, default=[0.5, 0.35],
                        help="dead-zone rounding offsets (0.5 = round to nearest)")
    from codec.bench import records

    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.encoder import DEFAULT_QUALITY
    from codec.errors import SadmError
    from codec.video import carphone_path

    started = time.perf_counter()
    try:
        path = args.clip or carphone_path()
        with tempfile.TemporaryDirectory() as workdir:
            rows = [row for train_range, test_range in args.splits
                    for row in sweep_split(path, train_range, test_range, args.qualities, args.roundings, workdir)]
    except SadmError as exc:
        sys.stderr.write(f"quant_sweep: error: {exc}\n")
        return 1
    print(f"# quantiser sweep on {os.path.basename(path)} (model excluded; decoded with the .npz model)")
    print("split          quality rounding  packets  header+end  total bits/frame  kbit/s   face dB  synth dB  loss dB")
    for r in rows:
        print(f"{r['split']:14s} {r['quality']:7d} {r['rounding']:8.2f} {r['packets_bits']:8.1f}"
              f" {r['header_end_bits']:11.1f} {r['total_bits']:17.1f} {r['kbps']:7.3f} {r['face_db']:9.2f}"
              f" {r['synth_db']:9.2f} {r['loss_db']:8.3f}")
    print(f"bar: total <= 36 bits/frame and loss <= 0.15 dB at the default quality ({DEFAULT_QUALITY}), "
          f"total <= 20 bits/frame at quality 0; {time.perf_counter() - started:.0f} s")
    records.save(args.record, "quant_sweep", {"clip": os.path.basename(path), "default_quality": DEFAULT_QUALITY,
                                              "rows": rows, "seconds": time.perf_counter() - started}, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as a table: per quality, bits/frame all in and the loss against `sadm synth`, per split
    (round-to-nearest rows; the dead-zone rows follow in a second table when there are any)."""
    f = record["figures"]
    rows, default = f["rows"], f["default_quality"]
    splits = list(dict.fromkeys(r["split"] for r in rows))
    tables = []
    for rounding in dict.fromkeys(r["rounding"] for r in rows):
        lines = [f"| quality (rounding {rounding:g}) | "
                 + " | ".join(f"{s.replace('/', ' → ')}: bits/frame, loss" for s in splits) + " |",
                 "|---" + "|---" * len(splits) + "|"]
        for quality in dict.fromkeys(r["quality"] for r in rows):
            cells = []
            for s in splits:
                r = next(r for r in rows if (r["split"], r["quality"], r["rounding"]) == (s, quality, rounding))
                cells.append(f"{r['total_bits']:.1f}, {r['loss_db']:.2f} dB")
            label = f"**{quality} (default)**" if quality == default else str(quality)
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        tables.append("\n".join(lines))
    note = (f"\n\n{f['clip']}; every byte counted (header, packets, end marker), model excluded; loss = "
            "`sadm synth`'s face PSNR from the same tracked points minus the decoded face PSNR.")
    return "\n\n".join(tables) + note + "\n"


if __name__ == "__main__":
    sys.exit(main())
