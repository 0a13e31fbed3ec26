"""Packets -> parameters -> frames: the receiver side, as one short pipeline.

    stream bytes -> header (+ embedded model) -> packets -> (pose, b_s[, b_g]) per frame
                 -> FaceModel.render: shape -> SADM texture -> warp -> compose -> frame

Lost or corrupt packets become concealed frames: the last received parameters are held
(`bitstream.concealment`, the decoder every receiver is built on), so there is one output frame
per coded frame, as far as `bitstream.output_bound` allows: a jump longer than a
loss can leave is a resynchronisation (a short hold, not every missing frame), nothing past the
stream's declared length is output, and a hard cap (``OutputLimits``) bounds frames and bytes.
Frames are rendered one at a time (`iter_frames`), so memory does not grow with the clip.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from bitstream.errors import BitstreamError
from bitstream.layout import APPEARANCE, BACKGROUND, CONVENTIONAL, REFRESH, REGION, SURROUND
from bitstream.output_bound import FrameTimeline, OutputLimits
from bitstream.pipeline import DecodedStream, decode_stream
from bitstream.stream import EventKind
from codec.appearance.coding import AppearanceDecoder
from codec.conventional.layer import ConventionalPictures
from codec.conventional.plate import PlateChain
from codec.conventional.region_layer import RegionPictures
from codec.errors import SadmError
from codec.model.face_model import FaceModel
from codec.motion.body import PlateMotion, body_points, body_weight
from codec.motion.coding import MotionDecoder
from codec.motion.refresh import RefreshWalk
from codec.parameters import iter_rendered, neutral_vector, render_parameters, split_vectors
from codec.surround.backdrop import SurroundBackdrops
from codec.surround.layer import SurroundPictures
from codec.wire import WireModel, check_stream_model, wire_for_stream


@dataclass
class DecodedClip:
    """Frames and what it took to get them."""

    values: np.ndarray  # (T, D) parameters per output frame (concealed rows hold the last received)
    received: np.ndarray  # (T,) bool: parameters came in a packet (False = concealed)
    stream: DecodedStream
    wire: WireModel
    timeline: FrameTimeline | None = None  # what the output bound decided (None: not applied)

    @property
    def concealed(self) -> int:
        return int((~self.received).sum())

    @property
    def has_appearance(self) -> bool:
        """The stream carries the appearance layer (`codec.appearance`)."""
        return bool(self.stream.header.layers and self.stream.layers.get(APPEARANCE))

    @property
    def has_conventional(self) -> bool:
        """The stream carries the conventional layer (`codec.conventional`)."""
        return bool(self.stream.header.layers and self.stream.layers.get(CONVENTIONAL))

    def conventional_pictures(self, where: str = "stream") -> ConventionalPictures:
        """A fresh walk of the conventional layer over this clip's frames (call `picture` in order)."""
        header = self.stream.header
        return ConventionalPictures(self.stream.layers.get(CONVENTIONAL, {}), header.width, header.height, where)

    @property
    def has_regions(self) -> bool:
        """The stream carries the region layer (`codec.conventional.region_layer`)."""
        return bool(self.stream.header.layers and self.stream.layers.get(REGION))

    def region_pictures(self, where: str = "stream") -> RegionPictures:
        """A fresh walk of the region layer over this clip's frames (call `patch` in order)."""
        header = self.stream.header
        return RegionPictures(self.stream.layers.get(REGION, {}), header.width, header.height, where)

    @property
    def has_surround(self) -> bool:
        """The stream carries the surround layer (`codec.surround`)."""
        return bool(self.stream.header.layers and self.stream.layers.get(SURROUND))

    def surround_backdrops(self, where: str = "stream") -> SurroundBackdrops:
        """A fresh walk of the surround layer over this clip's frames (call `at` in order)."""
        header = self.stream.header
        pictures = SurroundPictures(self.stream.layers.get(SURROUND, {}), header.width, header.height, where)
        return SurroundBackdrops(self.wire.model, pictures)

    def appearance_decoder(self, *, strict: bool = False, where: str = "stream") -> AppearanceDecoder:
        """A fresh walk of the appearance layer over this clip's frames (call `texture` in order)."""
        return AppearanceDecoder(self.wire.model, self.stream.layers.get(APPEARANCE, {}), where=where, strict=strict)

    @property
    def has_motion(self) -> bool:
        """The stream carries the camera-motion (background) layer (`codec.motion`)."""
        return bool(self.stream.header.layers and self.stream.layers.get(BACKGROUND))

    def motion_decoder(self, weight: np.ndarray | None = None) -> MotionDecoder:
        """The camera's and the body's motion of this clip's frames (`affine(frame)`, `body(frame)`),
        decoded from its layer items; ``weight``: the model's `body_weight`, when the caller has it."""
        header, model = self.stream.header, self.wire.model
        points = body_points(body_weight(model) if weight is None else weight)
        return MotionDecoder(self.stream.layers.get(BACKGROUND, {}), len(self.values), header.frames_per_packet,
                             header.intra_period, model.width, model.height, points)

    @property
    def has_refresh(self) -> bool:
        """The stream carries the background refresh (`codec.motion.refresh`)."""
        return bool(self.stream.header.layers and self.stream.layers.get(REFRESH))

    def refresh_walk(self, where: str = "stream") -> RefreshWalk:
        """A fresh walk of the refresh layer from the model's plate (call `before`, `after` in order)."""
        return RefreshWalk(self.stream.layers.get(REFRESH, {}), self.wire.model.plate, where)

    @property
    def capped(self) -> bool:
        """The output stopped at the hard cap (frames or bytes): later frames are missing."""
        return self.timeline is not None and self.timeline.stopped


