"""Fuzz the live receiver: mutated streams over real TCP and UDP sockets on 127.0.0.1.

Why: the receiver is the part of sadm that strangers talk to. This feeds it valid streams broken
in the ways an attacker or a bad link would break them and checks that it neither crashes nor
hangs nor grows, and that it still serves a good sender afterwards.

What runs: two `codec.live.Receiver`s in threads (one TCP, one UDP with its TCP side channel),
serving sessions without end, with short deadlines (1 s). Each input is one connection:

* TCP: a valid stream's bytes (header, packets, end marker), mutated: bit flips, truncation,
  a packet re-indexed far ahead (valid CRC, up to 2**32 - 1), payloads replaced with random bytes
  under a recomputed CRC, items duplicated, dropped or reordered, random garbage spliced in,
  absurd end-marker counts, or a random header field flipped;
* UDP: a valid handshake, then the datagrams mutated the same ways (plus datagrams dropped,
  duplicated and reordered) and an END message whose end marker may be mutated too.

The fuzzer sends, half-closes its side, and waits for the receiver to close the connection: an
input the receiver has not finished with within HANG_S is a hang; a receiver thread that died is a
crash (it is restarted). Every HEALTH_EVERY inputs a valid session must still complete on each
receiver. Figures: inputs run, crashes, hangs, failed health checks, max RSS (MB, this process:
fuzzer and receivers together), seconds.

Run ``python3 -m tools.live_fuzz --inputs 10000 [-m MODEL.npz] [--seed S] [--json FILE]``; without
``-m`` the carphone model is trained on frames 0:72 first (a few minutes).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from codec.bench import records as records_module
from tools.carphone_call import carphone_call

HANG_S = 15.0
"""Longest the receiver may take to finish one input (seconds) before it counts as a hang."""
HEALTH_EVERY = 200
SOCK_S = 5.0


@dataclass
class Corpus:
    """A valid stream cut into items, and what mutations need to rebuild packets."""

    header: bytes
    parsed_header: object
    packets: list[bytes]
    parsed: list[object]
    end: bytes
    frames: int
    udp_packets: list[bytes] = field(default_factory=list)


def make_corpus(wire, values: np.ndarray, fps, frames_per_packet: int = 5) -> Corpus:
    """A short valid stream of ``values`` (TCP items; and UDP packets, each with its frame index)."""
    from bitstream.format import Packet, StreamHeader, encode_packet
    from bitstream.stream import EndMarker, StreamReader
    from codec.encoder import EncoderSettings, encode_parameters

    data, _, header = encode_parameters(wire, values, EncoderSettings(frames_per_packet=frames_per_packet), fps)
    items = [i for i in StreamReader(data) if isinstance(i, (StreamHeader, Packet, EndMarker))]
    cut = [data[i.offset : i.offset + i.size] for i in items]
    packets = items[1:-1]
    first = np.cumsum([0] + [p.n_frames for p in packets])
    udp = [encode_packet(p.seq, p.payload, p.n_frames, p.intra, first_frame=int(f),
                         default_frames=header.frames_per_packet, n_components=header.n_components)
           for p, f in zip(packets, first, strict=False)]
    return Corpus(cut[0], header, cut[1:-1], packets, cut[-1], len(values), udp)


# --------------------------------------------------------------------------------------- mutations
def _flip(rng: np.random.Generator, data: bytes, bits: int) -> bytes:
    out = bytearray(data)
    for _ in range(bits):
        if out:
            i = int(rng.integers(len(out)))
            out[i] ^= 1 << int(rng.integers(8))
    return bytes(out)


def _repacket(rng: np.random.Generator, corpus: Corpus, k: int) -> bytes:
    """Packet k rebuilt with a valid CRC but a far first frame, a random payload or a random count."""
    from bitstream.format import encode_packet, payload_bound

    p, h = corpus.parsed[k], corpus.parsed_header
    n = p.n_frames
    payload = p.payload
    first = p.first_frame if p.first_frame is not None else 0
    stamp = None
    choice = int(rng.integers(4))
    if choice == 0:
        first = int(rng.choice([rng.integers(0, 1 << 32), 30000, first + int(rng.integers(1, 5000))]))
    elif choice == 1:
        payload = rng.integers(0, 256, int(rng.integers(0, min(payload_bound(n, h.n_components), 600) + 1)),
                               dtype=np.uint8).tobytes()
    elif choice == 2:
        n = int(rng.integers(1, 256))
        payload = rng.integers(0, 256, min(len(payload) + int(rng.integers(0, 40)),
                                           payload_bound(n, h.n_components)), dtype=np.uint8).tobytes()
    else:
        stamp = int(rng.integers(0, 1 << 35))
    return encode_packet(int(rng.integers(256)) if rng.random() < 0.3 else p.seq, payload, n, bool(p.intra),
                         first_frame=first, timestamp_us=stamp, default_frames=h.frames_per_packet,
                         n_components=h.n_components)


def _end(rng: np.random.Generator, corpus: Corpus) -> bytes:
    from bitstream.format import encode_end

    if rng.random() < 0.5:
        return corpus.end
    return encode_end(int(rng.choice([0, corpus.frames * 3, rng.integers(0, 1 << 32)])), int(rng.integers(0, 1 << 20)))


def mutate_items(rng: np.random.Generator, corpus: Corpus, packets: list[bytes]) -> list[bytes]:
    """The packets and end marker, mutated in one or a few ways (see the module docstring)."""
    items = list(packets)
    for _ in range(int(rng.integers(1, 4))):
        choice = int(rng.integers(8))
        if choice == 0 and items:
            k = int(rng.integers(len(items)))
            items[k] = _flip(rng, items[k], int(rng.integers(1, 9)))
        elif choice == 1 and items:
            k = int(rng.integers(len(corpus.parsed)))
            items[min(k, len(items) - 1)] = _repacket(rng, corpus, k)
        elif choice == 2 and items:
            k = int(rng.integers(len(items)))
            items.insert(k, items[k])  # duplicated
        elif choice == 3 and items:
            del items[int(rng.integers(len(items)))]  # dropped
        elif choice == 4 and len(items) > 1:
            rng.shuffle(items)  # reordered
        elif choice == 5:
            items.insert(int(rng.integers(len(items) + 1)),
                         rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        elif choice == 6 and items:
            k = int(rng.integers(len(items)))
            items[k] = items[k][: int(rng.integers(len(items[k]) + 1))]  # truncated
        else:
            items.append(_repacket(rng, corpus, int(rng.integers(len(corpus.parsed)))))
    items.append(_end(rng, corpus))
    return items


def mutate_header(rng: np.random.Generator, header: bytes) -> bytes:
    """Mostly the header as it is (so the mutations behind it are reached), sometimes broken."""
    roll = rng.random()
    if roll < 0.85:
        return header
    if roll < 0.93:
        return _flip(rng, header, int(rng.integers(1, 4)))
    return header[: int(rng.integers(len(header)))]


# ----------------------------------------------------------------------------------------- running
class _Served:
    """A receiver serving in a thread until stopped."""

    def __init__(self, wire, udp: bool):
        from codec.live import ModelStore, ReceiveOptions, Receiver

        self.rx = Receiver(ReceiveOptions("127.0.0.1", 0, udp=udp, sessions=0, timeout=1.0, header_s=1.0),
                           ModelStore(wire))
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            self.rx.serve()
        except BaseException as exc:  # noqa: BLE001 - counted as a crash
            self.error = exc

    @property
    def port(self) -> int:
        return self.rx.address[1]

    def wait_idle(self) -> None:
        """Until the receiver has no session (at most HANG_S)."""
        deadline = time.monotonic() + HANG_S
        while self.rx.session is not None and time.monotonic() < deadline:
            time.sleep(0.01)

    def alive(self) -> bool:
        return self.thread.is_alive() and self.error is None

    def stop(self) -> None:
        self.rx.stop()
        self.thread.join(HANG_S)


def _wait_closed(sock: socket.socket, deadline: float) -> bool:
    """Read until the receiver closes the connection; False if it has not by ``deadline``."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        sock.settimeout(left)
        try:
            if not sock.recv(65536):
                return True
        except (ConnectionResetError, BrokenPipeError):
            return True
        except TimeoutError:
            return False
        except OSError:
            return True


