"""Issue 19's live case, rerun: a valid stream of ~140 bytes whose second packet jumps to frame 30000,
sent to a real ``sadm stream receive -o out.y4m`` process over TCP and over UDP.

Why: before the concealment budget (`codec.live.budget`) the receiver concealed every skipped
frame, 30009 frames and 2.28 GB for 93 bytes. This shows what it writes now and what it costs.

What runs: the receiver as a subprocess (``--json``, ``-m MODEL``, one session); the stream is
the carphone model's header, one intra packet (frames 0-4), the same packet re-indexed to frame
30000 (valid CRC), and an end marker claiming 30005 frames. Figures per transport: bytes sent,
frames the receiver reports and writes, output bytes, the receiver's max RSS (MB, from wait4),
seconds, and its notice about the jump.

Run ``python3 -m tools.live_jump -m MODEL.npz [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time

from codec.bench import records as records_module


def jump_stream(wire, values, fps) -> tuple[bytes, list[bytes], bytes]:
    """(header, [first packet, the packet re-indexed to 30000], end marker claiming 30005 frames)."""
    from bitstream.format import encode_end, encode_packet
    from tools.live_fuzz import make_corpus

    corpus = make_corpus(wire, values, fps)
    p, h = corpus.parsed[0], corpus.parsed_header
    far = encode_packet(1, p.payload, p.n_frames, True, first_frame=30000, default_frames=h.frames_per_packet,
                        n_components=h.n_components)
    return corpus.header, [corpus.udp_packets[0], far], encode_end(30000 + p.n_frames, 2)


def run_case(model_path: str, header: bytes, packets: list[bytes], end: bytes, udp: bool) -> dict:
    from bitstream.transport import ControlKind, ControlParser, encode_control, recv_control

    folder = tempfile.mkdtemp(prefix="sadm-jump-")
    out = os.path.join(folder, "out.y4m")
    command = [sys.executable, "-m", "codec.cli", "stream", "receive", "--listen", "127.0.0.1:0", "--json",
               "-o", out, "-m", model_path] + (["--udp"] if udp else [])
    started = time.monotonic()
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    port = json.loads(proc.stdout.readline())["port"]
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        parser = ControlParser()
        sock.sendall(header)
        assert recv_control(sock, parser, 10, "receiver").kind == ControlKind.HAVE_MODEL
        if udp:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                u.bind(("127.0.0.1", 0))
                sock.sendall(encode_control(ControlKind.UDP_SOURCE, u.getsockname()[1].to_bytes(2, "big")))
                time.sleep(0.05)
                for d in packets:
                    u.sendto(d, ("127.0.0.1", port))
                time.sleep(0.05)
                sock.sendall(encode_control(ControlKind.END, end))
        else:
            sock.sendall(b"".join(packets) + end)
        bye = recv_control(sock, parser, 60, "receiver")
    _, status, usage = os.wait4(proc.pid, 0)
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    records = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    written = next((r for r in records if r["type"] == "output"), {})
    return {"transport": "udp" if udp else "tcp", "bytes_sent": len(header) + sum(map(len, packets)) + len(end),
            "bye_frames": int(bye.text) if bye.text.isdigit() else None, "frames_written": written.get("frames"),
            "output_bytes": os.path.getsize(out) if os.path.exists(out) else 0,
            "max_rss_mb": round(usage.ru_maxrss / 1024, 1), "seconds": round(time.monotonic() - started, 2),
            "exit_status": os.waitstatus_to_exitcode(status),
            "notice": next((line for line in stderr.splitlines() if "jumped" in line), None)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.live_jump", description=__doc__.split("\n\n")[0])
    parser.add_argument("-m", "--model", help="model .npz (default: train carphone 0:72 into a scratch folder)")
    records_module.add_record_option(parser, json_alias=True)
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as scratch:
        model_path = args.model or _trained_carphone(scratch)
        return _run(model_path, args, argv)


def _trained_carphone(folder: str) -> str:
    """A model trained on carphone 0:72 by `sadm train` in a child process, saved in ``folder``: the
    receiver's max RSS is read from wait4, and a child forked from a process that had trained a
    model in memory would count that memory too."""
    from codec.video import carphone_path

    sys.stderr.write("training the carphone model on frames 0:72 ...\n")
    path = os.path.join(folder, "carphone.npz")
    subprocess.run([sys.executable, "-m", "codec.cli", "train", carphone_path(), "--frames", "0:72", "-o", path],
                   check=True, stdout=subprocess.DEVNULL)
    return path


def _run(model_path: str, args: argparse.Namespace, argv: list[str] | None) -> int:
    from codec.encoder import analyse_frames
    from codec.model.face_model import FaceModel
    from codec.synthesis import track_clip
    from codec.video import carphone_path, read_video
    from codec.wire import WireModel

    model = FaceModel.load(model_path)
    wire = WireModel.of(model)
    clip = read_video(carphone_path(), "72:82")
    tracked = track_clip(clip.frames, float(clip.fps), model=model)
    values = analyse_frames(model, clip.frames, tracked.landmarks, tracked.found, texture=False)
    header, packets, end = jump_stream(wire, values, clip.fps)
    records = [run_case(model_path, header, packets, end, udp) for udp in (False, True)]
    for r in records:
        print(f"{r['transport'].upper()}: {r['bytes_sent']} bytes sent -> {r['frames_written']} frames written "
              f"({r['output_bytes'] / 1e6:.1f} MB), max RSS {r['max_rss_mb']:.0f} MB, {r['seconds']:.1f} s; "
              f"{r['notice']}")
    print(json.dumps({"type": "live_jump", "results": records}))
    records_module.save(args.record, "live_jump", {"results": records}, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as a table: what the receiver wrote for the forged jump, per transport."""
    lines = ["| transport | bytes sent | frames written | output, MB | receiver max RSS, MB | seconds | notice |",
             "|---|---|---|---|---|---|---|"]
    for r in record["figures"]["results"]:
        lines.append(f"| {r['transport'].upper()} | {r['bytes_sent']} | {r['frames_written']} | "
                     f"{r['output_bytes'] / 1e6:.1f} | {r['max_rss_mb']:.0f} | {r['seconds']:.1f} | {r['notice']} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
