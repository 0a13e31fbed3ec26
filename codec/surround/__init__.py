"""The surround layer: the person's body, hair and scenery as a low-rate conventional video, with
the model's face composited on it (``sadm encode --surround``; issue 17, parts 2 and 3).

Why: the model rebuilds the face and nothing else. Around it the decoder shows the neutral
frame's head band over a plate of the training frames, so the body, the hair and the scenery stay
where training had them. On carphone's held-out frames (72:120, model trained on 0:72) the body
below the chin holds 62 % of the full-frame squared error, the head band 10 % and the face 1.4 %:
the face is right and the frame is not (18.4 dB full frame, against x265's 22.6 at its floor).
What moves there is ordinary video, so an ordinary codec codes it, at a reduced frame rate
and, at the lower rates, a reduced size (the face, the only part that needs detail, is the
model's): every ``period``-th model frame goes through a low-delay VP9 segment at 1/``scale``
size (`codec.conventional.video`), and each decoded picture becomes the backdrop of the model's
frames until the next one (`backdrop.py`). Size, codec quality and period come together from
``--quality`` (`LADDER`) or ``--rate``; the stream declares them per segment, so the decoder
needs no rule of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Model frames per surround picture at the default ``--quality`` (55) unless told.
DEFAULT_PERIOD = 6
#: The most a stream may declare: a bound on how long one picture stands in for the scene.
MAX_PERIOD = 255
#: The coded picture at its reduced size is at least this many pixels wide: the widest
#: down-scale (1, 2, 4, 8) that keeps it picks the size (carphone 176 -> 88, 640x360 -> 160,
#: 1280x720 -> 160); a rung at the finer size halves that down-scale (176 -> 176, 640 -> 320).
MIN_CODED_WIDTH = 88
SCALES = (1, 2, 4, 8)


@dataclass(frozen=True)
class Rung:
    """One setting of the surround layer: at the finer picture size or the reduced one
    (`surround_scale`), the codec's quality knob ``coarser_by`` steps finer than its coarsest
    (VP9 crf 63 - ``coarser_by``), one picture every ``period`` model frames."""

    finer: bool
    coarser_by: int
    period: int

    def knob(self, high: int) -> int:
        """The codec's quality knob for its coarsest setting ``high`` (VP9 63, HEVC 51, AV1 63)."""
        return max(0, high - self.coarser_by)


#: The settings ``--quality`` climbs, from the lowest rate up, and the ``--quality`` below which
#: each is used (the last from 93 up). Chosen by measurement (a sweep of picture size, VP9 crf
#: 50-63 and period 1-24 on carphone's held-out frames 72:120, model trained on 0:72; these are
#: the points on the upper hull of full-frame PSNR against kbit/s, whole stream; measured with
#: the plate's 4 px margin of the time, which `codec.surround.backdrop.PLATE_MARGIN_PX` = 0 raises
#: by 0.00-0.16 dB):
#:    reduced crf 63 every 12: 3.93 kbit/s, 22.71 dB;  reduced crf 61 every 12: 4.53, 23.07;
#:    reduced crf 61 every 6: 5.37, 23.63;             reduced crf 58 every 6: 6.16, 24.01;
#:    finer crf 63 every 6: 8.70, 24.96;               finer crf 63 every 4: 10.87, 25.76;
#:    finer crf 63 every 3: 11.58, 26.25;              finer crf 63 every 2: 14.08, 27.00.
#: The ladder stops there: every frame at the finer size (18.95 kbit/s, 27.91 dB at crf 63) and
#: finer steps fall below x265 and SVT-AV1 coding the whole frame (x265 at 18.47 kbit/s: 29.06
#: dB), where a conventional codec's own face beats the model's. Lowering the crf at the reduced
#: size, or coding a picture every frame there, measured below this hull (crf 63 every 1: 10.92
#: kbit/s, 24.61 dB against 25.76 at 10.87 for the finer size every 4th frame).
LADDER = ((20.0, Rung(False, 0, 12)), (30.0, Rung(False, 2, 12)), (45.0, Rung(False, 2, 6)),
          (65.0, Rung(False, 5, DEFAULT_PERIOD)), (75.0, Rung(True, 0, 6)), (85.0, Rung(True, 0, 4)),
          (93.0, Rung(True, 0, 3)), (101.0, Rung(True, 0, 2)))
RUNGS = tuple(rung for _, rung in LADDER)
#: One ``--quality`` on each rung, lowest first (`sadm bench`'s surround curve).
RUNG_QUALITIES = (10, 25, 40, 55, 70, 80, 90, 100)
#: With ``--rate`` the surround layer (with the parameter stream) takes at most this share of the
#: target; the rate control spends the rest on the face (the appearance layer). A rung is a
#: step, so the rate control cannot meet a target between two rungs by the rung alone.
RATE_SHARE = 0.75


def rung_for_quality(quality: float) -> Rung:
    """The surround layer's setting at a ``--quality`` (`LADDER`)."""
    return next((rung for bound, rung in LADDER if quality < bound), RUNGS[-1])


def period_for_quality(quality: float) -> int:
    """Frames per surround picture at a ``--quality`` (its rung's, `LADDER`)."""
    return rung_for_quality(quality).period


def surround_scale(width: int, finer: bool = False) -> int:
    """The down-scale factor of the surround video for frames ``width`` pixels wide: the reduced
    size (at least `MIN_CODED_WIDTH` wide), or with ``finer`` twice that size (at most the frame's)."""
    reduced = max(s for s in SCALES if s == 1 or width / s >= MIN_CODED_WIDTH)
    return max(1, reduced // 2) if finer else reduced
