"""The appearance layer over a whole clip: the encoder's pass and the decoder's, item by item.

Encoder (`code_appearance`): after pose and b_s are coded, walk the frames in order with the
decoder's own reconstruction of them (closed loop), sample each frame's texture at the decoded
shape, let `Decider` choose nothing / a correction / an innovation. The updates of the frames one
parameter packet carries go in one layer item (a layer item costs 10-12 bytes of framing, too much
to pay per frame at a few kbit/s), keyed by the group's first frame, so it is written right after
that packet::

    [Setup, in the first item only] then per frame that sends an update:
    frame offset in the group (varint) | update length (varint) | update (`UpdateBytes`)

Decoder (`AppearanceDecoder`): the same walk over the decoded parameters; each frame's texture
comes from the learned state. If an update is missing (its version is not the state's), damaged,
or a frame's parameters were concealed, the state is no longer the encoder's: the decoder stops
applying updates and keeps predicting from the state it last held (`--strict`: an error), so it
never drifts; it says so once.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from bitstream.errors import BitstreamError
from bitstream.varint import decode_varint, encode_varint
from codec.appearance.decide import Decider
from codec.appearance.innovation import DEFAULT_CODEC, DEFAULT_QUALITY, InnovationCodec
from codec.appearance.layer import DEFAULT_STEP_SIGMAS, AppearanceLayer, FrameUpdate
from codec.appearance.state import StateLimits
from codec.appearance.wire import SETUP, AppearanceWireError, Setup, UpdateBytes
from codec.errors import SadmError
from codec.parameters import ParameterLayout


@dataclass(frozen=True)
class AppearanceSettings:
    """How the encoder runs the layer: ``lam`` (squared grey levels per bit: larger spends fewer
    bits), the correction step (texture sigmas), the state's limits, the innovation codec."""

    lam: float
    step_sigmas: float = DEFAULT_STEP_SIGMAS
    limits: StateLimits = field(default_factory=StateLimits)
    codec: str = DEFAULT_CODEC
    quality: int = DEFAULT_QUALITY


LAMBDA_AT_DEFAULT_QUALITY = 400.0
"""Lambda (squared grey levels per bit) at --quality 55; it halves every 5 quality points up."""


def lambda_for_quality(quality: int) -> float:
    """The appearance layer's lambda for a ``--quality`` (0..100): finer quality, smaller lambda."""
    return LAMBDA_AT_DEFAULT_QUALITY * 2.0 ** ((55 - quality) / 5.0)


class _LevelsCodec:
    """`InnovationCodec` as the decider uses it: residual in, (integer levels, levels per grey level) out."""

    def __init__(self, codec: InnovationCodec):
        self.codec = codec
        gain = codec.gain
        self.scale, self.gain = (1, int(gain)) if gain >= 1 else (int(round(1 / gain)), 1)

    def encode(self, residual: np.ndarray) -> bytes:
        return self.codec.encode(residual)

    def decode(self, data: bytes) -> tuple[np.ndarray, int]:
        return self.decode_with(data, None)

    def decode_with(self, data: bytes, header: bytes | None) -> tuple[np.ndarray, int]:
        levels = self.codec.decode(data, header).astype(np.int32)
        return levels * self.scale, self.gain


@dataclass
class AppearanceReport:
    """What the encoder's pass sent: per-frame kinds, bytes by part (setup, corrections,
    innovations, the items' own fields), and the texture error it left (grey levels^2)."""

    kinds: list[str] = field(default_factory=list)
    bytes_by_part: Counter = field(default_factory=Counter)
    mse: list[float] = field(default_factory=list)
    digests: list[str] = field(default_factory=list)
    """The encoder's state digest after every frame, when asked for (the decoder's must match)."""

    def counts(self) -> dict[str, int]:
        return dict(Counter(self.kinds))


