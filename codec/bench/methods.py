"""The curves `sadm bench` can draw, their defaults, and how the outputs name them."""

from __future__ import annotations

from codec.encoder import DEFAULT_QUALITY

#: The "10-minute call" the model is amortised over, seconds.
CALL_SECONDS = 600.0
DEFAULT_QUALITIES = (0, 25, DEFAULT_QUALITY, 75, 100)
DEFAULT_IMAGE_QUALITIES = (5, 10, 20, 40, 70)
#: Conventional targets, as multiples of the codec's floor (the floor itself is always a point).
DEFAULT_RATE_STEPS = (1.5, 2.5, 4.0, 6.5, 10.0)
#: Short curve name -> PyAV encoder.
CONVENTIONAL = {"x264": "libx264", "x265": "libx265", "av1": "libsvtav1", "vp9": "libvpx-vp9"}
#: SADM coded from the encoder-refined parameters (`sadm encode --refine`).
REFINED = "sadm-refined"
#: SADM with the appearance layer (`sadm encode --rate`), one point per target rate.
APPEARANCE = "appearance"
#: Its target rates, kbit/s all in (model excluded): from where the layer starts to 32 kbit/s.
DEFAULT_APPEARANCE_RATES = (2.0, 4.0, 8.0, 16.0, 32.0)
#: SADM with the surround layer (`sadm encode --surround`), one point per setting of its ladder.
SURROUND = "surround"
#: Its ``--quality`` values: one on each rung of the layer's ladder (`codec.surround.LADDER`).
DEFAULT_SURROUND_QUALITIES = (10, 25, 40, 55, 70, 80, 90, 100)
OURS = ("sadm", REFINED, APPEARANCE, SURROUND, "texture", "pixel-jpeg", "pixel-webp")
METHODS = OURS + tuple(f"{name}{suffix}" for name in CONVENTIONAL for suffix in ("", "-crop"))
ALIASES = {
    "all": METHODS,
    "ours": OURS,
    "pixel": ("pixel-jpeg", "pixel-webp"),
    "conventional": METHODS[len(OURS):],
    **{codec: (name, f"{name}-crop") for name, codec in CONVENTIONAL.items()},
}
#: What every table and plot says when test frames are also training frames.
OVERLAP_LABEL = "train = test"
#: Upscaling of the side-by-side still (nearest neighbour: the pixels as decoded).
STILL_SCALE = 3
#: The SADM quality the still, the per-frame plot and the payoff statement use (the nearest given).
REFERENCE_QUALITY = DEFAULT_QUALITY


def display_name(method: str) -> str:
    names = {"sadm": "SADM", REFINED: "SADM, encoder-refined", APPEARANCE: "SADM + appearance layer",
             SURROUND: "SADM + surround layer",
             "texture": "texture updating (b_g)", "pixel-jpeg": "pixel texture (JPEG)",
             "pixel-webp": "pixel texture (WebP)", "x264": "x264", "x265": "x265", "av1": "SVT-AV1", "vp9": "VP9"}
    if method.startswith("sadm-") and method != REFINED:
        return f"SADM ({method[5:]})"
    base = method.removesuffix("-crop")
    return names.get(base, base) + (" face crop" if method.endswith("-crop") else "")
