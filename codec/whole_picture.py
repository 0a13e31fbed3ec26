"""The choice between the two whole-picture layers (``sadm encode --whole-picture auto``; issue 17).

Why: the camera-motion layer (`codec.motion`, ~0.5 kbit/s) moves the trained plate with the camera
and keeps its full-resolution detail, which is what a still room filmed by a handheld camera needs
(single_face, held out: 30.7 dB full frame); the surround layer (`codec.surround`, a few kbit/s)
sends the body, the hair and the scenery as low-rate video, which is what a moving body in front
of a fixed camera needs (carphone at the default quality: 24.0 dB against 20.0 with camera
motion). Which one pays depends on the clip, so the encoder codes the clip both ways, decodes
each stream as the receiver will (closed loop: `codec.decoder.decode_bytes` + `render_clip`), and
keeps the one with the lower cost

    J = D + lambda * R,   D: full-frame luma squared error per model frame (grey levels^2, summed
                          over the frame's pixels), R: the whole stream's bits per frame (model
                          excluded),

with lambda from ``--quality`` (`whole_picture_lambda`); under ``--rate`` the one whose stream
meets the target with the higher full-frame PSNR (`choose`). A layer that cannot be made (no
frame's background matched the plate, or no frame is the model's) takes part as the stream
without it ("none"), so such a clip falls back to today's behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codec.conventional.clip import codec_quality_for

#: ``sadm encode --whole-picture`` choices: the encoder's choice, or one layer as its own flag gives it.
WHOLE_PICTURE = ("auto", "surround", "camera-motion")
#: The candidates' names as `sadm encode` prints them.
CAMERA_MOTION, SURROUND, NONE = "camera motion", "surround", "none"


def whole_picture_lambda(quality: float) -> float:
    """Lambda (luma squared error summed over a frame, grey levels^2, per bit) at a ``--quality``.

    HEVC's rate-distortion lambda for its quantiser QP, 0.57 * 2^((QP - 12) / 3) (the HM
    reference encoder's, SSE per bit), at the QP the conventional layer codes with at this quality
    (`codec.conventional.clip.codec_quality_for` for HEVC: 33 at the default 55, 51 at 0): the
    whole picture is then traded against bits as a conventional codec at the same ``--quality``
    would trade it. Measured against it (`tools.camera_motion_bench`): on carphone the surround's
    extra 4.7 kbit/s at the default quality buy about 400 grey levels^2 a pixel, ~65 000 per bit
    over the frame, far above lambda at any quality (73 at 55, 4 700 at 0); on single_face camera
    motion is both cheaper and better, so any lambda keeps it."""
    qp = codec_quality_for(quality, "hevc")
    return 0.57 * 2.0 ** ((qp - 12) / 3.0)


@dataclass
class Candidate:
    """One way to code the whole picture, as the decoder will show it."""

    name: str  # CAMERA_MOTION, SURROUND or NONE
    layers: dict[int, dict[int, bytes]]  # the extra layer items (`encode_parameters(layers=...)`)
    bits_per_frame: float  # the whole stream's, model excluded
    kbps: float
    sse: float  # mean over the model's frames of the full-frame luma squared error, grey levels^2
    full_psnr: float  # mean over the model's frames of the full-frame luma PSNR, dB
    data: bytes = b""  # the stream it was scored on (parameters and this layer only)
    decoded: np.ndarray | None = None  # (T, H, W, 3) the frames that stream decodes to
    note: str = ""  # why a layer is not there (a fallback), else empty

    def cost(self, lam: float) -> float:
        """D + lambda * R (grey levels^2 per frame)."""
        return self.sse + lam * self.bits_per_frame


@dataclass
class Choice:
    """The candidate kept, the one not kept, and how (``cost`` at ``lam``, ``rate``, or ``none``:
    neither layer could be made, nothing was scored)."""

    chosen: Candidate
    other: Candidate
    how: str
    lam: float
    rate_kbps: float | None = None

    def line(self) -> str:
        """One line for `sadm encode`: which, why, both figures."""
        def figures(c: Candidate) -> str:
            text = f"{c.name}: full {c.full_psnr:.2f} dB at {c.kbps:.2f} kbit/s"
            return text + (f", cost {c.cost(self.lam):.4g}" if self.how == "cost" else "") + \
                (f" ({c.note})" if c.note else "")
        if self.how == "none":
            return f"whole picture: none ({self.chosen.note}; coded as without the layers)"
        if self.how == "cost":
            why = f"lower D + lambda*R, lambda {self.lam:.3g} per bit"
        elif self.chosen.kbps <= self.rate_kbps and self.other.kbps <= self.rate_kbps:
            why = f"both within --rate {self.rate_kbps:g} kbit/s, the higher full-frame PSNR"
        elif self.chosen.kbps <= self.rate_kbps:
            why = f"the one within --rate {self.rate_kbps:g} kbit/s"
        else:
            why = f"neither within --rate {self.rate_kbps:g} kbit/s, the lower rate"
        return f"whole picture: {self.chosen.name} ({why}); {figures(self.chosen)}; {figures(self.other)}"


def choose(first: Candidate, second: Candidate, lam: float, rate_kbps: float | None = None) -> Choice:
    """The better of two candidates: the lower `Candidate.cost` at ``lam``; with ``rate_kbps``, of
    those within it the higher full-frame PSNR, and when neither is, the lower rate. Ties keep
    ``first``."""
    if rate_kbps is None:
        better = second.cost(lam) < first.cost(lam)
        how = "cost"
    else:
        fits = [c.kbps <= rate_kbps for c in (first, second)]
        if fits[0] and fits[1]:
            better = second.full_psnr > first.full_psnr
        elif fits[0] != fits[1]:
            better = fits[1]
        else:
            better = second.kbps < first.kbps
        how = "rate"
    chosen, other = (second, first) if better else (first, second)
    return Choice(chosen, other, how, lam, rate_kbps)


def score(frames: np.ndarray, decoded: np.ndarray, drawn: np.ndarray) -> tuple[float, float]:
    """(mean full-frame luma squared error, grey levels^2 summed over a frame; mean full-frame luma
    PSNR, dB) over the frames ``drawn`` (T,) bool marks (all frames when none is marked)."""
    from codec.metrics import psnr

    rows = np.flatnonzero(drawn) if np.any(drawn) else np.arange(len(frames))
    sse = [float(np.sum((frames[t, ..., 0].astype(np.float64) - decoded[t, ..., 0]) ** 2)) for t in rows]
    return float(np.mean(sse)), float(np.mean([psnr(frames[t, ..., 0], decoded[t, ..., 0]) for t in rows]))


def evaluate(name: str, layers: dict[int, dict[int, bytes]], wire, values: np.ndarray, settings, fps,
             frames: np.ndarray, drawn: np.ndarray, shot_changes: np.ndarray | None = None,
             note: str = "") -> Candidate:
    """Code ``values`` (T, D) with the extra ``layers`` (`codec.encoder.encode_parameters`), decode
    the bytes as a receiver does and score them against ``frames`` over the ``drawn`` frames."""
    from codec.decoder import decode_bytes, render_clip
    from codec.encoder import encode_parameters

    data, encoded, _ = encode_parameters(wire, values, settings, fps, shot_changes=shot_changes, layers=layers)
    decoded = render_clip(decode_bytes(data, wire=wire), strict=True)
    bits = 8.0 * (len(data) - encoded.account.model_bytes) / len(values)
    sse, full = score(frames, decoded, drawn)
    return Candidate(name, layers, bits, bits * float(fps) / 1000.0, sse, full, data, decoded, note)


def decide(wire, values: np.ndarray, settings, fps, frames: np.ndarray, drawn: np.ndarray, *,
           motion: dict[int, dict[int, bytes]], motion_note: str,
           surround: dict[int, dict[int, bytes]] | list[dict[int, dict[int, bytes]]],
           quality: float, rate_kbps: float | None = None, shot_changes: np.ndarray | None = None) -> Choice:
    """`choose` between the camera-motion layer ``motion`` and the surround layer ``surround``
    (each ``{layer id: items}``, empty when it could not be made: ``motion_note`` says why for the
    camera motion), each scored by `evaluate` on the clip's ``frames`` over the ``drawn`` ones.
    ``surround`` may be a list of the layer's alternatives, densest first: under ``rate_kbps`` the
    first whose whole stream is within it takes part (else the last), without a rate the first."""
    lam = whole_picture_lambda(quality)
    run = dict(wire=wire, values=values, settings=settings, fps=fps, frames=frames, drawn=drawn,
               shot_changes=shot_changes)
    alternatives = surround if isinstance(surround, list) else [surround]
    alternatives = [layers for layers in alternatives if any(layers.values())]
    no_motion = f"camera motion not estimated ({motion_note or 'nothing matched the plate'})"
    no_surround = "surround: no frame is the model's"
    if not motion and not alternatives:  # nothing to choose: the stream as without the layers, not scored
        nothing = Candidate(NONE, {}, 0.0, 0.0, 0.0, 0.0, note=f"neither layer applies: {no_motion}; {no_surround}")
        return Choice(nothing, nothing, "none", lam, rate_kbps)
    first = evaluate(CAMERA_MOTION if motion else NONE, motion, note="" if motion else no_motion, **run)
    if not alternatives:
        second = Candidate(NONE, {}, first.bits_per_frame, first.kbps, first.sse, first.full_psnr, first.data,
                           first.decoded, no_surround)
    else:
        for layers in alternatives if rate_kbps is not None else alternatives[:1]:
            second = evaluate(SURROUND, layers, **run)
            if rate_kbps is None or second.kbps <= rate_kbps:
                break
    return choose(first, second, lam, rate_kbps)


__all__ = ["CAMERA_MOTION", "NONE", "SURROUND", "WHOLE_PICTURE", "Candidate", "Choice", "choose", "decide", "evaluate",
           "score", "whole_picture_lambda"]
