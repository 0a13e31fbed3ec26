"""The encoder's pass of the camera-motion layer over a clip: estimate, quantise, code.

Runs on the frames and the tracked parameters (the head band it masks out needs the pose only to
a few pixels, so the unquantised pose serves), independently of the parameter packets: its
payloads join the stream as BACKGROUND layer items (`bitstream.pipeline.encode_stream(layers=...)`).
The camera is fitted first; the body's motion is then fitted against the plate as the decoder
will have moved it (the decoded camera motion), so it corrects what the camera leaves.
"""

from __future__ import annotations

import numpy as np

from bitstream.layout import BACKGROUND
from codec.model.shape import apply_pose
from codec.motion.body import body_points, body_region, body_weight, estimate_body_motion
from codec.motion.coding import (
    N_CAMERA,
    N_PARAMS,
    STEP_PX,
    MotionReport,
    affine_to_displacements,
    affine_to_point_displacements,
    control_offsets,
    displacements_to_affine,
    encode_layer,
)
from codec.motion.estimate import background_mask, estimate_motion, warp_plate
from codec.parameters import ParameterLayout


def _bands(model, values: np.ndarray) -> np.ndarray:
    return np.stack([frame_band(model, row) for row in values])


def control_frames(n_frames: int, frames_per_item: int) -> np.ndarray:
    """The frames (ascending) whose motion the layer codes (`codec.motion.coding.control_offsets`
    of each item): the only ones worth estimating, as the decoder interpolates the rest."""
    return np.concatenate([key + control_offsets(min(frames_per_item, n_frames - key))
                           for key in range(0, n_frames, frames_per_item)]) if n_frames else np.zeros(0, int)


class MotionEstimator:
    """The encoder's estimates, one control frame at a time, in order (a file's clip in
    `code_motion`, a live call's frames as they come, `codec.live.motion`): the camera's plate-to-
    frame affine, then the body's against the plate moved by the camera as the decoder will move it
    (its quantised corners: the closed loop), each fit started from the last one's."""

    def __init__(self, model):
        self.plate = model.plate[..., 0]
        self.weight = body_weight(model)
        self.points = body_points(self.weight)
        self.camera_guess: np.ndarray | None = None
        self.body_guess: np.ndarray | None = None
        self.camera_steps = np.zeros(N_CAMERA, np.int64)  # the last control's decoded corners (steps)

    def control(self, frame_luma: np.ndarray, band: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame's values (12,) pixels (the camera's corner displacements, then the body's
        `body_points`') and which were estimated (12,) bool (the others are to hold the previous
        control's). ``band``: the frame's head band (`codec.model.shape.apply_pose` of the model's
        band reference), masked out of both fits."""
        h, w = self.plate.shape
        values, valid = np.zeros(N_PARAMS), np.zeros(N_PARAMS, bool)
        camera = self.camera(frame_luma, band)
        if camera is not None:
            values[:N_CAMERA], valid[:N_CAMERA] = camera, True
            self.camera_steps = np.rint(camera / STEP_PX).astype(np.int64)
        decoded = self.camera_steps * STEP_PX
        moved_by = displacements_to_affine(decoded, w, h) if np.any(decoded) else None
        body = estimate_body_motion(warp_plate(self.plate, moved_by), frame_luma,
                                    body_region(self.weight, moved_by, band), self.points, self.body_guess)
        if body is not None:
            self.body_guess = body
            values[N_CAMERA:], valid[N_CAMERA:] = affine_to_point_displacements(body, self.points), True
        return values, valid

    def camera(self, frame_luma: np.ndarray, band: np.ndarray) -> np.ndarray | None:
        """The camera's corner displacements (6,) pixels, started from the last fit, or None (no
        fit passed the guard: the previous motion holds)."""
        h, w = self.plate.shape
        affine = estimate_motion(self.plate, frame_luma, background_mask((h, w), band), self.camera_guess)
        if affine is None:
            return None
        self.camera_guess = affine
        return affine_to_displacements(affine, w, h)


def estimate_clip(model, frames: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The camera alone on every frame (not only the controls): its corner displacements (T, 6)
    pixels and whether each was estimated (T,) bool, each fit started from the last one's. What a
    tool that places made changes in the scene needs (`tools.refresh_bench`); the layer itself
    fits only the control frames (`code_motion`)."""
    estimator = MotionEstimator(model)
    displacements, valid = np.zeros((len(frames), N_CAMERA)), np.zeros(len(frames), bool)
    for t in range(len(frames)):
        camera = estimator.camera(frames[t][..., 0], frame_band(model, values[t]))
        if camera is not None:
            displacements[t], valid[t] = camera, True
    return displacements, valid


def frame_band(model, values: np.ndarray) -> np.ndarray:
    """One frame's head band (pixels) from its parameters (D,)."""
    return apply_pose(model.frame_mesh.band_reference, values[ParameterLayout.of(model).pose])


