"""Live calls with the appearance layer (issue 16 part 3, issue 15 items 2-4): carphone's held-out
frames 72:120 streamed on 127.0.0.1 with the model trained on 0:72. Over TCP the receiver's state
is the sender's after every frame and its frames are what `sadm decode` makes of the same bytes;
over UDP a loss stops the layer, a reset brings both ends to the same state again; under --rate
the call meets its target."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from codec.appearance.coding import AppearanceEncoder, AppearanceSettings, code_appearance
from codec.live import ClipSource, ReplayAnalyser, SendOptions, run_sender
from codec.live.keys import CallKey
from tests.stream_helpers import finish, receiving, record_tcp_bytes

HELD_OUT = slice(72, 120)


def _call(wire, frames, values, found, fps, *, udp=False, realtime=False, key=None, drop=0.0, seed=0,
          rate=None, conventional="vp9", timeout=10.0, output=None, budget_ms=None):
    shown: dict[int, np.ndarray] = {}
    with receiving(wire, udp=udp, key=key, timeout=timeout, record_appearance=True, output=output,
                   on_frame=lambda i, f, r: shown.__setitem__(i, f)) as (rx, result, thread):
        options = SendOptions("127.0.0.1", rx.address[1], udp=udp, realtime=realtime, timeout=timeout, key=key,
                              conventional=conventional, conventional_fit_budget_ms=None, appearance=True,
                              rate_kbps=rate, appearance_record=True, drop=drop, seed=seed,
                              appearance_budget_ms=budget_ms)
        sent = run_sender(wire, ClipSource.from_frames(frames, fps), options, analyser=ReplayAnalyser(values, found))
        session = finish(result, thread).sessions[0]
    return sent, session, shown


def test_the_live_coder_packet_by_packet_gives_the_file_items(carphone, wire, values):
    """One walk for both paths: items taken per packet as a live sender takes them are the
    file's `code_appearance` items, byte for byte."""
    frames, v, found = carphone.frames[HELD_OUT], values[HELD_OUT], carphone.tracked.found[HELD_OUT]
    settings = AppearanceSettings(lam=400.0)
    items, report = code_appearance(wire.model, frames, v, found, settings, 10)
    coder = AppearanceEncoder(wire.model, settings)
    live = {}
    for t in range(len(v)):
        coder.frame(t, frames[t], v[t], bool(found[t]))
        if t % 10 == 9 or t == len(v) - 1:
            key = t - t % 10
            payload = coder.item(key, 10)
            if payload is not None:
                live[key] = payload
    assert items and live == items and report.counts().get("innovation", 0) > 0


@pytest.mark.parametrize("keyed", [False, True])
def test_tcp_call_learns_with_the_same_state_at_both_ends_and_decodes_as_a_file(carphone, wire, values, keyed,
                                                                                monkeypatch, tmp_path):
    from codec.decoder import decode_bytes, iter_frames
    from codec.live import OutputSink
    from codec.video import read_video

    written = record_tcp_bytes(monkeypatch)
    key = CallKey.generate() if keyed else None
    frames = carphone.frames[HELD_OUT]
    output = OutputSink(str(tmp_path / "call.y4m"))
    sent, session, shown = _call(wire, frames, values[HELD_OUT], carphone.tracked.found[HELD_OUT], carphone.fps,
                                 key=key, output=output)
    output.close()
    n = len(frames)
    assert sorted(shown) == list(range(n))
    a, r = sent.appearance, session.appearance
    assert a.counts.innovations > 0 and r.counts.updates == a.coder.updates > 0 and r.counts.stops == 0
    assert [r.digests[t] for t in range(n)] == a.coder.report.digests  # the same state after every frame
    for t in range(n):  # the sender's closed-loop render is what the receiver shows
        v = session.values[t]
        np.testing.assert_array_equal(shown[t], wire.model.render(v[:4], v[4:], texture_vector=a.textures[t]))
    if keyed:
        return  # sealed bytes are not a file
    clip = decode_bytes(bytes(written), None, wire=wire)  # what `sadm decode` makes of the call's bytes
    assert clip.has_appearance
    notices: list[str] = []
    received = read_video(str(tmp_path / "call.y4m")).frames  # the receiver's -o
    assert len(received) == n
    for t, frame in enumerate(iter_frames(clip, notices=notices)):
        np.testing.assert_array_equal(frame, received[t])
    assert not notices


