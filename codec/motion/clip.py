"""The encoder's pass of the camera-motion layer over a clip: estimate, quantise, code.

Runs on the frames and the tracked parameters (the head band it masks out needs the pose only to
a few pixels, so the unquantised pose serves), independently of the parameter packets: its
payloads join the stream as BACKGROUND layer items (`bitstream.pipeline.encode_stream(layers=...)`).
The camera is fitted first; the body's translation is then fitted against the plate as the decoder
will have moved it (the decoded camera motion), so it corrects what the camera leaves.
"""

from __future__ import annotations

import numpy as np

from bitstream.layout import BACKGROUND
from codec.model.shape import apply_pose
from codec.motion.body import body_region, body_weight, estimate_body_shift
from codec.motion.coding import (
    N_CAMERA,
    N_PARAMS,
    MotionReport,
    affine_to_displacements,
    displacements_to_affine,
    encode_layer,
)
from codec.motion.estimate import background_mask, estimate_motion, warp_plate
from codec.parameters import ParameterLayout


def _bands(model, values: np.ndarray) -> np.ndarray:
    layout = ParameterLayout.of(model)
    return np.stack([apply_pose(model.frame_mesh.band_reference, pose) for pose in values[:, layout.pose]])


def estimate_clip(model, frames: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the corner displacements (T, 6) pixels of the plate-to-frame motion and whether
    it was estimated (T,) bool (the others hold the previous motion)."""
    plate = model.plate[..., 0]
    h, w = plate.shape
    displacements = np.zeros((len(frames), N_CAMERA))
    valid = np.zeros(len(frames), bool)
    guess = None
    for t, band in enumerate(_bands(model, values)):
        affine = estimate_motion(plate, frames[t][..., 0], background_mask((h, w), band), guess)
        if affine is not None:
            guess, valid[t] = affine, True
            displacements[t] = affine_to_displacements(affine, w, h)
    return displacements, valid


def estimate_body(model, frames: np.ndarray, values: np.ndarray, camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the body's translation (T, 2) pixels against the plate moved by the decoded
    ``camera`` corner displacements (T, 6), and whether it was estimated (T,) bool."""
    plate = model.plate[..., 0]
    h, w = plate.shape
    weight = body_weight(model)
    shifts = np.zeros((len(frames), 2))
    valid = np.zeros(len(frames), bool)
    guess = None
    for t, band in enumerate(_bands(model, values)):
        affine = displacements_to_affine(camera[t], w, h) if np.any(camera[t]) else None
        shift = estimate_body_shift(warp_plate(plate, affine), frames[t][..., 0], body_region(weight, affine, band),
                                    guess)
        if shift is not None:
            guess, valid[t], shifts[t] = shift, True, shift
    return shifts, valid


def code_motion(model, frames: np.ndarray, values: np.ndarray, intra_period: int,
                frames_per_item: int) -> tuple[dict[int, dict[int, bytes]], MotionReport]:
    """The layer (``{BACKGROUND: items}``, or ``{}`` when neither the camera's nor the body's motion
    could be estimated on any frame, with a notice in the report) and what it sent. ``values``
    (T, D): the frames' parameters."""
    n = len(frames)
    targets, valid = np.zeros((n, N_PARAMS)), np.zeros((n, N_PARAMS), bool)
    targets[:, :N_CAMERA], camera_valid = estimate_clip(model, frames, values)
    valid[:, :N_CAMERA] = camera_valid[:, None]
    _, decoded = encode_layer(targets, valid, frames_per_item, intra_period)  # the camera as decoded
    targets[:, N_CAMERA:], body_valid = estimate_body(model, frames, values, decoded[:, :N_CAMERA])
    valid[:, N_CAMERA:] = body_valid[:, None]
    report = MotionReport(estimated=int(camera_valid.sum()), body_estimated=int(body_valid.sum()), frames=n)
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
    return [PlateMotion(displacements_to_affine(row, w, h), row[N_CAMERA:].copy(), weight) for row in report.decoded]


def refresh_layers(model, frames: np.ndarray, values: np.ndarray, layers: dict[int, dict[int, bytes]],
                   report: MotionReport, quality: float, fps, *, codec: str | None = None,
                   drawn: np.ndarray | None = None, cuts: np.ndarray | None = None):
    """The background refresh over the camera motion ``layers`` / ``report`` of `code_motion`
    (`codec.motion.refresh.code_refresh`): ``{REFRESH: items}`` (``{}`` when nothing pays) and its
    report. The codec is the conventional layer's (``codec``: its name, default VP9) at the knob
    ``--quality`` gives it, lambda the whole picture's at ``quality``."""
    from bitstream.layout import REFRESH
    from codec.conventional import CODEC_NAMES, DEFAULT_CODEC
    from codec.conventional.clip import codec_quality_for
    from codec.motion.refresh import code_refresh
    from codec.whole_picture import whole_picture_lambda

    name = codec or DEFAULT_CODEC
    items, sent = code_refresh(model, frames, _bands(model, values), decoded_motions(model, layers, report),
                               codec=CODEC_NAMES[name], quality=codec_quality_for(quality, name),
                               lam=whole_picture_lambda(quality), fps=fps, drawn=drawn, cuts=cuts)
    return ({REFRESH: items} if items else {}), sent
