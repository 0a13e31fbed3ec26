"""Measures of one operating point (rates from bytes, PSNR in dB) and of the curves (BD, the bar, the payoff)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from codec.bench.methods import CALL_SECONDS
from codec.errors import SadmError

#: Percentile of the per-frame face PSNR reported beside the mean (`score_frames`).
LOW_PERCENTILE = 5.0


def rate_measures(n_bytes: int, n_frames: int, fps: float | Fraction, model_bytes: int = 0) -> dict[str, float]:
    """Rates from a byte count: kbit/s over ``n_frames / fps`` seconds and bits per frame, plus the
    same with ``model_bytes`` (sent once) amortised over the clip and over a 10-minute call."""
    seconds = n_frames / float(fps)
    kbps = 8.0 * n_bytes / seconds / 1000.0
    return {
        "bytes": int(n_bytes),
        "kbps": kbps,
        "bits_per_frame": 8.0 * n_bytes / n_frames,
        "kbps_with_model_clip": 8.0 * (n_bytes + model_bytes) / seconds / 1000.0,
        "kbps_with_model_10min": kbps + 8.0 * model_bytes / CALL_SECONDS / 1000.0,
        "model_bytes": int(model_bytes),
    }


def score_frames(references: np.ndarray, decoded: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                 *, crop: tuple[int, int, int, int] | None = None) -> dict:
    """Mean and per-frame PSNR (dB) of decoded YCrCb frames, over the frames with a face found.

    With ``crop`` (x, y, w, h), ``decoded`` holds frames whose pixels outside the window are the
    original's (nothing was coded there); only the face PSNR is defined, and the face hull must lie
    inside the window.
    """
    from codec.metrics import frame_scores, hull_mask

    keys = ("face_psnr", "head_psnr", "full_psnr", "colour_psnr")
    per_frame = {k: np.full(len(references), np.nan) for k in keys}
    outside = 0
    for i in np.flatnonzero(found):
        scores = frame_scores(references[i], decoded[i], landmarks[i])
        for k in keys:
            per_frame[k][i] = scores[k]
        if crop is not None:
            x, y, w, h = crop
            mask = hull_mask(landmarks[i], references[i].shape)
            inside = np.zeros_like(mask)
            inside[y:y + h, x:x + w] = True
            outside += int((mask & ~inside).sum())
    if crop is not None:
        if outside:
            raise SadmError(f"face crop {crop} leaves {outside} face pixels outside the coded window")
        for k in ("head_psnr", "full_psnr", "colour_psnr"):
            per_frame[k][:] = np.nan
    means = {k: (float(np.nanmean(v)) if np.isfinite(v).any() else None) for k, v in per_frame.items()}
    # The worst frames matter as much as the mean: a codec wrong on one frame in twenty is wrong in
    # every call. The 5th percentile of the per-frame face PSNR says how bad those are.
    face = per_frame["face_psnr"]
    means["face_psnr_p5"] = (float(np.nanpercentile(face, LOW_PERCENTILE)) if np.isfinite(face).any() else None)
    return {"means": means, "per_frame_face": face}


@dataclass
class Point:
    """One operating point of one method."""

    method: str
    family: str  # "sadm", "texture", "pixel" or "conventional"
    label: str  # short setting for tables ("q50", "floor (crf51)" ...)
    settings: dict
    rates: dict  # `rate_measures` + kbps_steady
    psnr: dict  # face/head/full/colour means (dB or None)
    per_frame_face: np.ndarray
    encode_ms: float
    decode_ms: float
    files: list[str] = field(default_factory=list)
    floor: bool = False
    still: np.ndarray | None = None  # the decoded still frame (YCrCb), for the side-by-side

    @property
    def kbps(self) -> float:
        return float(self.rates["kbps"])

    @property
    def face(self) -> float:
        return float(self.psnr["face_psnr"])

    def record(self, overlap: bool) -> dict:
        return {
            "method": self.method, "family": self.family, "label": self.label, "floor": self.floor,
            "settings": jsonable(self.settings), "files": self.files, "train_eq_test": overlap,
            "measures": jsonable({**self.rates, **self.psnr, "encode_ms_per_frame": self.encode_ms,
                                   "decode_ms_per_frame": self.decode_ms}),
            "per_frame": {"face_psnr": jsonable(self.per_frame_face)},
        }


def jsonable(value):
    """JSON-ready copy: numpy scalars/arrays to Python, tuples to lists, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, Fraction):
        return f"{value.numerator}/{value.denominator}"
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def curves(points: list[Point]) -> dict[str, list[Point]]:
    """Points per method, sorted by rate."""
    out: dict[str, list[Point]] = {}
    for p in points:
        out.setdefault(p.method, []).append(p)
    return {m: sorted(ps, key=lambda p: p.kbps) for m, ps in out.items()}


