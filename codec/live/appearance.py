"""The appearance layer in a live call (issue 16 part 3, issue 15 items 2 and 4): the model keeps
learning during the call, identically at both ends.

Sender (`AppearanceSender`): per frame, after its parameters are coded, the file encoder's walk
(`codec.appearance.coding.AppearanceEncoder`, closed loop on the decoded parameters) decides and
applies the frame's update; frames the conventional layer draws walk the state without a target,
as in a file. The updates of one parameter packet's frames go in one layer item keyed by the
packet's first frame, written just BEFORE the packet (`codec.live.conventional`'s order), the
first one with the setup. Over TCP an item goes only when it has something (so a TCP call's bytes
are a stream file, `sadm decode` shows the same frames); over UDP one goes for every packet,
possibly empty, so the receiver tells a lost item from none.

Loss (UDP): a lost or damaged item, an update whose version the state does not hold, or a lost
parameter packet (concealed frames) means the receiver's state is no longer the sender's. The
receiver then stops applying updates, draws SADM's own face (never a state the sender does not
hold), and asks on the TCP side channel for a reset (`ControlKind.APPEARANCE_RESET`, body: the
epoch it holds; at most every `RESET_REQUEST_INTERVAL_S`). The sender restarts the layer from the
empty state at its next frame: the item of that frame's packet starts with a `Reset` naming the
new epoch and the frame, and both ends learn again from there. (Issue 15's fuller form, coding
against the last state the receiver acknowledged so that a loss costs no relearning, is not built.)

Rate (`--rate KBPS`): a leaky bucket over every byte the call sends per packet (parameters, all
layer items, their framing) against the target; lambda follows the bucket's fullness, updated per
frame from the update bytes chosen (and the parameters' bytes per frame so far), reconciled with
the bytes sent per packet, no look-ahead (`RateController`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from bitstream.accounting import PacketStats
from bitstream.format import LayerItem
from bitstream.layout import APPEARANCE
from codec.appearance.coding import AppearanceDecoder, AppearanceEncoder, AppearanceSettings
from codec.parameters import ParameterLayout

RESET_REQUEST_INTERVAL_S = 0.25
"""Shortest time between two reset requests of a receiver (seconds)."""
RESET_IN_FLIGHT_S = 1.0
"""A sender ignores a request from a receiver that has not yet seen its last reset if that reset
left less than this long ago (seconds): it is on its way; after that it is taken as lost."""
MAX_PENDING_ITEMS = 256
"""Most appearance items a receiver holds ahead of playout (a hostile sender cannot grow it)."""

BUCKET_S = 0.5
"""Rate control: the bucket holds this many seconds of the target's bits; credit beyond it is lost."""
LAMBDA_TAU_S = BUCKET_S / 4
"""Rate control: lambda grows e-fold per this many seconds of the target's bits in the bucket."""
RATE_START_LAMBDA = 2000.0
"""Rate control: lambda at the start of a call (squared grey levels per bit); the bucket moves it."""
LAMBDA_LIMITS = (1.0, 1e7)
LIVE_INNOVATION_OPTIONS = {"preset": "6"}
"""The live sender's SVT-AV1 options for innovations over the file encoder's (preset 2): measured by
hand (`AppearanceEncoder` on the held-out frames at --quality 55, the 2-core AMD EPYC VM,
2026-12-22), preset 6 took half the time a decided frame (carphone 16 against 34 ms, single_face
640x360 40 against 81 before the decisions' own speed-ups) for the same innovation bytes on carphone
(3242 against 3263) and 6 % fewer on single_face at 0.12 dB lower texture PSNR; preset 8 and 10
were no faster and lost more. The decoder needs no option: any preset decodes alike."""
BUDGET_MS = 10.0
"""Sender time per frame (ms, on average) the layer's decisions may take in a real-time call. A
decision (sampling the frame's texture, the least squares, an innovation's image coding) costs
12-17 ms at 176x144 and 29-45 ms at 640x360 on the 2-core AMD EPYC VM (``tools.live_learn_bench``),
more than a 30 frames/s call has beside tracking; so frames are decided as often as the budget
allows and the others walk the state with no update (both ends alike: the receiver sees no update)."""


