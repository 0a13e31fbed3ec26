"""The conventional layer's last picture as the plate for the model's next frames.

When the model resumes after a run of conventional frames (a hand over the mouth, a cut back to
the same person somewhere else), drawing its frames over the trained plate snaps the body and the
scenery back to where the training frames had them: a pop the viewer sees, and on carphone's
held-out frames after an occluded span about 18.5 dB full-frame luma PSNR against 35.7 on the last
conventional picture. The decoded picture of the run's last frame, outside its head band
(`codec.model.compose.refreshed_plate`), is a better plate: measured on those frames (carphone
72:120 with a flat patch over the mouth on 84:100, model trained on 0:72), 25.0 dB on average over
the 20 model frames that follow, decaying from 27.3 to 21.5 as the car and the body move on.

Where the person is in that picture is known only from coded parameters: the head band of the
run's last frame (whose parameters are held from the last tracked face when it had none, e.g.
behind the hand) and of the first model frame after it; the plate keeps the old pixels over both.

It is not always better (a cut to another scene and back: the last picture shows the other
scene), so the encoder decides, by measurement, for each run followed by a model frame: it
renders the model's next frames (up to `EVALUATION_FRAMES`) over both plates and sets the
layer's plate flag where the new one lowers the full-frame luma error. The flag costs no bits
(a spare bit of the entry's flags byte). Both ends keep the plate with `PlateChain`, the encoder
from the pictures it will send, the decoder from the ones it decoded.

With the camera-motion layer (`codec.motion`) the plate moves by motions estimated against the
trained plate, so there no flag is set and a decoder ignores any.
"""

from __future__ import annotations

import numpy as np

from codec.conventional.layer import runs
from codec.model.compose import Backdrop, refreshed_plate
from codec.parameters import ParameterLayout

#: Model frames after a conventional run over which the encoder compares the two plates (about a
#: second at 30 frames/s: the new plate's gain fades as the scene moves on, see the docstring).
EVALUATION_FRAMES = 30


class PlateChain:
    """The plate the model's frames are drawn on: the trained one until a flagged conventional
    picture replaces it (then that picture outside its own head band, the previous plate inside)."""

    def __init__(self, model):
        self.model = model
        self.layout = ParameterLayout.of(model)
        self.backdrop: Backdrop = model.backdrop
        self.frame: int | None = None  # the frame whose picture the plate is now, None: the trained one

    @property
    def plate(self) -> np.ndarray:
        return self.backdrop.plate

    def candidate(self, picture: np.ndarray, values: np.ndarray, frame: int, now: int) -> np.ndarray:
        """The plate ``picture`` (frame ``frame``'s) would give, drawn first at model frame ``now``:
        the head may be where the coded parameters ``values`` (T, D) of either frame put it."""
        bands = [self.model.head_band(values[t][self.layout.pose], values[t][self.layout.shape]) for t in (frame, now)]
        return refreshed_plate(picture, bands, self.plate)

    def follow(self, frame: int | None, picture: np.ndarray | None, values: np.ndarray, now: int) -> Backdrop:
        """The backdrop for model frame ``now``, after the layer has named ``frame``'s ``picture``
        the plate (None: none yet); ``values`` (T, D) are the decoded parameters."""
        if frame is not None and frame != self.frame and picture is not None:
            self.backdrop = self.backdrop.with_plate(self.candidate(picture, values, frame, now))
            self.frame = frame
        return self.backdrop


def choose_plates(model, frames: np.ndarray, values: np.ndarray, mask: np.ndarray, found: np.ndarray,
                  pictures: dict[int, np.ndarray]) -> set[int]:
    """Frames whose conventional picture becomes the plate: the last frame of each run of ``mask``
    (T,) followed by a model frame with a face (``found``) and by model frames that the new plate draws
    better (full-frame luma squared error, summed over up to `EVALUATION_FRAMES` of them).
    ``values`` (T, D) are the parameters as the decoder reconstructs them; ``pictures`` the
    conventional pictures it will show."""
    chain = PlateChain(model)
    layout = chain.layout
    chosen: set[int] = set()
    spans = runs(mask)
    for index, (_, stop) in enumerate(spans):
        last = stop - 1
        if stop >= len(frames) or not found[stop] or last not in pictures:
            continue
        end = min(spans[index + 1][0] if index + 1 < len(spans) else len(frames), stop + EVALUATION_FRAMES)
        candidate = chain.candidate(pictures[last], values, last, stop)
        errors = np.zeros(2)
        for t in range(stop, end):
            pose, b_s = values[t, layout.pose], values[t, layout.shape]
            source = frames[t][..., 0].astype(np.int32)
            for which, backdrop in enumerate((chain.backdrop, chain.backdrop.with_plate(candidate))):
                drawn = model.render(pose, b_s, backdrop=backdrop)[..., 0].astype(np.int32)
                errors[which] += float(np.sum((drawn - source) ** 2))
        if errors[1] < errors[0]:
            chosen.add(last)
            chain.follow(last, pictures[last], values, stop)
    return chosen


__all__ = ["EVALUATION_FRAMES", "PlateChain", "choose_plates"]
