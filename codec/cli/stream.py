"""`sadm stream send` and `sadm stream receive`: a live call over TCP or UDP (see `codec.live`).

Registered into the main parser by `codec.cli.main`. Every failure the user can cause ends in one line
``sadm: error: ...``; Ctrl-C, SIGTERM or SIGHUP on either end closes the stream (sender: end
marker) or the output (receiver) cleanly, then exits with status 130; a second one aborts (the
receiver's output is discarded). ``stream keygen`` makes the pre-shared key of ``--key``.
"""

from __future__ import annotations

import argparse
import sys

from codec.cli.argtypes import add_fitter_option, rate_kbps, real_number, whole_number
from codec.errors import SadmError

_drop = real_number(0.0, 1.0, include_hi=False, hint=", e.g. 0.05 for 5 %")
_seconds = real_number(0.0, 3600.0, include_lo=False)
_count = whole_number(0)
_port = whole_number(0, 65535)
_positive = whole_number(1, 255)
_quality = whole_number(0, 100)
_period = whole_number(1, 65535)
_enrol_seconds = real_number(0.0, 600.0, include_lo=False)
_kbps = real_number(1.0, 100000.0)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``stream send`` and ``stream receive`` to the main parser's subcommands."""
    from bitstream.transport import DEFAULT_TIMEOUT_S
    from codec.conventional import CODEC_NAMES, DEFAULT_CODEC
    from codec.encoder import DEFAULT_FRAMES_PER_PACKET, DEFAULT_QUALITY
    from codec.live.budget import DEFAULT_MAX_FRAMES
    from codec.live.enrol_report import DEFAULT_ENROL_S, DEFAULT_ENROL_TRIES, DEFAULT_MODEL_KBPS
    from codec.live.output import DEFAULT_MAX_OUTPUT_BYTES
    from codec.refine import MAX_ITERATIONS

    stream = sub.add_parser("stream", help="a live call: send or receive over TCP or UDP")
    actions = stream.add_subparsers(dest="stream_command", required=True, parser_class=type(stream))

    send = actions.add_parser("send", help="track, code and send a clip or a camera live")
    source = send.add_mutually_exclusive_group(required=True)
    source.add_argument("video", nargs="?", help="clip to send (.mp4, .y4m or a PNG folder)")
    source.add_argument("--camera", type=_count, metavar="N", help="send camera N instead of a clip")
    send.add_argument("-m", "--model", help="the sender's model (.npz); without it the call starts with enrolment: "
                                            "the first --enrol seconds train one while they go as ordinary video")
    send.add_argument("--enrol", type=_enrol_seconds, metavar="SECONDS",
                      help=f"without -m: seconds recorded to train the model on (default {DEFAULT_ENROL_S:g}); "
                           "the model then goes to the receiver in parts and the call switches to it")
    send.add_argument("--model-rate", type=_kbps, default=DEFAULT_MODEL_KBPS, metavar="KBPS",
                      help=f"without -m: rate of the model's transfer, kbit/s (default {DEFAULT_MODEL_KBPS:g})")
    send.add_argument("--enrol-tries", type=_positive, metavar="N",
                      help=f"without -m: windows to record before giving up when one has too few faces "
                           f"(default {DEFAULT_ENROL_TRIES})")
    send.add_argument("--save-model", metavar="FILE.npz", help="without -m: also keep the trained model in this file")
    send.add_argument("--to", required=True, metavar="HOST:PORT", help="where the receiver listens")
    send.add_argument("--udp", action="store_true", help="one packet per datagram (handshake over TCP)")
    send.add_argument("--quality", type=_quality, default=DEFAULT_QUALITY,
                      help=f"0 (fewest bits) .. 100 (finest steps), default {DEFAULT_QUALITY}")
    pace = send.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_true", default=True,
                      help="pace frames at the clip's frame rate, stamp capture times (default)")
    pace.add_argument("--fast", dest="realtime", action="store_false",
                      help="send as fast as tracking allows (no timestamps, no latency figures)")
    send.add_argument("--refine", action="store_true",
                      help="search near each frame's tracked pose and shape for the ones the receiver renders "
                           "closest to the frame (about 20 ms a frame per iteration)")
    send.add_argument("--refine-iterations", type=whole_number(1, MAX_ITERATIONS), default=1, metavar="N",
                      help="search iterations per frame with --refine (default 1, which keeps up with 30 frames/s)")
    add_fitter_option(send, "how each frame is refined (before --refine's search, if asked)")
    send.add_argument("--drop", type=_drop, default=0.0, metavar="P",
                      help="drop this fraction of datagrams at random (UDP; seeded by --seed)")
    send.add_argument("--seed", type=int, default=0, help="seed of --drop (default 0)")
    send.add_argument("--frames", help="half-open frame range A:B (default: all)")
    send.add_argument("--frames-per-packet", type=_positive, default=DEFAULT_FRAMES_PER_PACKET,
                      help=f"frames grouped per packet (default {DEFAULT_FRAMES_PER_PACKET}; each extra frame "
                           "adds one frame time of latency)")
    send.add_argument("--intra-period", type=_period,
                      help="frames between intra frames (default: 1 s over TCP, every packet over UDP)")
    send.add_argument("--timeout", type=_seconds, default=DEFAULT_TIMEOUT_S,
                      help=f"seconds to wait for the receiver (default {DEFAULT_TIMEOUT_S:g})")
    send.add_argument("--key", metavar="FILE",
                      help="seal the call with this pre-shared key (sadm stream keygen): encrypted, authenticated")
    send.add_argument("--no-conventional", action="store_true",
                      help="never switch to the conventional layer (frames without a face repeat the last "
                           "parameters, as before; the stream is then exactly what it was before the layer)")
    send.add_argument("--conventional-codec", choices=tuple(CODEC_NAMES), default=DEFAULT_CODEC,
                      help="codec of the conventional layer: frames the model cannot draw (no face, a new "
                           f"scene, another person) go as low-delay video (default {DEFAULT_CODEC})")
    send.add_argument("--camera-motion", action="store_true",
                      help="send the camera-motion layer: the receiver moves the background with the camera and "
                           "the shoulders with the person (a few hundred bit/s; as sadm encode --camera-motion)")
    learn = send.add_mutually_exclusive_group()
    learn.add_argument("--appearance", action="store_true",
                       help="run the appearance layer: the model keeps learning during the call, identically at "
                            "both ends (corrections and innovations, rate-distortion optimised at --quality)")
    learn.add_argument("--rate", type=rate_kbps(100000), metavar="KBPS",
                       help="the appearance layer at this rate (kbit/s, everything the call sends, the model "
                            "excluded): lambda follows a leaky bucket per packet")
    send.add_argument("--json", action="store_true", help="figures and results as JSON lines on stdout")
    send.set_defaults(handler=cmd_send)

    receive = actions.add_parser("receive", help="wait for a sender, decode live, write and/or show the video")
    receive.add_argument("--listen", required=True, metavar="HOST:PORT", help="address to listen on (port 0: any)")
    receive.add_argument("--udp", action="store_true", help="packets by UDP datagram (handshake on TCP, same port)")
    models = receive.add_mutually_exclusive_group()
    models.add_argument("-m", "--model", help="a model already held (.npz): no transfer if the sender uses it")
    models.add_argument("--model-cache", metavar="DIR", help="folder of models held; received models are kept there")
    receive.add_argument("-o", "--output", help=".y4m (lossless), .mp4, or a folder for PNGs")
    receive.add_argument("--view", type=_port, metavar="HTTP_PORT", help="serve a live view on this port")
    receive.add_argument("--view-host", default="127.0.0.1", help="address of the live view (default 127.0.0.1)")
    receive.add_argument("--sessions", type=_count, default=1,
                         help="stop after this many completed sessions (0: run until Ctrl-C; default 1)")
    receive.add_argument("--timeout", type=_seconds, default=DEFAULT_TIMEOUT_S,
                         help=f"drop a peer silent for this many seconds (default {DEFAULT_TIMEOUT_S:g})")
    receive.add_argument("--header-timeout", type=_seconds, metavar="SECONDS",
                         help="drop a connection without a complete stream header this long after it connects "
                              "(default: --timeout)")
    receive.add_argument("--max-frames", type=whole_number(1, 1 << 32), default=DEFAULT_MAX_FRAMES, metavar="N",
                         help=f"end a session after N frames (default {DEFAULT_MAX_FRAMES}, one hour at 30 frames/s)")
    receive.add_argument("--max-output-bytes", type=_byte_count, default=DEFAULT_MAX_OUTPUT_BYTES, metavar="BYTES",
                         help="stop when the output holds this many raw frame bytes (suffix K, M or G; "
                              f"default {DEFAULT_MAX_OUTPUT_BYTES // 1024**3}G)")
    receive.add_argument("--key", metavar="FILE",
                         help="accept only calls sealed with this pre-shared key; anything else is dropped silently")
    receive.add_argument("--json", action="store_true", help="figures and results as JSON lines on stdout")
    receive.set_defaults(handler=cmd_receive)

    keygen = actions.add_parser("keygen", help="make a pre-shared key for --key (a file only its owner can read)")
    keygen.add_argument("-o", "--output", required=True, metavar="FILE", help="where to write the key (mode 0600)")
    keygen.set_defaults(handler=cmd_keygen)


