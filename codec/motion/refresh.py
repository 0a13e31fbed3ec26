"""Background refresh (issue 17 part 3): coded pictures of what the camera motion does not explain.

Why: the camera-motion layer (`codec.motion`) warps the trained plate and never changes it, so a
walk-by, a light change or an object put down outside the head stays wrong for the rest of the
clip. The encoder, in closed loop, compares the background the decoder will draw (its plate moved
by the decoded motion, `PlateMotion`) with the source outside the head; where a compact region's
error stays above what motion explains it codes that region's box with the conventional layer's
codec (`codec.conventional.video`: a low-delay segment of the box, at a reduced scale where that
is enough; on four crops of single_face and carphone, 96x160 to 320x180, measured once with a
one-off script through OpenCV's encoders and this module's segment coding, VP9's and AV1's key
frames were 2-4 dB luma PSNR above WebP's at equal bytes, and JPEG's smallest file was 900-2100
bytes where theirs were 90-1100; VP9 is the conventional layer's codec, so it is the default) and
sends it when the distortion it removes beats lambda times its bits.

The rule (`changed_box`, on luma, in the spirit of `codec.conventional.occlusion`): seeds are
background pixels (outside the head band dilated by `codec.motion.estimate.HEAD_MARGIN_PX`) whose
error is over `SEED_GREY` grey levels, opened with a square of about 1/`OPEN_DIVISOR` of the
frame width (misregistration along edges is a thin line and goes; a changed region is a blob);
components of at least `MIN_AREA_FRACTION` of the frame are kept and grow into the connected
pixels over `WEAK_GREY` within twice the margin of their box (hysteresis: a change's fainter parts
join it), and the box around them is grown by `MARGIN_FRACTION` of the frame width (the margin).

A refresh is a *segment*: the box coded over a run of frames as one low-delay segment of the
conventional layer's codec (key frame first), of one of two kinds:

* **persistent**: each decoded picture is shown on its frame and written into the plate, in the
  plate's coordinates (through the inverse of that frame's camera motion), so later frames warp
  the updated plate (a light change, an object that stays, the scene after a move);
* **transient**: each decoded picture is blended over its frame only (something that moves, a
  walk-by: the plate is not touched, so nothing stale stays when it has gone).

The encoder (`code_refresh`) walks the clip greedily, in closed loop on the plate as refreshed so
far: where the rule finds a change it codes the run of frames where the rule keeps finding one (to
`HORIZON_FRAMES` or a cut) on their union box, at each format (`SCALES` x three codec knobs), and
compares, by lambda x bits - distortion removed, the segment's first L pictures (L = 1, 2, 4, ...,
all) as persistent (counted over the frames to the horizon: the last picture lasts) or as
transient (counted over the L frames), and a single persistent picture on the first frame's box.
The lowest is sent if it is below zero (no refresh); a transient one only when it beats every
persistent one, since a persistent one lasts past the horizon too.

The head is a *hole* (`Hole`): the convex hull of the head bands of the segment's frames, dilated
by `codec.motion.estimate.HEAD_MARGIN_PX`; its pixels are never written or blended (the encoder
fills them with the decoder's own background before coding, so they cost almost no bits), so the
person is never painted into the plate. The hull travels in the segment's header, so the decoder
needs no parameters for it.

One REFRESH layer item per refreshed frame::

    version (1 byte, `REFRESH_VERSION`) | flags (bit 0: persistent, bit 1: segment start)
    [segment start only] codec id | quality | scale (1 byte each) | box x0 | y0 | width | height
    (pixels, varints) | hole vertices K | hole margin (1 byte each; K = 0: none) | K x (x, y)
    (pixels, varints) | frames (varint)
    the codec's packet for the frame

Decoder (`RefreshWalk`): a segment is decoded whole at its first frame, up to its first missing or
damaged item; in frame order a persistent picture is written into the walk's plate before the
frame is drawn, and every picture is blended over its drawn frame. A lost item ends its segment
(the frames after it get nothing: the old plate holds); a damaged or refused one (another
version, a box or a hole vertex outside the frame, over `MAX_HOLE_VERTICES` vertices, a scale over
`MAX_SCALE`, bytes the codec refuses) likewise,
with one notice. Encoder and decoder run the same operations on the same decoded pixels, so their
plates, and so their pictures, are identical.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import cv2
import numpy as np

from bitstream.errors import BitstreamError
from bitstream.varint import decode_varint, encode_varint
from codec.conventional.layer import MAX_SCALE
from codec.conventional.occlusion import Box, bounding_box
from codec.conventional.region_layer import feather_weights
from codec.conventional.video import (
    CODECS,
    QUALITY_RANGE,
    SegmentDecoder,
    SegmentFormat,
    VideoCodecError,
    encode_segment,
)
from codec.model.compose import band_cover
from codec.motion.estimate import HEAD_MARGIN_PX

REFRESH_VERSION = 1
PERSISTENT, SEGMENT_START = 0x01, 0x02
#: A background pixel whose luma error (grey levels) is over this seeds a changed region.
SEED_GREY = 24
#: ... and the region grows from them into the connected pixels over this (hysteresis).
WEAK_GREY = 16
#: The seeds are opened with a square of (frame width / this) pixels, at least 5.
OPEN_DIVISOR = 48
#: A seed component must cover this share of the frame.
MIN_AREA_FRACTION = 0.004
#: The box around the kept components is grown by this share of the frame width on every side.
MARGIN_FRACTION = 0.02
#: Frames after a persistent refresh (this one included) over which its gain is counted (a second),
#: and the longest run of transient pictures one segment carries.
HORIZON_FRAMES = 30
#: Width of the blend at the box's and the hole's edges (pixels).
FEATHER_PX = 3
#: Down-scales tried (a scale is skipped when the box's shorter side would be under 16 px there).
SCALES = (1, 2, 4)
#: Bytes of item framing a refresh costs per frame besides its payload (`bitstream.layers`: 8
#: bytes plus the frame index and length varints, 11-12 for most frames).
ITEM_FRAMING_BYTES = 12


#: Largest dilation (pixels) a hole may declare.
MAX_HOLE_MARGIN_PX = 64
#: Most vertices a hole's polygon may have (a convex hull of head bands: a few dozen at most).
MAX_HOLE_VERTICES = 64


@dataclass(frozen=True)
class Hole:
    """Where the head may be over a segment's frames: a convex polygon (integer frame pixels, the
    hull of their head bands) dilated by ``margin`` pixels. Both ends rasterise it the same way
    (integer vertices, `cv2.fillConvexPoly`, a square dilation)."""

    vertices: tuple[tuple[int, int], ...]
    margin: int

    @staticmethod
    def around(bands: list[np.ndarray], width: int, height: int) -> Hole | None:
        """The hole of head bands (each (27, 2) pixels): their convex hull, cut to the frame, dilated
        by `HEAD_MARGIN_PX` (the background mask's margin), or None when none is in the frame."""
        points = np.concatenate(bands).astype(np.float32)
        points = np.clip(np.rint(points), [0, 0], [width - 1, height - 1]).astype(np.int32)
        hull = cv2.convexHull(points).reshape(-1, 2)
        if len(hull) > MAX_HOLE_VERTICES:
            hull = cv2.approxPolyDP(hull.reshape(-1, 1, 2), 1.0, True).reshape(-1, 2)[:MAX_HOLE_VERTICES]
        return Hole(tuple((int(x), int(y)) for x, y in hull), HEAD_MARGIN_PX) if len(hull) >= 3 else None

    def mask(self, box: Box) -> np.ndarray:
        """(box height, box width) bool: the hole's pixels inside ``box``."""
        m = self.margin
        grown = np.zeros((box.height + 2 * m, box.width + 2 * m), np.uint8)
        corners = np.array(self.vertices, np.int32) - [box.x0 - m, box.y0 - m]
        cv2.fillConvexPoly(grown, corners, 1, lineType=cv2.LINE_8)
        if m:
            grown = cv2.dilate(grown, np.ones((2 * m + 1, 2 * m + 1), np.uint8))
        return grown[m:m + box.height, m:m + box.width].astype(bool)

    def to_bytes(self) -> bytes:
        return (bytes([len(self.vertices), self.margin])
                + b"".join(encode_varint(v, 3) for vertex in self.vertices for v in vertex))


@dataclass(frozen=True)
class RefreshSegment:
    """What a segment's first item declares: persistent or transient, the codec format, the box
    (frame pixels), the head's hole (None: none) and its frames."""

    persistent: bool
    fmt: SegmentFormat
    box: Box
    hole: Hole | None
    length: int

    def start_bytes(self) -> bytes:
        """The item's bytes before the codec's packet at the segment's first frame."""
        fmt, box = self.fmt, self.box
        numbers = (box.x0, box.y0, box.width, box.height)
        flags = SEGMENT_START | (PERSISTENT if self.persistent else 0)
        hole = self.hole.to_bytes() if self.hole is not None else bytes([0, 0])
        return (bytes([REFRESH_VERSION, flags, fmt.codec, fmt.quality, fmt.scale])
                + b"".join(encode_varint(v, 3) for v in numbers) + hole + encode_varint(self.length, 2))


CONTINUATION = bytes([REFRESH_VERSION, 0])
"""The item's bytes before the codec's packet at a segment's later frames."""


def parse_item(payload: bytes, where: str, width: int, height: int) -> tuple[RefreshSegment | None, bytes]:
    """One item, checked against a ``width`` x ``height`` frame: its segment's declaration (None:
    it goes on with the current segment) and the codec's packet (`BitstreamError`, one line)."""
    if len(payload) < 2:
        raise BitstreamError(f"{where}: refresh item cut short")
    version, flags = payload[:2]
    if version != REFRESH_VERSION:
        raise BitstreamError(f"{where}: refresh item version {version} (this decoder reads {REFRESH_VERSION})")
    if not flags & SEGMENT_START:
        return None, payload[2:]
    if len(payload) < 5:
        raise BitstreamError(f"{where}: refresh segment header cut short")
    codec, quality, scale = payload[2:5]
    if codec not in CODECS or not 1 <= scale <= MAX_SCALE:
        raise BitstreamError(f"{where}: refresh segment names codec {codec}, scale {scale}")
    pos, numbers = 5, []
    for _ in range(4):
        value, pos = decode_varint(payload, pos, 3)
        numbers.append(value)
    x0, y0, w, h = numbers
    if len(payload) < pos + 2:
        raise BitstreamError(f"{where}: refresh segment header cut short")
    count, margin = payload[pos], payload[pos + 1]
    pos += 2
    vertices = []
    for _ in range(2 * count):
        value, pos = decode_varint(payload, pos, 3)
        vertices.append(value)
    length, pos = decode_varint(payload, pos, 2)
    xs, ys = vertices[0::2], vertices[1::2]
    if (not w or not h or x0 + w > width or y0 + h > height or not length or count > MAX_HOLE_VERTICES
            or margin > MAX_HOLE_MARGIN_PX or any(x >= width for x in xs) or any(y >= height for y in ys)):
        raise BitstreamError(f"{where}: refresh box {w}x{h} at ({x0}, {y0}), a hole of {count} vertices "
                             f"(margin {margin}) or {length} frames: not inside the {width}x{height} frame")
    box = Box(x0, y0, x0 + w, y0 + h)
    hole = Hole(tuple(zip(xs, ys, strict=True)), margin) if count else None
    fmt = SegmentFormat.for_frame(codec, quality, scale, w, h)
    return RefreshSegment(bool(flags & PERSISTENT), fmt, box, hole, length), payload[pos:]


def item_weights(box: Box, hole: Hole | None, width: int, height: int) -> np.ndarray:
    """(box height, box width) float32: how much of the refresh's pixels replace what is drawn: 1
    inside, a `FEATHER_PX` ramp at the box's edges (none along the frame's), 0 in the hole with a
    ramp outside it."""
    weights = feather_weights(box, FEATHER_PX, width, height)
    if hole is None:
        return weights
    inside = hole.mask(box)
    if not inside.any():
        return weights
    # Chebyshev distance (pixels) to the nearest hole pixel: integer steps, the same at both ends
    away = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_C, 3)
    return weights * np.clip(away / (FEATHER_PX + 1), 0.0, 1.0)


