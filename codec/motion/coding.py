"""The camera-motion layer over a whole clip: quantise, range-code, and walk it back at the decoder.

A frame's motion (a plate-to-frame affine) is carried as the displacement of three frame corners,
top-left (0, 0), top-right (W, 0) and bottom-left (0, H), in steps of `STEP_PX`: six integers,
which fix the affine and whose error is a displacement the eye can judge; then the body region's
affine motion (`codec.motion.body`) as the displacement of three corners of its box
(`codec.motion.body.body_points`) in the same steps: twelve integers in all. Camera drift is smooth
over a packet's third of a second, so only every `CONTROL_SPACING`-th frame of an item (and its
last) is a control frame that carries corners; the frames between are interpolated linearly from
the controls on either side (the whole item arrives with its packet, so this adds no delay).
Closed loop: each control's corners are predicted by the previous control's decoded corners (zero
at the first control of an intra item, one every intra period, so a lost item costs at most one
intra period), and the residual is range-coded (`bitstream.entropy.EntropyCoder`) under this
layer's own fixed tables (`MOTION_TABLES`). A control whose motion could not be estimated sends a
zero residual: the previous motion is held.

Measured on held-out single_face (43:72) and carphone (72:120), background PSNR against the
unquantised estimate (31.63 / 18.31 dB) and ideal payload: every frame at 1/4 px 31.60 / 18.31 dB
for ~470 bit/s; every 5th frame at 1/2 px 31.26 / 18.29 dB for ~130 bit/s (the choice: the items'
framing, ~260 bit/s at 3 items a second, already costs more).

The controls of the frames one parameter packet carries go in one BACKGROUND layer item (10-12
bytes of framing each, too much to pay per frame), keyed by the group's first frame::

    frames in the group (varint) | range-coded (controls, 12) residuals

Decoder (`MotionDecoder`): the same walk. An item that is missing or damaged, or that follows one
in the same intra period, gives no controls; its frames are interpolated between the controls that
did decode (held at the ends), and the decoder says so once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bitstream.entropy import EntropyCoder
from bitstream.errors import BitstreamError
from bitstream.tables import ScaleTables
from bitstream.varint import decode_varint, encode_varint

STEP_PX = 0.5
"""Quantisation step of a corner displacement (pixels)."""
CONTROL_SPACING = 5
"""Every 5th frame of an item (offsets 4, 9, ...) and its last carries corners."""
N_CAMERA = 6
"""Coded camera values per control frame: (dx, dy) of three corners."""
N_BODY = 6
"""... and the body's: (dx, dy) of three corners of its box."""
N_PARAMS = N_CAMERA + N_BODY
MOTION_TABLES = ScaleTables(np.full((2, N_PARAMS), [[16 * 16], [0]], np.uint16),
                            np.array([[16] * N_CAMERA + [32] * N_BODY, [0] * N_PARAMS], np.uint16))
"""Laplace scales in 1/16 step: 16 steps (8 px) for any value at an intra control; for the change
from the previous control 1 step (half a pixel) for a corner (handheld drift over a sixth of a
second), 2 steps for the body (carphone's shoulders move up to a pixel a frame)."""
MAX_GROUP_FRAMES = 255
"""Most frames one item carries (a packet holds at most 255)."""


def corners(width: int, height: int) -> np.ndarray:
    """The three control points (3, 2) in pixels: top-left, top-right, bottom-left."""
    return np.array([[0.0, 0.0], [float(width), 0.0], [0.0, float(height)]])


def affine_to_displacements(affine: np.ndarray, width: int, height: int) -> np.ndarray:
    """(6,) corner displacements (pixels) of a (2, 3) plate-to-frame affine."""
    return affine_to_point_displacements(affine, corners(width, height))


def displacements_to_affine(displacements: np.ndarray, width: int, height: int) -> np.ndarray:
    """The (2, 3) affine that moves the three corners by ``displacements`` (6,) pixels."""
    return point_displacements_to_affine(displacements, corners(width, height))


