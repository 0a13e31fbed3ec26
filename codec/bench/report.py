"""The benchmark's text: table.md, the README headline, results.csv and the summary `sadm bench` prints."""

from __future__ import annotations

import csv
import json
import math

from codec.bench.methods import OVERLAP_LABEL, REFINED, display_name
from codec.bench.scoring import Point
from codec.encoder import DEFAULT_QUALITY


def _fmt(value, digits: int = 2, empty: str = "—") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return empty
    return f"{value:.{digits}f}"


def table_markdown(result: dict, by_method: dict[str, list[Point]]) -> str:
    """table.md: every point, the floors, BD numbers, the bar and the texture-updating payoff."""
    meta = result["meta"]
    tag = f" — **{OVERLAP_LABEL}**" if meta["train_eq_test"] else ""
    lines = [f"# Rate-distortion benchmark: {meta['video_name']}, train {meta['train']}, test {meta['test']}{tag}", "",
             f"Command: `{meta['command']}`  ", f"Test: {meta['test_frames']} frames at {meta['fps']:.3f} fps "
             f"({meta['test_seconds']:.2f} s), {meta['frames_scored']} with a face found (scored); "
             f"{meta['width']}x{meta['height']}. Run time {meta['seconds']:.0f} s, {meta['jobs']} job(s).", "",
             "Rates from the bytes (kbit/s = 1000 bit/s over the test clip); ours without the model, `+model` "
             f"columns add the {meta['model_wire_bytes']}-byte model (wire form) amortised over this clip / a "
             "10-minute call; `steady` leaves out one-time start-up bytes (our stream headers; the codecs' key "
             "frame). PSNR: luma, dB; face = hull of the landmarks found on the original frame; colour = YCbCr "
             "6:1:1. Crop runs code only the face window (no full/colour PSNR).", ""]
    if meta["train_eq_test"]:
        lines += [f"**{OVERLAP_LABEL}**: the test frames overlap the training frames, so the model has seen them.", ""]
    lines += ["| method | setting | kbit/s | bits/frame | +model clip | +model 10 min | steady kbit/s | face dB | "
              "face dB, 5th pct | full dB | colour dB | enc ms/f | dec ms/f |", "|" + "---|" * 13]
    for method, pts in by_method.items():
        for p in pts:
            r = p.rates
            lines.append(f"| {display_name(method)} | {p.label} | {_fmt(r['kbps'])} | {_fmt(r['bits_per_frame'], 0)} | "
                         f"{_fmt(r['kbps_with_model_clip'], 1)} | {_fmt(r['kbps_with_model_10min'])} | "
                         f"{_fmt(r.get('kbps_steady'))} | {_fmt(p.psnr['face_psnr'])} | "
                         f"{_fmt(p.psnr.get('face_psnr_p5'))} | {_fmt(p.psnr['full_psnr'])} | "
                         f"{_fmt(p.psnr['colour_psnr'])} | {_fmt(p.encode_ms, 1)} | {_fmt(p.decode_ms, 1)} |")
    return "\n".join(lines + _analysis_lines(result, tag, "##")) + "\n"


def _analysis_lines(result: dict, tag: str, level: str) -> list[str]:
    """The floors, BD numbers, the bar and the texture-updating payoff, as markdown lines."""
    lines = ["", f"{level} Conventional floors (lowest reachable rate, low delay){tag}", "",
              "| codec | floor kbit/s | bits/frame | of which key frame, bytes | how | face dB |",
              "|---|---|---|---|---|---|"]
    for f in result["floors"]:
        lines.append(f"| {display_name(f['method'])} | {_fmt(f['kbps'])} | {_fmt(f['bits_per_frame'], 0)} | "
                     f"{f['key_frame_bytes']} | {f['label']} | {_fmt(f['face_psnr'])} |")
    for method, reason in result["skipped"].items():
        lines.append(f"| {display_name(method)} | skipped: {reason} | | | | |")
    lines += _bd_lines(result["bd"], "SADM", level, tag)
    if result.get("bd_appearance"):
        lines += _bd_lines(result["bd_appearance"], "SADM + appearance layer", level, tag)
    if result.get("bd_surround"):
        lines += _bd_lines(result["bd_surround"], "SADM + surround layer", level, tag, "full-frame PSNR")
    return lines + _bar_and_payoff_lines(result, tag, level)


