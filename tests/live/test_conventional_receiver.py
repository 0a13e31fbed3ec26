"""When the live receiver knows a frame's conventional-layer status (`ConventionalReceiver.resolved`):
a packet with no item ahead of it, where none is due, is the model's at once (no grace wait)."""

from bitstream.items import LayerItem
from bitstream.layout import CONVENTIONAL
from codec.conventional.layer import framed_entry
from codec.live.conventional import ConventionalReceiver


def item(key: int, frames: range, seq: int = 0) -> LayerItem:
    """A layer item keyed ``key`` with an (undecodable, never decoded here) entry for each of ``frames``."""
    payload = b"".join(framed_entry(t - key, None, 1, b"\x00") for t in frames)
    return LayerItem(CONVENTIONAL, key, seq, payload)


def test_a_packet_with_no_item_due_is_resolved_on_arrival():
    rx = ConventionalReceiver(176, 144)
    assert not rx.resolved(0)
    rx.packet(0, 10)
    assert all(rx.resolved(t) for t in range(10))
    assert not rx.resolved(10)  # its packet has not come


def test_an_item_that_came_first_resolves_its_packet_with_its_entries():
    rx = ConventionalReceiver(176, 144)
    rx.packet(0, 10)
    rx.item(item(10, range(18, 20)))  # ahead of its packet, as the live sender writes it
    assert rx.resolved(18) and rx.resolved(19)
    rx.packet(10, 10)
    assert all(rx.resolved(t) for t in range(10, 20))


def test_after_a_conventional_last_frame_the_next_packet_waits_for_its_item():
    """The sender always sends an item (possibly empty) for the packet after a conventional one:
    until it comes (or is given up on), the next packet's frames are not resolved."""
    rx = ConventionalReceiver(176, 144)
    rx.item(item(10, range(18, 20)))
    rx.packet(10, 10)
    rx.packet(20, 10)
    assert not any(rx.resolved(t) for t in range(20, 30))
    rx.item(item(20, range(0), seq=1))  # the empty item: the model draws 20:30
    assert all(rx.resolved(t) for t in range(20, 30))


def test_after_a_key_request_the_next_packet_waits_for_an_item():
    rx = ConventionalReceiver(176, 144)
    rx.packet(0, 10)
    rx._broken = True  # a picture was lost (what `picture` sets)
    assert rx.wants_key(now=100.0)
    rx.packet(10, 10)
    assert not rx.resolved(10)
    rx.item(item(10, range(0)))
    assert rx.resolved(10)
    rx.packet(20, 10)
    assert rx.resolved(20)  # the request was answered: nothing more is due


def test_the_sender_sends_a_packets_items_before_the_packet():
    from codec.live.sender import _HeldSink

    class Sink:
        def __init__(self):
            self.sent = []

        def write(self, data):
            self.sent.append(bytes(data))
            return len(data)

    sink = Sink()
    held = _HeldSink(sink)
    held.hold()
    held.write(b"packet 0")
    held.ahead()
    held.write(b"item 0")
    held.behind()
    held.release()
    held.write(b"after")
    assert sink.sent == [b"item 0", b"packet 0", b"after"]
