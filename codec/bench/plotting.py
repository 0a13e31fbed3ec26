"""The benchmark's figures: rate-distortion curves, face PSNR per frame, the side-by-side still (PNG)."""

from __future__ import annotations

import numpy as np

from codec.bench.methods import APPEARANCE, REFERENCE_QUALITY, REFINED, STILL_SCALE, SURROUND, display_name
from codec.bench.scoring import Point

_COLOURS = {"sadm": "#d62728", REFINED: "#7b0f10", APPEARANCE: "#e377c2", SURROUND: "#000000",
            "texture": "#ff7f0e", "pixel-jpeg": "#8c564b", "pixel-webp": "#9467bd",
            "x264": "#1f77b4", "x265": "#2ca02c", "av1": "#17becf", "vp9": "#7f7f7f"}
_MARKERS = {"sadm": "o", REFINED: "*", APPEARANCE: "d", SURROUND: "o",
            "texture": "s", "pixel-jpeg": "^", "pixel-webp": "v", "x264": "D", "x265": "P",
            "av1": "X", "vp9": "h"}


_REGRESSOR_COLOURS = {"linear": "#f4a6a6", "poly2": "#e7b37a", "mlp": "#c9a0dc", "svr": "#a6cee3",
                      "krr": "#b2df8a", "ensemble": "#fb9a99"}


def _style(method: str) -> dict:
    base = method.removesuffix("-crop")
    if base.startswith("sadm-") and base != REFINED:
        return {"color": _REGRESSOR_COLOURS.get(base[5:], "#cccccc"), "marker": ".", "linestyle": "-",
                "linewidth": 1.0}
    style = {"color": _COLOURS.get(base, "k"), "marker": _MARKERS.get(base, "o"), "linewidth": 1.6,
             "linestyle": "--" if method.endswith("-crop") else "-"}
    if method in ("sadm", REFINED, SURROUND):
        style["linewidth"] = 2.4
    return style


def plot_rd(by_method: dict[str, list[Point]], measure: str, path: str, title: str, bar: dict | None) -> None:
    """PSNR (dB) against kbit/s on a log axis, one curve per method; conventional floors ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11.5, 6.0), dpi=110)
    for method, pts in by_method.items():
        pts = [p for p in pts if p.psnr.get(measure) is not None]
        if not pts:
            continue
        style = _style(method)
        ax.plot([p.kbps for p in pts], [p.psnr[measure] for p in pts], label=display_name(method), markersize=5,
                **style)
        for p in pts:
            if p.floor:
                ax.plot(p.kbps, p.psnr[measure], marker="o", markersize=11, markerfacecolor="none",
                        markeredgecolor=style["color"], linestyle="none")
    if bar and measure == "face_psnr":
        for v in bar.get("variants", []):
            ax.axvline(v["limit_kbps"], color=_COLOURS["x265"], linestyle=":" if v["x265"] == "x265" else "-.",
                       linewidth=1.0, alpha=0.8)
            ax.annotate(f"{display_name(v['x265'])} floor / 5", (v["limit_kbps"], 0.02),
                        xycoords=("data", "axes fraction"),
                        rotation=90, fontsize=7, color=_COLOURS["x265"], ha="right", va="bottom")
    ax.set_xscale("log")
    ax.set_xlabel("rate, kbit/s (log; model excluded; rings = each codec's floor)")
    ax.set_ylabel({"face_psnr": "face-region luma PSNR, dB", "full_psnr": "full-frame luma PSNR, dB"}[measure])
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _nearest(values: list[int], target: int) -> int:
    return min(values, key=lambda v: (abs(v - target), v))


def reference_point(pts: list[Point], quality: int = REFERENCE_QUALITY) -> Point | None:
    if not pts:
        return None
    qualities = [p.settings.get("quality", p.settings.get("image_quality")) for p in pts]
    if None in qualities:
        return pts[len(pts) // 2]
    want = _nearest(qualities, quality)
    return pts[qualities.index(want)]


def plot_per_frame(by_method: dict[str, list[Point]], first_frame: int, path: str, title: str) -> None:
    """Face PSNR per test frame (as the paper's Fig. 3): ours at the reference quality, each
    conventional curve at its floor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.0, 6.5), dpi=110)
    for method, pts in by_method.items():
        if method.startswith("sadm-") and method != REFINED:
            continue
        point = next((p for p in pts if p.floor), None) if pts[0].family == "conventional" else \
            reference_point(pts, 20 if pts[0].family == "pixel" else REFERENCE_QUALITY)
        if point is None:
            continue
        style = _style(method)
        y = point.per_frame_face
        x = np.arange(first_frame, first_frame + len(y))
        ax.plot(x, y, color=style["color"], linestyle=style["linestyle"],
                linewidth=2.2 if method == "sadm" else 1.1,
                label=f"{display_name(method)} {point.label}: {point.kbps:.1f} kbit/s, mean {point.face:.2f} dB")
    ax.set_xlabel("frame")
    ax.set_ylabel("face-region luma PSNR, dB")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def side_by_side_still(original: np.ndarray, panels: list[tuple[str, np.ndarray | None]], path: str,
                       caption: str = "original") -> None:
    """PNG of original | SADM | texture updating | [appearance layer |] x265 (YCrCb frames), each
    upscaled ``STILL_SCALE``x nearest-neighbour, with a caption strip above each panel."""
    import cv2

    from codec.video import ycc_to_bgr

    tiles = []
    for text_lines, frame in [(caption, original), *panels]:
        h, w = original.shape[:2]
        image = np.full((h, w, 3), 64, np.uint8) if frame is None else ycc_to_bgr(frame)
        image = cv2.resize(image, (w * STILL_SCALE, h * STILL_SCALE), interpolation=cv2.INTER_NEAREST)
        strip = np.full((44, image.shape[1], 3), 255, np.uint8)
        for row, text in enumerate(text_lines.split("\n")[:2]):
            cv2.putText(strip, text, (6, 17 + 20 * row), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([strip, image]))
        tiles.append(np.full((tiles[-1].shape[0], 4, 3), 255, np.uint8))
    cv2.imwrite(path, np.hstack(tiles[:-1]))