def blend(picture: np.ndarray, pixels: np.ndarray, box: Box, weights: np.ndarray) -> np.ndarray:
    """``picture`` (H, W[, C]) uint8 with ``pixels`` blended over ``box`` by ``weights``."""
    out = picture.copy()
    w = weights if picture.ndim == 2 else weights[..., None]
    under = out[box.slices].astype(np.float32)
    out[box.slices] = np.clip(np.rint(w * pixels.astype(np.float32) + (1.0 - w) * under), 0, 255)
    return out


def write_plate(plate: np.ndarray, pixels: np.ndarray, box: Box, weights: np.ndarray,
                affine: np.ndarray | None) -> np.ndarray:
    """The plate (H, W, 3) uint8 with a persistent refresh written in: the box's ``pixels`` (frame
    pixels, blended by ``weights``) moved into the plate's coordinates through the inverse of the
    frame's plate-to-frame ``affine`` (None: the frame is the plate)."""
    height, width = plate.shape[:2]
    if affine is None:
        return blend(plate, pixels, box, weights)
    layer = np.zeros((height, width, 4), np.float32)
    layer[box.slices][..., :3] = pixels.astype(np.float32) * weights[..., None]
    layer[box.slices][..., 3] = weights
    # plate(x) = frame(A x): warpAffine's inverse map with A itself.
    moved = cv2.warpAffine(layer, np.asarray(affine, np.float64), (width, height),
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=(0, 0, 0, 0))
    alpha = moved[..., 3:]
    return np.clip(np.rint(plate.astype(np.float32) * (1.0 - alpha) + moved[..., :3]), 0, 255).astype(np.uint8)


