"""Enrolment's defaults and what it did, as the sender reports it (`codec.live.enrol_sender`); a
light module, so the command line's help needs no codec import."""

from __future__ import annotations

from dataclasses import asdict, dataclass

DEFAULT_ENROL_S = 8.0
"""Default enrolment window (seconds, ``--enrol``): what the model is trained on. 8 s at 30 frames/s
is 240 frames, several times the 43 to 72 frames the held-out figures train on, for the expressions
and head poses a call shows (training them takes about 38 CPU s at 640x360: ``tools.enrol_bench``)."""
DEFAULT_ENROL_TRIES = 3
"""Windows enrolment records before it gives up when one has too few faces (``--enrol-tries``):
someone who steps away while the call starts gets two more windows to come back."""
DEFAULT_MODEL_KBPS = 256.0
"""Default rate of the model transfer (kbit/s, ``--model-rate``): a 35 kB model (176x144) in about
1.1 s, a 64 kB one (the compact budget at any size) in 2 s; a fraction of any broadband link."""


@dataclass
class EnrolReport:
    """What enrolment did: frames sent as pictures, training, the model's transfer (sender's view)."""

    frames: int  # frames sent as conventional pictures during enrolment (the stream's frame 0 follows)
    window: int  # frames recorded to train on
    faces: int  # of them with a face
    train_wall_s: float
    train_cpu_s: float
    model_bytes: int
    model_parts: int
    frames_during_transfer: int  # pictures sent between the model's first and last part
    transfer_s: float
    picture_bytes: int  # the pictures' bytes (codec packets and entry fields)
    wire_bytes: int  # everything sent during enrolment (messages, pictures, model, framing)
    seconds: float  # first picture to ENROL_DONE
    kbps: float  # wire_bytes over ``seconds``
    saved: str | None = None
    fingerprint: str = ""  # the trained model's (hex), which the stream header names
    loop_cpu_ms: float = 0.0  # the sender's loop, CPU ms per enrolment frame (capture, coding, sending)
    max_gap_ms: float = 0.0  # longest time between two pictures sent, and the frame after it
    max_gap_frame: int = 0
    track_cpu_s: float = 0.0  # of ``train_cpu_s``, tracking the window's landmarks
    warmed_frames: int = 0  # frames the stream's analyser followed during the transfer (warm at the switch)
    attempts: int = 1  # windows recorded (earlier ones had too few faces)
    window_start: int = 0  # the call's frame the trained window starts at


def enrol_record(report: EnrolReport) -> dict:
    return asdict(report)


def enrol_text(r: EnrolReport) -> str:
    return (f"  enrolment: {r.frames} frames as conventional pictures over {r.seconds:.1f} s ({r.kbps:.1f} kbit/s "
            f"with the model), trained on {r.window} frames ({r.faces} with a face) in {r.train_wall_s:.1f} s "
            f"({r.train_cpu_s:.1f} CPU s); model {r.model_bytes} bytes in {r.model_parts} parts over "
            f"{r.transfer_s:.1f} s" + (f"; kept in {r.saved}" if r.saved else ""))
