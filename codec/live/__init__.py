"""Live streaming: a sender that tracks, codes and sends frame by frame, and a receiver that decodes
and renders packets as they arrive (``sadm stream send`` / ``sadm stream receive``).

Sender, per frame: capture (paced at the clip's frame rate with ``realtime``) -> landmarks
(`LandmarkTracker`, one frame at a time) -> (pose, b_s) -> closed-loop DPCM -> group of up to
``frames_per_packet`` frames -> range coding -> one packet (its capture timestamp is the group's
first frame's), the last three by `bitstream.packetiser.Packetiser`, which ``sadm encode`` runs
too: the frames, symbols and packets are exactly those of ``sadm encode`` on the same frames; only
the timestamps differ.

Over UDP the sender puts an intra frame at the start of every packet (`UDP_INTRA_FRAMES`) and the
first-frame index in every packet, so a lost datagram costs only its own frames; over TCP nothing
is lost and the intra period stays one second. Capture timestamps are wall-clock microseconds
modulo 2**35 (`TIMESTAMP_MODULUS_US`).

Receiver: one thread, one ``selectors`` loop over the listening socket, the connections, the UDP
socket and a wake-up socket; it sleeps in the kernel until a socket is readable or the next frame is
due, so waiting costs no CPU. Connections may be pending (before their stream header) in numbers
(up to `MAX_PENDING`; when full, the oldest without a valid header makes room); the first to send a
valid header becomes the session. A second sender whose
header arrives while that session is active is REFUSED with a BUSY message and disconnected (not
queued: a live call has one far end, and a queued sender would only stream into a buffer); once the
active sender has sent its end marker, a new header waits until the last frames have played out.
Garbage, an absurd length field, a disconnect mid-packet, a missed deadline of its phase (header,
model, packets: `codec.live.deadlines`), bytes that do not authenticate (``--key``:
`codec.live.sealing`) or a model that does not match the stream end that connection only; the
receiver keeps listening,
and its output keeps the frames written so far (every session's frames, appended in order). It
stops after ``sessions`` sessions that reached their end marker, on `Receiver.stop`, or on Ctrl-C
(SIGTERM, SIGHUP: `codec.live.signals`), and in every case shows the frames already received and
leaves the output a complete file. What a session may conceal and give is bounded
(`codec.live.budget`).

Playout: frames are placed by index; a frame that never arrives (lost packet, or an inter packet
that cannot be decoded before the next intra frame) is concealed by holding the last parameters, so
every coded frame gives exactly one output frame. Packets with a capture timestamp (a realtime
sender) are played out at the rate they were captured: frame k of a packet is due k / fps after the
packet arrived, so every frame waits the same (n - 1) / fps "grouping delay" (the time the sender
waited for the group's last frame) plus the processing and transport time. Without timestamps
(``--fast``) frames are shown as soon as they are decoded.

Both ends use the WIRE model (`codec.wire.WireModel`), so they render identical frames.
"""

from bitstream.packetiser import TIMESTAMP_MODULUS_US
from codec.live.analyser import FrameAnalyser, ReplayAnalyser
from codec.live.clock import unwrap_timestamp
from codec.live.deadlines import MAX_PENDING
from codec.live.figures import FigurePrinter, LiveFigures, format_figures
from codec.live.model_store import ModelStore
from codec.live.output import OutputSink
from codec.live.playout import Playout
from codec.live.receiver import Receiver
from codec.live.report import ReceiveReport, SessionReport
from codec.live.sender import (
    UDP_INTRA_FRAMES,
    SendOptions,
    SendReport,
    default_intra_period,
    run_sender,
    sender_record,
    sender_text,
)
from codec.live.session import ReceiveOptions
from codec.live.source import CameraSource, ClipSource

__all__ = [
    "MAX_PENDING", "TIMESTAMP_MODULUS_US", "UDP_INTRA_FRAMES", "CameraSource", "ClipSource",
    "FigurePrinter", "FrameAnalyser", "LiveFigures", "ModelStore", "OutputSink", "Playout",
    "ReceiveOptions", "ReceiveReport", "Receiver", "ReplayAnalyser", "SendOptions", "SendReport", "SessionReport",
    "default_intra_period", "format_figures", "run_sender", "sender_record", "sender_text", "unwrap_timestamp",
]
