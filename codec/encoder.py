"""Frames -> parameters -> packets: the sender side of the codec.

Per frame the encoder sends the pose (4 values) and b_s (n_s values); with the texture layer
(``texture=True``, the "texture updating" baseline the paper argues against) it also sends the
frame's true b_g. Quantisation, closed-loop prediction, range coding and framing are the
`bitstream` package's; this module only decides what the vectors are.

Both ends render with the same WIRE model (`codec.wire.WireModel`), and both take the vectors apart
with one layout (`codec.parameters`): this module and `codec.decoder` import those, never each other,
and the decoder's frames equal the encoder's local reconstruction, bit for bit.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

from bitstream import quant
from bitstream.format import StreamHeader, snap_steps
from bitstream.packetiser import intra_mask_for
from bitstream.pipeline import EncodedStream, encode_stream
from bitstream.prediction import fit_momentum
from bitstream.tables import fit_scales_from
from codec.errors import SadmError
from codec.model.face_model import FaceModel
from codec.parameters import N_POSE, neutral_vector, parameter_vectors
from codec.wire import WireModel

#: Default quality: measured with ``tools/quant_sweep.py`` on carphone's two held-out splits, the
#: one quality whose decoded face stayed within 0.15 dB of `sadm synth` on both within 36
#: bits/frame all-in (55: 35.3 and 30.3 bits/frame, 0.13 and 0.14 dB). Coarser qualities lost more
#: on the second split (52: 0.28 dB, 54: 0.19), 56 lost 0.20 there. What is lost is geometry: the
#: 0.5 px translation steps misplace a face that SADM now renders sharper; quantising SADM's
#: inputs alone costs under 0.01 dB.
DEFAULT_QUALITY = 55
#: Floor under the shape steps at quality 50, as RMS landmark motion in pixels (a unit-norm shape
#: basis vector moves each of the N points by 1/sqrt(N) on average, hence the sqrt(N) factor).
SHAPE_MIN_STEP_PX = 0.25
#: Frames per packet: 10 frames (333 ms at 30 fps) keeps framing + flush under ~1 kbit/s overhead
#: share while the grouping delay stays a third of a second.
DEFAULT_FRAMES_PER_PACKET = 10
#: Where the entropy coder's scale tables come from (`EncoderSettings.tables`).
TABLE_SOURCES = ("clip", "training")
#: Fewest frames a clip needs before its own residuals, rather than the training frames', fit the
#: tables (below this a per-clip fit is guesswork from a handful of samples).
MIN_CLIP_FRAMES_FOR_TABLES = 16


@dataclass
class EncoderSettings:
    """What `encode_parameters` needs beyond the parameters: quality, layers, packetisation."""

    quality: int = DEFAULT_QUALITY
    texture: bool = False
    intra_period: int | None = None  # frames; None = one second
    frames_per_packet: int = DEFAULT_FRAMES_PER_PACKET
    embed_model: bool = False
    rounding: float = quant.DEFAULT_ROUNDING  # dead-zone rounding offset (0.5 = round to nearest)
    tables: str = "clip"  # fit the entropy tables to the coded clip's residuals, or to the training frames'
    momentum: bool = True  # predict with per-component momentum fitted like the tables (else plain DPCM)

    def __post_init__(self) -> None:
        if self.tables not in TABLE_SOURCES:
            raise SadmError(f"entropy tables from {self.tables!r}: choose one of {', '.join(TABLE_SOURCES)}")


def intra_period_for(settings: EncoderSettings, fps: Fraction | float) -> int:
    """Frames between intra frames: ``settings.intra_period``, or one second at ``fps``."""
    return settings.intra_period if settings.intra_period is not None else max(1, round(float(fps)))


def make_header(wire: WireModel, settings: EncoderSettings, fps: Fraction | float, clip: np.ndarray | None = None,
                extra_intra: np.ndarray | None = None) -> StreamHeader:
    """The stream header: steps from the quality, and the entropy coder's scale tables (so encoder
    and decoder share one integer probability model).

    The tables are fitted to DPCM residuals at the header's steps. With ``settings.tables ==
    "clip"`` and the whole clip known in advance (``clip``: its (T, D) parameter vectors, at least
    `MIN_CLIP_FRAMES_FOR_TABLES` frames; ``extra_intra``: its shot changes), they are fitted to the
    clip's own residuals, as JPEG's optimised Huffman tables are to the image: the header costs the
    same and the decoder reads the tables from it either way. Carphone, held out, quality 50: 21.8
    -> 19.7 bits/frame of symbols (the test frames move more than the training frames). Otherwise
    (live streams, whose future is unknown, short clips, ``tables == "training"``) they are fitted
    to the training frames' residuals, kept in the model for this.

    The DPCM momentum coefficients (`bitstream.prediction`) are fitted on the same vectors; on a
    whole clip they are sent only when they save more than their header bytes. Whenever ``clip`` is
    given the header also says how many frames it has, so a reader of a copy cut short can count
    what is missing.
    """
    model = wire.model
    texture_sigmas = model.texture.pca.sigmas if settings.texture else None
    steps = quant.steps_for_quality(settings.quality, model.shape.pca.sigmas, texture_sigmas,
                                    shape_min_step=SHAPE_MIN_STEP_PX * np.sqrt(model.shape.mean.shape[0])).vector()
    steps = snap_steps(steps)  # fit the tables to the steps the header will carry
    n_texture = model.texture.n_components if settings.texture else 0
    intra_period = intra_period_for(settings, fps)
    whole_clip = settings.tables == "clip" and clip is not None and len(clip) >= MIN_CLIP_FRAMES_FOR_TABLES
    if whole_clip:
        fit_values, fit_extra = np.asarray(clip, dtype=np.float64), extra_intra
    else:
        if model.training is None:
            raise SadmError("model holds no training parameters, needed to fit the entropy coder's tables")
        data = model.training
        fit_values = parameter_vectors(model, data.poses, data.shape_params,
                                       data.texture_params if settings.texture else None)
        fit_extra = None
    fit_values = fit_values - neutral_vector(model, n_texture)
    mask = intra_mask_for(len(fit_values), intra_period, fit_extra)
    momentum = None
    if settings.momentum:  # on a whole clip, only if it saves more than its header bytes
        worth = 8.0 * ((len(steps) + 1) // 2) if whole_clip else 0.0
        momentum = fit_momentum(fit_values, steps, mask, settings.rounding, worth_bits=worth)
    symbols, _ = quant.encode(fit_values, steps, mask, rounding=settings.rounding, momentum=momentum)
    scales = fit_scales_from(quant.intra_symbols(fit_values, steps, rounding=settings.rounding), symbols[~mask])
    fps_fraction = model.fps if fps is None else fps
    return StreamHeader(
        fps_num=fps_fraction.numerator, fps_den=fps_fraction.denominator, width=model.width,
        height=model.height, n_pose=N_POSE, n_shape=model.shape.n_components,
        n_texture=n_texture, steps=steps, scales=scales,
        intra_period=intra_period, frames_per_packet=settings.frames_per_packet,
        fingerprint=wire.fingerprint, model_embedded=settings.embed_model, momentum=momentum,
        total_frames=None if clip is None else len(clip),
    )


def frame_parameters(model: FaceModel, frame: np.ndarray, points: np.ndarray, texture: bool) -> np.ndarray:
    """(D,) parameters of one frame from its 68 landmarks (pixels): pose and b_s, and with
    ``texture`` the frame's own b_g (its texture sampled on the model's mesh and projected)."""
    pose, shape_params = model.analyse(points)
    parts = [pose, shape_params]
    if texture:
        face = model.face_points(pose, shape_params)
        parts.append(model.texture.pca.project(model.texture.space.sample(frame, face)))
    return np.concatenate(parts)


def held_parameters(model: FaceModel, previous: np.ndarray | None, texture: bool) -> np.ndarray:
    """What a frame without a face is coded as: the previous frame's parameters, which cost almost
    nothing to code, or the neutral frame's before the first face."""
    if previous is not None:
        return previous
    return neutral_vector(model, model.texture.n_components if texture else 0)


