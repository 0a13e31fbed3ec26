"""Shared by the streaming tests: a receiver served in a thread, always stopped and joined."""

from __future__ import annotations

import contextlib
import threading

from codec.live import ModelStore, ReceiveOptions, Receiver

JOIN_S = 20.0
"""Longest wait (seconds) for a receiver thread: a hang fails the test instead of blocking the suite."""


@contextlib.contextmanager
def receiving(wire=None, *, udp=False, timeout=3.0, sessions=1, output=None, cache=None, view=None,
              printer=None, on_frame=None, **options):
    """A Receiver serving in a thread; yields (receiver, result dict, thread); always stopped.
    ``options``: further `ReceiveOptions` fields (header_s, max_frames, max_pending, key)."""
    rx = Receiver(ReceiveOptions("127.0.0.1", 0, udp=udp, sessions=sessions, timeout=timeout, **options),
                  ModelStore(wire, cache), output=output, view=view, printer=printer, on_frame=on_frame)
    result = {}

    def run():
        try:
            result["report"] = rx.serve()
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            result["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield rx, result, thread
    finally:
        rx.stop()
        thread.join(JOIN_S)
        assert not thread.is_alive(), "receiver thread did not stop"


def finish(result, thread):
    """The receiver's report once it has finished by itself (and had no error)."""
    thread.join(JOIN_S)
    assert not thread.is_alive(), "receiver did not finish"
    assert "error" not in result, result.get("error")
    return result["report"]


def stream_items(wire, values, fps):
    """A file-coded stream of ``values`` cut into its items: (parsed items, their bytes, the
    encoder's reconstruction); items are the header, the packets and the end marker."""
    from bitstream.stream import EndMarker, Packet, StreamHeader, StreamReader
    from codec.encoder import EncoderSettings, encode_parameters

    data, encoded, _ = encode_parameters(wire, values, EncoderSettings(), fps)
    items = [i for i in StreamReader(data) if isinstance(i, (StreamHeader, Packet, EndMarker))]
    return items, [data[i.offset : i.offset + i.size] for i in items], encoded.reconstruction



def record_tcp_bytes(monkeypatch) -> bytearray:
    """Every byte the sender writes to its TCP connections from now on (the call as a stream file,
    for `sadm decode`), passed on unchanged."""
    from bitstream.transport import TcpSink

    written = bytearray()
    original = TcpSink.write

    def write(self, data):
        written.extend(data)
        return original(self, data)

    monkeypatch.setattr(TcpSink, "write", write)
    return written
