"""What ``--key`` costs: bytes per packet and kbit/s of a sealed call against the same call in the clear.

Why: a keyed call seals every packet with ChaCha20-Poly1305; the nonce is implicit (the TCP item
count, the UDP frame index), so the cost should be the 16-byte tag per packet and nothing else.
This measures it instead of assuming it.

What runs, over real sockets on 127.0.0.1: a `codec.live.Receiver` in a thread and
`codec.live.run_sender` streaming carphone (frames 0:120 by default, as the README's rate table)
at full speed (``--fast``; the rates are over the video's duration, frames / fps, so they do not
depend on the pacing), with the model trained on frames 0:72 and the parameters the tracker gives,
once in the clear and once with a fresh key, over TCP and over UDP (10 frames per packet). Figures
per call, from the sender's report: packets, packet bytes (sadm framing + payload [+ tag]), bytes
per packet, and the rates (payload, packets, + IP/UDP or IP/TCP headers, kbit/s); and the bytes the
key adds per packet.

Run ``python3 -m tools.key_overhead [-m MODEL.npz] [--frames A:B] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import threading

from codec.bench import records as records_module
from tools.carphone_call import carphone_call


def call(wire, frames, fps, values, *, udp: bool, key) -> dict:
    """One call on loopback; the sender's figures and what the receiver got."""
    from codec.live import ClipSource, ModelStore, ReceiveOptions, Receiver, ReplayAnalyser, SendOptions, run_sender

    rx = Receiver(ReceiveOptions("127.0.0.1", 0, udp=udp, sessions=1, timeout=30.0, key=key), ModelStore(wire))
    result = {}
    thread = threading.Thread(target=lambda: result.update(report=rx.serve()), daemon=True)
    thread.start()
    try:
        sent = run_sender(wire, ClipSource.from_frames(frames, fps, "carphone"),
                          SendOptions("127.0.0.1", rx.address[1], udp=udp, realtime=False, timeout=30.0, key=key),
                          analyser=ReplayAnalyser(values))
        thread.join(30.0)
    finally:
        rx.stop()
        thread.join(30.0)
    f = sent.figures
    return {"transport": "udp" if udp else "tcp", "keyed": key is not None, "frames": sent.frames,
            "receiver_frames": sent.receiver_frames, "packets": f["packets"], "packet_bytes": f["packet_bytes"],
            "bytes_per_packet": f["packet_bytes"] / f["packets"], "kbps_payload": f["kbps_payload"],
            "kbps_packets": f["kbps_packets"], "kbps_wire": f["kbps_wire"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.key_overhead", description=__doc__.split("\n\n")[0])
    parser.add_argument("-m", "--model", help="model .npz (default: train carphone 0:72)")
    parser.add_argument("--frames", default="0:120", help="frame range to send (default 0:120)")
    records_module.add_record_option(parser, json_alias=True)
    args = parser.parse_args(argv)
    from codec.encoder import analyse_frames
    from codec.live.keys import CallKey
    from codec.video import parse_frame_range

    setup = carphone_call(args.model)
    clip, tracked, model, wire = setup.clip, setup.tracked, setup.model, setup.wire
    start, stop = parse_frame_range(args.frames, len(clip.frames))
    values = analyse_frames(model, clip.frames, tracked.landmarks, tracked.found, texture=False)[start:stop]
    frames = clip.frames[start:stop]
    records = []
    for udp in (False, True):
        plain = call(wire, frames, clip.fps, values, udp=udp, key=None)
        sealed = call(wire, frames, clip.fps, values, udp=udp, key=CallKey.generate())
        sealed["added_bytes_per_packet"] = (sealed["packet_bytes"] - plain["packet_bytes"]) / sealed["packets"]
        records += [plain, sealed]
        for r in (plain, sealed):
            print(f"{r['transport'].upper()} {'keyed ' if r['keyed'] else 'clear '} {r['packets']:3d} packets, "
                  f"{r['bytes_per_packet']:6.1f} bytes/packet; payload {r['kbps_payload']:.3f} kbit/s, "
                  f"packets {r['kbps_packets']:.3f}, + IP headers {r['kbps_wire']:.3f}; receiver got "
                  f"{r['receiver_frames']} of {r['frames']} frames"
                  + (f"; the key adds {r['added_bytes_per_packet']:.1f} bytes/packet" if r["keyed"] else ""))
    print(json.dumps({"type": "key_overhead", "results": records}))
    records_module.save(args.record, "key_overhead", {"frames": args.frames, "results": records}, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as a table: bytes per packet and rates, in the clear and keyed, per transport."""
    lines = ["| transport, 10 frames per packet | bytes per packet | payload, kbit/s | + sadm framing, kbit/s "
             "| + IP/UDP or IP/TCP headers, kbit/s |", "|---|---|---|---|---|"]
    for r in record["figures"]["results"]:
        added = f" (+{r['added_bytes_per_packet']:.1f})" if r["keyed"] else ""
        lines.append(f"| {r['transport'].upper()}, {'`--key`' if r['keyed'] else 'in the clear'} | "
                     f"{r['bytes_per_packet']:.1f}{added} | {r['kbps_payload']:.3f} | {r['kbps_packets']:.3f} | "
                     f"{r['kbps_wire']:.3f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