def code_appearance(model, frames: np.ndarray, values: np.ndarray, found: np.ndarray,
                    settings: AppearanceSettings, frames_per_item: int,
                    *, digests: bool = False) -> tuple[dict[int, bytes], AppearanceReport]:
    """The layer's items (first frame of each group of ``frames_per_item`` -> payload; none at all
    when no frame updates: the setup alone would be wasted) and the report.

    ``values`` (T, D): the parameters as the decoder reconstructs them; ``found`` (T,): frames with
    a tracked face (the others send nothing; both ends still walk them). ``digests``: keep the
    state's digest after every frame in the report (it hashes the whole state: for tests).
    """
    layer = AppearanceLayer(model, settings.step_sigmas, settings.limits)
    innovation = InnovationCodec(model.texture.space, codec=settings.codec, quality=settings.quality)
    decider = Decider(layer, _LevelsCodec(innovation), settings.lam)
    setup = Setup(settings.step_sigmas, settings.limits, innovation.header).encode()
    shape = ParameterLayout.of(model)
    groups: dict[int, bytearray] = {0: bytearray(setup)}
    report = AppearanceReport()
    report.bytes_by_part["setup"] += len(setup)
    for t in range(len(values)):
        pose, b_s = values[t, shape.pose], values[t, shape.shape]
        if not found[t]:
            layer.apply(t, pose, b_s, None)
            report.kinds.append("none")
            if digests:
                report.digests.append(layer.state.digest())
            continue
        target = model.texture.space.sample(frames[t], model.face_points(pose, b_s))
        version = layer.state.updates
        width = layer.coded_width
        choice = decider.choose(t, pose, b_s, target)
        report.kinds.append(choice.kind)
        report.mse.append(choice.mse)
        if digests:
            report.digests.append(layer.state.digest())
        if choice.update is None:
            continue
        has_delta = choice.update.delta is not None
        update = UpdateBytes(version, width if has_delta else 0, choice.correction if has_delta else b"",
                             choice.innovation).encode()
        key = t - t % frames_per_item
        entry = encode_varint(t - key, 2) + encode_varint(len(update), 3) + update
        groups.setdefault(key, bytearray()).extend(entry)
        report.bytes_by_part["corrections"] += len(choice.correction) if has_delta else 0
        report.bytes_by_part["innovations"] += len(choice.innovation)
        report.bytes_by_part["fields"] += len(entry) - (len(choice.correction) if has_delta else 0) \
            - len(choice.innovation)
    if len(groups) == 1 and len(groups[0]) == len(setup):
        # No frame updated: the layer would carry only its setup. The stream goes without the
        # layer, so SADM-only rates cost nothing more than SADM alone (on carphone under
        # `--whole-picture auto --rate 4`, the setup alone put the stream 2 % over the target).
        report.bytes_by_part["setup"] = 0
        return {}, report
    return {key: bytes(data) for key, data in groups.items()}, report


def split_group(payload: bytes, key: int, where: str, what: str = "appearance") -> dict[int, bytes]:
    """A group item's updates by frame index (the setup, if any, already split off); ``what`` names
    the layer in the error (the conventional layer packs its frames the same way)."""
    out: dict[int, bytes] = {}
    pos = 0
    try:
        while pos < len(payload):
            offset, pos = decode_varint(payload, pos, max_bytes=2)
            length, pos = decode_varint(payload, pos, max_bytes=3)
            if pos + length > len(payload) or (key + offset) in out:
                raise BitstreamError("an update runs past the item or repeats a frame")
            out[key + offset] = bytes(payload[pos:pos + length])
            pos += length
    except BitstreamError as exc:
        raise AppearanceWireError(f"{where}: {what} item does not parse ({exc})") from None
    return out


def split_setup(payload: bytes, where: str) -> tuple[Setup | None, bytes]:
    """A payload's setup (if it starts with one) and the update bytes after it."""
    if not payload or payload[0] != SETUP:
        return None, payload
    return Setup.parse(payload, where)


def payload_parts(payloads: dict[int, bytes]) -> dict[str, int]:
    """Bytes of the layer's payloads by part (setup, corrections, innovations, fields), read
    without the model (for `sadm info`); an item that does not parse counts as ``damaged``."""
    parts = Counter({"setup": 0, "corrections": 0, "innovations": 0, "fields": 0})
    for key, payload in sorted(payloads.items()):
        try:
            _, rest = split_setup(payload, "info")
            parts["setup"] += len(payload) - len(rest)
            for body in split_group(rest, key, "info").values():
                update = UpdateBytes.decode(body, "info")
                parts["corrections"] += len(update.correction)
                parts["innovations"] += len(update.innovation)
            parts["fields"] += len(rest)
        except AppearanceWireError:
            parts["damaged"] += len(payload)
    parts["fields"] -= parts["corrections"] + parts["innovations"]
    return dict(parts)