def analyse_frames(model: FaceModel, frames: np.ndarray, landmarks: np.ndarray, found: np.ndarray,
                   texture: bool) -> np.ndarray:
    """(T, D) parameter vectors of tracked frames (`frame_parameters`; a frame without a face is
    `held_parameters`)."""
    rows = []
    previous = None
    for frame, points, ok in zip(frames, landmarks, found, strict=True):
        previous = frame_parameters(model, frame, points, texture) if ok else held_parameters(model, previous,
                                                                                               texture)
        rows.append(previous)
    return np.stack(rows)


def encode_parameters(wire: WireModel, values: np.ndarray, settings: EncoderSettings, fps: Fraction | float,
                      timestamps_us: np.ndarray | None = None,
                      shot_changes: np.ndarray | None = None,
                      layers: dict[int, dict[int, bytes]] | None = None) -> tuple[bytes, EncodedStream, StreamHeader]:
    """Code (T, D) parameter vectors as a complete stream; returns its bytes, the writer's
    account and reconstruction (what the decoder will see, in parameter units: the coded vectors
    are relative to `neutral_vector`), and the header.

    ``shot_changes`` (T,) bool: frames that start a new shot get an intra frame (and a new packet),
    so prediction never crosses a cut and a receiver can join there. ``layers``: layer items
    (layer id -> frame -> payload, e.g. the camera motion of `codec.motion.clip.code_motion`);
    without them (None or empty) the stream is byte for byte what it was before layers.
    """
    if settings.embed_model and wire.exact:
        raise SadmError("cannot embed the exact model file; embed its compact form (WireModel.of)")
    values = np.asarray(values, dtype=np.float64)
    header = make_header(wire, settings, fps, clip=values, extra_intra=shot_changes)
    if layers:
        header = replace(header, layers=True)
    buffer = io.BytesIO()
    origin = neutral_vector(wire.model, header.n_texture)
    encoded = encode_stream(buffer, header, values - origin,
                            model=wire.data if settings.embed_model else None,
                            timestamps_us=timestamps_us, extra_intra=shot_changes, rounding=settings.rounding,
                            layers=layers or None)
    return buffer.getvalue(), replace(encoded, reconstruction=encoded.reconstruction + origin), header


def stream_kbps(data: bytes, encoded: EncodedStream, fps: Fraction | float, n_frames: int) -> float:
    """A coded stream's rate without its embedded model (kbit/s): ``data`` and ``encoded`` as
    `encode_parameters` (or a layered encoder) returns them, over ``n_frames`` at ``fps``."""
    return 8.0 * (len(data) - encoded.account.model_bytes) * float(fps) / max(n_frames, 1) / 1000.0
