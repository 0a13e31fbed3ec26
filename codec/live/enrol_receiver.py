"""The receiver's side of enrolment (issue 16 part 3): the pictures a sender with no model yet sends
while it records and trains, the model's parts as they come, and what to say meanwhile.

`Enrolment` is fed the enrolment messages (`codec.live.enrol_wire`) of the connection that began
with ENROL; `codec.live.receiver.Receiver` shows its pictures in order (``queue``: due time, frame
index, picture) and, once the stream header follows ENROL_DONE, hands it to the session, whose
frames then continue its frame count (the call is one session: one frame count, one output).
Pictures are shown ``(frames_per_packet - 1) / fps`` after they arrive when the sender paces in
real time: the model's frames wait that long for their packet (the grouping delay), so the switch
from pictures to the model neither pauses nor jumps.
"""

from __future__ import annotations

import collections
import time

import numpy as np

from bitstream.errors import BitstreamError
from bitstream.transport import TransportError
from codec.errors import SadmError
from codec.live.enrol_wire import (
    MAX_ENROL_FRAMES,
    MAX_PICTURE_BYTES,
    EnrolStart,
    parse_offer,
    parse_part,
    parse_picture,
)
from codec.wire import WireModel

MAX_QUEUED_BYTES = 256 * 1024 * 1024
"""Most bytes of decoded pictures waiting to be shown (a paced sender keeps about a packet's worth;
one sending far faster than it could have captured is dropped instead of filling memory)."""