@dataclass
class AppearanceCounts:
    """What one end's appearance layer did."""

    items: int = 0  # items sent (sender) or received (receiver)
    updates: int = 0  # updates sent (sender) or applied (receiver)
    innovations: int = 0
    corrections: int = 0
    resets: int = 0  # restarts from empty (sender: done; receiver: applied)
    reset_requests: int = 0  # sent (receiver) or received (sender)
    stops: int = 0  # receiver: times its state stopped being the sender's
    frames_stopped: int = 0  # receiver: frames drawn as SADM's face while stopped
    state_bytes: int = 0  # the learned state's budget (bytes), at the end
    slots: int = 0  # learned texture slots in use at the end
    entries: int = 0  # remembered expressions at the end
    lam: float = 0.0  # sender: lambda at the end (rate control moves it)
    item_bytes: int = 0  # sender: bytes of its layer items, framing in
    decided: int = 0  # sender: frames with a face it decided (the others, over its time budget, walked)


class RateController:
    """Lambda from a leaky bucket (see the module docstring): ``target_kbps`` over the whole call's
    bytes, ``fps`` the frame rate. `packet` is told each packet's frames and the bytes sent with it;
    `frame`, between packets, each frame's update bytes as the coder chose them, so that lambda
    follows the spending frame by frame: told only per packet, a packet's ten frames were all coded
    at the lambda of before them, and a burst of innovations late in a call was not paid back
    (carphone's 8 s call at --rate 8 spent 9.56 kbit/s)."""

    def __init__(self, target_kbps: float, fps: float, start_lambda: float = RATE_START_LAMBDA):
        self.rate = float(target_kbps) * 1000.0  # bits/s
        self.fps = float(fps)
        self.fullness = 0.0  # bits spent beyond the budget so far (negative: credit), bounded below
        self.start = math.log(start_lambda)
        self.bits = 0.0
        self.frames = 0
        self.pending_bits = 0.0  # the frames' since the last packet: their updates and their parameters' estimate
        self.pending_frames = 0
        self.base_bits_per_frame = 0.0  # the parameter packets' bits per frame so far (the estimate)

    @property
    def lam(self) -> float:
        pending = self.pending_bits - self.rate * self.pending_frames / self.fps
        level = (self.fullness + pending) / (self.rate * LAMBDA_TAU_S)
        return float(np.clip(math.exp(self.start + min(level, 40.0)), *LAMBDA_LIMITS))

    @property
    def kbps(self) -> float:
        """The rate spent so far (kbit/s)."""
        return self.bits * self.fps / 1000.0 / max(self.frames, 1)

    def frame(self, update_bytes: int) -> None:
        """One frame coded since the last packet, with ``update_bytes`` of appearance update."""
        self.pending_bits += 8.0 * update_bytes + self.base_bits_per_frame
        self.pending_frames += 1

    def packet(self, n_frames: int, sent_bytes: int, packet_bytes: int | None = None) -> None:
        """Packets of ``n_frames`` frames went, ``sent_bytes`` in all (``packet_bytes`` of them the
        parameters'): the bucket takes the bytes sent and forgets the frames' estimates."""
        bits = 8.0 * sent_bytes
        self.bits += bits
        if packet_bytes is not None and n_frames:
            self.base_bits_per_frame = 8.0 * packet_bytes / n_frames
        self.frames += n_frames
        self.fullness = max(self.fullness + bits - self.rate * n_frames / self.fps, -self.rate * BUCKET_S)
        self.pending_bits = 0.0
        self.pending_frames = 0