def _send_quietly(sock: socket.socket, data: bytes) -> None:
    with contextlib.suppress(OSError):  # the receiver dropped us already: that is an answer too
        sock.sendall(data)


def tcp_input(port: int, header: bytes, items: list[bytes]) -> bool:
    """One TCP input; True when the receiver finished with it in time."""
    with socket.create_connection(("127.0.0.1", port), timeout=SOCK_S) as sock:
        _send_quietly(sock, header + b"".join(items))
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_WR)
        return _wait_closed(sock, time.monotonic() + HANG_S)


def udp_input(port: int, header: bytes, datagrams: list[bytes], end: bytes) -> bool:
    """One UDP input (handshake on TCP, datagrams, END); True when finished with in time."""
    from bitstream.transport import ControlKind, ControlParser, TransportError, encode_control, recv_control

    with socket.create_connection(("127.0.0.1", port), timeout=SOCK_S) as sock, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", 0))
        _send_quietly(sock, header)
        try:
            reply = recv_control(sock, ControlParser(), SOCK_S, "receiver")
        except TransportError:
            return True  # refused or closed: finished with
        if reply.kind != ControlKind.HAVE_MODEL:  # a header mutated into another model's: give up
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_WR)
            return _wait_closed(sock, time.monotonic() + HANG_S)
        _send_quietly(sock, encode_control(ControlKind.UDP_SOURCE, udp.getsockname()[1].to_bytes(2, "big")))
        for d in datagrams:
            with contextlib.suppress(OSError):
                udp.sendto(d[:1400], ("127.0.0.1", port))
        _send_quietly(sock, encode_control(ControlKind.END, end[:1024]))
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_WR)
        return _wait_closed(sock, time.monotonic() + HANG_S)