class Enrolment:
    """One enrolment in progress (see the module docstring). Bad messages raise TransportError;
    a picture the decoder cannot make holds the last one (and says so in ``events``)."""

    def __init__(self, peer: str, start: EnrolStart, now: float):
        self.peer, self.start, self.started = peer, start, now
        self.delay = (start.frames_per_packet - 1) / float(start.fps) if start.paced else 0.0
        self.queue: collections.deque[tuple[float, int, np.ndarray]] = collections.deque()
        self.frames = 0  # pictures received
        self.shown = 0
        self.picture_bytes = 0
        self.wire_bytes = 0  # every enrolment message's bytes (framing included)
        self.events: list[str] = []
        self.status = "recording"
        self._pieces = bytearray()
        self._decoder = None
        self._last: np.ndarray | None = None
        self._last_due = 0.0
        self.model_size: int | None = None
        self.fingerprint: bytes | None = None
        self._model = bytearray()
        self.model_started: float | None = None
        self.model_s = 0.0
        self.wire: WireModel | None = None
        self.done_at: float | None = None
        self.next_tick = now + 1.0
        self.pictures_during_model = 0  # pictures that arrived between the model's offer and its last part
        self.last_shown_at: float | None = None  # monotonic time the last picture was shown
        self.gaps = [0, 0.0, 0.0]  # intervals between pictures shown: count, sum, max (seconds)
        self.switch_gap_s: float | None = None  # last picture shown -> the model's first frame shown

    def shown_now(self, now: float) -> None:
        """A picture was shown at ``now`` (for the intervals the report gives)."""
        if self.last_shown_at is not None:
            gap = now - self.last_shown_at
            self.gaps = [self.gaps[0] + 1, self.gaps[1] + gap, max(self.gaps[2], gap)]
        self.last_shown_at = now
        self.shown += 1

    def first_model_frame(self, now: float) -> None:
        if self.switch_gap_s is None and self.last_shown_at is not None:
            self.switch_gap_s = now - self.last_shown_at

    # ------------------------------------------------------------------------------ messages
    def picture(self, body: bytes, now: float) -> None:
        """An ENROL_PICTURE message: a piece of frame ``frames``'s picture; the last piece queues it."""
        index, last, piece = parse_picture(body)
        if index != self.frames:
            raise TransportError(f"enrolment picture for frame {index}, expected frame {self.frames}")
        self._pieces += piece
        if len(self._pieces) > MAX_PICTURE_BYTES:
            raise TransportError(f"enrolment picture of more than {MAX_PICTURE_BYTES} bytes")
        if not last:
            return
        entry, self._pieces = bytes(self._pieces), bytearray()
        self.picture_bytes += len(entry)
        picture = self._decode(index, entry)
        if picture is None:
            picture = self._last if self._last is not None else np.full((self.start.height, self.start.width, 3), 128,
                                                                         np.uint8)
        self._last = picture
        due = max(now + self.delay, self._last_due)
        self._last_due = due
        if (len(self.queue) + 1) * picture.nbytes > MAX_QUEUED_BYTES:
            raise TransportError(f"enrolment pictures come far faster than they are shown ({len(self.queue)} waiting)")
        self.queue.append((due, index, picture))
        self.frames += 1
        self.pictures_during_model += self.model_size is not None and self.wire is None
        if self.frames > MAX_ENROL_FRAMES:
            raise TransportError(f"more than {MAX_ENROL_FRAMES} enrolment pictures")

    def _decode(self, index: int, entry: bytes) -> np.ndarray | None:
        from codec.conventional.layer import declares_stream_size, parse_entry
        from codec.conventional.video import SegmentDecoder, VideoCodecError

        try:
            parsed = parse_entry(entry, f"{self.peer}: enrolment frame {index}")
        except BitstreamError as exc:
            raise TransportError(str(exc)) from None
        if parsed.starts is not None:
            if not declares_stream_size(parsed.starts, self.start.width, self.start.height):
                raise TransportError(f"enrolment pictures declare {parsed.starts.width}x{parsed.starts.height}, "
                                     f"not the {self.start.width}x{self.start.height} announced")
            try:
                self._decoder = SegmentDecoder(parsed.starts, self.start.width, self.start.height)
            except (VideoCodecError, ValueError, OSError) as exc:
                raise TransportError(f"no decoder for the enrolment pictures ({exc})") from None
        if self._decoder is None:
            raise TransportError("the first enrolment picture starts no segment")
        try:
            pictures = self._decoder.decode_packet(parsed.packet)
        except VideoCodecError as exc:
            self.events.append(f"enrolment frame {index}: {exc}; the last picture held")
            return None
        return pictures[0] if len(pictures) == 1 else None

    def offer(self, body: bytes, now: float) -> None:
        if self.model_size is not None:
            raise TransportError("a second MODEL_OFFER")
        self.model_size, self.fingerprint = parse_offer(body)
        self.model_started = now
        self.status = "sending the model"

    def part(self, body: bytes, now: float) -> WireModel | None:
        """A MODEL_PART: the model once its last part is in (checked against the offer), else None."""
        if self.model_size is None or self.wire is not None:
            raise TransportError("MODEL_PART outside a model transfer")
        offset, data = parse_part(body)
        if offset != len(self._model) or offset + len(data) > self.model_size:
            raise TransportError(f"MODEL_PART at {offset} (+{len(data)} bytes), expected {len(self._model)} "
                                 f"of {self.model_size}")
        self._model += data
        if len(self._model) < self.model_size:
            return None
        try:
            wire = WireModel.from_bytes(bytes(self._model), f"model from {self.peer}")
        except SadmError as exc:
            raise TransportError(f"the model sent is unusable: {exc}") from None
        if wire.fingerprint != self.fingerprint:
            raise TransportError("the model sent does not match its offer (fingerprint differs)")
        self.wire, self._model = wire, bytearray()
        self.model_s = now - self.model_started
        self.status = "model received"
        return wire

    # ------------------------------------------------------------------------------ saying so
    @property
    def model_fraction(self) -> float:
        if self.model_size is None:
            return 0.0
        return 1.0 if self.wire is not None else len(self._model) / self.model_size

    def progress(self) -> str:
        """One line: what enrolment is at (the receiver's status line and live view)."""
        if self.model_size is None:
            return f"enrolling: {self.status} ({self.frames} pictures shown, no model yet)"
        return (f"enrolling: model {100 * self.model_fraction:.0f} % received ({self.frames} pictures "
                f"shown, the model's {self.model_size} bytes)")

    def figures(self, now: float) -> dict:
        seconds = max(now - self.started, 1e-9)
        return {"type": "enrolment", "side": "recv", "frames": self.shown, "fps": float(self.start.fps),
                "enrolment": self.progress(), "model_percent": round(100 * self.model_fraction, 1),
                "kbps_wire": 8 * self.wire_bytes / seconds / 1000, "t": seconds}

    def summary(self) -> dict:
        """What the session report says about enrolment."""
        seconds = (self.done_at or time.monotonic()) - self.started
        return {"frames": self.frames, "picture_bytes": self.picture_bytes, "wire_bytes": self.wire_bytes,
                "seconds": seconds, "kbps": 8 * self.wire_bytes / max(seconds, 1e-9) / 1000,
                "model_bytes": self.model_size or 0, "model_s": self.model_s,
                "pictures_during_model": self.pictures_during_model,
                "interval_mean_ms": 1000 * self.gaps[1] / max(self.gaps[0], 1), "interval_max_ms": 1000 * self.gaps[2],
                "switch_gap_ms": None if self.switch_gap_s is None else 1000 * self.switch_gap_s,
                "fingerprint": None if self.fingerprint is None else self.fingerprint.hex(), "events": self.events[:20]}
