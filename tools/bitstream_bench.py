"""Bitstream bench: bits/frame (symbols, framing, total) and entropy-coder speed on synthetic data.

Run ``python3 -m tools.bitstream_bench [--record FILE]`` (a `codec.bench.records` record of every table;
:func:`markdown` renders it for docs/results.md). Data: ``bitstream.synthetic.talking_head_track`` (pose + 5
shape parameters, smooth motion plus landmark jitter, tuned to cost about what the carphone
prototype did at quality 50), scales trained on a different seed. Baselines, measured in the same
process: the empirical (histogram) entropy of the same symbols, and zlib -9 of the symbols as
int16. Prints figures only; nothing here asserts timings.
"""

from __future__ import annotations

import argparse
import io
import time
import zlib

import numpy as np

from bitstream import EntropyCoder, encode_stream, intra_mask_for, plan_packets, quant
from bitstream.synthetic import example_header, talking_head_track

FPS = 30000 / 1001


def _empirical_entropy_bits(symbols: np.ndarray, mask: np.ndarray) -> float:
    """Sum over components and intra/inter of n * H(histogram): an optimistic ideal (no model cost)."""
    total = 0.0
    for rows in (symbols[mask], symbols[~mask]):
        for d in range(rows.shape[1]):
            if rows.shape[0]:
                _, counts = np.unique(rows[:, d], return_counts=True)
                total -= float((counts * np.log2(counts / rows.shape[0])).sum())
    return total


def rate_table(n_frames: int, qualities: list[int], packet_sizes: list[int], intra_period: int) -> list[dict]:
    """bits/frame split per quality and frames-per-packet (printed; returned as rows)."""
    rows = []
    values = talking_head_track(n_frames, seed=1)
    print(f"\n## bits/frame, pose + 5 shape, {n_frames} frames, intra period {intra_period}")
    print("quality  F  latency_ms  symbols  (flush)  framing  header+end  total   | entropy  ratio  zlib   ratio")
    for q in qualities:
        for f in packet_sizes:
            header = example_header(n_frames, q, f, intra_period, seed=1)
            buf = io.BytesIO()
            enc = encode_stream(buf, header, values)
            b = enc.account.bits_per_frame()
            mask = intra_mask_for(n_frames, intra_period)
            h = _empirical_entropy_bits(enc.symbols, mask) / n_frames
            z = 8 * len(zlib.compress(enc.symbols.astype("<i2").tobytes(), 9)) / n_frames
            rows.append({"quality": q, "frames_per_packet": f, "intra_period": intra_period,
                         "latency_ms": 1000 * f / FPS, **b, "entropy": h, "zlib": z})
            print(
                f"{q:7d} {f:3d} {1000 * f / FPS:10.0f} {b['symbols']:8.2f} {b['flush']:7.2f} {b['framing']:8.2f} "
                f"{b['stream']:10.2f} {b['total']:7.2f}   | {h:7.2f} {b['symbols'] / h:6.3f} {z:6.1f} "
                f"{b['symbols'] / z:6.3f}"
            )
    return rows


def trim_saving(n_frames: int, packet_sizes: list[int]) -> list[dict]:
    """Payload bits/frame with constriction's whole-word flush vs the trimmed flush."""
    header = example_header(n_frames, 50, 10, 30, seed=1)
    values = talking_head_track(n_frames, seed=1)
    mask = intra_mask_for(n_frames, 30)
    symbols, _ = quant.encode(values, header.steps, mask, header.intra_offsets)
    coder = EntropyCoder(header.scales)
    print("\n## flush: payload bits/frame, whole 32-bit words vs trimmed (quality 50)")
    print("  F  ideal  words  trimmed  saved_bytes_per_packet")
    rows = []
    for f in packet_sizes:
        ideal = words = trimmed = 0.0
        plans = plan_packets(n_frames, f, 30)
        for p in plans:
            block, m = symbols[p.start : p.start + p.n_frames], mask[p.start : p.start + p.n_frames]
            ideal += coder.information_bits(block, m)
            words += 8 * len(coder.encode_group(block, m, trim=False))
            trimmed += 8 * len(coder.encode_group(block, m))
        print(f"{f:3d} {ideal / n_frames:6.2f} {words / n_frames:6.2f} {trimmed / n_frames:8.2f} "
              f"{(words - trimmed) / 8 / len(plans):10.2f}")
        rows.append({"frames_per_packet": f, "ideal": ideal / n_frames, "words": words / n_frames,
                     "trimmed": trimmed / n_frames, "saved_bytes_per_packet": (words - trimmed) / 8 / len(plans)})
    return rows