class AppearanceSender:
    """The sender's side (see the module docstring): `frame` per frame, `items` per packet
    closed, `request_reset` when the receiver asks."""

    def __init__(self, model, settings: AppearanceSettings, *, every_packet: bool, fps: float,
                 rate_kbps: float | None = None, digests: bool = False, textures: bool = False,
                 budget_ms: float | None = None):
        """``budget_ms``: average ms per frame decisions may take (`BUDGET_MS`; None: decide every
        frame, whatever it costs: reproducible, for tests and benchmarks)."""
        if settings.innovation_options is None:
            settings = replace(settings, innovation_options=dict(LIVE_INNOVATION_OPTIONS))
        self.coder = AppearanceEncoder(model, settings, digests=digests)
        self.budget_s = None if budget_ms is None else float(budget_ms) / 1000.0
        self._credit_s = 0.0
        self._decide_s = 0.0  # what the last decision cost
        self.every_packet = bool(every_packet)
        self.rate = None if rate_kbps is None else RateController(rate_kbps, fps)
        if self.rate is not None:
            self.coder.lam = self.rate.lam
        self.counts = AppearanceCounts()
        self._reset_wanted = False
        self._reset_sent_at: float | None = None
        self.code_s = 0.0
        self.epochs: list[int] | None = [] if digests or textures else None
        """Per frame, when digests or textures are kept: the epoch of the state it was coded with (tests)."""
        self.textures: list[np.ndarray] | None = [] if textures else None
        """Per frame, when asked for: the texture the sender's closed loop drew (tests)."""

    def request_reset(self, held_epoch: int, now: float | None = None) -> None:
        """The receiver (holding ``held_epoch``) lost the state: restart at the next frame, unless a
        reset it has not yet seen is on its way."""
        now = time.monotonic() if now is None else now
        self.counts.reset_requests += 1
        if self.coder.setup_due and self.coder.epoch > 0:
            return  # a reset is waiting for its packet
        in_flight = self._reset_sent_at is not None and now - self._reset_sent_at < RESET_IN_FLIGHT_S
        if held_epoch < self.coder.epoch and in_flight:
            return
        self._reset_wanted = True

    def frame(self, t: int, frame: np.ndarray, values: np.ndarray, found: bool) -> str:
        """Code frame ``t`` (``found``: the model draws it with a face to match)."""
        started = time.perf_counter()
        if self._reset_wanted:
            self._reset_wanted = False
            self.coder.restart(t)
            self.counts.resets += 1
        decide = found
        if found and self.budget_s is not None:
            self._credit_s = min(self._credit_s + self.budget_s, max(self._decide_s, self.budget_s) * 2)
            decide = self._credit_s >= self._decide_s
        kind = self.coder.frame(t, frame if decide else None, values, decide)
        if self.rate is not None:
            self.rate.frame(self.coder.last_update_bytes)
            self.coder.lam = self.rate.lam
        if decide:
            self.counts.decided += 1
            self._decide_s = time.perf_counter() - started
            self._credit_s -= self._decide_s
        if self.epochs is not None:
            self.epochs.append(self.coder.epoch)
        if self.textures is not None:
            layer = self.coder.layer
            self.textures.append(layer.texture(layer.state.last_codes))
        if kind == "innovation":
            self.counts.innovations += 1
        elif kind == "correction":
            self.counts.corrections += 1
        self.code_s += time.perf_counter() - started
        return kind

    def items(self, stats: list[PacketStats]) -> list[tuple[int, bytes]]:
        """(frame key, payload) of the items that go just before the packets ``stats``."""
        out = []
        for packet in stats:
            reset = self.coder.setup_due and self.coder.epoch > 0
            payload = self.coder.item(packet.first_frame, packet.n_frames, empty=self.every_packet)
            if payload is not None:
                out.append((packet.first_frame, payload))
                if reset and not self.coder.setup_due:
                    self._reset_sent_at = time.monotonic()
        self.counts.items += len(out)
        return out

    def sent(self, stats: list[PacketStats], item_bytes: int) -> None:
        """The packets ``stats`` went with ``item_bytes`` of layer items: rate control's step."""
        if self.rate is None or not stats:
            return
        packet_bytes = sum(p.packet_bytes for p in stats)
        self.rate.packet(sum(p.n_frames for p in stats), packet_bytes + item_bytes, packet_bytes)
        self.coder.lam = self.rate.lam

    def finish(self) -> AppearanceCounts:
        c, state = self.counts, self.coder.layer.state
        c.updates = self.coder.updates
        c.state_bytes = state.nbytes()
        c.slots, c.entries, c.lam = state.n_slots, state.n_entries, self.coder.lam
        return c


