"""Deadlines per session phase: a peer that sends a byte now and then cannot hold the receiver.

A read timeout restarts with every byte, so one byte every few seconds holds a connection for
ever. Here each phase of a connection has a deadline that only real progress moves:

    header   the stream header must be complete within ``header_s`` of connecting
    model    the model must arrive at MIN_MODEL_BYTES_PER_S or faster: each next chunk is due
             ``header_s`` + (bytes so far + one chunk) / MIN_MODEL_BYTES_PER_S after the request
    stream   a complete packet (or control message, or valid datagram) at least every ``timeout``
             seconds; partial packets do not count
    waiting  a sender whose header waits for the last session to play out: ``timeout`` seconds

The receiver sleeps until the earliest deadline (``selectors`` timeout), so waiting costs no CPU.
"""

from __future__ import annotations

from bitstream.format import MODEL_CHUNK_BYTES

MAX_PENDING = 64
"""Most connections held at once (the session, the ones waiting, and handshakes in progress). When
full, the oldest connection that has not sent a valid header is dropped for the newcomer, so junk
connections cannot lock a real sender out."""
LISTEN_BACKLOG = 128
"""Connections the kernel queues before the receiver accepts them (accepted in a loop)."""
MIN_MODEL_BYTES_PER_S = 32 * 1024
"""Slowest model transfer accepted (bytes/s): a 37 kB model gets header_s + 3 s, 16 MiB 9 minutes."""


class PhaseClock:
    """The deadline of one connection (monotonic seconds) for the phase it is in."""

    def __init__(self, header_s: float, timeout_s: float, now: float):
        self.header_s = float(header_s)
        self.timeout_s = float(timeout_s)
        self.phase = "header"
        self.started = now
        self.deadline = now + self.header_s
        self.model_bytes = 0

    def enter(self, phase: str, now: float) -> None:
        """Start ``phase`` ("header", "model", "stream" or "waiting") at ``now``."""
        self.phase, self.started, self.model_bytes = phase, now, 0
        if phase == "model":
            self.deadline = now + self.header_s + MODEL_CHUNK_BYTES / MIN_MODEL_BYTES_PER_S
        elif phase == "header":
            self.deadline = now + self.header_s
        else:
            self.deadline = now + self.timeout_s

    def progress(self, now: float, model_bytes: int | None = None) -> None:
        """Something complete arrived: a packet, a control message, a datagram (stream phase), or
        model chunks totalling ``model_bytes`` (model phase)."""
        if self.phase == "model" and model_bytes is not None and model_bytes > self.model_bytes:
            self.model_bytes = model_bytes
            self.deadline = self.started + self.header_s + (model_bytes + MODEL_CHUNK_BYTES) / MIN_MODEL_BYTES_PER_S
        elif self.phase == "stream":
            self.deadline = now + self.timeout_s

    def expired(self, now: float) -> bool:
        return now > self.deadline

    def reason(self, now: float) -> str:
        """Why the connection is dropped at its deadline (one line)."""
        if self.phase == "header":
            return f"sent no complete stream header within {self.header_s:g} s of connecting (header timeout)"
        if self.phase == "model":
            return (f"the model is too slow: {self.model_bytes} bytes in {now - self.started:.1f} s, "
                    f"{MIN_MODEL_BYTES_PER_S // 1024} kB/s needed (model timeout)")
        if self.phase == "waiting":
            return f"waited {self.timeout_s:g} s for the last session to end (timeout)"
        return f"sent no complete packet for {self.timeout_s:g} s (packet timeout)"
