"""Keyed calls (``--key``): sealed items, the keyed handshake, and what a keyed receiver lets in.

Unit tests on the sealing layer (every split, every tampered byte), then real calls on 127.0.0.1
over TCP and UDP: a keyed call works end to end and costs exactly 16 bytes more per packet;
a sender without the key, with another key, a tampered packet and a replayed datagram get
nothing through, and the receiver answers them nothing.
"""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from bitstream.format import Packet, StreamHeader, encode_model_chunks, encode_packet
from bitstream.stream import EndMarker, StreamReader
from bitstream.transport import ControlKind, encode_control, recv_control
from codec.encoder import EncoderSettings, encode_parameters
from codec.errors import SadmError
from codec.live import ClipSource, ReplayAnalyser, SendOptions, run_sender
from codec.live.keyed import sender_handshake
from codec.live.keys import AuthError, CallKey
from codec.live.sealing import TAG_BYTES, SealedControlParser, TcpOpener, TcpSealer, UdpOpener, UdpSealer
from tests.stream_helpers import finish, receiving

SOCK_S = 5.0


@pytest.fixture(scope="module")
def key():
    return CallKey.generate()


@pytest.fixture(scope="module")
def items(carphone, wire, values):
    """A 30-frame stream with its model embedded, cut into items (bytes), UDP style (every
    packet carries its frame index), plus the parsed header and the reconstruction."""
    data, encoded, header = encode_parameters(wire, values[72:102], EncoderSettings(), carphone.fps)
    parsed = [i for i in StreamReader(data) if isinstance(i, (StreamHeader, Packet, EndMarker))]
    cut = [data[i.offset : i.offset + i.size] for i in parsed]
    header = parsed[0]
    first = np.cumsum([0] + [p.n_frames for p in parsed[1:4]])
    packets = [encode_packet(p.seq, p.payload, p.n_frames, p.intra, first_frame=int(f),
                             default_frames=header.frames_per_packet, n_components=header.n_components)
               for p, f in zip(parsed[1:4], first, strict=False)]
    return {"header": cut[0], "packets": packets, "end": cut[4], "parsed": parsed, "model": wire.data,
            "reconstruction": encoded.reconstruction}


# ------------------------------------------------------------------------------------ sealing layer
def plain_items(items) -> list[bytes]:
    return ([items["header"]] + encode_model_chunks(items["model"], 4096)[:3] + items["packets"] + [items["end"]]
            + [encode_control(ControlKind.UDP_SOURCE, b"\x12\x34")])


def test_sealed_items_open_in_any_split_and_cost_exactly_the_tag(items):
    plain = plain_items(items)
    sealer = TcpSealer(os.urandom(32))
    sealed = [sealer.seal(p) for p in plain]
    assert [len(s) - len(p) for s, p in zip(sealed, plain, strict=True)] == [TAG_BYTES] * len(plain)
    assert all(p[-20:] not in s for p, s in zip(plain[1:4], sealed[1:4], strict=True))  # model bytes hidden
    stream = b"".join(sealed)
    for step in (1, 7, 64, len(stream)):
        opener = TcpOpener(sealer.key)
        out = b"".join(opener.feed(stream[i : i + step]) for i in range(0, len(stream), step))
        assert out == b"".join(plain)


def test_every_tampered_byte_and_every_reordering_fails(items):
    plain = plain_items(items)[4:7]  # the three packets
    sealer = TcpSealer(os.urandom(32))
    sealer.header = items["parsed"][0]
    sealed = [sealer.seal(p) for p in plain]
    stream = b"".join(sealed)
    whole = b"".join(plain)
    for i in range(len(stream)):
        bad = bytearray(stream)
        bad[i] ^= 0x01
        opener = TcpOpener(sealer.key)
        opener.header = items["parsed"][0]
        out = opener.feed(bytes(bad))
        assert out != whole and whole.startswith(out)  # only the genuine items before the damage
    opener = TcpOpener(sealer.key)
    opener.header = items["parsed"][0]
    assert opener.feed(sealed[1] + sealed[0]) == b"" and opener.failed  # reordered: the counter differs
    with pytest.raises(AuthError):
        opener.feed(sealed[0])  # a failed connection stays failed


