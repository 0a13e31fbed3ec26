"""The conventional layer in a live call (issue 18): frames the model cannot draw sent as ordinary
low-delay video beside the parameter packets, and shown by the receiver in their place.

Sender (`ConventionalSender`): per frame, the file encoder's decision (`codec.conventional.decide`)
on what the sender has at that moment: the tracker's verdict (no face), and, with ``fit`` on, the
decoder's own render of the coded parameters scored against the frame (scene, poor fit, another
person; it costs a render a frame, see ``tools.live_conventional``). There is no look-ahead, so no
"bridge" frames either (`codec.conventional.clip.BRIDGE_FRAMES`). A run of conventional frames is
one segment coded by one encoder context kept open across frames (`codec.conventional.video.
open_encoder`: the file's settings, no B frames, no look-ahead, one packet per frame at once). The
parameters are coded for every frame as before, so the model resumes with no gap.

Framing: the file's (`codec.conventional.layer`): the entries of the frames one parameter packet
carries go in one layer item keyed by the packet's first frame. A live sender writes it right
BEFORE the packet (a file has it after, `bitstream.layers` order; the receiver takes either), so
that a receiver holding a packet knows whether an item came for it: a packet with no item ahead of
it, where none is due, is drawn by the model at once instead of waiting `LAYER_GRACE_S` for an
item that will not come (that wait was 55 ms of latency on every frame of a call whose face
never left: ``tools.live_bench``, carphone). A live
sender cannot know how long a segment will be when it starts it, so an entry's "frames left"
counts the segment's frames in its own packet; the next packet's entries go on with it (the file
decoder follows them, `ConventionalPictures._continues`). An item is also written, possibly
empty, for the packet after one whose last frame was conventional, and for the next packet after a
key-picture request: an empty item says "the model draws these frames", so the receiver can tell a
segment's end from a lost item. A clip with a face throughout sends no layer item at all.

Receiver (`ConventionalReceiver`): ``picture(t)``, in playout order, is frame ``t``'s conventional
picture or None (the model draws). An item is due for a packet when the last entry received was
for the frame before it (the sender then always sends one) or a key picture was asked for and no
item has come since; a packet for which no item is due and none came first is the model's. Frame
``t`` is conventional when its packet's item has an entry for it; when the item is missing (lost,
damaged) while a segment is open, the last picture is held (never the model's face on a faceless
frame) and a key picture is asked for over the TCP side
channel (`ControlKind.KEY_PICTURE`, at most one per `KEY_REQUEST_INTERVAL_S`); the sender then
starts a new segment (a key frame), or, with no segment open, sends an empty item. Until the
decoder has a key frame again, every conventional frame holds the last picture.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from bitstream.accounting import PacketStats
from bitstream.format import LayerItem
from bitstream.layout import CONVENTIONAL
from codec.appearance.coding import split_group
from codec.appearance.wire import AppearanceWireError
from codec.conventional import CODEC_NAMES
from codec.conventional.decide import frame_fit, reason_for, texture_residual
from codec.conventional.layer import declares_stream_size, framed_entry, parse_entry
from codec.conventional.video import SegmentDecoder, SegmentFormat, VideoCodecError, encode_at_once, open_encoder

KEY_REQUEST_INTERVAL_S = 0.25
"""Shortest time between two key-picture requests (seconds): a request and the key frame it brings
take a round trip and a packet's grouping; asking again sooner would only cost more key frames."""
FIT_BUDGET_MS = 8.0
"""Sender time per frame (ms, on average) the render-based judgement may take. Judging a frame with
a face costs a render of the coded parameters and its scores: about 3 ms at 176x144, 45 ms at
640x360 on the 2-core AMD EPYC VM (``tools.live_conventional``), more than a 30 frames/s call has
beside tracking; so frames are judged as often as the budget allows, always the first one with a
face after a faceless one or a shot change, and a frame not judged keeps the last verdict."""
LARGE_FIT_BUDGET_MS = 5.0
"""The budget for frames larger than `LARGE_FRAME_PIXELS` (ms). Why smaller: issue 16's bar is the
sender's CPU a frame (33.3 ms), of which the analysis and the rest left less than 8 ms at 1280x720
(the sender used 34.2 ms a frame with 8, `tools.live_bench`); and a judgement made cheaper (about 23
ms instead of 38 at 1280x720: the render and `frame_fit`, `tools.render_ab`) judges within 5 ms
about as many frames as 8 ms judged before (one in four or five)."""
LARGE_FRAME_PIXELS = 640 * 360


def fit_budget_ms_of(width: int, height: int) -> float:
    """The judgement's budget (ms a frame) for frames of ``width`` x ``height`` pixels."""
    return LARGE_FIT_BUDGET_MS if int(width) * int(height) > LARGE_FRAME_PIXELS else FIT_BUDGET_MS


