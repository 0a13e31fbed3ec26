"""Rebuilding a clip from its landmarks alone, and scoring it (what `sadm synth` and the demo run).

For every frame: landmarks -> pose + b_s -> `FaceModel.render` (SADM predicts the texture,
nothing else is used). `sadm synth` passes the tracked landmarks fitted to the model
(`codec.refine.fit_landmarks`) and scores on the tracked ones' hull. Beside it, for reference,
the same frame with the mean texture only (b_g = 0), with the TRUE b_g of that frame (the best any
b_g can do), and SADM pasted on the static neutral frame (the ghost-head baseline). All are
scored on the same pixels (see `codec.metrics`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from codec.metrics import frame_scores
from codec.model.face_model import FaceModel
from codec.model.landmarks import TrackedLandmarks, landmark_box, track_frames
from codec.parameters import ParameterLayout
from codec.progress import progress

#: Rendering variants scored beside SADM: name -> description.
REFERENCES = {
    "sadm": "SADM (texture predicted from shape)",
    "mean_texture": "mean texture only (b_g = 0)",
    "true_texture": "true b_g of each frame (texture sent)",
    "own_texture": "each frame's own texture, no PCA (ceiling of warp + paste)",
    "static_paste": "SADM on the static neutral frame",
}


@dataclass
class SynthResult:
    """Rebuilt frames (N, H, W, 3) YCrCb and per-variant, per-frame scores in dB."""

    frames: np.ndarray
    scores: dict[str, dict[str, np.ndarray]]
    missing: np.ndarray  # (N,) bool: no face found on the original frame (held previous parameters)
    variants: dict[str, np.ndarray] = field(default_factory=dict)

    def mean(self, variant: str, measure: str) -> float:
        """Mean over the frames where a face was found (dB)."""
        values = self.scores[variant][measure][~self.missing]
        return float(values.mean()) if values.size else float("nan")


#: Temporal smoothing of the landmarks. Off by default: on carphone (train 0:72, test 72:120,
#: `sadm demo`) the One-Euro filter's small lag on expression changes cost SADM face PSNR: 27.03
#: against 27.49 dB on fitted landmarks, 26.50 against 26.84 dB on the points as tracked.
SMOOTH_LANDMARKS = False


def track_clip(frames: np.ndarray, fps: float, *, smooth: bool = SMOOTH_LANDMARKS,
               model: FaceModel | None = None) -> TrackedLandmarks:
    """Track the 68 landmarks through YCrCb frames (luma only).

    With a ``model``, a re-detection among several faces picks the one that best matches the
    model's face (its neutral frame's face box: size and position).
    """
    reference = landmark_box(model.neutral_landmarks) if model is not None else None
    return track_frames(frames[..., 0], float(fps), smooth=smooth, progress=True, reference_box=reference)


def synthesise(model: FaceModel, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray, *,
               noise_px: float = 0.0, seed: int = 0, references: bool = True, seam: str = "feather",
               background: str = "layered", keep_variants: bool = False,
               refine_iterations: int = 0, score_landmarks: np.ndarray | None = None) -> SynthResult:
    """Rebuild every frame from its landmarks; with ``references`` also render and score the others.

    ``score_landmarks`` (T, 68, 2) pixels, default ``landmarks``: the points whose hull is the face
    region scored (and searched, when refining). `sadm synth` renders from model-fitted landmarks
    (`fit_landmarks`) and scores on the tracked ones, so that both are judged on the same pixels.

    ``noise_px`` adds Gaussian noise (standard deviation in pixels) to the landmarks first, as in the
    paper's Table 2. Frames with no face hold the previous frame's parameters (and are not scored).
    ``refine_iterations`` > 0 renders from encoder-refined parameters instead (`codec.refine`, as
    ``sadm encode --refine``): SADM's own search for SADM and the variants that share its geometry,
    a separate search for the mean texture, so that the two stay comparable.
    """
    from codec.refine import refine_frame

    rng = np.random.default_rng(seed)
    variants = list(REFERENCES) if references else ["sadm"]
    outputs = {name: [] for name in variants}
    rows = {name: [] for name in variants}
    pose = shape_params = None
    zeros = np.zeros(model.texture.n_components)
    mean_pose = mean_shape = None  # the mean texture's own geometry when refining
    layout = ParameterLayout.of(model)
    for index in progress(range(len(frames)), len(frames), "synth"):
        frame, points = frames[index], landmarks[index]
        region = points if score_landmarks is None else score_landmarks[index]
        if found[index]:
            noisy = points + rng.normal(0.0, noise_px, points.shape) if noise_px > 0 else points
            pose, shape_params = model.analyse(noisy)
            mean_pose, mean_shape = pose, shape_params
            if refine_iterations > 0:
                tracked = np.concatenate([pose, shape_params])
                refined = refine_frame(model, frame, region, tracked, iterations=refine_iterations)
                pose, shape_params = refined[layout.pose], refined[layout.shape]
                if references:
                    refined = refine_frame(model, frame, region, tracked, iterations=refine_iterations,
                                           texture_params=zeros)
                    mean_pose, mean_shape = refined[layout.pose], refined[layout.shape]
        elif pose is None:
            pose, shape_params = model.neutral_pose, np.zeros(model.shape.n_components)
            mean_pose, mean_shape = pose, shape_params
        rendered = {"sadm": model.render(pose, shape_params, seam=seam, background=background)}
        if references:
            rendered["mean_texture"] = model.render(mean_pose, mean_shape, zeros, seam=seam, background=background)
            own = model.texture.space.sample(frame, model.face_points(pose, shape_params))
            rendered["true_texture"] = model.render(pose, shape_params, model.texture.pca.project(own), seam=seam,
                                                    background=background)
            rendered["own_texture"] = model.render(pose, shape_params, seam=seam, background=background,
                                                   texture_vector=own)
            rendered["static_paste"] = model.render(pose, shape_params, seam=seam, background="static")
        for name in variants:
            outputs[name].append(rendered[name])
            score_points = region if found[index] else model.shape.to_image(pose, shape_params)
            rows[name].append(frame_scores(frame, rendered[name], score_points))
    scores = {name: {key: np.array([r[key] for r in rows[name]]) for key in rows[name][0]} for name in variants}
    stacked = {name: np.stack(v) for name, v in outputs.items()} if keep_variants else {}
    return SynthResult(frames=np.stack(outputs["sadm"]), scores=scores, missing=~found, variants=stacked)


def score_rows(result: SynthResult, *, describe: bool = False) -> list[str]:
    """One line per scored variant: mean face, head and full-frame luma PSNR (dB), aligned under a
    ``face    head    full`` heading; ``describe`` appends what each variant is."""
    rows = []
    for name, text in REFERENCES.items():
        if name in result.scores:
            row = (f"  {name:22s} {result.mean(name, 'face_psnr'):6.2f}  {result.mean(name, 'head_psnr'):6.2f}  "
                   f"{result.mean(name, 'full_psnr'):6.2f}")
            rows.append(f"{row}   ({text})" if describe else row)
    return rows


def side_by_side(original: np.ndarray, rebuilt: np.ndarray, *, labels: bool = True) -> np.ndarray:
    """One YCrCb frame: original | rebuilt | 4x absolute luma difference (mid-grey = no error)."""
    import cv2

    diff = np.clip(128 + 4 * (rebuilt[..., 0].astype(np.int16) - original[..., 0]), 0, 255).astype(np.uint8)
    diff_frame = np.dstack([diff, np.full_like(diff, 128), np.full_like(diff, 128)])
    panel = np.hstack([original, rebuilt, diff_frame])
    if labels:
        h, w = original.shape[:2]
        scale = max(0.3, w / 400)
        for i, text in enumerate(("original", "rebuilt", "4x error")):
            cv2.putText(panel, text, (i * w + 3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (235, 128, 128), 1,
                        cv2.LINE_AA)
    return panel
