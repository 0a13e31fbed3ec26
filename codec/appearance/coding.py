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
from codec.appearance.wire import RESET, SETUP, AppearanceWireError, Reset, Setup, UpdateBytes
from codec.errors import SadmError
from codec.parameters import ParameterLayout

NOT_WITH_TEXTURE = "the appearance layer predicts the texture itself; it does not combine with --texture"
"""The error for a stream that sends b_g every frame (``--texture``) and asks for the layer too."""


@dataclass(frozen=True)
class AppearanceSettings:
    """How the encoder runs the layer: ``lam`` (squared grey levels per bit: larger spends fewer
    bits), the correction step (texture sigmas), the state's limits, the innovation codec."""

    lam: float
    step_sigmas: float = DEFAULT_STEP_SIGMAS
    limits: StateLimits = field(default_factory=StateLimits)
    codec: str = DEFAULT_CODEC
    quality: int = DEFAULT_QUALITY
    #: The innovation encoder's own options over its defaults (`codec.appearance.image_codecs`; e.g.
    #: a faster SVT-AV1 preset for a live call): the decoder needs none of them.
    innovation_options: dict[str, str] | None = None
    #: False: corrections only, never an innovation (a target rate too low for the smallest one).
    innovations: bool = True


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


class AppearanceEncoder:
    """The encoder's walk one frame at a time (closed loop): what `code_appearance` runs over a
    clip and the live sender runs as frames come (`codec.live.appearance`).

    `frame` decides and applies frame ``t``'s update on the state and keeps its entry; `item` gives
    the payload of the parameter packet for frames [first, first + n) (the setup first when one is
    due) and forgets those entries. `restart` begins a new state from empty (a live receiver that
    lost an update asked for it): its item then starts with a `Reset` naming the new epoch and the
    frame it starts at, so the receiver knows where the new state begins. ``lam`` may change
    between frames (rate control); the receiver never needs it.
    """

    def __init__(self, model, settings: AppearanceSettings, *, digests: bool = False):
        self.model = model
        self.settings = settings
        self.digests = digests
        self.shape = ParameterLayout.of(model)
        self.report = AppearanceReport()
        self.epoch = 0
        self.updates = 0
        """Updates sent over the whole run (all epochs)."""
        self._entries: dict[int, tuple[bytes, int]] = {}  # frame -> (update bytes, payload bytes in them)
        self.last_update_bytes = 0
        """The bytes the last `frame` added to the items (its update and the entry's fields; 0: none)."""
        self._start(reset_at=None)

    def _start(self, reset_at: int | None) -> None:
        s = self.settings
        self.layer = AppearanceLayer(self.model, s.step_sigmas, s.limits)
        innovation = InnovationCodec(self.model.texture.space, codec=s.codec, quality=s.quality,
                                     options=s.innovation_options)
        self.decider = Decider(self.layer, _LevelsCodec(innovation), s.lam, allow_innovation=s.innovations)
        setup = Setup(s.step_sigmas, s.limits, innovation.header).encode()
        self._setup = setup
        self._setup_frame = 0 if reset_at is None else reset_at
        self._reset = reset_at is not None

    @property
    def lam(self) -> float:
        return self.decider.lam

    @lam.setter
    def lam(self, value: float) -> None:
        self.decider.lam = float(value)

    def restart(self, frame: int) -> None:
        """From frame ``frame`` on, code against a new empty state (the next epoch); entries of the
        frames before it that are still waiting for their packet's item stay as they were."""
        self.epoch += 1
        self._start(reset_at=int(frame))

    @property
    def setup_due(self) -> bool:
        """A setup (or reset) is still to be sent."""
        return self._setup is not None

    def frame(self, t: int, frame: np.ndarray | None, values: np.ndarray, found: bool) -> str:
        """Decide and apply frame ``t`` (``values`` (D,) its parameters as the decoder has them;
        ``frame`` the source frame, unused when ``found`` is False: both ends still walk it).
        Returns the kind chosen (none / correction / innovation)."""
        layer, report = self.layer, self.report
        pose, b_s = values[self.shape.pose], values[self.shape.shape]
        self.last_update_bytes = 0
        if not found:
            layer.apply(t, pose, b_s, None)
            report.kinds.append("none")
            if self.digests:
                report.digests.append(layer.state.digest())
            return "none"
        target = self.model.texture.space.sample(frame, self.model.face_points(pose, b_s))
        version = layer.state.updates
        width = layer.coded_width
        choice = self.decider.choose(t, pose, b_s, target)
        report.kinds.append(choice.kind)
        report.mse.append(choice.mse)
        if self.digests:
            report.digests.append(layer.state.digest())
        if choice.update is None:
            return choice.kind
        has_delta = choice.update.delta is not None
        update = UpdateBytes(version, width if has_delta else 0, choice.correction if has_delta else b"",
                             choice.innovation).encode()
        self._entries[t] = (update, len(update) - (len(choice.correction) if has_delta else 0)
                            - len(choice.innovation))
        self.updates += 1
        self.last_update_bytes = len(update) + 3  # with its entry's offset and length fields
        report.bytes_by_part["corrections"] += len(choice.correction) if has_delta else 0
        report.bytes_by_part["innovations"] += len(choice.innovation)
        return choice.kind

    @property
    def pending(self) -> list[int]:
        """Frames whose entries wait for their packet's item, in order."""
        return sorted(self._entries)

    def item(self, first: int, n_frames: int, *, empty: bool = False) -> bytes | None:
        """The payload of the item for the packet of frames [first, first + n_frames): the setup (or
        reset) if due and within reach, then each updating frame's entry (frame offset | length |
        update). None when there is nothing to send, unless ``empty``: then b"" (an item sent for
        every packet lets a receiver over UDP tell a lost item from none)."""
        out = bytearray()
        if self._setup is not None and self._setup_frame < first + n_frames:
            if self._reset:
                out += Reset(self.epoch, max(self._setup_frame - first, 0)).encode()
            out += self._setup
            self.report.bytes_by_part["setup"] += len(out)
            self._setup = None
        for t in [t for t in sorted(self._entries) if first <= t < first + n_frames]:
            update, fields = self._entries.pop(t)
            entry = encode_varint(t - first, 2) + encode_varint(len(update), 3) + update
            out += entry
            self.report.bytes_by_part["fields"] += len(entry) - len(update) + fields
        if not out:
            return b"" if empty else None
        return bytes(out)


