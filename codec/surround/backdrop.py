"""Each surround picture as the backdrop of the model's frames, until the next one.

A decoded picture shows the person as they were at its frame ``s``: their body, hair and the
scene. For frame ``s`` itself the face is pasted straight on it. For the frames after it (until
the next picture) the head has moved on, so the picture takes the place of the model's neutral
frame in the usual composition (`codec.model.compose.compose_background`): its head band, placed
by frame ``s``'s coded pose and b_s, moves rigidly with the pose over a plate that is the picture
itself with that band filled from around it (`codec.model.compose.plate_from_picture`).
Pasting the face on the held picture instead leaves the picture's own face beside the model's
wherever the head moved (a doubled outline, seen on carphone at every 4th frame); moving the band
gives one head, with a smear at the band's edge where the inpainted plate shows.

Measured with ``sadm encode --surround`` on carphone 72:120 (model 0:72; VP9 crf 63 at 88x72):
24.6 dB full frame with a picture every frame, 23.6 dB with one every 4th (23.4 with the trained
plate behind the band instead of the inpainting, which left a pale blob beside the head; pasting
the face on the held picture measured 23.7 in a scratch script, with two heads); face PSNR
unchanged (26.7 dB).
"""

from __future__ import annotations

import numpy as np

from codec.model.compose import Backdrop, FrameMesh, plate_from_picture
from codec.parameters import ParameterLayout
from codec.surround.layer import SurroundPictures


class SurroundBackdrops:
    """The backdrop of each model frame, from the surround pictures (`at`, in frame order).

    A picture's own frame is drawn straight on it; only the frames after it need its mesh and
    plate (`backdrop_of`: a triangulation and an inpainting, a few ms), so those are built once,
    at the first such frame, and never with a picture every frame."""

    def __init__(self, model, pictures: SurroundPictures):
        self.model = model
        self.pictures = pictures
        self.layout = ParameterLayout.of(model)
        self._picture: np.ndarray | None = None
        self._values: np.ndarray | None = None
        self._held: Backdrop | None = None

    def at(self, t: int, values: np.ndarray) -> tuple[Backdrop | None, str]:
        """Frame ``t``'s backdrop (None before the first picture) and how the model composes on it
        (`FaceModel.render`'s ``background``: ``static`` on the frame's own picture, ``layered``
        on a held one); ``values`` (D,) are its decoded parameters. Call for every frame in order,
        shown by the model or not."""
        picture = self.pictures.picture(t)
        if picture is not None:
            self._picture, self._values, self._held = picture, np.array(values, copy=True), None
            return Backdrop(picture, picture, self.model.frame_mesh), "static"  # static: only the picture is used
        if self._picture is None:
            return None, "layered"
        if self._held is None:
            self._held = backdrop_of(self.model, self._picture, self._values, self.layout)
        return self._held, "layered"


#: The plate's fill (`codec.model.compose.plate_from_picture`) runs on the picture shrunk to about
#: this width (pixels): at carphone's 176 at full size (shrinking Telea's inpainting there cost
#: 0.1 dB full frame), at 640x360 at a third, so that its cost does not grow with the camera's
#: resolution.
INPAINT_WIDTH_PX = 176


#: The plate's hole is the picture's head band itself, not dilated (`codec.model.compose.band_cover`;
#: the trained plate's 4 px margin, `codec.model.compose.PLATE_MARGIN_PX`, is for a plate of other
#: frames). The picture's own pixels just outside its band are its scene at that very frame, and
#: filling them too streaked more of the scene (and of the hair beyond the band) into the hole:
#: held out, full frame with margin 0 against 4 px: carphone +0.00 (half size every 12th) to
#: +0.16 dB (full size every 4th: 25.92 against 25.76; every 2nd +0.14), single_face +0.03 to
#: +0.08 dB; by eye the grey smear beside carphone's head shrinks.
PLATE_MARGIN_PX = 0


def backdrop_of(model, picture: np.ndarray, values: np.ndarray, layout: ParameterLayout | None = None) -> Backdrop:
    """The backdrop a surround ``picture`` gives, its frame's decoded parameters ``values`` (D,)
    placing the head."""
    layout = layout or ParameterLayout.of(model)
    pose, b_s = values[layout.pose], values[layout.shape]
    height, width = picture.shape[:2]
    mesh = FrameMesh.build(model.shape.to_image(pose, b_s), pose, width, height, whole=False)  # layered only
    plate = plate_from_picture(picture, [model.head_band(pose, b_s)], max(1, width // INPAINT_WIDTH_PX),
                               margin=PLATE_MARGIN_PX)
    return Backdrop(picture, plate, mesh)


__all__ = ["SurroundBackdrops", "backdrop_of"]