class AppearanceDecoder:
    """The decoder's walk: `texture(frame, pose, b_s, received)` for every output frame in order."""

    def __init__(self, model, payloads: dict[int, bytes], *, where: str = "stream", strict: bool = False):
        self.model = model
        self.payloads = payloads
        self.where = where
        self.strict = strict
        self.notices: list[str] = []
        self.layer: AppearanceLayer | None = None
        self.codec: _LevelsCodec | None = None
        self.codec_header = b""
        self.stopped = False
        self.applied = 0
        self.updates: dict[int, bytes] = {}
        self._damaged: list[tuple[int, str]] = []  # (first frame of a damaged item, why), in order
        first = payloads.get(0)
        if first is None:
            self._stop("the appearance setup (frame 0) is missing")
            return
        try:
            setup, rest = split_setup(first, f"{where}: frame 0")
        except AppearanceWireError as exc:
            self._stop(str(exc))
            return
        for key, payload in sorted(payloads.items()):
            try:
                self.updates.update(split_group(rest if key == 0 else payload, key, f"{where}: frame {key}"))
            except AppearanceWireError as exc:
                self._damaged.append((key, str(exc)))
        if setup is None:
            self._stop("frame 0's appearance item carries no setup")
            return
        self.layer = AppearanceLayer(model, setup.step_sigmas, setup.limits)
        self.codec = _LevelsCodec(InnovationCodec(model.texture.space))
        self.codec_header = setup.codec_header

    def _stop(self, reason: str) -> None:
        if self.strict:
            raise SadmError(f"{self.where}: appearance layer: {reason}")
        if not self.stopped:
            self.notices.append(f"appearance layer stopped: {reason}; the face is drawn from the state held "
                                "before it (no later updates)")
        self.stopped = True

    def texture(self, frame: int, pose: np.ndarray, shape_params: np.ndarray, received: bool) -> np.ndarray | None:
        """The frame's shape-normalised texture (None: draw SADM's own, the layer never started)."""
        layer = self.layer
        if layer is None:
            return None
        if not received and not self.stopped:
            self._stop(f"frame {frame}'s parameters were concealed")
        if self.stopped:
            return layer.texture(layer.state.predict(pose, shape_params).codes)
        update = None
        if self._damaged and frame >= self._damaged[0][0]:
            self._stop(self._damaged[0][1])
            return layer.texture(layer.state.predict(pose, shape_params).codes)
        payload = self.updates.get(frame)
        if payload is not None:
            try:
                update = self._update(frame, payload)
            except SadmError as exc:
                if self.strict:
                    raise
                self._stop(str(exc))
                return self._held(pose, shape_params)
        codes = layer.apply(frame, pose, shape_params, update)
        self.applied += update is not None
        return layer.texture(codes)

    def _held(self, pose: np.ndarray, shape_params: np.ndarray) -> np.ndarray:
        """A frame drawn from the state as held (predicted, nothing applied): after the layer stopped."""
        return self.layer.texture(self.layer.state.predict(pose, shape_params).codes)

    def _update(self, frame: int, payload: bytes) -> FrameUpdate:
        where = f"{self.where}: frame {frame}"
        update = UpdateBytes.decode(payload, where)
        state = self.layer.state
        if update.version != state.updates:
            raise SadmError(f"{where}: appearance update {update.version} where the state holds {state.updates} "
                            "(an update was lost)")
        if update.width and update.width != self.layer.coded_width:
            raise SadmError(f"{where}: appearance correction of {update.width} components, the state has "
                            f"{self.layer.coded_width}")
        delta = (self.layer.corrections.decode(update.correction, update.width) if update.width else None)
        if update.innovation:
            residual, gain = self.codec.decode_with(update.innovation, self.codec_header)
            return FrameUpdate(delta=delta, residual=residual, gain=gain)
        return FrameUpdate(delta=delta)