def _appearance_budget(realtime: bool) -> float | None:
    """The appearance layer's time budget per frame: in a real-time call, `BUDGET_MS`; with --fast
    there is no frame time to keep, so every frame is decided."""
    from codec.live.appearance import BUDGET_MS

    return BUDGET_MS if realtime else None


def _byte_count(text: str) -> int:
    """``--max-output-bytes``: a whole number of bytes, with an optional K, M or G (powers of 1024)."""
    scale = {"K": 1024, "M": 1024**2, "G": 1024**3}.get(text.strip()[-1:].upper(), 1)
    digits = text.strip()[:-1] if scale > 1 else text.strip()
    try:
        value = int(digits) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a byte count (e.g. 500M or 4G)") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be at least 1 byte")
    return value


def _key(path: str | None):
    from codec.live.keys import CallKey

    return CallKey.load(path) if path is not None else None


def cmd_keygen(args: argparse.Namespace) -> int:
    from codec.live.keys import CallKey

    CallKey.generate().save(args.output)
    print(f"wrote a call key to {args.output} (mode 0600): give it to the other end over a safe channel, "
          "then use --key on both")
    return 0


def _address(text: str, flag: str) -> tuple[str, int]:
    from bitstream.transport import TransportError, parse_address

    try:
        return parse_address(text, flag)
    except TransportError as exc:
        raise SadmError(str(exc)) from None