def changed_box(source_luma: np.ndarray, drawn_luma: np.ndarray, background: np.ndarray) -> Box | None:
    """The box of the background (``background`` (H, W) bool) where the drawn picture misses the
    source in compact regions (the rule of the module docstring), or None."""
    height, width = source_luma.shape
    error = np.abs(source_luma.astype(np.int16) - drawn_luma.astype(np.int16))
    size = max(5, width // OPEN_DIVISOR)
    seeds = cv2.morphologyEx(((error > SEED_GREY) & background).astype(np.uint8), cv2.MORPH_OPEN,
                             np.ones((size, size), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(seeds, connectivity=8)
    big = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= MIN_AREA_FRACTION * width * height) + 1
    if not len(big):
        return None
    strong = np.isin(labels, big)
    margin = max(4, round(MARGIN_FRACTION * width))
    near = bounding_box(strong).grown(2 * margin, width, height).mask((height, width))
    weak = ((error > WEAK_GREY) & background & near) | strong  # hysteresis: the change's fainter parts join it
    _, labels = cv2.connectedComponents(weak.astype(np.uint8), connectivity=8)
    touched = np.unique(labels[strong])
    return bounding_box(np.isin(labels, touched[touched > 0])).grown(margin, width, height)


@dataclass
class RefreshReport:
    """What the encoder's pass sent: the (start, stop) of each segment of persistent pictures and of
    each run of transient ones, frames where the rule found a change, and payload bytes."""

    persistent: list[tuple[int, int]] = field(default_factory=list)
    runs: list[tuple[int, int]] = field(default_factory=list)
    detected: int = 0
    bytes: int = 0
    boxes: list[tuple[int, int, int, int]] = field(default_factory=list)  # each segment's (x0, y0, x1, y1)
    plate: np.ndarray | None = None  # the plate after the last frame, as the decoder will hold it


class RefreshWalk:
    """The decoder's walk (the encoder's pass runs the same operations): the plate as refreshed so
    far, and per frame, in order, `before(t, affine)` (writes a persistent picture, returns the
    plate to draw on) then `after(picture)` (blends a transient one over the drawn picture). A
    segment is decoded whole at its first frame, up to its first missing or damaged item (the
    frames after that get nothing: inter prediction needs every picture before)."""

    def __init__(self, payloads: dict[int, bytes], plate: np.ndarray, where: str = "stream"):
        self.payloads, self.plate, self.where = payloads, plate, where
        self.height, self.width = plate.shape[:2]
        self.notices: list[str] = []
        self.written = self.blended = 0
        self._segment: RefreshSegment | None = None
        self._weights: np.ndarray | None = None
        self._pictures: dict[int, np.ndarray] = {}
        self._pending: np.ndarray | None = None

    def _notice(self, text: str) -> None:
        if not self.notices:
            self.notices.append(f"refresh layer: {text}; the plate holds")

    def _parse(self, t: int) -> tuple[RefreshSegment | None, bytes] | None:
        payload = self.payloads.get(t)
        if payload is None:
            return None
        try:
            return parse_item(payload, f"{self.where}: frame {t}", self.width, self.height)
        except BitstreamError as exc:
            self._notice(str(exc))
            return None

    def _start(self, t: int, segment: RefreshSegment, packet: bytes) -> None:
        packets = [packet]
        for u in range(t + 1, t + segment.length):
            item = self._parse(u)
            if item is None or item[0] is not None:
                self._notice(f"{self.where}: refresh frame {u} is missing or damaged; its segment stops there")
                break
            packets.append(item[1])
        try:
            pictures = SegmentDecoder(segment.fmt, segment.box.width, segment.box.height).decode(packets)
        except VideoCodecError as exc:
            self._notice(f"{self.where}: refresh segment at frame {t}: {exc}")
            pictures = []
        self._segment = segment
        self._weights = item_weights(segment.box, segment.hole, self.width, self.height)
        self._pictures = {t + i: p for i, p in enumerate(pictures)}

    def before(self, t: int, affine: np.ndarray | None) -> np.ndarray:
        """The plate frame ``t`` is drawn on, after its persistent refresh if it has one."""
        item = self._parse(t)
        if item is not None and item[0] is not None:
            self._start(t, *item)
        pixels = self._pictures.pop(t, None)
        if item is not None and pixels is None:
            self._notice(f"{self.where}: refresh frame {t}: the start of its segment is missing or undecodable")
        self._pending = None
        if pixels is not None and self._segment.persistent:
            self.plate = write_plate(self.plate, pixels, self._segment.box, self._weights, affine)
            self.written += 1
        self._pending = pixels  # this frame shows its picture as it decoded (a persistent one too)
        return self.plate

    def after(self, picture: np.ndarray) -> np.ndarray:
        """The drawn frame with its transient refresh blended in, if it has one."""
        if self._pending is None:
            return picture
        self.blended += 1
        return blend(picture, self._pending, self._segment.box, self._weights)


def _sse(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    diff = a.astype(np.float32) - b.astype(np.float32)
    return float(np.sum(diff * diff if mask is None else (diff * diff)[mask]))


def _union(boxes: list[Box | None]) -> Box | None:
    known = [b for b in boxes if b is not None]
    if not known:
        return None
    out = known[0]
    for b in known[1:]:
        out = out.union(b)
    return out


@dataclass
class _Option:
    cost: float  # lambda * bits - distortion removed (grey levels^2); 0: no refresh
    segment: RefreshSegment | None = None
    packets: list[bytes] = field(default_factory=list)
    plate: np.ndarray | None = None  # the plate after a persistent refresh


class _Pass:
    """The encoder's state while it walks the clip (see `code_refresh`)."""

    def __init__(self, model, frames, bands, motions, codec, knobs, lam, fps, drawn, cuts):
        self.frames, self.bands, self.motions = frames, bands, motions
        self.codec, self.knobs, self.lam, self.fps, self.drawn, self.cuts = codec, knobs, lam, fps, drawn, cuts
        self.n, self.height, self.width = frames.shape[:3]
        self.plate = model.plate.copy()

    def moved(self, t: int, plate: np.ndarray) -> np.ndarray:
        """What the decoder draws outside the head at frame ``t`` from ``plate``."""
        return plate if self.motions[t] is None else self.motions[t].apply(plate)

    def background(self, t: int) -> np.ndarray:
        return ~band_cover(self.bands[t], (self.height, self.width), HEAD_MARGIN_PX)

    def detect(self, t: int) -> Box | None:
        drawn = self.moved(t, np.ascontiguousarray(self.plate[..., 0]))
        return changed_box(self.frames[t][..., 0], drawn, self.background(t))

    def formats(self, box: Box):
        for scale in SCALES:
            if scale == 1 or min(box.width, box.height) >= 16 * scale:
                for knob in self.knobs:
                    yield SegmentFormat.for_frame(self.codec, knob, scale, box.width, box.height)

    def crops(self, start: int, stop: int, box: Box, hole: Hole | None) -> np.ndarray:
        """The source's box over frames start..stop-1, the hole filled with the decoder's background."""
        out = np.array(self.frames[start:stop][:, box.slices[0], box.slices[1]], order="C")  # a copy, always
        inside = None if hole is None else hole.mask(box)
        if inside is not None and inside.any():
            for i, t in enumerate(range(start, stop)):
                out[i][inside] = self.moved(t, self.plate)[box.slices][inside]
        return out

    def hole(self, start: int, stop: int) -> Hole | None:
        return Hole.around([self.bands[u] for u in range(start, stop)], self.width, self.height)

    def code(self, crops: np.ndarray, fmt: SegmentFormat, box: Box) -> tuple[list[bytes], list[np.ndarray]] | None:
        try:
            packets = encode_segment(crops, fmt, self.fps)
            return packets, SegmentDecoder(fmt, box.width, box.height).decode(packets)
        except VideoCodecError:
            return None

    def bits(self, segment: RefreshSegment, packets: list[bytes]) -> float:
        fields = len(segment.start_bytes()) + len(CONTINUATION) * (len(packets) - 1)
        return 8.0 * (fields + sum(map(len, packets)) + ITEM_FRAMING_BYTES * len(packets))

    def horizon(self, start: int, t: int) -> int:
        """The first frame from ``start`` on that a segment starting at ``t`` no longer reaches:
        `HORIZON_FRAMES` after ``t``, the clip's end or the next cut."""
        end = start
        while end < min(self.n, t + HORIZON_FRAMES) and not self.cuts[end]:
            end += 1
        return end

    def baseline(self, t: int, end: int) -> tuple[dict, dict, dict]:
        """Frames ``t`` .. ``end`` - 1 without a refresh: the luma drawn from the current plate, the
        background masks and the squared errors there (each frame's plate warped once)."""
        luma = np.ascontiguousarray(self.plate[..., 0])
        drawn = {u: self.moved(u, luma) for u in range(t, end)}
        masks = {u: self.background(u) for u in range(t, end)}
        base = {u: _sse(self.frames[u][..., 0], drawn[u], masks[u]) for u in range(t, end)}
        return drawn, masks, base

    def persistent(self, t: int, box: Box) -> _Option:
        """The best single-frame picture written into the plate at ``t``, by its gain over the
        frames it lasts (to `HORIZON_FRAMES` or the next cut)."""
        hole = self.hole(t, t + 1)
        weights = item_weights(box, hole, self.width, self.height)
        stop = self.horizon(t + 1, t)
        _, masks, base = self.baseline(t, stop)
        crops = self.crops(t, t + 1, box, hole)
        affine = self.affine(t)
        best = _Option(0.0)
        for fmt in self.formats(box):
            coded = self.code(crops, fmt, box)
            if coded is None:
                continue
            packets, pictures = coded
            segment = RefreshSegment(True, fmt, box, hole, 1)
            plate = write_plate(self.plate, pictures[0], box, weights, affine)
            new = np.ascontiguousarray(plate[..., 0])
            shown = blend(self.moved(t, new), pictures[0][..., 0], box, weights)  # frame t shows its picture
            gain = base[t] - _sse(self.frames[t][..., 0], shown, masks[t])
            gain += sum(base[u] - _sse(self.frames[u][..., 0], self.moved(u, new), masks[u])
                        for u in range(t + 1, stop))
            cost = self.lam * self.bits(segment, packets) - gain
            if cost < best.cost:
                best = _Option(cost, segment, packets, plate)
        return best

    def run(self, t: int, box: Box) -> _Option:
        """The best segment over frames t.. on the union box of the frames where the rule still
        finds a change (up to `HORIZON_FRAMES` or a cut): its first L pictures (L = 1, 2, 4, ...,
        all) blended over their frames (transient), or written into the plate one after the other
        (persistent: the last one lasts to the horizon), whichever costs least at each format."""
        boxes, stop = [box], t + 1
        while stop < min(self.n, t + HORIZON_FRAMES) and self.drawn[stop] and not self.cuts[stop]:
            found = self.detect(stop)
            if found is None:
                break
            boxes.append(found)
            stop += 1
        end = self.horizon(stop, t)  # the persistent pictures' gain is counted to here
        union = _union(boxes)
        hole = self.hole(t, stop)
        weights = item_weights(union, hole, self.width, self.height)
        crops = self.crops(t, stop, union, hole)
        before, masks, base = self.baseline(t, end)
        inside = Box(0, 0, union.width, union.height)
        lengths = sorted({min(2 ** k, stop - t) for k in range(8)})
        best = _Option(0.0)
        for fmt in self.formats(union):
            coded = self.code(crops, fmt, union)
            if coded is None:
                continue
            packets, pictures = coded
            # transient: each frame's gain on the union box (the rest of the frame is unchanged)
            gains = []
            for i, u in enumerate(range(t, stop)):
                drawn = before[u][union.slices]
                source = self.frames[u][..., 0][union.slices]
                gains.append(_sse(source, drawn) - _sse(source, blend(drawn, pictures[i][..., 0], inside, weights)))
            total = np.cumsum(gains)
            # persistent: the plate after each picture, and the frames' gains on it (each frame of the
            # segment shows its own picture over the updated plate)
            plates, plate, kept = [], self.plate, []
            for i, u in enumerate(range(t, stop)):
                plate = write_plate(plate, pictures[i], union, weights, self.affine(u))
                plates.append(plate)
                shown = blend(self.moved(u, np.ascontiguousarray(plate[..., 0])), pictures[i][..., 0], union, weights)
                kept.append(base[u] - _sse(self.frames[u][..., 0], shown, masks[u]))
            for length in lengths:
                new = np.ascontiguousarray(plates[length - 1][..., 0])
                after = sum(base[u] - _sse(self.frames[u][..., 0], self.moved(u, new), masks[u])
                            for u in range(t + length, end))
                segment = RefreshSegment(True, fmt, union, hole, length)
                cost = self.lam * self.bits(segment, packets[:length]) - (sum(kept[:length]) + after)
                if cost < best.cost:
                    best = _Option(cost, segment, packets[:length], plates[length - 1])
                # transient: kept only when it beats the persistent one (which lasts past the horizon)
                segment = RefreshSegment(False, fmt, union, hole, length)
                cost = self.lam * self.bits(segment, packets[:length]) - float(total[length - 1])
                if cost < best.cost:
                    best = _Option(cost, segment, packets[:length])
        return best

    def affine(self, t: int) -> np.ndarray | None:
        return None if self.motions[t] is None else self.motions[t].affine


def code_refresh(model, frames: np.ndarray, bands: np.ndarray, motions: list, *, codec: int, quality: int,
                 lam: float, fps: Fraction, drawn: np.ndarray | None = None,
                 cuts: np.ndarray | None = None) -> tuple[dict[int, bytes], RefreshReport]:
    """The layer's items (frame -> payload) and what was sent.

    ``frames`` (T, H, W, 3) the source; ``bands`` (T, 27, 2) each frame's head band (pixels, the
    encoder's estimate: the decoder never needs it); ``motions`` (T,) each frame's decoded
    `codec.motion.body.PlateMotion` (or None: the plate as it is), exactly as the decoder will
    apply it; ``codec``/``quality``: the conventional codec and its quality knob at ``--quality``
    (a coarser knob halfway to the codec's coarsest and the coarsest are tried too); ``lam``:
    squared luma error per bit (`codec.whole_picture.whole_picture_lambda`); ``drawn`` (T,) bool:
    frames the model draws (the others get no refresh); ``cuts`` (T,) bool: shot changes (no gain
    is counted past one, no run crosses one).

    Greedy in frame order: where the rule finds a change on the plate as refreshed so far, the
    best persistent picture and the best run of transient pictures are coded at each format
    (`SCALES` x the knobs) and the lowest of lambda * bits - distortion removed is kept, if it is
    below zero (no refresh)."""
    n = len(frames)
    drawn = np.ones(n, bool) if drawn is None else np.asarray(drawn, bool)
    cuts = np.zeros(n, bool) if cuts is None else np.asarray(cuts, bool)
    low, high = QUALITY_RANGE[codec]
    knobs = sorted({int(np.clip(q, low, high)) for q in (quality, (quality + high) // 2, high)})
    walk = _Pass(model, frames, bands, motions, codec, knobs, lam, fps, drawn, cuts)
    items: dict[int, bytes] = {}
    report = RefreshReport()
    t = 0
    while t < n:
        box = walk.detect(t) if drawn[t] else None
        if box is None:
            t += 1
            continue
        report.detected += 1
        kept = min((walk.persistent(t, box), walk.run(t, box)), key=lambda option: option.cost)
        if kept.segment is None:
            t += 1
            continue
        for i, packet in enumerate(kept.packets):
            items[t + i] = (kept.segment.start_bytes() if i == 0 else CONTINUATION) + packet
            report.bytes += len(items[t + i])
        box = kept.segment.box
        report.boxes.append((box.x0, box.y0, box.x1, box.y1))
        if kept.segment.persistent:
            walk.plate = kept.plate
            report.persistent.append((t, t + kept.segment.length))
        else:
            report.runs.append((t, t + kept.segment.length))
        t += kept.segment.length
    report.plate = walk.plate
    return items, report


__all__ = ["REFRESH_VERSION", "RefreshReport", "RefreshSegment", "RefreshWalk", "blend", "changed_box",
           "code_refresh", "item_weights", "parse_item", "payload_bytes", "write_plate"]


def payload_bytes(payloads: dict[int, bytes], width: int, height: int) -> dict[str, int]:
    """Bytes of the layer by part (codec packets, item fields), read without decoding (`sadm info`),
    and the frames and segments it refreshes (an item that does not parse counts as fields)."""
    parts = {"frames": len(payloads), "segments": 0, "packets": 0, "fields": 0}
    for t, payload in payloads.items():
        try:
            segment, packet = parse_item(payload, f"frame {t}", width, height)
        except BitstreamError:
            parts["fields"] += len(payload)
            continue
        parts["segments"] += segment is not None
        parts["packets"] += len(packet)
        parts["fields"] += len(payload) - len(packet)
    return parts
