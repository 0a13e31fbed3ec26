"""Which frames send only a region (an occluder over the face) instead of the whole frame.

`plan_regions` runs after the whole-frame choice (`codec.conventional.clip.choose_frames`): on
every frame with a tracked face (or one the tracker lost in a short gap, its points carried
through by `codec.conventional.occlusion.fill_tracker_gaps`) that the whole-frame rule did not
send away for another reason (scene, other person), it reads the decoder's own render and takes
the frame when `codec.conventional.occlusion.find_occlusion` finds a compact region the model
does not explain while the rest of the face fits. Those frames keep their model parameters (the
gap frames' from the carried points), leave the conventional layer and get a region box. When no
frame is taken, nothing changes: the plan says so and the stream stays byte for byte what it was.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from codec.conventional.clip import BRIDGE_FRAMES, FrameChoice, bridge_gaps
from codec.conventional.decide import FULL_PSNR_FLOOR_DB
from codec.conventional.layer import runs
from codec.conventional.occlusion import Box, Occlusion, fill_tracker_gaps, find_occlusion
from codec.metrics import psnr

#: Whole-frame reasons a region may replace: the model's own frames, a bad fit, a lost face.
REPLACEABLE = ("model", "poor fit", "no face", "bridge")


@dataclass
class RegionPlan:
    """The outcome: parameters (T, D) to code, the new per-frame choice, each region frame's box,
    the points used for the tracker-gap frames (T, 68, 2), the per-frame verdicts looked at and the
    render they read (T, H, W, 3; the tracker-gap frames' from their carried points)."""

    values: np.ndarray
    choice: FrameChoice
    boxes: dict[int, Box]
    landmarks: np.ndarray
    verdicts: dict[int, Occlusion] = field(default_factory=dict)
    rendered: np.ndarray | None = None

    @property
    def regions(self) -> np.ndarray:
        """(T,) bool: frames that carry a region."""
        mask = np.zeros(len(self.values), bool)
        mask[list(self.boxes)] = True
        return mask


def plan_regions(model, frames: np.ndarray, values: np.ndarray, rendered: np.ndarray, landmarks: np.ndarray,
                 found: np.ndarray, choice: FrameChoice, texture: bool, rerender) -> RegionPlan | None:
    """The region plan for a clip, or None when no frame takes a region.

    ``values`` (T, D) the analysed parameters, ``rendered`` (T, H, W, 3) what the decoder draws from
    their coded form, ``landmarks`` (T, 68, 2) the tracked points, ``found`` (T,) the tracked frames,
    ``choice`` the whole-frame choice; ``rerender(values)`` gives the decoder's render of other
    parameters (called once, when a tracker gap is filled)."""
    from codec.encoder import frame_parameters

    found = np.asarray(found, bool)
    points, filled = fill_tracker_gaps(frames, landmarks, found)
    candidates = np.array([r in REPLACEABLE for r in choice.reasons]) & (found | filled)
    filled &= candidates
    trial = np.array(values, np.float64, copy=True)
    if filled.any():
        for t in np.flatnonzero(filled):
            trial[t] = frame_parameters(model, frames[t], points[t], texture)
        rendered = rerender(trial)
    verdicts: dict[int, Occlusion] = {}
    boxes: dict[int, Box] = {}
    for t in np.flatnonzero(candidates):
        if filled[t] and psnr(frames[t][..., 0], rendered[t][..., 0]) < FULL_PSNR_FLOOR_DB:
            continue  # the carried points lead nowhere near the picture: a scene, not an occluder
        verdicts[int(t)] = verdict = find_occlusion(frames[t], rendered[t], points[t])
        if verdict.occluded:
            boxes[int(t)] = verdict.box
    boxes = _bridge(boxes, choice.reasons)
    if not boxes:
        return None
    taken = np.zeros(len(values), bool)
    taken[list(boxes)] = True
    out = np.array(values, np.float64, copy=True)
    out[taken & filled] = trial[taken & filled]
    reasons = ["occluded" if taken[t] else ("model" if r == "bridge" else r) for t, r in enumerate(choice.reasons)]
    return RegionPlan(out, bridge_gaps(reasons), boxes, points, verdicts, rendered)


def _bridge(boxes: dict[int, Box], reasons: list[str]) -> dict[int, Box]:
    """Runs of at most `BRIDGE_FRAMES` model frames between two region runs join them (one segment,
    one key frame, as the conventional layer's bridge), with the box of the frame before."""
    if not boxes:
        return boxes
    mask = np.zeros(len(reasons), bool)
    mask[list(boxes)] = True
    out = dict(boxes)
    for start, stop in runs(~mask):
        if start > 0 and stop < len(reasons) and stop - start <= BRIDGE_FRAMES and \
                all(reasons[t] in ("model", "bridge") for t in range(start, stop)):
            for t in range(start, stop):
                out[t] = boxes[start - 1].union(boxes[stop])
    return out


__all__ = ["REPLACEABLE", "RegionPlan", "plan_regions"]