def cmd_send(args: argparse.Namespace) -> int:
    from codec.live import CameraSource, ClipSource, FigurePrinter, SendOptions, run_sender, sender_record, sender_text
    from codec.live.signals import Abort, StopSignals
    from codec.model.face_model import FaceModel
    from codec.wire import WireModel

    host, port = _address(args.to, "--to")
    if port == 0:
        raise SadmError(f"--to {args.to}: give the receiver's port")
    if args.drop and not args.udp:
        raise SadmError("--drop needs --udp (TCP does not lose packets)")
    if args.model is not None and (args.enrol is not None or args.save_model is not None
                                   or args.enrol_tries is not None):
        flag = ("--enrol" if args.enrol is not None else "--save-model" if args.save_model is not None
                else "--enrol-tries")
        raise SadmError(f"{flag} is for a call that trains its model (without -m); -m {args.model} gives one")
    if args.save_model is not None and not args.save_model.endswith(".npz"):
        raise SadmError(f"--save-model {args.save_model}: model files must end in .npz")
    wire = WireModel.of(FaceModel.load(args.model)) if args.model is not None else None
    source = CameraSource(args.camera, args.frames) if args.camera is not None else ClipSource(args.video, args.frames)
    options = SendOptions(host=host, port=port, udp=args.udp, quality=args.quality, realtime=args.realtime,
                          drop=args.drop, seed=args.seed, frames_per_packet=args.frames_per_packet,
                          intra_period=args.intra_period, timeout=args.timeout,
                          refine_iterations=args.refine_iterations if args.refine else 0, fitter=args.fitter,
                          key=_key(args.key), conventional=None if args.no_conventional else args.conventional_codec,
                          appearance=args.appearance, rate_kbps=args.rate,
                          appearance_budget_ms=_appearance_budget(args.realtime), camera_motion=args.camera_motion)
    printer = FigurePrinter(args.json)
    transport = "udp" if args.udp else "tcp"
    try:
        with StopSignals():
            if wire is None:
                from codec.live.enrol_report import DEFAULT_ENROL_S, DEFAULT_ENROL_TRIES
                from codec.live.enrol_sender import EnrolOptions, run_enrolled

                enrol = EnrolOptions(seconds=DEFAULT_ENROL_S if args.enrol is None else args.enrol,
                                     model_kbps=args.model_rate, save_model=args.save_model,
                                     tries=DEFAULT_ENROL_TRIES if args.enrol_tries is None else args.enrol_tries)
                report = run_enrolled(source, options, enrol, printer=printer)
            else:
                report = run_sender(wire, source, options, printer=printer)
    except KeyboardInterrupt as stop:
        report = getattr(stop, "report", None)
        if report is not None:
            printer.result(sender_text(report, transport) + "\n  (interrupted: the stream was closed cleanly)",
                           sender_record(report, transport))
        raise
    except Abort as stop:
        printer.notice(str(stop))
        raise KeyboardInterrupt from None
    printer.result(sender_text(report, transport), sender_record(report, transport))
    return 0


