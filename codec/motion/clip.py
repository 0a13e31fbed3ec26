"""The encoder's pass of the camera-motion layer over a clip: estimate, quantise, code.

Runs on the frames and the tracked parameters (the head band it masks out needs the pose only to
a few pixels, so the unquantised pose serves), independently of the parameter packets: its
payloads join the stream as BACKGROUND layer items (`bitstream.pipeline.encode_stream(layers=...)`).
"""

from __future__ import annotations

import numpy as np

from bitstream.layout import BACKGROUND
from codec.model.shape import apply_pose
from codec.motion.coding import MotionReport, affine_to_displacements, encode_layer
from codec.motion.estimate import background_mask, estimate_motion
from codec.parameters import ParameterLayout


def estimate_clip(model, frames: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the corner displacements (T, 6) pixels of the plate-to-frame motion and whether
    it was estimated (T,) bool (the others hold the previous motion)."""
    layout = ParameterLayout.of(model)
    plate = model.plate[..., 0]
    h, w = plate.shape
    displacements = np.zeros((len(frames), 6))
    valid = np.zeros(len(frames), bool)
    guess = None
    for t in range(len(frames)):
        band = apply_pose(model.frame_mesh.band_reference, values[t, layout.pose])
        affine = estimate_motion(plate, frames[t][..., 0], background_mask((h, w), band), guess)
        if affine is not None:
            guess, valid[t] = affine, True
            displacements[t] = affine_to_displacements(affine, w, h)
    return displacements, valid


def code_motion(model, frames: np.ndarray, values: np.ndarray, intra_period: int,
                frames_per_item: int) -> tuple[dict[int, dict[int, bytes]], MotionReport]:
    """The layer (``{BACKGROUND: items}``, or ``{}`` when no frame's motion could be estimated, with
    a notice in the report) and what it sent. ``values`` (T, D): the frames' parameters."""
    displacements, valid = estimate_clip(model, frames, values)
    report = MotionReport(estimated=int(valid.sum()), frames=len(frames))
    if not valid.any():
        report.notices.append("camera motion: no frame's background could be matched to the plate better than "
                              "with no motion (too little of it shows, it has no detail, or the camera did not "
                              "move); coded without the background layer")
        report.decoded = np.zeros((len(frames), 6))
        return {}, report
    items, report.decoded = encode_layer(displacements, valid, frames_per_item, intra_period)
    report.bytes = sum(len(v) for v in items.values())
    return {BACKGROUND: items}, report


def motion_layers(model, frames: np.ndarray, values: np.ndarray, settings, fps) -> tuple[dict[int, dict[int, bytes]],
                                                                                      MotionReport]:
    """`code_motion` with the packet grouping and intra period a stream coded with ``settings``
    (`codec.encoder.EncoderSettings`) at ``fps`` will have."""
    from codec.encoder import intra_period_for

    return code_motion(model, frames, values, intra_period_for(settings, fps), settings.frames_per_packet)