def healthy(port: int, corpus: Corpus, udp: bool) -> bool:
    """A valid session still completes: the BYE says every frame."""
    from bitstream.transport import ControlKind, ControlParser, TransportError, encode_control, recv_control

    try:
        with socket.create_connection(("127.0.0.1", port), timeout=SOCK_S) as sock:
            parser = ControlParser()
            sock.sendall(corpus.header)
            if recv_control(sock, parser, HANG_S, "receiver").kind != ControlKind.HAVE_MODEL:
                return False
            if udp:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                    u.bind(("127.0.0.1", 0))
                    sock.sendall(encode_control(ControlKind.UDP_SOURCE, u.getsockname()[1].to_bytes(2, "big")))
                    time.sleep(0.02)
                    for d in corpus.udp_packets:
                        u.sendto(d, ("127.0.0.1", port))
                    time.sleep(0.02)
                    sock.sendall(encode_control(ControlKind.END, corpus.end))
            else:
                sock.sendall(b"".join(corpus.packets) + corpus.end)
            bye = recv_control(sock, parser, HANG_S, "receiver")
            return bye.kind == ControlKind.BYE and bye.text == str(corpus.frames)
    except (OSError, TransportError):
        return False


def max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kilobytes


def fuzz(wire, corpora: list[Corpus], inputs: int, seed: int = 0, udp_share: float = 0.4, log=None) -> dict:
    """Run ``inputs`` mutated inputs against fresh receivers; returns the figures (see the module
    docstring)."""
    rng = np.random.default_rng(seed)
    served = {False: _Served(wire, False), True: _Served(wire, True)}
    figures = {"inputs": 0, "tcp_inputs": 0, "udp_inputs": 0, "crashes": 0, "hangs": 0, "health_checks": 0,
               "health_failures": 0, "rss_mb_start": round(max_rss_mb(), 1)}
    started = time.monotonic()
    try:
        for n in range(inputs):
            corpus = corpora[int(rng.integers(len(corpora)))]
            udp = bool(rng.random() < udp_share)
            header = mutate_header(rng, corpus.header)
            if udp and len(header) < len(corpus.header):  # a cut header: nothing to wait for but the close
                done = tcp_input(served[True].port, header, [])
            elif udp:
                items = mutate_items(rng, corpus, corpus.udp_packets)
                done = udp_input(served[True].port, header, items[:-1], items[-1])
            else:
                done = tcp_input(served[False].port, header, mutate_items(rng, corpus, corpus.packets))
            figures["inputs"] += 1
            figures["udp_inputs" if udp else "tcp_inputs"] += 1
            figures["hangs"] += not done
            for kind, s in served.items():
                if not s.alive():
                    figures["crashes"] += 1
                    if log:
                        log.write(f"crash after input {n}: {s.error!r}\n")
                    s.stop()
                    served[kind] = _Served(wire, kind)
            if (n + 1) % HEALTH_EVERY == 0 or n + 1 == inputs:
                for kind, s in served.items():
                    s.wait_idle()  # a mutated stream's frames may still be playing out (up to 10 s)
                    figures["health_checks"] += 1
                    ok = healthy(s.port, corpora[0], kind)
                    figures["health_failures"] += not ok
                    if not ok and log:
                        log.write(f"health check failed on the {'UDP' if kind else 'TCP'} receiver: "
                                  f"{(s.rx.refused or ['?'])[-1]}\n")
                if log:
                    log.write(f"{n + 1} inputs, {figures['crashes']} crashes, {figures['hangs']} hangs, "
                              f"max RSS {max_rss_mb():.0f} MB, {time.monotonic() - started:.0f} s\n")
    finally:
        for s in served.values():
            s.stop()
    figures["max_rss_mb"] = round(max_rss_mb(), 1)
    figures["seconds"] = round(time.monotonic() - started, 1)
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.live_fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--inputs", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-m", "--model", help="model .npz (default: train carphone 0:72)")
    records_module.add_record_option(parser, json_alias=True)
    args = parser.parse_args(argv)
    from codec.encoder import analyse_frames

    setup = carphone_call(args.model)
    clip, tracked, model, wire = setup.clip, setup.tracked, setup.model, setup.wire
    values = analyse_frames(model, clip.frames, tracked.landmarks, tracked.found, texture=False)
    corpora = corpora_of(wire, values, clip.fps)
    figures = {"type": "live_fuzz", "seed": args.seed,
               **fuzz(wire, corpora, args.inputs, args.seed, log=sys.stderr)}
    print(json.dumps(figures))
    records_module.save(args.record, "live_fuzz", figures, argv)
    return 0 if figures["crashes"] == figures["hangs"] == figures["health_failures"] == 0 else 1


def corpora_of(wire, values: np.ndarray, fps) -> list[Corpus]:
    """The valid streams mutations start from: 10 moving frames, and 10 still ones (cheap to show)."""
    return [make_corpus(wire, values[72:82], fps), make_corpus(wire, np.repeat(values[90:91], 10, axis=0), fps)]


if __name__ == "__main__":
    raise SystemExit(main())


def markdown(record: dict) -> str:
    """The record as one row: inputs by transport, crashes, hangs, health checks, memory, time."""
    f = record["figures"]
    keys = ("inputs", "crashes", "hangs", "health_checks", "health_failures", "max_rss_mb", "seconds")
    shown = [k for k in keys if k in f]
    return "\n".join(["| " + " | ".join(k.replace("_", " ") for k in shown) + " |",
                      "|" + "---|" * len(shown),
                      "| " + " | ".join(f"{f[k]:.0f}" if isinstance(f[k], float) else str(f[k]) for k in shown) + " |"])