def code_appearance(model, frames: np.ndarray, values: np.ndarray, found: np.ndarray,
                    settings: AppearanceSettings, frames_per_item: int,
                    *, digests: bool = False) -> tuple[dict[int, bytes], AppearanceReport]:
    """The layer's items (first frame of each group of ``frames_per_item`` -> payload; none at all
    when no frame updates: the setup alone would be wasted) and the report.

    ``values`` (T, D): the parameters as the decoder reconstructs them; ``found`` (T,): frames with
    a tracked face (the others send nothing; both ends still walk them). ``digests``: keep the
    state's digest after every frame in the report (it hashes the whole state: for tests).
    """
    coder = AppearanceEncoder(model, settings, digests=digests)
    for t in range(len(values)):
        coder.frame(t, frames[t] if found[t] else None, values[t], bool(found[t]))
    report = coder.report
    if not coder.updates:
        # No frame updated: the layer would carry only its setup. The stream goes without the
        # layer, so SADM-only rates cost nothing more than SADM alone (on carphone under
        # `--whole-picture auto --rate 4`, the setup alone put the stream 2 % over the target).
        report.bytes_by_part["setup"] = 0
        return {}, report
    keys = sorted({0} | {t - t % frames_per_item for t in coder.pending})
    groups = {key: coder.item(key, frames_per_item) for key in keys}
    return {key: data for key, data in groups.items() if data is not None}, report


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
    """The decoder's walk: `texture(frame, pose, b_s, received)` for every output frame in order.

    A file's items are all given at once (``payloads``); a live receiver gives them with `add` as
    they arrive, before playout reaches their frames (``live``: a stopped layer then draws SADM's
    own face, not the state it held, and a `Reset` from the sender starts a new state from empty
    at its frame, after which updates apply again).
    """

    def __init__(self, model, payloads: dict[int, bytes] | None = None, *, where: str = "stream",
                 strict: bool = False, live: bool = False):
        self.model = model
        self.where = where
        self.strict = strict
        self.live = live
        self.notices: list[str] = []
        self.layer: AppearanceLayer | None = None
        self.codec: _LevelsCodec | None = None
        self.codec_header = b""
        self.stopped = False
        self.stops = 0
        """Times the layer stopped (a live call recovers with a reset and may stop again)."""
        self.applied = 0
        self.epoch = 0
        self.epoch_start = 0
        """Frame at which the state in use started (0, or a reset's frame)."""
        self.updates: dict[int, bytes] = {}
        self._damaged: list[tuple[int, str]] = []  # (first frame of a damaged item, why), in order
        self._resets: dict[int, tuple[int, Setup]] = {}  # frame -> (epoch, setup) of a reset not yet reached
        if payloads is None:
            return
        if payloads.get(0) is None:
            self._stop("the appearance setup (frame 0) is missing")
            return
        for key, payload in sorted(payloads.items()):
            self.add(key, payload)
        if self.layer is None:
            damaged = [why for key, why in self._damaged if key == 0]
            self._stop(damaged[0] if damaged else "frame 0's appearance item carries no setup")

    def add(self, key: int, payload: bytes) -> None:
        """One item's payload (``key``: its packet's first frame): its setup or reset, its updates."""
        where = f"{self.where}: frame {key}"
        try:
            rest = payload
            if payload[:1] == bytes([RESET]):
                reset, rest = Reset.parse(payload, where)
                setup, rest = Setup.parse(rest, where)
                if reset.epoch > self.epoch:
                    self._resets[key + reset.offset] = (reset.epoch, setup)
            else:
                setup, rest = split_setup(payload, where)
                if setup is not None and key != 0:
                    raise AppearanceWireError(f"{where}: an appearance setup after frame 0")
                if setup is not None and self.layer is None and self.epoch == 0:
                    self._begin(setup)
            self.updates.update(split_group(rest, key, where))
        except AppearanceWireError as exc:
            self._damaged.append((key, str(exc)))
            self._damaged.sort()

    def _begin(self, setup: Setup) -> None:
        self.layer = AppearanceLayer(self.model, setup.step_sigmas, setup.limits)
        self.codec = _LevelsCodec(InnovationCodec(self.model.texture.space))
        self.codec_header = setup.codec_header

    def stop(self, reason: str) -> None:
        """The state is no longer the encoder's (``reason``): stop applying updates."""
        self._stop(reason)

    def _stop(self, reason: str) -> None:
        if self.strict:
            raise SadmError(f"{self.where}: appearance layer: {reason}")
        if not self.stopped:
            self.stops += 1
            shown = ("SADM's own face is drawn until the sender starts a new state" if self.live else
                     "the face is drawn from the state held before it (no later updates)")
            self.notices.append(f"appearance layer stopped: {reason}; {shown}")
        self.stopped = True

    def _restart(self, frame: int) -> None:
        """A reset reaches ``frame``: a new state from empty, updates apply again."""
        epoch, setup = self._resets.pop(frame)
        self._resets = {f: r for f, r in self._resets.items() if r[0] > epoch}
        self.epoch, self.epoch_start, self.stopped = epoch, frame, False
        self._damaged = [d for d in self._damaged if d[0] >= frame]
        self._begin(setup)

    def texture(self, frame: int, pose: np.ndarray, shape_params: np.ndarray, received: bool) -> np.ndarray | None:
        """The frame's shape-normalised texture (None: draw SADM's own, the layer never started or,
        live, is stopped)."""
        if frame in self._resets:
            self._restart(frame)
        layer = self.layer
        if layer is None:
            return None
        if not received and not self.stopped:
            self._stop(f"frame {frame}'s parameters were concealed")
        if self.stopped:
            return None if self.live else self._held(pose, shape_params)
        update = None
        if self._damaged and frame >= self._damaged[0][0]:
            self._stop(self._damaged[0][1])
            return None if self.live else self._held(pose, shape_params)
        payload = self.updates.pop(frame, None)
        if payload is not None:
            try:
                update = self._update(frame, payload)
            except (SadmError, ValueError, IndexError) as exc:  # BitstreamError is a ValueError
                if self.strict and isinstance(exc, SadmError):
                    raise
                self._stop(str(exc) if isinstance(exc, SadmError) else
                           f"{self.where}: frame {frame}: appearance update does not decode ({exc})")
                return None if self.live else self._held(pose, shape_params)
        codes = layer.apply(frame, pose, shape_params, update)
        self.applied += update is not None
        return layer.texture(codes)

    def reset_due(self, frame: int) -> bool:
        """A reset received from the sender starts a new state at ``frame``."""
        return frame in self._resets

    def forget_before(self, frame: int) -> None:
        """Drop what concerns frames before ``frame`` (a live receiver's bounded memory)."""
        for t in [t for t in self.updates if t < frame]:
            del self.updates[t]
        for t in [t for t in self._resets if t < frame]:
            del self._resets[t]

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