LAYER_GRACE_S = 0.05
"""How long a due frame waits for its packet's layer item (seconds), when one is due (see the module
docstring), before it is shown as what the receiver knows: the item leaves right before its packet,
so it is normally there already."""
MAX_PENDING_ENTRIES = 1024
"""Most frames' entries held ahead of playout; more (a hostile or broken sender) are dropped."""
MAX_PENDING_BYTES = 16 * 1024 * 1024
"""Most bytes of entries held ahead of playout."""


@dataclass
class ConventionalCounts:
    """What one end's conventional layer did (frames, segments, bytes of codec packets)."""

    frames: int = 0  # frames coded (sender) or shown (receiver) conventionally, held ones included
    segments: int = 0  # key frames: segment starts
    held: int = 0  # receiver: conventional frames that held the last picture (an entry lost or undecodable)
    key_requests: int = 0  # key-picture requests sent (receiver) or received (sender)
    judged: int = 0  # sender: frames with a face judged by the decoder's render (the others kept the last verdict)
    packet_bytes: int = 0  # bytes of codec packets
    reasons: dict[str, int] | None = None  # sender: frames per reason (`codec.conventional.decide.REASONS`)


class ConventionalSender:
    """Decides per frame and codes the conventional frames; `items` gives the layer items of the
    packets just written (see the module docstring). ``fit``: also judge frames with a face by the
    decoder's render (scene cut, poor fit, another person), at a render per frame, within
    ``fit_budget_ms`` a frame on average ("auto": `fit_budget_ms_of` the frame size; None: every
    frame)."""

    def __init__(self, model, width: int, height: int, fps: Fraction, *, codec: str, quality: int,
                 scale: int = 1, fit: bool = True, fit_budget_ms: float | str | None = "auto"):
        self.model = model
        self.fps = Fraction(fps)
        self.fmt = SegmentFormat.for_frame(CODEC_NAMES[codec], int(quality), int(scale), int(width), int(height))
        try:  # refuse a codec this PyAV lacks before the call starts, not at the first faceless frame
            open_encoder(self.fmt, self.fps)
        except (VideoCodecError, ValueError) as exc:
            raise VideoCodecError(f"the conventional layer's {codec} encoder cannot start ({exc})") from None
        self.fit = bool(fit)
        if fit_budget_ms == "auto":
            fit_budget_ms = fit_budget_ms_of(width, height)
        self.fit_budget_s = None if fit_budget_ms is None else float(fit_budget_ms) / 1000.0
        self._credit_s = 0.0
        self._judge_s = 0.0  # what the last judgement cost
        self._verdict = "model"  # the last judgement's
        self._had_face = False
        self.counts = ConventionalCounts(reasons={})
        self._ctx = None
        self._pts = 0
        self._restart = False
        self._marker = False
        self._pending: dict[int, tuple[SegmentFormat | None, bytes]] = {}
        self._last_conventional = False  # the last frame of the last packet written was conventional
        self.decide_s = 0.0
        """Seconds spent deciding (the render and its scores), for the per-frame cost."""
        self.code_s = 0.0
        """Seconds spent in the conventional encoder."""

    def request_key(self) -> None:
        """The receiver lost a picture: restart the segment at the next conventional frame (or, with
        none open, say in the next packet's item that the model draws)."""
        self.counts.key_requests += 1
        if self._ctx is not None:
            self._restart = True
        else:
            self._marker = True

    def reason(self, frame: np.ndarray, values: np.ndarray, found: bool, landmarks: np.ndarray | None,
               n_shape: int, n_texture: int, shot_change: bool = False, closes_packet: bool = False) -> str:
        """Why frame ``frame`` (YCrCb) goes where it goes (`REASONS`): ``values`` (D,) the coded
        parameters as the decoder has them, ``landmarks`` (68, 2) the tracked points; a frame with a
        face is judged by the render within `FIT_BUDGET_MS` (``fit_budget_ms``; None: every frame).

        ``closes_packet``: the frame is its packet's last, which leaves only once its verdict is
        known; within a budget such a frame keeps the last verdict (its credit goes to the next
        frame) unless it must be judged (the face back, a shot change), so a judgement never delays
        a packet: at 1280x720 one took 20-38 ms, which every frame of the packet waited."""
        import time

        started = time.perf_counter()
        had_face, self._had_face = self._had_face, bool(found)
        if not found or not self.fit or landmarks is None:
            reason = reason_for(bool(found), None)
        else:
            if self.fit_budget_s is not None:
                self._credit_s = min(self._credit_s + self.fit_budget_s, max(self._judge_s, self.fit_budget_s) * 2)
            forced = not had_face or shot_change
            if self.fit_budget_s is None or forced or (self._credit_s >= self._judge_s and not closes_packet):
                pose, shape = values[:4], values[4:4 + n_shape]
                rendered = self.model.render(pose, shape, values[4 + n_shape:] if n_texture else None)
                self._verdict = reason_for(True, frame_fit(frame, rendered, landmarks),
                                           texture_residual(self.model, frame, pose, shape))
                self._judge_s = time.perf_counter() - started
                self._credit_s -= self._judge_s
                self.counts.judged += 1
            reason = self._verdict
        self.decide_s += time.perf_counter() - started
        return reason

    def frame(self, index: int, frame: np.ndarray, reason: str) -> None:
        """Code frame ``index`` conventionally if ``reason`` says so (its entry waits for its packet)."""
        import time

        self.counts.reasons[reason] = self.counts.reasons.get(reason, 0) + 1
        if reason == "model":
            self._close()
            return
        started = time.perf_counter()
        starts = self._ctx is None or self._restart
        if starts:
            self._close()
            self._ctx, self._pts, self._restart = open_encoder(self.fmt, self.fps), 0, False
            self.counts.segments += 1
        try:
            packet = encode_at_once(self._ctx, frame, self.fmt, self._pts)
        except VideoCodecError as exc:
            raise VideoCodecError(f"{exc} (call frame {index})") from None
        self._pts += 1
        self._pending[index] = (self.fmt if starts else None, packet)
        self.counts.frames += 1
        self.counts.packet_bytes += len(packet)
        self.code_s += time.perf_counter() - started

    def items(self, stats: list[PacketStats]) -> list[tuple[int, bytes]]:
        """(frame key, payload) of the layer items that go right after the packets ``stats``."""
        out = []
        for packet in stats:
            frames = range(packet.first_frame, packet.first_frame + packet.n_frames)
            entries = {t: self._pending.pop(t) for t in frames if t in self._pending}
            if entries or self._last_conventional or self._marker:
                payload = bytearray()
                for t, (fmt, data) in entries.items():
                    left = 1
                    while t + left in entries and entries[t + left][0] is None:
                        left += 1
                    payload += framed_entry(t - packet.first_frame, fmt, left, data)
                out.append((packet.first_frame, bytes(payload)))
                self._marker = False
            self._last_conventional = (frames[-1] in entries) if len(frames) else False
        return out

    def _close(self) -> None:
        """End the open segment (its encoder's last frames are all out: one packet per frame)."""
        self._ctx = None