def speed(n_frames: int, frames_per_packet: int, repeats: int) -> dict:
    """Entropy coder frames/s (D = 9) for packets of ``frames_per_packet``, encode and decode."""
    header = example_header(n_frames, 50, frames_per_packet, 30, seed=1)
    values = talking_head_track(n_frames, seed=1)
    mask = intra_mask_for(n_frames, 30)
    symbols, _ = quant.encode(values, header.steps, mask, header.intra_offsets)
    coder = EntropyCoder(header.scales)
    plans = plan_packets(n_frames, frames_per_packet, 30)
    blocks = [(symbols[p.start : p.start + p.n_frames], mask[p.start : p.start + p.n_frames]) for p in plans]
    best_enc = best_dec = best_z = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        payloads = [coder.encode_group(b, m) for b, m in blocks]
        t1 = time.perf_counter()
        for (b, m), data in zip(blocks, payloads, strict=True):
            coder.decode_group(data, b.shape[0], b.shape[1], m)
        t2 = time.perf_counter()
        for b, _ in blocks:
            zlib.compress(b.astype("<i2").tobytes(), 9)
        t3 = time.perf_counter()
        best_enc, best_dec, best_z = min(best_enc, t1 - t0), min(best_dec, t2 - t1), min(best_z, t3 - t2)
    print(f"\n## entropy coder speed, D = 9, packets of {frames_per_packet} frames, best of {repeats}")
    print(f"encode {n_frames / best_enc:10.0f} frames/s (incl. flush trimming)")
    print(f"decode {n_frames / best_dec:10.0f} frames/s")
    print(f"zlib -9 per packet (baseline) {n_frames / best_z:10.0f} frames/s; encode is "
          f"{best_z / best_enc:.2f}x its speed")
    t0 = time.perf_counter()
    quant.encode(values, header.steps, mask, header.intra_offsets)
    t1 = time.perf_counter()
    quant.decode(symbols, header.steps, mask, header.intra_offsets)
    t2 = time.perf_counter()
    print(f"DPCM quantiser: encode {n_frames / (t1 - t0):10.0f} frames/s, decode {n_frames / (t2 - t1):10.0f} frames/s")
    figures = {"frames_per_packet": frames_per_packet, "repeats": repeats, "encode_fps": n_frames / best_enc,
               "decode_fps": n_frames / best_dec, "zlib_fps": n_frames / best_z,
               "dpcm_encode_fps": n_frames / (t1 - t0), "dpcm_decode_fps": n_frames / (t2 - t1)}
    best_stream = np.inf
    for _ in range(repeats):  # the whole path, frame by frame: DPCM, grouping, range coding, framing
        t0 = time.perf_counter()
        encode_stream(io.BytesIO(), header, values)
        best_stream = min(best_stream, time.perf_counter() - t0)
    print(f"encode_stream (packetiser, all of it): {n_frames / best_stream:10.0f} frames/s, best of {repeats}")
    figures["stream_encode_fps"] = n_frames / best_stream
    momentum = np.full(header.n_components, 0.5)  # second-order prediction: decoded frame by frame
    t0 = time.perf_counter()
    mom_symbols, _ = quant.encode(values, header.steps, mask, header.intra_offsets, momentum=momentum)
    t1 = time.perf_counter()
    quant.decode(mom_symbols, header.steps, mask, header.intra_offsets, momentum=momentum)
    t2 = time.perf_counter()
    print(f"DPCM with momentum: encode {n_frames / (t1 - t0):10.0f} frames/s, decode {n_frames / (t2 - t1):10.0f} "
          "frames/s")
    figures.update(momentum_encode_fps=n_frames / (t1 - t0), momentum_decode_fps=n_frames / (t2 - t1))
    return figures


def main(argv: list[str] | None = None) -> None:
    """Print every table."""
    from codec.bench import records

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=9000, help="frames per synthetic clip (default 5 min)")
    ap.add_argument("--repeats", type=int, default=3)
    records.add_record_option(ap)
    args = ap.parse_args(argv)
    packet_sizes = [1, 5, 6, 10, 15, 30]
    rates = rate_table(args.frames, [0, 25, 50, 75, 100], packet_sizes, 30)
    rates += rate_table(args.frames, [50], [10, 30], 60)
    rates += rate_table(args.frames, [50], [10, 30], 0)
    trim = trim_saving(args.frames, packet_sizes)
    speeds = [speed(args.frames, 10, args.repeats), speed(args.frames, 1, args.repeats)]
    records.save(args.record, "bitstream_bench", {"frames": args.frames, "rates": rates, "flush": trim,
                                                  "speed": speeds}, argv)


def markdown(record: dict) -> str:
    """The record as three tables: bits/frame (intra every second), flush trimming, coder speed."""
    f = record["figures"]
    lines = [f"Synthetic pose + 5 shape track of {f['frames']} frames (`bitstream.synthetic`), bits/frame:", "",
             "| quality | frames/packet | intra period | symbols | framing | header + end | total | "
             "histogram entropy | zlib -9 |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in f["rates"]:
        lines.append(f"| {r['quality']} | {r['frames_per_packet']} | {r['intra_period']} | {r['symbols']:.2f} | "
                     f"{r['framing']:.2f} | {r['stream']:.2f} | {r['total']:.2f} | {r['entropy']:.2f} | "
                     f"{r['zlib']:.1f} |")
    lines += ["", "| frames/packet | ideal | whole 32-bit words | trimmed flush | saved bytes/packet |",
              "|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['frames_per_packet']} | {r['ideal']:.2f} | {r['words']:.2f} | {r['trimmed']:.2f} | "
              f"{r['saved_bytes_per_packet']:.2f} |" for r in f["flush"]]
    lines += ["", "| frames/packet | encode, frames/s | decode, frames/s | zlib -9, frames/s | DPCM encode / decode "
              "| DPCM with momentum encode / decode |", "|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['frames_per_packet']} | {r['encode_fps']:.0f} | {r['decode_fps']:.0f} | {r['zlib_fps']:.0f} | "
              f"{r['dpcm_encode_fps']:.0f} / {r['dpcm_decode_fps']:.0f} | {r['momentum_encode_fps']:.0f} / "
              f"{r['momentum_decode_fps']:.0f} |" for r in f["speed"]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