def affine_to_point_displacements(affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(6,) displacements (pixels) that the (2, 3) ``affine`` gives the three ``points`` (3, 2):
    top-left (x0, y0), top-right (x1, y0), bottom-left (x0, y1)."""
    affine = np.asarray(affine, np.float64)
    return (points @ affine[:, :2].T + affine[:, 2] - points).ravel()


def point_displacements_to_affine(displacements: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The (2, 3) affine that moves the three ``points`` (as `affine_to_point_displacements`) by
    ``displacements`` (6,) pixels; closed form, so every machine draws the same."""
    d = np.asarray(displacements, np.float64)[:6].reshape(3, 2)
    (x0, y0), x1, y1 = points[0], points[1, 0], points[2, 1]
    # x' = x + d0 + (d1 - d0) (x - x0) / (x1 - x0) + (d2 - d0) (y - y0) / (y1 - y0): exact at the points.
    gradient = np.stack([(d[1] - d[0]) / (x1 - x0), (d[2] - d[0]) / (y1 - y0)], axis=1)
    shift = d[0] - gradient @ np.array([x0, y0])
    return np.concatenate([gradient + np.eye(2), shift[:, None]], axis=1)


def control_offsets(n_frames: int) -> np.ndarray:
    """Offsets within an item of ``n_frames`` frames that carry corners."""
    offsets = np.arange(CONTROL_SPACING - 1, n_frames, CONTROL_SPACING)
    return offsets if offsets.size and offsets[-1] == n_frames - 1 else np.r_[offsets, n_frames - 1].astype(int)


def intra_items(frames_per_item: int, intra_period: int) -> int:
    """Items from one intra item to the next: about the parameters' intra period (0: only the first)."""
    return max(1, round(intra_period / frames_per_item)) if intra_period > 0 else 0


def is_intra_item(key: int, frames_per_item: int, intra_period: int) -> bool:
    """Whether the item starting at frame ``key`` predicts its first control from zero."""
    every = intra_items(frames_per_item, intra_period)
    index = key // frames_per_item
    return index == 0 if every == 0 else index % every == 0


def interpolate(frames: np.ndarray, controls: np.ndarray, n_frames: int) -> np.ndarray:
    """Per-frame values (T, 12) from the controls at ``frames`` (K,) ascending with values
    (K, 12): linear between controls, held before the first and after the last (zeros when K = 0)."""
    out = np.zeros((n_frames, N_PARAMS))
    if len(frames):
        t = np.arange(n_frames)
        for d in range(N_PARAMS):
            out[:, d] = np.interp(t, frames, controls[:, d])
    return out


_CODER: list[EntropyCoder] = []


def _coder() -> EntropyCoder:
    if not _CODER:
        _CODER.append(EntropyCoder(MOTION_TABLES))
    return _CODER[0]


class MotionItemEncoder:
    """The encoder's closed loop, one item at a time (a file's whole clip in `encode_layer`, a live
    call's packet groups as they complete, `codec.live.motion`): holds the last control's decoded
    values, the prediction of the next."""

    def __init__(self, frames_per_item: int, intra_period: int):
        self.frames_per_item, self.intra_period = frames_per_item, intra_period
        self.previous = np.zeros(N_PARAMS, np.int64)  # the last control's decoded values, in steps

    def item(self, key: int, n_frames: int, displacements: np.ndarray, valid: np.ndarray) -> tuple[bytes, np.ndarray]:
        """The payload of the item for frames ``key`` .. ``key + n_frames - 1`` and the values
        (controls, 12) pixels its controls decode to; ``displacements`` / ``valid`` (controls, 12):
        the estimates at `control_offsets` ``(n_frames)``."""
        intra = is_intra_item(key, self.frames_per_item, self.intra_period)
        symbols = np.zeros((len(control_offsets(n_frames)), N_PARAMS), np.int64)
        decoded = np.zeros((len(symbols), N_PARAMS))
        for k in range(len(symbols)):
            prediction = np.zeros(N_PARAMS, np.int64) if (intra and k == 0) else self.previous
            target = np.where(valid[k], np.rint(displacements[k] / STEP_PX).astype(np.int64), self.previous)
            symbols[k] = target - prediction
            self.previous = prediction + symbols[k]
            decoded[k] = self.previous * STEP_PX
        mask = np.zeros(len(symbols), bool)
        mask[0] = intra
        return encode_varint(n_frames, 2) + _coder().encode_group(symbols, mask), decoded


def encode_layer(displacements: np.ndarray, valid: np.ndarray, frames_per_item: int,
                 intra_period: int) -> tuple[dict[int, bytes], np.ndarray]:
    """The items (first frame of each group -> payload) of a clip's (T, 12) values (the camera's and
    the body's corner displacements, pixels; ``valid`` (T, 12): values estimated, the others hold),
    and the per-frame values (T, 12) the decoder will draw. Each value's chain is its own, so the
    corners decoded do not depend on the body columns."""
    n_total = len(displacements)
    encoder = MotionItemEncoder(frames_per_item, intra_period)
    items: dict[int, bytes] = {}
    at, values = [], []
    for key in range(0, n_total, frames_per_item):
        n = min(frames_per_item, n_total - key)
        frames = key + control_offsets(n)
        items[key], decoded = encoder.item(key, n, displacements[frames], valid[frames])
        at.extend(frames)
        values.extend(decoded)
    return items, interpolate(np.array(at), np.array(values).reshape(-1, N_PARAMS), n_total)


def decode_item(payload: bytes, intra: bool) -> tuple[int, np.ndarray]:
    """The frame count and the residual symbols (controls, 12) of one item (BitstreamError when it
    does not parse)."""
    n, pos = decode_varint(payload, 0, max_bytes=2)
    if not 1 <= n <= MAX_GROUP_FRAMES:
        raise BitstreamError(f"a motion item of {n} frames")
    count = len(control_offsets(n))
    mask = np.zeros(count, bool)
    mask[0] = intra
    return n, _coder().decode_group(payload[pos:], count, N_PARAMS, mask).astype(np.int64)


@dataclass
class MotionReport:
    """What the encoder's pass found and sent: frames with an estimate, bytes, the decoded motion."""

    estimated: int = 0
    """Control frames with a camera fit."""
    body_estimated: int = 0
    """Control frames with a body fit."""
    frames: int = 0
    controls: int = 0
    """Control frames (`control_offsets` of each item): the frames estimated."""
    bytes: int = 0
    decoded: np.ndarray = field(default_factory=lambda: np.zeros((0, N_PARAMS)))
    """(T, 12) decoded corner displacements of the camera and the body (pixels)."""
    notices: list[str] = field(default_factory=list)


class MotionWalk:
    """The decoder's walk, one item at a time, in the order they arrive (`MotionDecoder` over a
    file's items, `codec.live.motion` over a call's): each item's controls, predicted from the last
    control decoded; an item that does not follow the last one, or that does not parse, breaks the
    chain until the next intra item. ``problems``: what went wrong, in order."""

    def __init__(self, frames_per_item: int, intra_period: int, n_frames: int | None = None):
        self.frames_per_item, self.intra_period, self.n_frames = frames_per_item, intra_period, n_frames
        self.previous: np.ndarray | None = None  # the last control's values (steps), None: chain broken
        self.expected_key = 0
        self.problems: list[str] = []

    def add(self, key: int, payload: bytes) -> list[tuple[int, np.ndarray]]:
        """The controls (frame, values (12,) pixels) item ``key`` gives (none when it is refused)."""
        if key < 0 or key % self.frames_per_item or (self.n_frames is not None and key >= self.n_frames):
            self.problems.append(f"an item at frame {key}, which starts no packet group")
            return []
        intra = is_intra_item(key, self.frames_per_item, self.intra_period)
        if key != self.expected_key:
            self.previous = None  # an item before this one is missing (or this one came twice)
            self.problems.append(f"the item for frames {self.expected_key}..{key - 1} is missing" if
                                 key > self.expected_key else f"the item for frame {key} came out of order")
        self.expected_key = key + self.frames_per_item
        try:
            n, symbols = decode_item(payload, intra)
        except BitstreamError as exc:
            self.previous = None
            self.problems.append(f"frame {key}: {exc}")
            return []
        if not intra and self.previous is None:
            return []  # predicted from a control this decoder does not hold
        if self.n_frames is not None:
            n = min(n, self.n_frames - key)
        controls = []
        for k, offset in enumerate(control_offsets(n)):
            self.previous = (np.zeros(N_PARAMS, np.int64) if (intra and k == 0) else self.previous) + symbols[k]
            controls.append((key + int(offset), self.previous * STEP_PX))
        return controls


class MotionDecoder:
    """The decoder's walk: `affine(frame)` is the plate-to-frame affine (2, 3) of an output frame,
    or None when no control decoded (the plate as it is). Decodes every item up front (twelve
    integers per control: cheap), so frames may be asked for in any order."""

    def __init__(self, payloads: dict[int, bytes], n_frames: int, frames_per_item: int, intra_period: int,
                 width: int, height: int, body_points: np.ndarray | None = None):
        self.width, self.height = width, height
        self.body_points = body_points
        self.notices: list[str] = []
        walk = MotionWalk(frames_per_item, intra_period, n_frames)
        at, values = [], []
        for key, payload in sorted(payloads.items()):
            for frame, value in walk.add(key, payload):
                at.append(frame)
                values.append(value)
        problems = walk.problems
        if payloads and walk.expected_key < n_frames:
            problems.append(f"the items after frame {walk.expected_key - 1} are missing")
        self.displacements = interpolate(np.array(at, int), np.array(values).reshape(-1, N_PARAMS), n_frames)
        self.active = bool(at)
        if problems:
            self.notices.append(f"background layer: {problems[0]}; those frames' camera motion is "
                                "interpolated from the controls that decoded")

    def affine(self, frame: int) -> np.ndarray | None:
        """The frame's plate-to-frame affine (2, 3), or None (no control decoded, or past the clip)."""
        if not self.active or not 0 <= frame < len(self.displacements):
            return None
        return displacements_to_affine(self.displacements[frame], self.width, self.height)

    def body(self, frame: int) -> np.ndarray | None:
        """The frame's body motion (2, 3) in frame pixels (`codec.motion.body.PlateMotion`), or None
        (as `affine`, or no ``body_points``)."""
        if not self.active or self.body_points is None or not 0 <= frame < len(self.displacements):
            return None
        return point_displacements_to_affine(self.displacements[frame, N_CAMERA:], self.body_points)