class ConventionalReceiver:
    """The receiver's side of the layer (see the module docstring): items and packets in as they
    arrive, ``picture(t)`` in playout order."""

    def __init__(self, width: int, height: int, where: str = "stream"):
        self.width, self.height, self.where = int(width), int(height), where
        self.counts = ConventionalCounts()
        self.notices: list[str] = []
        self._entries: dict[int, bytes] = {}
        self._entry_bytes = 0
        self._covered: dict[int, int] = {}  # item key -> frames its packet carries (known when both came)
        self._packets: dict[int, int] = {}  # packet first frame -> frames, for the items still to come
        self._items: set[int] = set()  # keys of the items received
        self._newest_packet = -1
        self._last_entry: int | None = None  # the newest frame an item gave an entry for
        self._awaiting_item = False  # a key picture was asked for and no item has come since
        self._ended = False
        self._next = 0  # the next frame playout gives
        self._decoder: SegmentDecoder | None = None
        self._decoded_upto = -1
        self._in_segment = False
        self._broken = False
        self._last: np.ndarray | None = None
        self._last_request = -1e9

    # ------------------------------------------------------------------------------ arrivals
    def packet(self, first: int | None, n_frames: int) -> None:
        """A parameter packet for frames [first, first + n_frames) was placed."""
        if first is None:
            return
        self._newest_packet = max(self._newest_packet, first)
        if first + n_frames > self._next:
            self._packets[first] = n_frames
        if first in self._items or not self._item_due(first):
            self._covered[first] = n_frames  # its item came first, or none is coming: resolved
        self._trim()

    def _item_due(self, first: int) -> bool:
        """Whether the sender sends an item for the packet starting at ``first`` even if it has no
        new segment: after a packet whose last frame was conventional, and after a key request."""
        return self._awaiting_item or (self._last_entry is not None and self._last_entry == first - 1)

    def item(self, item: LayerItem) -> None:
        """A conventional layer item arrived (damaged ones never get here: their CRC fails)."""
        key = item.frame
        try:
            entries = split_group(item.payload, key, f"{self.where}: frame {key}", what="conventional")
        except AppearanceWireError as exc:
            self.notices.append(str(exc))
            return
        if len(self._items) >= MAX_PENDING_ENTRIES:
            self.notices.append(f"{self.where}: conventional items beyond {MAX_PENDING_ENTRIES} ahead of playout "
                                "dropped")
            return
        self._items.add(key)
        self._awaiting_item = False
        if entries:
            self._last_entry = max(max(entries), self._last_entry if self._last_entry is not None else -1)
        if key in self._packets:
            self._covered[key] = self._packets[key]
        for t, body in entries.items():
            if t < self._next or t in self._entries:
                continue
            if len(self._entries) >= MAX_PENDING_ENTRIES or self._entry_bytes + len(body) > MAX_PENDING_BYTES:
                self.notices.append(f"{self.where}: conventional entries beyond {MAX_PENDING_ENTRIES} frames or "
                                    f"{MAX_PENDING_BYTES} bytes ahead of playout dropped")
                break
            self._entries[t] = body
            self._entry_bytes += len(body)
        self._trim()

    def end(self) -> None:
        """The end of the stream: every frame's status is known."""
        self._ended = True

    def resolved(self, t: int) -> bool:
        """Whether frame ``t``'s layer status is known: its entry or its packet's item came, a later
        packet came (items follow their packet), or the stream ended."""
        return self._ended or t in self._entries or self._newest_packet > t or self._covered_by(t)

    def _covered_by(self, t: int) -> bool:
        return any(k <= t < k + n for k, n in self._covered.items())

    def _trim(self) -> None:
        """Forget what concerns frames playout has passed (bounded state)."""
        for k in [k for k, n in self._covered.items() if k + n <= self._next]:
            del self._covered[k]
        for k in [k for k, n in self._packets.items() if k + n <= self._next]:
            del self._packets[k]
        self._items = {k for k in self._items if k in self._covered or k in self._packets or k >= self._next}

    # ------------------------------------------------------------------------------ playout
    def picture(self, t: int) -> np.ndarray | None:
        """Frame ``t``'s conventional picture (the last one held where it is lost or cannot be
        decoded), or None where the model draws; frames come in order (a skip breaks a segment)."""
        if t > self._next and self._in_segment:
            self._broken = True  # frames skipped (a resynchronisation): the decoder lost its reference
        self._next = max(self._next, t + 1)
        body = self._entries.pop(t, None)
        if body is not None:
            self._entry_bytes -= len(body)
            picture = self._decode(t, body)
        elif self._covered_by(t) or not self._in_segment:
            self._in_segment, self._broken, self._decoder = False, False, None
            self._trim()
            return None
        else:
            self._broken = True
            picture = None
        self._in_segment = True
        self.counts.frames += 1
        if picture is None:
            self.counts.held += 1
            picture = self._last if self._last is not None else np.full((self.height, self.width, 3), 128, np.uint8)
        self._last = picture
        self._trim()
        return picture

    def _decode(self, t: int, body: bytes) -> np.ndarray | None:
        try:
            entry = parse_entry(body, f"{self.where}: frame {t}")
        except Exception as exc:  # BitstreamError: a damaged entry
            self.notices.append(str(exc))
            self._broken = True
            return None
        if entry.starts is not None:
            fmt = entry.starts
            if not declares_stream_size(fmt, self.width, self.height):
                self.notices.append(f"{self.where}: conventional segment at frame {t} declares "
                                    f"{fmt.width}x{fmt.height} at 1/{fmt.scale} size; the last picture is held")
                self._broken, self._decoder = True, None
                return None
            try:
                self._decoder = SegmentDecoder(fmt, self.width, self.height)
            except (VideoCodecError, ValueError, OSError) as exc:  # PyAV without that decoder
                self.notices.append(f"{self.where}: conventional segment at frame {t}: no decoder ({exc})")
                self._broken, self._decoder = True, None
                return None
            self._decoded_upto, self._broken = t - 1, False
            self.counts.segments += 1
        if self._decoder is None or self._broken or self._decoded_upto != t - 1:
            self._broken = True
            return None
        try:
            pictures = self._decoder.decode_packet(entry.packet)
        except VideoCodecError as exc:
            self.notices.append(f"{self.where}: conventional frame {t}: {exc}")
            pictures = []
        if len(pictures) != 1:
            self._broken = True
            return None
        self._decoded_upto = t
        self.counts.packet_bytes += len(entry.packet)
        return pictures[0]

    def wants_key(self, now: float) -> bool:
        """Whether to ask the sender for a key picture now (a picture was lost; rate-limited)."""
        if not self._broken or now - self._last_request < KEY_REQUEST_INTERVAL_S:
            return False
        self._last_request = now
        self._awaiting_item = True
        self.counts.key_requests += 1
        return True


def is_conventional(item: LayerItem) -> bool:
    return item.layer == CONVENTIONAL