def test_udp_opener_refuses_replays_tampering_and_strangers(items):
    header = items["parsed"][0]
    k = os.urandom(32)
    sealer, opener = UdpSealer(k, header), UdpOpener(k, header)
    datagrams = [sealer.seal(p) for p in items["packets"]]
    assert opener.open(datagrams[0]) == items["packets"][0]
    assert opener.open(datagrams[0]) is None  # replayed
    tampered = bytearray(datagrams[1])
    tampered[len(tampered) // 2] ^= 0x80
    assert opener.open(bytes(tampered)) is None
    assert opener.open(UdpSealer(os.urandom(32), header).seal(items["packets"][1])) is None  # another key
    assert opener.open(items["packets"][1]) is None  # in the clear
    assert opener.open(datagrams[1]) == items["packets"][1]  # the real one still gets through
    assert opener.open(b"") is None and opener.open(b"\xa5" * 40) is None


def test_layer_items_are_sealed_on_tcp_and_as_datagrams():
    """Synthetic layered stream: every item (layer items with their CRC-32) seals and opens, a layer
    payload is hidden and a tampered one fails; as a datagram a layer item seals and opens once
    (a replay is dropped), a model chunk may not be one."""
    import dataclasses
    import io

    from bitstream import APPEARANCE, LayerItem, encode_stream
    from bitstream.synthetic import example_header, talking_head_track
    from bitstream.transport import TransportError

    header = dataclasses.replace(example_header(20, frames_per_packet=5), layers=True)
    secret = b"appearance bytes of frame "
    buf = io.BytesIO()
    encode_stream(buf, header, talking_head_track(20), layers={APPEARANCE: {f: secret + bytes([f]) for f in range(20)}})
    data = buf.getvalue()
    parsed = list(StreamReader(data))
    plain = [data[i.offset : i.offset + i.size] for i in parsed if hasattr(i, "size") and i.size]
    assert sum(isinstance(i, LayerItem) for i in parsed) == 20 and b"".join(plain) == data
    sealer = TcpSealer(os.urandom(32))
    sealed = b"".join(sealer.seal(p) for p in plain)
    assert secret not in sealed and len(sealed) == len(data) + TAG_BYTES * len(plain)
    assert TcpOpener(sealer.key).feed(sealed) == data
    layer = next(i for i in parsed if isinstance(i, LayerItem))
    at = layer.offset + TAG_BYTES * parsed.index(layer) + 10  # inside the first layer item's payload
    bad = bytearray(sealed)
    bad[at] ^= 0x01
    opener = TcpOpener(sealer.key)
    assert opener.feed(bytes(bad)) == data[: layer.offset] and opener.failed
    plain_layer = data[layer.offset : layer.offset + layer.size]
    udp_key = os.urandom(32)
    datagram = UdpSealer(udp_key, header).seal(plain_layer)
    assert secret not in datagram and len(datagram) == len(plain_layer) + TAG_BYTES
    udp_opener = UdpOpener(udp_key, header)
    assert udp_opener.open(datagram) == plain_layer and udp_opener.open(datagram) is None  # replayed
    with pytest.raises(TransportError):
        UdpSealer(udp_key, header).seal(encode_model_chunks(b"model bytes")[0])


# --------------------------------------------------------------------------------------- key files
def test_keygen_writes_an_owner_only_key_and_never_overwrites(tmp_path):
    path = tmp_path / "call.key"
    run = [sys.executable, "-m", "codec.cli", "stream", "keygen", "-o", str(path)]
    done = subprocess.run(run, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert len(CallKey.load(str(path)).secret) == 32
    again = subprocess.run(run, capture_output=True, text=True, timeout=60)
    assert again.returncode != 0 and again.stderr.startswith("sadm: error:") and "exists" in again.stderr
    (tmp_path / "bad.key").write_text("hello\n")
    with pytest.raises(SadmError, match="not a sadm call key"):
        CallKey.load(str(tmp_path / "bad.key"))


# ----------------------------------------------------------------------------------------- calls
def send(wire, rx, carphone, values, n=20, **options):
    opts = SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=SOCK_S, **options)
    return run_sender(wire, ClipSource.from_frames(carphone.frames[72 : 72 + n], carphone.fps), opts,
                      analyser=ReplayAnalyser(values[72 : 72 + n]))


@pytest.mark.parametrize("udp", [False, True])
def test_a_keyed_call_works_end_to_end_and_costs_16_bytes_per_packet(wire, carphone, values, key, udp):
    with receiving(wire, udp=udp) as (rx, result, thread):
        plain = send(wire, rx, carphone, values, udp=udp)
        report = finish(result, thread)
    with receiving(wire, udp=udp, key=key) as (rx, result, thread):
        sealed = send(wire, rx, carphone, values, udp=udp, key=key)
        keyed = finish(result, thread)
    a, b = report.sessions[0], keyed.sessions[0]
    assert b.completed and b.received.all() and sealed.receiver_frames == 20
    np.testing.assert_array_equal(b.values, a.values)  # the same frames, bit for bit
    packets = b.figures["packets"]
    assert packets == a.figures["packets"] > 0
    assert b.figures["packet_bytes"] - a.figures["packet_bytes"] == TAG_BYTES * packets
    assert sealed.figures["packet_bytes"] - plain.figures["packet_bytes"] == TAG_BYTES * packets


def test_the_model_travels_sealed_to_a_receiver_without_it(wire, carphone, values, key):
    with receiving(None, key=key) as (rx, result, thread):
        sent = send(wire, rx, carphone, values, key=key)
        report = finish(result, thread)
    s = report.sessions[0]
    assert sent.model_needed and s.model_bytes > len(wire.data) and s.completed and sent.receiver_frames == 20


def silent_close(sock: socket.socket) -> bool:
    """True when the peer closes without sending a single byte."""
    sock.settimeout(SOCK_S)
    try:
        return sock.recv(4096) == b""
    except ConnectionResetError:
        return True


@pytest.mark.parametrize("udp", [False, True])
def test_senders_without_the_key_get_nothing_through_and_no_answer(wire, carphone, values, items, key, udp):
    with receiving(wire, udp=udp, key=key, sessions=1) as (rx, result, thread):
        with pytest.raises(SadmError) as unkeyed:
            send(wire, rx, carphone, values, udp=udp)
        assert "\n" not in str(unkeyed.value) and "--key" in str(unkeyed.value)
        with pytest.raises(SadmError, match="does not hold this key") as other:
            send(wire, rx, carphone, values, udp=udp, key=CallKey.generate())
        assert "\n" not in str(other.value)
        with socket.create_connection(("127.0.0.1", rx.address[1]), timeout=SOCK_S) as raw:
            raw.sendall(items["header"] + b"".join(items["packets"]) + items["end"])  # a stream in the clear
            assert silent_close(raw)
        with socket.create_connection(("127.0.0.1", rx.address[1]), timeout=SOCK_S) as raw:
            raw.sendall(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())
            assert silent_close(raw)
        sent = send(wire, rx, carphone, values, udp=udp, key=key)  # the real sender is still served
        report = finish(result, thread)
    assert sent.receiver_frames == 20 and len(report.sessions) == 1
    assert rx.unauthenticated >= 3


def keyed_client(rx, key, header_bytes):
    """A hand-made keyed sender: hello, sealed header; returns (socket, keys, sealer, control parser)."""
    sock = socket.create_connection(("127.0.0.1", rx.address[1]), timeout=SOCK_S)
    keys = sender_handshake(sock, key, SOCK_S, "receiver")
    sealer = TcpSealer(keys.sender_tcp)
    control = SealedControlParser(keys.receiver_tcp)
    sock.sendall(sealer.seal(header_bytes))
    assert recv_control(sock, control, SOCK_S, "receiver").kind == ControlKind.HAVE_MODEL
    return sock, keys, sealer, control


def test_a_tampered_packet_ends_the_connection_and_is_never_decoded(wire, items, key):
    with receiving(wire, key=key) as (rx, result, thread):
        sock, _, sealer, _ = keyed_client(rx, key, items["header"])
        with sock:
            first, second = (sealer.seal(p) for p in items["packets"][:2])
            bad = bytearray(second)
            bad[8] ^= 0x04  # one payload bit
            sock.sendall(first + bytes(bad))
            assert silent_close(sock)
        rx.stop()
        thread.join(SOCK_S)
    s = result["report"].sessions[0]
    assert len(s.values) == 10 and s.received.all() and "authenticate" in s.reason
    np.testing.assert_array_equal(s.values, items["reconstruction"][:10])


def test_a_replayed_or_forged_datagram_gets_nothing_through(wire, items, key):
    header = items["parsed"][0]
    with receiving(wire, udp=True, key=key) as (rx, result, thread), \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        sock, keys, sealer, control = keyed_client(rx, key, items["header"])
        with sock:
            udp.bind(("127.0.0.1", 0))
            sock.sendall(sealer.seal(encode_control(ControlKind.UDP_SOURCE, udp.getsockname()[1].to_bytes(2, "big"))))
            time.sleep(0.1)
            target = ("127.0.0.1", rx.address[1])
            datagrams = [UdpSealer(keys.sender_udp, header).seal(p) for p in items["packets"]]
            forged = UdpSealer(os.urandom(32), header).seal(items["packets"][1])
            for d in (datagrams[0], datagrams[0], forged, items["packets"][1], datagrams[0]):
                udp.sendto(d, target)  # packet 0, its replays, a forgery and a packet in the clear
            time.sleep(0.2)
            sock.sendall(sealer.seal(encode_control(ControlKind.END, items["end"])))
            bye = recv_control(sock, control, SOCK_S, "receiver")
        report = finish(result, thread)
    s = report.sessions[0]
    assert bye.kind == ControlKind.BYE and s.figures["packets"] == 1 and int(s.received.sum()) == 10
    assert rx.unauthenticated >= 4


def test_a_keyed_sender_to_a_receiver_without_a_key_is_told_in_one_line(wire, carphone, values, key):
    with receiving(wire) as (rx, result, thread):
        with pytest.raises(SadmError, match="has no key") as err:
            send(wire, rx, carphone, values, key=key)
        assert "\n" not in str(err.value)


def test_a_missing_or_bad_key_file_is_one_line_on_both_commands(carphone, tmp_path, capsys):
    from codec.cli.main import main

    (tmp_path / "bad.key").write_text("not a key\n")
    for key in ("missing.key", "bad.key"):
        for command in (["send", carphone.path, "-m", carphone.model_path, "--to", "127.0.0.1:9"],
                        ["receive", "--listen", "127.0.0.1:0"]):
            assert main(["stream", *command, "--key", str(tmp_path / key)]) != 0
            err = capsys.readouterr().err
            assert err.startswith("sadm: error: --key") and err.count("\n") == 1 and "keygen" in err