def bd_table(by_method: dict[str, list[Point]], reference: str = "sadm", metric: str = "face_psnr") -> list[dict]:
    """BD-rate and BD-PSNR (``metric``: face PSNR, or ``full_psnr``, the full frame's; then the
    face-crop runs, which code only the face, are left out) of ``reference`` relative to every
    other curve.

    BD-rate < 0: SADM needs fewer bits for the same face PSNR; BD-PSNR > 0: SADM is better at the
    same rate. Computed only over the interval both curves cover, reported as no overlap otherwise.
    """
    from codec.bench.bdrate import bd_psnr, bd_rate

    ref = by_method.get(reference, [])
    rows = []

    def quality(pts: list[Point]) -> list[float]:
        return [float(p.psnr[metric]) for p in pts]

    for method, pts in by_method.items():
        if method == reference or (metric == "full_psnr" and method.endswith("-crop")):
            continue
        row = {"method": method, "reference": reference, "metric": metric}
        try:
            rate = bd_rate([p.kbps for p in pts], quality(pts), [p.kbps for p in ref], quality(ref))
            psnr = bd_psnr([p.kbps for p in pts], quality(pts), [p.kbps for p in ref], quality(ref))
        except ValueError as exc:
            row.update(bd_rate=None, bd_psnr=None, note=str(exc))
            rows.append(row)
            continue
        row.update(
            bd_rate=rate.value, bd_rate_overlap=rate.overlap, bd_rate_interval_db=rate.interval,
            bd_rate_overlap_fraction=rate.overlap_fraction, bd_psnr=psnr.value, bd_psnr_overlap=psnr.overlap,
            bd_psnr_interval_kbps=psnr.interval, psnr_range_other=rate.range_a, psnr_range_sadm=rate.range_b,
            rate_range_other=psnr.range_a, rate_range_sadm=psnr.range_b, notes=list(rate.notes + psnr.notes),
            text_rate=str(rate), text_psnr=str(psnr),
        )
        rows.append(row)
    return rows


def _interp_face(pts: list[Point], kbps: float) -> float | None:
    """Face PSNR of a curve at ``kbps`` (linear in log rate between its points); None outside it."""
    rates = np.log10([p.kbps for p in pts])
    if not rates[0] <= math.log10(kbps) <= rates[-1]:
        return None
    return float(np.interp(math.log10(kbps), rates, [p.face for p in pts]))


def bar_check(by_method: dict[str, list[Point]]) -> dict:
    """The project's bar: at <= 1/5 of the x265 floor rate, SADM's face PSNR >= x265's at its floor."""
    sadm = by_method.get("sadm", [])
    out: dict = {"rule": "at <= 1/5 of the x265 floor rate, SADM face PSNR >= x265 face PSNR at its floor",
                 "variants": []}
    for method in ("x265", "x265-crop"):
        floor = next((p for p in by_method.get(method, []) if p.floor), None)
        if floor is None or not sadm:
            continue
        limit = floor.kbps / 5.0
        under = [p for p in sadm if p.kbps <= limit]
        best = max(under, key=lambda p: p.face) if under else None
        lowest = min(sadm, key=lambda p: p.kbps)
        steady_limit = (floor.rates.get("kbps_steady") or math.nan) / 5.0
        steady_under = [p for p in sadm if p.rates["kbps_steady"] <= steady_limit]
        out["variants"].append({
            "x265": method, "floor_kbps": floor.kbps, "floor_face_psnr": floor.face, "limit_kbps": limit,
            "sadm_points_under_limit": [p.label for p in under],
            "sadm_best_under_limit": None if best is None else {"label": best.label, "kbps": best.kbps,
                                                                "face_psnr": best.face},
            "met": best is not None and best.face >= floor.face,
            "sadm_lowest": {"label": lowest.label, "kbps": lowest.kbps, "face_psnr": lowest.face,
                            "fraction_of_floor": lowest.kbps / floor.kbps},
            "steady_state": {"x265_floor_kbps_steady": floor.rates.get("kbps_steady"),
                             "sadm_best_under_limit": max((p.face for p in steady_under), default=None),
                             "met": bool(steady_under) and max(p.face for p in steady_under) >= floor.face},
        })
    out["met"] = bool(out["variants"]) and all(v["met"] for v in out["variants"])
    return out


def texture_payoff(by_method: dict[str, list[Point]]) -> list[dict]:
    """Where each texture-updating method starts paying off: the lowest rate at which its face PSNR
    exceeds the best SADM reaches at any of its rates, and what x265 gives at that rate."""
    sadm = by_method.get("sadm", [])
    if not sadm:
        return []
    ceiling = max(p.face for p in sadm)
    x265 = [by_method[m] for m in ("x265", "x265-crop") if m in by_method]
    rows = []
    for method in ("texture", "pixel-jpeg", "pixel-webp"):
        pts = by_method.get(method)
        if not pts:
            continue
        first = next((p for p in pts if p.face > ceiling), None)
        row = {"method": method, "sadm_ceiling_db": ceiling, "range_kbps": [pts[0].kbps, pts[-1].kbps],
               "range_db": [min(p.face for p in pts), max(p.face for p in pts)]}
        if first is None:
            row["pays_off_from_kbps"] = None
        else:
            at = [v for v in (_interp_face(c, first.kbps) for c in x265) if v is not None]
            row.update(pays_off_from_kbps=first.kbps, at_face_psnr=first.face, label=first.label,
                       margin_db=first.face - ceiling,
                       x265_best_at_that_rate=max(at) if at else None)
        rows.append(row)
    return rows
