"""What the commands check and report about an input clip: its frame size against the model's, and
the frames in which no face was found (one warning line on stderr naming them)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING

import numpy as np

from codec.errors import SadmError

if TYPE_CHECKING:
    from codec.model.face_model import FaceModel
    from codec.video import Clip


def check_frame_size(model: FaceModel, clip: Clip, path: str) -> None:
    if (clip.width, clip.height) != (model.width, model.height):
        raise SadmError(f"{path}: frames are {clip.width}x{clip.height}, the model was trained on "
                        f"{model.width}x{model.height}")


#: Ranges listed by `warn_missing_faces` before "...".
MAX_LISTED_RANGES = 8


def frame_ranges(mask: np.ndarray, first: int = 0, limit: int = MAX_LISTED_RANGES) -> str:
    """The frames where ``mask`` is True as ranges, numbered in the source clip (``first``: the
    clip's first frame there): ``"3-7, 12, 40-41"``, the first ``limit`` ranges then ``...``."""
    mask = np.asarray(mask, dtype=bool)
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(np.int8), 0]))
    runs = [(int(a) + first, int(b) - 1 + first) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:limit])
    return text + (", ..." if len(runs) > limit else "")


def warn_missing_faces(found: np.ndarray, first: int, what: str) -> None:
    """One warning on stderr naming the frames without a face (numbered in the source clip)."""
    missing = ~np.asarray(found, dtype=bool)
    if missing.any():
        sys.stderr.write(f"sadm: warning: no face found on {int(missing.sum())} of {missing.size} frames "
                         f"({frame_ranges(missing, first)}); they {what}\n")