def cmd_receive(args: argparse.Namespace) -> int:
    from codec.live import FigurePrinter, ModelStore, OutputSink, ReceiveOptions, Receiver
    from codec.live.signals import Abort, StopSignals
    from codec.model.face_model import FaceModel
    from codec.wire import WireModel

    host, port = _address(args.listen, "--listen")
    key = _key(args.key)
    output = OutputSink(args.output, args.max_output_bytes) if args.output else None
    wire = WireModel.of(FaceModel.load(args.model)) if args.model else None
    store = ModelStore(wire, args.model_cache)
    printer = FigurePrinter(args.json)
    options = ReceiveOptions(host=host, port=port, udp=args.udp, sessions=args.sessions, timeout=args.timeout,
                             header_s=args.header_timeout, max_frames=args.max_frames, key=key)
    view = None
    if args.view is not None:
        from codec.live.view import LiveView

        view = LiveView(args.view, args.view_host).start()
    try:
        receiver = Receiver(options, store, output=output, view=view, printer=printer)
    except Exception:
        if view is not None:
            view.close()
        raise
    bound = f"{receiver.address[0]}:{receiver.address[1]}"
    via = ("UDP (handshake on TCP)" if args.udp else "TCP") + (", sealed with --key" if key is not None else "")
    printer.result(f"listening on {bound} ({via})" + (f"; live view at {view.url}" if view else ""),
                   {"type": "listening", "host": receiver.address[0], "port": receiver.address[1],
                    "transport": "udp" if args.udp else "tcp", "view": view.url if view else None})
    interrupted = False
    try:
        # Ctrl-C, SIGTERM and SIGHUP stop the loop between two steps; a second signal aborts.
        with StopSignals(on_first=receiver.stop) as signals:
            try:
                receiver.serve()
            except KeyboardInterrupt:
                interrupted = True
            except Abort:
                raise
            except BaseException:
                if output is not None:
                    output.close()  # the frames so far stay a complete file
                raise
            interrupted = interrupted or bool(signals.received)
            frames = output.close() if output is not None else 0
    except Abort as stop:
        if output is not None:
            output.abort()
        printer.notice(f"{stop}: {args.output} not written" if output is not None else str(stop))
        raise KeyboardInterrupt from None
    finally:
        if view is not None:
            view.close()
    if output is not None:
        text = (f"wrote {frames} frames to {args.output}" if frames else
                f"no frame received: {args.output} not written")
        printer.result(text + (" (interrupted)" if interrupted else ""),
                       {"type": "output", "path": args.output, "frames": frames, "interrupted": interrupted})
    if interrupted:
        raise KeyboardInterrupt
    sys.stdout.flush()
    return 0