def code_motion(model, frames: np.ndarray, values: np.ndarray, intra_period: int,
                frames_per_item: int) -> tuple[dict[int, dict[int, bytes]], MotionReport]:
    """The layer (``{BACKGROUND: items}``, or ``{}`` when neither the camera's nor the body's motion
    could be estimated on any frame, with a notice in the report) and what it sent. ``values``
    (T, D): the frames' parameters."""
    n = len(frames)
    at = control_frames(n, frames_per_item)  # the decoder interpolates the frames between
    targets, valid = np.zeros((n, N_PARAMS)), np.zeros((n, N_PARAMS), bool)
    estimator = MotionEstimator(model)
    for t in at:
        targets[t], valid[t] = estimator.control(frames[t][..., 0], frame_band(model, values[t]))
    camera_valid, body_valid = valid[:, 0], valid[:, N_CAMERA]
    report = MotionReport(estimated=int(camera_valid.sum()), body_estimated=int(body_valid.sum()), frames=n,
                          controls=len(at))
    if not valid.any():
        report.notices.append("camera motion: no frame's background or body could be matched to the plate better "
                              "than with no motion (too little of it shows, it has no detail, or nothing moved); "
                              "coded without the background layer")
        report.decoded = np.zeros((n, N_PARAMS))
        return {}, report
    items, report.decoded = encode_layer(targets, valid, frames_per_item, intra_period)
    report.bytes = sum(len(v) for v in items.values())
    return {BACKGROUND: items}, report


def motion_layers(model, frames: np.ndarray, values: np.ndarray, settings, fps) -> tuple[dict[int, dict[int, bytes]],
                                                                                      MotionReport]:
    """`code_motion` with the packet grouping and intra period a stream coded with ``settings``
    (`codec.encoder.EncoderSettings`) at ``fps`` will have."""
    from codec.encoder import intra_period_for

    return code_motion(model, frames, values, intra_period_for(settings, fps), settings.frames_per_packet)


def decoded_motions(model, layers: dict[int, dict[int, bytes]], report: MotionReport) -> list:
    """Per frame the `PlateMotion` the decoder will apply (None for every frame when ``layers``
    carries no BACKGROUND items): the decoded corners and body shift of ``report``, through the
    same functions as `codec.motion.coding.MotionDecoder`."""
    from codec.motion.body import PlateMotion

    if not layers.get(BACKGROUND):
        return [None] * len(report.decoded)
    h, w = model.plate.shape[:2]
    weight = body_weight(model)
    points = body_points(weight)
    return [PlateMotion.of_values(row, w, h, points, weight) for row in report.decoded]


def refresh_layers(model, frames: np.ndarray, values: np.ndarray, layers: dict[int, dict[int, bytes]],
                   report: MotionReport, quality: float, fps, *, codec: str | None = None,
                   drawn: np.ndarray | None = None, cuts: np.ndarray | None = None, lam: float | None = None):
    """The background refresh over the camera motion ``layers`` / ``report`` of `code_motion`
    (`codec.motion.refresh.code_refresh`): ``{REFRESH: items}`` (``{}`` when nothing pays) and its
    report. The codec is the conventional layer's (``codec``: its name, default VP9) at the knob
    ``--quality`` gives it, lambda the whole picture's at ``quality`` (or ``lam``)."""
    from bitstream.layout import REFRESH
    from codec.conventional import CODEC_NAMES, DEFAULT_CODEC
    from codec.conventional.clip import codec_quality_for
    from codec.motion.refresh import code_refresh
    from codec.whole_picture import whole_picture_lambda

    name = codec or DEFAULT_CODEC
    items, sent = code_refresh(model, frames, _bands(model, values), decoded_motions(model, layers, report),
                               codec=CODEC_NAMES[name], quality=codec_quality_for(quality, name),
                               lam=whole_picture_lambda(quality) if lam is None else lam, fps=fps, drawn=drawn,
                               cuts=cuts)
    return ({REFRESH: items} if items else {}), sent


#: The ``--quality`` values the refresh steps down under ``--rate`` (from the stream's own), until
#: its bits fit what the target leaves, ...
RATE_QUALITIES = (55, 40, 25, 10, 0)
#: ... then lambda at quality 0 times these (only the cheapest refreshes still pay).
RATE_LAMBDA_FACTORS = (4.0, 16.0, 64.0)


def refresh_kbps(items: dict[int, dict[int, bytes]], n_frames: int, fps) -> float:
    """kbit/s of a refresh layer (``{REFRESH: items}`` or ``{}``), item framing included."""
    from codec.motion.refresh import ITEM_FRAMING_BYTES

    sizes = [len(p) + ITEM_FRAMING_BYTES for layer in items.values() for p in layer.values()]
    return 8.0 * sum(sizes) * float(fps) / max(n_frames, 1) / 1000.0


def refresh_for_rate(model, frames: np.ndarray, values: np.ndarray, layers: dict[int, dict[int, bytes]],
                     report: MotionReport, quality: float, fps, *, rate_kbps: float | None, base_kbps: float = 0.0,
                     **options):
    """`refresh_layers` at ``quality``, and the quality it was coded at; under ``rate_kbps`` (the
    share of the target the refresh may fill, with ``base_kbps`` already spent by the rest of the
    stream) at the highest of ``quality`` and the `RATE_QUALITIES` below it whose refresh fits, then
    at quality 0's lambda times `RATE_LAMBDA_FACTORS`, or none (``{}``, quality None) when even the
    last does not: the rate sets the refresh's lambda, as it does the other layers'."""
    from codec.whole_picture import whole_picture_lambda

    steps = [(quality, None)]
    if rate_kbps is not None:
        steps += [(q, None) for q in RATE_QUALITIES if q < quality]
        steps += [(0, whole_picture_lambda(0) * factor) for factor in RATE_LAMBDA_FACTORS]
    for step, lam in steps:
        items, sent = refresh_layers(model, frames, values, layers, report, step, fps, lam=lam, **options)
        if rate_kbps is None or base_kbps + refresh_kbps(items, len(frames), fps) <= rate_kbps:
            return items, sent, (step if lam is None else f"0 with {lam / whole_picture_lambda(0):g}x its lambda")
    return {}, sent, None