class AppearanceReceiver:
    """The receiver's side: items and packets in as they arrive, `texture` in playout order (every
    frame, shown by the model or not). ``every_packet``: the sender sends an item for every packet
    (UDP), so a packet whose item did not come before its frames play lost it."""

    def __init__(self, model, *, every_packet: bool, where: str = "stream", digests: bool = False):
        self.decoder = AppearanceDecoder(model, where=where, live=True)
        self.layout = ParameterLayout.of(model)
        self.every_packet = bool(every_packet)
        self.where = where
        self.counts = AppearanceCounts()
        self._own_notices: list[str] = []
        self.active = False  # an appearance item arrived: the sender runs the layer
        self._keys: set[int] = set()  # keys of the items received, not yet played
        self._packets: dict[int, int] = {}  # first frame -> frames, of packets placed and not yet played
        self._next = 0
        self._last_request = -1e9
        self.digests: dict[int, str] | None = {} if digests else None
        """Per frame, when asked for: the state's digest after it (tests)."""
        self.epochs: dict[int, int] | None = {} if digests else None
        """Per frame, when digests are kept: the epoch of the state (tests)."""

    def item(self, item: LayerItem) -> None:
        if len(self._keys) >= MAX_PENDING_ITEMS:
            self._notice(f"{self.where}: appearance items beyond {MAX_PENDING_ITEMS} ahead of playout dropped")
            return
        self.active = True
        self.counts.items += 1
        if item.frame >= self._next:
            self._keys.add(item.frame)
        self.decoder.add(item.frame, item.payload)

    def packet(self, first: int | None, n_frames: int) -> None:
        if first is not None and first + n_frames > self._next:
            self._packets[first] = n_frames

    def texture(self, t: int, values: np.ndarray, received: bool) -> np.ndarray | None:
        """Frame ``t``'s texture (None: SADM's own face); ``values`` (D,) its decoded parameters."""
        d = self.decoder
        pose, shape_params = values[self.layout.pose], values[self.layout.shape]
        if t != self._next and self.active:
            d.stop(f"frames {self._next}..{t - 1} were left out (resynchronised)")
        self._next = t + 1
        if t in self._packets:  # the first frame of a packet: did its item come?
            self._packets.pop(t)
            if self.every_packet and self.active and t not in self._keys and received:
                d.stop(f"the appearance item of frame {t}'s packet was lost")
        if self.active and d.layer is None and not d.reset_due(t):
            d.stop("the appearance setup was lost")
        before = d.epoch
        texture = d.texture(t, pose, shape_params, received)
        if d.epoch != before:
            self.counts.resets += 1
        if d.stopped and self.active:
            self.counts.frames_stopped += 1
        self.counts.stops = d.stops
        self.counts.updates = d.applied
        if self.epochs is not None:
            self.epochs[t] = d.epoch
        if self.digests is not None and d.layer is not None and not d.stopped:
            self.digests[t] = d.layer.state.digest()
        d.forget_before(t + 1)
        self._keys = {k for k in self._keys if k > t}
        return texture

    def wants_reset(self, now: float) -> int | None:
        """The epoch to name in a reset request, when one is to be sent now (else None)."""
        if not (self.active and self.decoder.stopped) or now - self._last_request < RESET_REQUEST_INTERVAL_S:
            return None
        self._last_request = now
        self.counts.reset_requests += 1
        return self.decoder.epoch

    @property
    def notices(self) -> list[str]:
        """One line per stop and per refused item, in order."""
        return self._own_notices + self.decoder.notices

    def _notice(self, text: str) -> None:
        if text not in self._own_notices:
            self._own_notices.append(text)

    def finish(self) -> AppearanceCounts:
        c = self.counts
        layer = self.decoder.layer
        if layer is not None:
            c.state_bytes, c.slots, c.entries = layer.state.nbytes(), layer.state.n_slots, layer.state.n_entries
        return c


def is_appearance(item: LayerItem) -> bool:
    return item.layer == APPEARANCE
