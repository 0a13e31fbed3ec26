"""The carphone clip, tracked, and the model a live benchmark streams with.

Why: the live benchmarks (`tools.loss_bench`, `tools.key_overhead`, `tools.live_fuzz`) all start
from the same three things: the whole clip, dlib's landmarks on it, and a model, either the one
given with ``-m`` or one trained as `sadm train carphone --frames 0:72` trains it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TextIO


@dataclass
class CarphoneCall:
    """The clip (``clip.frames``: YCrCb, ``clip.fps``), its tracked landmarks, and the model with
    its wire form (what both ends of a call hold)."""

    clip: object
    tracked: object
    model: object
    wire: object


def carphone_call(model_path: str | None, log: TextIO = sys.stderr) -> CarphoneCall:
    """Read and track all of carphone; load ``model_path`` or train on frames 0:72."""
    from codec.model.face_model import FaceModel, TrainConfig, train
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video
    from codec.wire import WireModel

    clip = read_video(carphone_path())
    tracked = track_clip(clip.frames, float(clip.fps))
    if model_path:
        model = FaceModel.load(model_path)
    else:
        log.write("training the carphone model on frames 0:72 ...\n")
        model, _, _ = train(clip.frames[:72], tracked.landmarks[:72], clip.fps, TrainConfig())
    return CarphoneCall(clip=clip, tracked=tracked, model=model, wire=WireModel.of(model))