def resolve_model(stream: DecodedStream, model_path: str | None, where: str,
                  wire: WireModel | None = None) -> WireModel:
    """The model to decode with: the embedded one, else ``wire``, else the form of ``-m MODEL``
    that the stream names (`wire_for_stream`: the file itself, or its compact form).
    `check_stream_model` then checks it against the stream."""
    if stream.model is not None and stream.model.fingerprint_ok:
        return WireModel.from_bytes(stream.model.data, where)
    if wire is not None:
        return wire  # `check_stream_model` compares its fingerprint
    if model_path is None:
        if stream.header.model_embedded:
            raise SadmError(f"{where}: the embedded model is damaged or missing; pass -m MODEL.npz")
        raise SadmError(f"{where}: no model in the stream; pass -m MODEL.npz")
    return wire_for_stream(FaceModel.load(model_path), stream.header, model_path, where)


def decode_bytes(data: bytes, model_path: str | None = None, where: str = "stream",
                 wire: WireModel | None = None, limits: OutputLimits | None = None) -> DecodedClip:
    """Parse and decode a whole stream into per-frame parameters (no rendering yet), at most as
    many frames as `bitstream.output_bound` allows (``limits``: the hard cap, default
    `OutputLimits()`)."""
    try:
        stream = decode_stream(data, limits=limits)
    except BitstreamError as exc:  # an unusable stream header: name the stream
        raise SadmError(f"{where}: {exc}") from None
    wire = resolve_model(stream, model_path, where, wire)
    header = stream.header
    model = wire.model
    check_stream_model(wire, header, where)
    playout = stream.playout(limits, origin=neutral_vector(model, header.n_texture))  # the coded origin
    return DecodedClip(values=playout.values, received=playout.received, stream=stream, wire=wire,
                       timeline=playout.timeline)


def render_clip(clip: DecodedClip, *, strict: bool = False, notices: list[str] | None = None) -> np.ndarray:
    """The decoded frames (T, H, W, 3) YCrCb, all in memory (see `iter_frames` for long clips)."""
    if (clip.has_appearance or clip.has_motion or clip.has_conventional or clip.has_regions or clip.has_surround
            or clip.has_refresh):
        return np.stack(list(iter_frames(clip, strict=strict, notices=notices)))
    return render_parameters(clip.wire.model, clip.values, clip.stream.header.texture_present)