def _bd_lines(rows: list[dict], ours: str, level: str, tag: str, measure: str = "face PSNR") -> list[str]:
    """One BD table: ``ours`` (the rows' reference curve) against each other curve, on ``measure``."""
    lines = ["", f"{level} BD-rate / BD-PSNR of {ours} against each method ({measure}, PCHIP){tag}", "",
             f"BD-rate < 0: {ours} needs that much fewer bits at equal {measure}; BD-PSNR > 0: its {measure} is "
             "that much higher at equal rate. Only where the curves overlap.", "",
             f"| vs | BD-rate | over {measure} | BD-PSNR | over rate |", "|---|---|---|---|---|"]
    for row in rows:
        if row.get("bd_rate_overlap") is None:
            lines.append(f"| {display_name(row['method'])} | — | {row.get('note', '')} | — | |")
            continue
        rate = f"{row['bd_rate']:+.1f} %" if row["bd_rate_overlap"] else "no overlap"
        over_r = ("{:.2f}–{:.2f} dB".format(*row["bd_rate_interval_db"]) if row["bd_rate_overlap"] else
                  "ours {:.2f}–{:.2f} dB vs {:.2f}–{:.2f} dB".format(*row["psnr_range_sadm"], *row["psnr_range_other"]))
        psnr = f"{row['bd_psnr']:+.2f} dB" if row["bd_psnr_overlap"] else "no overlap"
        over_p = ("{:.2f}–{:.2f} kbit/s".format(*row["bd_psnr_interval_kbps"]) if row["bd_psnr_overlap"] else
                  "ours {:.2f}–{:.2f} vs {:.2f}–{:.2f} kbit/s".format(*row["rate_range_sadm"],
                                                                      *row["rate_range_other"]))
        lines.append(f"| {display_name(row['method'])} | {rate} | {over_r} | {psnr} | {over_p} |")
    return lines


def _bar_and_payoff_lines(result: dict, tag: str, level: str) -> list[str]:
    """The x265 bar and where texture updating starts paying off, as markdown lines."""
    lines = ["", f"{level} The bar{tag}", "", f"Rule: {result['bar']['rule']}.", ""]
    for v in result["bar"]["variants"]:
        best = v["sadm_best_under_limit"]
        low = v["sadm_lowest"]
        verdict = "**met**" if v["met"] else "**not met**"
        if best is None:
            detail = (f"no SADM point is at or under {v['limit_kbps']:.2f} kbit/s; SADM's lowest ({low['label']}) is "
                      f"{low['kbps']:.2f} kbit/s = 1/{1 / low['fraction_of_floor']:.1f} of the floor, at "
                      f"{low['face_psnr']:.2f} dB")
        else:
            detail = f"SADM {best['label']} at {best['kbps']:.2f} kbit/s gives {best['face_psnr']:.2f} dB"
        steady = v["steady_state"]
        lines.append(f"- vs {display_name(v['x265'])}: floor {v['floor_kbps']:.2f} kbit/s at "
                     f"{v['floor_face_psnr']:.2f} dB, "
                     f"limit {v['limit_kbps']:.2f} kbit/s: {detail} — {verdict}. Without one-time start-up bytes "
                     f"(x265 floor {_fmt(steady['x265_floor_kbps_steady'])} kbit/s steady): "
                     f"{'met' if steady['met'] else 'not met'}.")
    if not result["bar"]["variants"]:
        lines.append("- not evaluated (needs the sadm and x265 curves).")
    lines += ["", f"{level} Where texture updating starts paying off{tag}", ""]
    for row in result["payoff"]:
        if row["pays_off_from_kbps"] is None:
            lines.append(f"- {display_name(row['method'])}: never exceeds SADM's best face PSNR "
                         f"({row['sadm_ceiling_db']:.2f} dB) in its range "
                         f"{row['range_kbps'][0]:.1f}–{row['range_kbps'][1]:.1f} kbit/s "
                         f"({row['range_db'][0]:.2f}–{row['range_db'][1]:.2f} dB).")
        else:
            x265 = row["x265_best_at_that_rate"]
            x265 = f"{x265:.2f} dB" if x265 is not None else "not measured (outside its curve)"
            lines.append(f"- {display_name(row['method'])}: first beats SADM's best "
                         f"({row['sadm_ceiling_db']:.2f} dB) at "
                         f"{row['pays_off_from_kbps']:.1f} kbit/s ({row['label']}, {row['at_face_psnr']:.2f} dB, "
                         f"{row['margin_db']:+.2f} dB); x265 "
                         f"(best of full frame and crop) at that rate: {x265}.")
    if not result["payoff"]:
        lines.append("- not evaluated (needs sadm and a texture-updating method).")
    notes = result.get("notes", [])
    if notes:
        lines += ["", f"{level} Notes", ""] + [f"- {n}" for n in notes]
    return lines