def test_without_the_layer_the_model_draws_sadm(carphone, wire, values):
    """Sanity of the comparison above: the learned texture is not SADM's own render."""
    frames = carphone.frames[HELD_OUT]
    sent, session, shown = _call(wire, frames, values[HELD_OUT], carphone.tracked.found[HELD_OUT], carphone.fps)
    v = session.values[-1]
    assert not np.array_equal(shown[len(frames) - 1], wire.model.render(v[:4], v[4:], None))


@pytest.mark.parametrize(("drop", "seed", "keyed"), [(0.05, 6, False), (0.2, 3, False), (0.05, 6, True)])
def test_udp_loss_stops_the_layer_and_a_reset_brings_both_ends_to_the_same_state(carphone, wire, values, drop,
                                                                                 seed, keyed):
    """Carphone 72:120 played forth and back (96 frames); a loss stops the receiver's layer (SADM's
    face), it asks for a reset, and from the reset on both ends hold the same state and the
    receiver shows the sender's closed-loop frames."""
    idx = np.r_[np.arange(72, 120), np.arange(119, 71, -1)]
    # Paced at 5 frames/s with the layer kept to 100 ms a frame (about 0.1 s a decision here, more
    # on a loaded machine, where it then decides fewer frames): the sender keeps its pace, so the
    # receiver, a thread of the same process, plays the frames while the call goes on and can ask
    # for its reset (after the end marker it no longer asks).
    sent, session, shown = _call(wire, carphone.frames[idx], values[idx], carphone.tracked.found[idx], Fraction(5),
                                 udp=True, realtime=True, drop=drop, seed=seed, budget_ms=100.0,
                                 key=CallKey.generate() if keyed else None)
    n = len(idx)
    assert sorted(shown) == list(range(n))
    a, r = sent.appearance, session.appearance
    assert sent.figures["lost_packets"] + sent.layer_datagrams_dropped > 0
    assert r.counts.stops >= 1 and r.counts.reset_requests >= 1 and a.counts.resets >= 1 and r.counts.resets >= 1
    assert a.counts.resets <= r.counts.reset_requests <= 4 * r.counts.stops + 4  # requests are rate-limited
    last = max(t for t in range(n) if a.epochs[t] == a.coder.epoch and (t == 0 or a.epochs[t - 1] != a.coder.epoch))
    good = [t for t in range(last, n) if t in r.digests and r.epochs[t] == a.epochs[t]]
    assert len(good) >= (n - last) // 2 and last < n - 10
    for t in good:
        assert r.digests[t] == a.coder.report.digests[t], t
        v = session.values[t]
        np.testing.assert_array_equal(shown[t], wire.model.render(v[:4], v[4:], texture_vector=a.textures[t]))
    for t in range(n):  # every frame the receiver drew from a state is the sender's at that frame
        if t in r.digests:
            assert r.epochs[t] == a.epochs[t] and r.digests[t] == a.coder.report.digests[t], t


@pytest.mark.parametrize("target", [4.0, 8.0])
def test_rate_control_meets_the_target_over_a_call(carphone, wire, values, target):
    """--rate 4 and 8 over 240 frames (carphone 72:120 forth and back): everything the call sends
    per frame (packets, layer items, their framing) within +-10 % of the target, with the layer
    spending (with lambda told only per packet, --rate 8 spent 9.56 kbit/s)."""
    idx = np.r_[np.arange(72, 120), np.arange(119, 71, -1)]
    idx = np.r_[idx, idx, idx][:240]
    sent, session, _ = _call(wire, carphone.frames[idx], values[idx], carphone.tracked.found[idx], carphone.fps,
                             rate=target)
    f = sent.figures
    kbps = 8 * (f["packet_bytes"] + f.get("layer_bytes", 0)) * float(carphone.fps) / 1000 / sent.frames
    assert abs(kbps - target) <= 0.1 * target, kbps
    assert sent.appearance.counts.item_bytes > 0.5 * f.get("layer_bytes", 0) > 0
    assert session.appearance.counts.stops == 0


def test_rate_control_raises_lambda_within_a_packet_as_the_frames_spend():
    """Lambda follows each frame's update bytes before the packet closes, and the packet's real
    bytes replace the estimates when it does."""
    from codec.live.appearance import RateController

    rate = RateController(4.0, 30.0)
    start = rate.lam
    rate.frame(0)
    assert rate.lam < start  # a frame with no update: credit
    rate.frame(400)
    spent = rate.lam
    assert spent > start  # a 400-byte innovation: over the budget at once
    rate.packet(2, 420, 20)
    told_once = RateController(4.0, 30.0)
    told_once.packet(2, 420, 20)
    assert rate.pending_frames == 0 and rate.lam == told_once.lam  # the estimates are gone
    assert rate.base_bits_per_frame == 80.0  # the parameters' 20 bytes over 2 frames, for the next estimates


