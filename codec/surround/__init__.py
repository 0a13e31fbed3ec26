"""The surround layer: the person's body, hair and scenery as a low-rate conventional video, with
the model's face composited on it (``sadm encode --surround``; issue 17, parts 2 and 3).

Why: the model rebuilds the face and nothing else. Around it the decoder shows the neutral
frame's head band over a plate of the training frames, so the body, the hair and the scenery stay
where training had them. On carphone's held-out frames (72:120, model trained on 0:72) the body
below the chin holds 62 % of the full-frame squared error, the head band 10 % and the face 1.4 %:
the face is right and the frame is not (18.4 dB full frame, against x265's 22.6 at its floor).
What moves there is ordinary video, so an ordinary codec codes it, at reduced size and frame rate
(the face, the only part that needs detail, is the model's): every ``period``-th model frame goes
through a low-delay VP9 segment at 1/``scale`` size (`codec.conventional.video`), and each decoded
picture becomes the backdrop of the model's frames until the next one (`backdrop.py`).
"""

from __future__ import annotations

#: Model frames per surround picture unless told (`sadm encode --surround-period`).
DEFAULT_PERIOD = 4
#: The most a stream may declare: a bound on how long one picture stands in for the scene.
MAX_PERIOD = 255
#: The coded picture is at least this many pixels wide: the widest down-scale (1, 2, 4, 8) that
#: keeps it picks the size (carphone 176 -> 88, 640x360 -> 160, 1280x720 -> 160).
MIN_CODED_WIDTH = 88
SCALES = (1, 2, 4, 8)


#: ``--quality`` below each bound -> frames per picture, when the period is not given (at the
#: default quality, 55, `DEFAULT_PERIOD`; ``--rate`` picks it from the rate instead,
#: `codec.surround.clip.SurroundPlan.for_rate`).
PERIOD_FOR_QUALITY = ((30.0, 12), (45.0, 8), (65.0, 4), (85.0, 2))
#: The periods ``--rate`` chooses from, densest first.
RATE_PERIODS = (1, 2, 4, 8, 12, 16)
#: With ``--rate`` the surround layer (with the parameter stream) takes at most this share of the
#: target; the rate control spends the rest on the face (the appearance layer). A period is a
#: step, so the rate control cannot meet a target between two periods by the period alone.
RATE_SHARE = 0.75


def period_for_quality(quality: float) -> int:
    """Frames per surround picture at a ``--quality`` (`PERIOD_FOR_QUALITY`; 1 from 85 up)."""
    return next((period for bound, period in PERIOD_FOR_QUALITY if quality < bound), 1)


def surround_scale(width: int) -> int:
    """The down-scale factor of the surround video for frames ``width`` pixels wide."""
    return max(s for s in SCALES if s == 1 or width / s >= MIN_CODED_WIDTH)


def surround_quality(codec_quality: int, high: int) -> int:
    """The surround video's codec quality knob from the conventional layer's (``codec_quality``,
    `codec.conventional.clip.codec_quality_for`) and the codec's coarsest setting ``high``: 22
    steps coarser, as the surround needs no detail the face has (at ``--quality`` 55, VP9 crf 63)."""
    return int(min(high, codec_quality + 22))