def iter_frames(clip: DecodedClip, *, strict: bool = False, notices: list[str] | None = None,
                where: str = "stream") -> Iterator[np.ndarray]:
    """The decoded frames (H, W, 3) YCrCb one at a time, in order (memory: one frame).

    With the appearance layer each frame's texture comes from its learned state (`--strict`: a
    missing or damaged update is an error; else the layer stops and ``notices`` gets one line).
    With the background layer the plate moves with the camera (`codec.motion`); its items are
    numbered by coded frame, so when frames were left out (a resynchronisation) it is not applied.
    With the conventional layer its frames show its pictures (`codec.conventional.layer`; a lost or
    damaged one holds the last picture, and ``notices`` says so), and a picture it names the plate
    is the one the model's next frames are drawn on (`codec.conventional.plate`; not with the
    background layer, whose motions are relative to the trained plate). With the region layer its
    boxes are composited over the model's picture (`codec.conventional.region_layer`; where a
    region is known but its pixels are not, the last picture shown is held, never the model's face
    alone). With the refresh layer (`codec.motion.refresh`) the plate the camera motion moves is
    rewritten where a persistent refresh says, and a transient one is blended over its frame; a
    lost or refused one leaves the plate as it was. With the surround layer each of its pictures is
    the backdrop of the model's frames until the next (`codec.surround.backdrop`; the background
    layer is then not applied).
    """
    if not (clip.has_appearance or clip.has_motion or clip.has_conventional or clip.has_regions
            or clip.has_surround or clip.has_refresh):
        yield from iter_rendered(clip.wire.model, clip.values, clip.stream.header.texture_present)
        return
    model = clip.wire.model
    walk = clip.appearance_decoder(strict=strict, where=where) if clip.has_appearance else None
    pictures = clip.conventional_pictures(where) if clip.has_conventional else None
    regions = clip.region_pictures(where) if clip.has_regions else None
    shown = None  # the last frame output (held where a region's pixels are missing)
    dropped = clip.timeline is not None and clip.timeline.dropped
    surround = clip.surround_backdrops(where) if clip.has_surround and not dropped else None
    weight = body_weight(model) if clip.has_motion and not dropped and surround is None else None
    motion = clip.motion_decoder(weight) if weight is not None else None
    refresh = clip.refresh_walk(where) if clip.has_refresh and not dropped and surround is None else None
    plates = PlateChain(model) if pictures is not None and not (clip.has_motion or clip.has_refresh) else None
    poses, shapes, textures = split_vectors(model, clip.values, clip.stream.header.texture_present)
    for t in range(len(clip.values)):
        pose, b_s = poses[t], shapes[t]
        if walk is not None:  # the layer's state walks every frame, shown or not
            texture = walk.texture(t, pose, b_s, bool(clip.received[t]) and not dropped)
        picture = pictures.picture(t) if pictures is not None and not dropped else None
        patch = regions.patch(t) if regions is not None and not dropped else None
        around, mode = surround.at(t, clip.values[t]) if surround is not None else (None, "layered")
        if refresh is not None:  # its plate walks every frame, drawn or not
            refreshed = model.backdrop.with_plate(refresh.before(t, None if motion is None else motion.affine(t)))
        if picture is None and patch is not None and patch.frozen:
            picture = shown if shown is not None else np.full((model.height, model.width, 3), 128, np.uint8)
        if picture is None:  # the model draws this frame (the conventional layer's frames show its pictures)
            moved = None if motion is None else PlateMotion(motion.affine(t), motion.body(t), weight)
            backdrop = None if plates is None else plates.follow(pictures.plate_frame, pictures.plate, clip.values, t)
            if around is not None:
                backdrop = around
            elif refresh is not None:
                backdrop = refreshed
            if walk is not None:
                picture = model.render(pose, b_s, texture_vector=texture, plate_motion=moved, backdrop=backdrop,
                                       background=mode)
            else:
                picture = model.render(pose, b_s, None if textures is None else textures[t], plate_motion=moved,
                                       backdrop=backdrop, background=mode)
            if refresh is not None:
                picture = refresh.after(picture)
            if patch is not None:
                picture = patch.over(picture)
        shown = picture
        yield picture
    if notices is not None:
        if walk is not None:
            notices.extend(walk.notices)
        if pictures is not None:
            notices.extend(pictures.notices)
        if regions is not None:
            notices.extend(regions.notices)
        if surround is not None:
            notices.extend(surround.pictures.notices)
        if refresh is not None:
            notices.extend(refresh.notices)
        if motion is not None:
            notices.extend(motion.notices)
        elif clip.has_motion and surround is not None:
            notices.append("background layer not applied: the surround layer draws the scene")
        elif clip.has_motion:
            notices.append("background layer not applied: frames were left out (resynchronised), "
                           "so its frame numbers no longer match the output")


def damage_report(clip: DecodedClip) -> list[str]:
    """Human-readable lines about what was lost, skipped or truncated."""
    bound = clip.timeline.events if clip.timeline is not None else []
    lines = [str(event) for event in [*clip.stream.events, *bound]]
    if clip.concealed:
        lines.append(f"{clip.concealed} of {len(clip.values)} frames concealed (held the last parameters)")
    if clip.timeline is not None and clip.timeline.dropped:
        lines.append(f"{clip.timeline.dropped} missing frames not output (resynchronised, or past the cap)")
    if any(e.kind == EventKind.TRUNCATED for e in clip.stream.events) and clip.stream.end is None:
        expected = clip.stream.expected_frames
        have = clip.timeline.next if clip.timeline is not None else len(clip.values)
        if expected is not None and expected > have:
            lines.append(f"the stream is truncated: {expected - have} of {expected} frames are missing "
                         f"(frames {have}..{expected - 1}, after the last complete packet)")
        else:
            lines.append("the stream is truncated: frames after the last complete packet are missing")
    return lines