def test_the_command_line_refuses_a_bad_rate(capsys):
    from codec.cli.main import main

    with pytest.raises(SystemExit) as stop:
        main(["stream", "send", "x.mp4", "--to", "127.0.0.1:9", "--rate", "fast"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and "--rate" in err[-1] and "Traceback" not in "".join(err)


# ------------------------------------------------------------------------------ bad input, no sockets
@pytest.fixture(scope="module")
def coded(carphone, wire, values):
    """The sender's side over carphone 72:102 in packets of 10 (UDP: an item for every packet),
    restarted at frame 20: the items, the sender's digests and epochs per frame."""
    from bitstream.accounting import PacketStats
    from codec.live.appearance import AppearanceSender

    sender = AppearanceSender(wire.model, AppearanceSettings(lam=400.0), every_packet=True, fps=30.0, digests=True)
    items = []
    for t in range(30):
        if t == 20:
            sender.request_reset(0)
        sender.frame(t, carphone.frames[72 + t], values[72 + t], True)
        if t % 10 == 9:
            stats = PacketStats(seq=t // 10, first_frame=t - 9, n_frames=10, packet_bytes=0, payload_bytes=0)
            items += sender.items([stats])
    return items, sender.coder.report.digests, sender.epochs


def _receive(wire, values, items, *, skip=(), replace=None):
    """Feed the items (all but ``skip`` keys; ``replace`` key -> payload) and packets to a UDP
    receiver; returns (receiver, textures by frame, the epoch each reset request named by frame)."""
    from bitstream.format import LayerItem
    from codec.live.appearance import AppearanceReceiver

    r = AppearanceReceiver(wire.model, every_packet=True, digests=True)
    sequence = [key for key, _ in items]
    payloads = dict(items)
    textures, requests = {}, {}
    for key in sequence:
        if key not in skip:
            payload = (replace or {}).get(key, payloads[key])
            r.item(LayerItem(layer=1, frame=key, seq=0, payload=payload))
        r.packet(key, 10)
    for t in range(30):
        textures[t] = r.texture(t, values[72 + t], True)
        epoch = r.wants_reset(float(t))  # one frame a second: every stopped frame may ask
        if epoch is not None:
            requests[t] = epoch
    return r, textures, requests


@pytest.mark.parametrize("case", ["lost", "garbage", "out of order", "version"])
def test_a_bad_item_stops_the_layer_once_draws_sadm_and_the_reset_restores_the_senders_state(wire, values, coded,
                                                                                             case):
    items, digests, epochs = coded
    assert epochs[19] == 0 and epochs[20] == 1
    from bitstream.varint import encode_varint
    from codec.appearance.coding import split_group, split_setup
    from codec.appearance.wire import UpdateBytes

    key, payload = items[1]
    kwargs = {"lost": {"skip": {10}}, "garbage": {"replace": {10: b"\x05\xff\xff\xff"}}}.get(case, {})
    if case == "out of order":  # packet 0's updates again in packet 10's place (a replayed item)
        kwargs = {"replace": {10: split_setup(items[0][1], "test")[1]}}
    elif case == "version":  # packet 10's updates claim versions the state does not hold
        forged = bytearray()
        for t, body in sorted(split_group(payload, key, "test").items()):
            u = UpdateBytes.decode(body, "test")
            body = UpdateBytes(u.version + 7, u.width, u.correction, u.innovation).encode()
            forged += encode_varint(t - key, 2) + encode_varint(len(body), 3) + body
        kwargs = {"replace": {10: bytes(forged)}}
    r, textures, requests = _receive(wire, values, items, **kwargs)
    assert r.counts.stops == 1 and len([n for n in r.notices if "stopped" in n]) == 1  # one line, once
    stopped = [t for t in range(20) if textures[t] is None]
    assert stopped and stopped[-1] == 19 and 10 <= stopped[0] <= 19  # SADM's face from the bad item on
    assert requests == {t: 0 for t in stopped}  # it asks for a new state, naming the epoch it holds
    assert r.counts.resets == 1  # the sender's reset at frame 20 (sent before the request: a spurious one)
    for t in range(20, 30):  # from the reset on, the sender's state again: no drift
        assert textures[t] is not None and r.digests[t] == digests[t], t
    for t in range(stopped[0]):
        assert r.digests[t] == digests[t]


def test_an_enrolled_call_learns_from_the_enrolled_model(carphone):
    """No -m: after enrolment (2 s of carphone) the layer starts from the model just trained, and
    both ends hold the same learned state after every frame."""
    from codec.live.enrol_sender import EnrolOptions, run_enrolled

    with receiving(None, timeout=10.0, record_appearance=True) as (rx, result, thread):
        options = SendOptions("127.0.0.1", rx.address[1], realtime=False, timeout=10.0, conventional="vp9",
                              conventional_fit_budget_ms=None, appearance=True, appearance_record=True)
        sent = run_enrolled(ClipSource.from_frames(carphone.frames, carphone.fps), options,
                            EnrolOptions(seconds=2.0))
        session = finish(result, thread).sessions[0]
    a, r = sent.appearance, session.appearance
    assert session.enrolment is not None and sent.frames == len(carphone.frames) - sent.enrolment.frames > 0
    assert r is not None and r.counts.updates == a.coder.updates > 0 and r.counts.stops == 0
    assert [r.digests[t] for t in range(sent.frames)] == a.coder.report.digests


def test_sadm_stream_send_appearance_and_rate_on_the_command_line(carphone, wire, tmp_path, capsys):
    """The command line with its own tracker: --appearance and --rate run the layer, the closing
    report says what it sent; the receiver applies every update."""
    from codec.cli.main import main
    from codec.video import write_video

    write_video(tmp_path / "clip.y4m", list(carphone.frames[72:102]), 30)
    for extra in (["--appearance"], ["--rate", "6"]):
        with receiving(wire) as (rx, result, thread):
            code = main(["stream", "send", str(tmp_path / "clip.y4m"), "-m", carphone.model_path, "--to",
                         f"127.0.0.1:{rx.address[1]}", "--fast", *extra])
            session = finish(result, thread).sessions[0]
        out = capsys.readouterr().out
        assert code == 0 and "appearance layer:" in out and session.figures["frames"] == 30, out
        assert session.appearance is not None and session.appearance.counts.updates > 0
        assert session.appearance.counts.stops == 0
        assert ("rate control:" in out) == (extra[0] == "--rate")


def test_over_its_time_budget_the_layer_decides_fewer_frames_and_both_ends_still_agree(carphone, wire, values):
    """A 2 ms budget (far below what a decision costs): frames over it walk the state with no
    update; the receiver, which cannot tell, still holds the sender's state after every frame."""
    from bitstream.accounting import PacketStats
    from bitstream.format import LayerItem
    from codec.live.appearance import AppearanceReceiver, AppearanceSender

    sender = AppearanceSender(wire.model, AppearanceSettings(lam=400.0), every_packet=False, fps=30.0, digests=True,
                              budget_ms=2.0)
    receiver = AppearanceReceiver(wire.model, every_packet=False, digests=True)
    for t in range(30):
        sender.frame(t, carphone.frames[72 + t], values[72 + t], True)
        if t % 10 == 9:
            stats = PacketStats(seq=t // 10, first_frame=t - 9, n_frames=10, packet_bytes=0, payload_bytes=0)
            for key, payload in sender.items([stats]):
                receiver.item(LayerItem(layer=1, frame=key, seq=0, payload=payload))
            for u in range(t - 9, t + 1):
                receiver.texture(u, values[72 + u], True)
    assert 1 <= sender.counts.decided < 30
    assert [receiver.digests[t] for t in range(30)] == sender.coder.report.digests


def test_mutated_items_never_crash_the_receiver(wire, values, coded):
    """Bit flips, cuts and garbage in the items' payloads (which the layer item's CRC-32 would catch
    on the wire): the receiver stops or goes on, never raises, and always gives a texture or SADM's."""
    import random

    items, _, _ = coded
    rng = random.Random(5)
    for _ in range(30):
        mutated = []
        for key, payload in items:
            data = bytearray(payload)
            kind = rng.randrange(3)
            if kind == 0 and data:
                for _ in range(rng.randrange(1, 4)):
                    data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            elif kind == 1:
                data = data[:rng.randrange(len(data) + 1)]
            else:
                data = bytearray(rng.randbytes(rng.randrange(1, 64)))
            mutated.append((key, bytes(data)))
        r, textures, _ = _receive(wire, values, mutated)
        assert len(textures) == 30 and len(r.notices) <= 8