def headline(record: dict, *, every_regressor: bool = False) -> str:
    """One row per curve of a `sadm bench` record: its rate and face PSNR from the lowest to the highest
    point (SADM's default quality beside it), model excluded, and SADM's BD-rate against it.
    ``every_regressor``: also the curves of SADM refitted with each regressor (``--regressors``)."""
    f = record["figures"]
    by_method: dict[str, list[dict]] = {}
    for p in f["points"]:
        if every_regressor or not p["method"].startswith("sadm-") or p["method"] == REFINED:
            by_method.setdefault(p["method"], []).append(p)
    bd = {row["method"]: row for row in f["bd"]}
    lines = ["| method | rate, kbit/s (model excluded) | face PSNR, dB | SADM's BD-rate against it |",
             "|---|---|---|---|"]
    for method, pts in by_method.items():
        pts = sorted(pts, key=lambda p: p["measures"]["kbps"])
        low, high = pts[0]["measures"], pts[-1]["measures"]
        name = display_name(method)
        default = next((p for p in pts if p["label"] == f"q{DEFAULT_QUALITY}"), None)
        if default is not None and method.startswith("sadm"):
            m = default["measures"]
            name += f" {pts[0]['label']} … {pts[-1]['label']} (q{DEFAULT_QUALITY}: {m['kbps']:.2f} kbit/s, " \
                    f"{m['face_psnr']:.2f} dB)"
        elif any(p["floor"] for p in pts):
            name += f" (floor and {len(pts) - 1} higher rates)"
        elif len(pts) > 1:
            name += f" {pts[0]['label']} … {pts[-1]['label']}"
        row = bd.get(method, {})
        rate = ("(the reference)" if method == "sadm" else f"{row['bd_rate']:+.1f} %" if row.get("bd_rate_overlap")
                else "no overlap")
        if len(pts) == 1:
            lines.append(f"| {name} | {low['kbps']:.2f} | {_fmt(low['face_psnr'])} | {rate} |")
        else:
            lines.append(f"| {name} | {low['kbps']:.2f} … {high['kbps']:.2f} | {_fmt(low['face_psnr'])} … "
                         f"{_fmt(high['face_psnr'])} | {rate} |")
    meta = f["meta"]
    lines += ["", f"{meta['video_name']}: model trained on frames {meta['train']}, frames {meta['test']} coded "
              f"({meta['test_frames']} frames, never seen in training); face PSNR is luma over the landmarks' hull."]
    return "\n".join(lines) + "\n"


def markdown(record: dict) -> str:
    """The record for docs/results.md: the headline table, then floors, BD numbers, bar and payoff."""
    f = record["figures"]
    tag = f" — **{OVERLAP_LABEL}**" if f["meta"]["train_eq_test"] else ""
    return headline(record, every_regressor=True) + "\n".join(_analysis_lines(f, tag, "####")) + "\n"


def write_csv(path: str, records: list[dict]) -> None:
    columns = ["method", "family", "label", "floor", "train_eq_test", "bytes", "kbps", "bits_per_frame",
               "kbps_with_model_clip", "kbps_with_model_10min", "kbps_steady", "model_bytes", "face_psnr",
               "face_psnr_p5", "head_psnr", "full_psnr", "colour_psnr", "encode_ms_per_frame", "decode_ms_per_frame",
               "files", "settings"]
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for r in records:
            m = r["measures"]
            row = [r["method"], r["family"], r["label"], r["floor"], r["train_eq_test"]]
            row += [m.get(c) for c in columns[5:19]]
            row += [";".join(r["files"]), json.dumps(r["settings"], sort_keys=True)]
            writer.writerow(["" if v is None else v for v in row])


def summary(result: dict) -> str:
    """The lines `sadm bench` prints at the end."""
    meta = result["meta"]
    tag = f" [{OVERLAP_LABEL}]" if meta["train_eq_test"] else ""
    lines = [f"bench{tag}: {meta['video_name']} train {meta['train']} test {meta['test']}: "
             f"{len(result['points'])} points in {meta['seconds']:.0f} s"]
    for f in result["floors"]:
        lines.append(f"  floor {display_name(f['method']):18s} {f['kbps']:7.2f} kbit/s  face {f['face_psnr']:.2f} dB")
    for row in result["bd"]:
        if row.get("bd_rate_overlap") is None:
            continue
        rate = f"{row['bd_rate']:+.1f} %" if row["bd_rate_overlap"] else "no overlap"
        psnr = f"{row['bd_psnr']:+.2f} dB" if row["bd_psnr_overlap"] else "no overlap"
        lines.append(f"  SADM vs {display_name(row['method']):22s} BD-rate {rate:>12s}   BD-PSNR {psnr:>12s}")
    bar = result["bar"]
    if bar["variants"]:
        lines.append("  bar (" + bar["rule"] + "): " + ", ".join(
            f"vs {display_name(v['x265'])} {'met' if v['met'] else 'not met'}" for v in bar["variants"]))
    for method, reason in result["skipped"].items():
        lines.append(f"  skipped {method}: {reason}")
    return "\n".join(lines)
