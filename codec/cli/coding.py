"""`sadm encode`, `sadm decode`, `sadm info`: the codec commands on files.

Registered into the main parser by `codec.cli.main`. Streams are written to a temporary name and renamed
when complete; decoding writes one frame per coded frame (concealed frames included), within the
bound of `bitstream.output_bound` (``--max-frames``, ``--max-bytes``: the hard cap).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from codec.cli.argtypes import add_fitter_option, byte_size, rate_kbps, whole_number
from codec.conventional import CODEC_NAMES, DEFAULT_CODEC
from codec.errors import SadmError

CALL_SECONDS = 600.0  # the "10-minute call" the model's cost is amortised over

_quality = whole_number(0, 100)
_period = whole_number(1, 65535)


def add_commands(sub: argparse._SubParsersAction) -> None:
    from bitstream.output_bound import DEFAULT_MAX_BYTES, DEFAULT_MAX_FRAMES
    from codec.encoder import DEFAULT_FRAMES_PER_PACKET, DEFAULT_QUALITY, TABLE_SOURCES
    from codec.refine import DEFAULT_ITERATIONS, MAX_ITERATIONS
    from codec.surround import DEFAULT_PERIOD, MAX_PERIOD
    from codec.whole_picture import WHOLE_PICTURE

    encode = sub.add_parser("encode", help="code a clip as a .sadm stream")
    encode.add_argument("video")
    encode.add_argument("-m", "--model", required=True)
    encode.add_argument("-o", "--output", required=True, help="stream file to write (.sadm)")
    encode.add_argument("--frames", help="half-open frame range A:B (default: all)")
    encode.add_argument("--quality", type=_quality, default=DEFAULT_QUALITY,
                        help=f"0 (fewest bits) .. 100 (finest steps), default {DEFAULT_QUALITY}")
    encode.add_argument("--texture", action="store_true", help="also send b_g every frame (texture updating)")
    encode.add_argument("--refine", action="store_true",
                        help="search near the tracked pose and shape for the ones the decoder renders closest "
                             "to each frame (about 1 dB face PSNR, ~10 frames/s; not with --texture)")
    encode.add_argument("--refine-iterations", type=whole_number(1, MAX_ITERATIONS), default=DEFAULT_ITERATIONS,
                        metavar="N", help=f"search iterations per frame with --refine (default {DEFAULT_ITERATIONS}; "
                                          "the search only)")
    add_fitter_option(encode, "how --refine refines")
    encode.add_argument("--appearance", action="store_true",
                        help="add the appearance layer: per frame, rate-distortion optimised at --quality, a "
                             "correction of SADM's texture or a coded innovation the model learns (issue 15)")
    encode.add_argument("--rate", type=rate_kbps(10000), metavar="KBPS",
                        help="meet this rate (kbit/s, all framing in, model excluded) with the appearance layer")
    encode.add_argument("--camera-motion", action="store_true",
                        help="add the background layer: the camera's motion, estimated against the model's plate "
                             "and coded in ~0.5 kbit/s, moves the scenery behind the head (issue 17)")
    encode.add_argument("--refresh", action="store_true",
                        help="with the camera motion: where the scenery changes beyond that motion, code the changed "
                             "box as a refresh where it pays at --quality (or fits --rate); tens of kbit/s when it "
                             "is sent at the default quality")
    encode.add_argument("--surround", action="store_true",
                        help="add the surround layer: the body, hair and scenery as a low-rate video (one picture "
                             "every few frames, its size, codec quality and period from --quality or --rate) that "
                             "the model's face is drawn on (issue 17; not with --camera-motion)")
    encode.add_argument("--whole-picture", choices=WHOLE_PICTURE, metavar="|".join(WHOLE_PICTURE),
                        help="auto: code the clip with the camera motion and with the surround layer, decode both "
                             "and keep the one with the lower full-frame distortion + lambda x rate at --quality "
                             "(under --rate: the one within the rate with the higher full-frame PSNR); surround, "
                             "camera-motion: the same as --surround, --camera-motion")
    encode.add_argument("--surround-period", type=whole_number(1, MAX_PERIOD), default=None, metavar="N",
                        help=f"frames per surround picture (default: from --quality, {DEFAULT_PERIOD} at "
                             f"{DEFAULT_QUALITY}; with --rate, the highest setting that leaves a quarter of the "
                             "rate to the face)")
    encode.add_argument("--no-conventional", action="store_true",
                        help="never switch to the conventional layer (frames without a face repeat the last "
                             "parameters, as before issue 18)")
    encode.add_argument("--no-regions", action="store_true",
                        help="send a frame with an occluder over the face (a hand over the mouth) whole through "
                             "the conventional layer instead of coding only the occluder's region over the "
                             "model's face")
    encode.add_argument("--conventional-codec", choices=tuple(CODEC_NAMES), default=DEFAULT_CODEC,
                        help="codec of the conventional layer (frames the model cannot draw; default "
                             f"{DEFAULT_CODEC})")
    encode.add_argument("--embed-model", action="store_true", help="put the compact model in the stream")
    encode.add_argument("--intra-period", type=_period, help="frames between intra frames (default: 1 s)")
    encode.add_argument("--frames-per-packet", type=_period, default=DEFAULT_FRAMES_PER_PACKET,
                        help=f"frames grouped per packet (default {DEFAULT_FRAMES_PER_PACKET})")
    encode.add_argument("--tables", choices=TABLE_SOURCES, default=TABLE_SOURCES[0],
                        help="fit the entropy tables to this clip (default; two passes) or to the training frames")
    encode.set_defaults(handler=cmd_encode)

    decode = sub.add_parser("decode", help="decode a .sadm stream to video")
    decode.add_argument("stream")
    decode.add_argument("-m", "--model", help="model file, unless the stream embeds one")
    decode.add_argument("-o", "--output", required=True, help=".y4m (lossless), .mp4, or a folder for PNGs")
    decode.add_argument("--strict", action="store_true",
                        help="exit non-zero if anything was concealed; a missing or damaged appearance update "
                             "is an error")
    decode.add_argument("--max-frames", type=whole_number(0), default=DEFAULT_MAX_FRAMES, metavar="N",
                        help=f"write at most N frames (default {DEFAULT_MAX_FRAMES}, 2 hours at 30 fps; 0: no cap)")
    decode.add_argument("--max-bytes", type=byte_size, default=DEFAULT_MAX_BYTES, metavar="SIZE",
                        help=f"write at most SIZE bytes of decoded pixels, width x height x 3 a frame (e.g. 16G; "
                             f"default {DEFAULT_MAX_BYTES >> 30}G; 0: no cap)")
    decode.set_defaults(handler=cmd_decode)

    info = sub.add_parser("info", help="print a stream's header and where its bits go")
    info.add_argument("stream")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(handler=cmd_info)


def _read_stream(path: str) -> bytes:
    if not os.path.isfile(path):
        raise SadmError(f"{path}: no such stream file")
    with open(path, "rb") as handle:
        return handle.read()


def cmd_encode(args: argparse.Namespace) -> int:
    from codec.clip_checks import check_frame_size, warn_missing_faces
    from codec.encoder import EncoderSettings, analyse_frames, encode_parameters, stream_kbps
    from codec.model.face_model import FaceModel
    from codec.parameters import render_parameters
    from codec.refine import refine_clip
    from codec.synthesis import track_clip
    from codec.video import AtomicPath, read_video
    from codec.wire import WireModel

    if args.refine and args.texture:
        raise SadmError("--refine chooses the shape SADM renders from; it does not apply to --texture streams")
    auto = _whole_picture(args)
    started = time.perf_counter()
    model = FaceModel.load(args.model)
    clip = read_video(args.video, args.frames)
    check_frame_size(model, clip, args.video)
    tracked = track_clip(clip.frames, float(clip.fps), model=model)
    faceless = not tracked.found.any()
    if faceless and args.no_conventional:
        raise SadmError(f"{args.video}: no face found in frames {args.frames or 'all'}")
    if faceless:
        sys.stderr.write(f"sadm: {args.video}: no face found in frames {args.frames or 'all'}: every frame is "
                         "coded by the conventional layer\n")
    wire = WireModel.for_stream(model, args.embed_model)
    settings = EncoderSettings(quality=args.quality, texture=args.texture, intra_period=args.intra_period,
                               frames_per_packet=args.frames_per_packet, embed_model=args.embed_model,
                               tables=args.tables)
    values = analyse_frames(wire.model, clip.frames, tracked.landmarks, tracked.found, args.texture)
    if args.refine and not faceless:  # render with the model the decoder will hold
        values = refine_clip(wire.model, clip.frames, tracked.landmarks, tracked.found, values,
                             iterations=args.refine_iterations, method=args.fitter)
    motion_layer, motion = {}, None
    if args.camera_motion or auto:
        from codec.motion.clip import motion_layers

        motion_layer, motion = motion_layers(wire.model, clip.frames, values, settings, clip.fps)
        for line in motion.notices:
            sys.stderr.write(f"sadm: warning: {args.video}: {line}\n")
    motion_candidate = motion_layer
    if auto:  # no extra layer until the choice is made
        motion_layer = {}
    data, encoded, header = encode_parameters(wire, values, settings, clip.fps, shot_changes=tracked.shot_change,
                                              layers=motion_layer)
    local = render_parameters(wire.model, encoded.reconstruction, args.texture)
    choice = plan = None
    if not args.no_conventional:
        from codec.conventional.clip import choose_frames

        choice = choose_frames(wire.model, clip.frames, local, encoded.reconstruction, tracked.landmarks,
                               tracked.found)
        if not args.no_regions:
            from codec.conventional.regions import plan_regions

            def rerender(trial: np.ndarray) -> np.ndarray:
                _, coded, _ = encode_parameters(wire, trial, settings, clip.fps, shot_changes=tracked.shot_change,
                                                layers=motion_layer)
                return render_parameters(wire.model, coded.reconstruction, args.texture)

            plan = plan_regions(wire.model, clip.frames, values, local, tracked.landmarks, tracked.found, choice,
                                args.texture, rerender)
            if plan is not None:
                values, choice = plan.values, plan.choice
        if not choice.conventional.any() and plan is None:
            choice = None
    base_kbps = stream_kbps(data, encoded, clip.fps, len(clip.frames))  # the stream so far, for the shares below
    refresh = None
    if (args.camera_motion or auto) and motion_candidate and args.refresh:
        from codec.motion.clip import refresh_for_rate
        from codec.surround import RATE_SHARE

        drawn = np.ones(len(clip.frames), bool) if choice is None else ~choice.conventional
        share = None if args.rate is None else args.rate * (1.0 if auto else RATE_SHARE)  # as the surround's
        refresh_layer, refresh, refresh_quality = refresh_for_rate(
            wire.model, clip.frames, values, motion_candidate, motion, args.quality, clip.fps, rate_kbps=share,
            base_kbps=base_kbps, codec=args.conventional_codec, drawn=drawn, cuts=tracked.shot_change)
        motion_candidate.update(refresh_layer)  # the same dict: auto compares it as one candidate
        if refresh_layer and not auto and choice is None and not (args.appearance or args.rate is not None):
            data, encoded, header = encode_parameters(wire, values, settings, clip.fps,
                                                      shot_changes=tracked.shot_change, layers=motion_layer)
    surround = whole = None
    if args.surround or auto:
        from codec.surround import RATE_SHARE
        from codec.surround.clip import SurroundPlan

        drawn = np.ones(len(clip.frames), bool) if choice is None else ~choice.conventional
        plan_around = SurroundPlan(clip.frames, drawn, clip.fps, settings.frames_per_packet,
                                   period=args.surround_period, codec=args.conventional_codec)
        if args.rate is None:
            surround = plan_around.at(args.quality)
        else:  # the highest rung that leaves a quarter of the rate to the face (auto: the highest within it)
            surround = plan_around.for_rate(args.quality, args.rate, base_kbps, share=1.0 if auto else RATE_SHARE)
        from bitstream.layout import SURROUND

        if auto:
            from codec.whole_picture import decide

            options = [surround]  # under --rate: from the highest rung that may fit to the lowest
            if args.rate is not None:
                options += plan_around.below(surround)
            whole = decide(wire, values, settings, clip.fps, clip.frames, drawn, motion=motion_candidate,
                           motion_note="the warning above" if motion.notices else "",
                           surround=[{SURROUND: o.items} for o in options], quality=args.quality,
                           rate_kbps=args.rate, shot_changes=tracked.shot_change)
            motion_layer = whole.chosen.layers
            surround = next((o for o in options if motion_layer.get(SURROUND) is o.items), None)
            if motion_layer is not motion_candidate:
                motion = None
        else:
            motion_layer = {**motion_layer, SURROUND: surround.items}
        if choice is None and not (args.appearance or args.rate is not None):
            data, encoded, header = encode_parameters(wire, values, settings, clip.fps,
                                                      shot_changes=tracked.shot_change, layers=motion_layer)
    with_appearance = args.appearance or args.rate is not None
    appearance = None
    if with_appearance:
        from codec.appearance.coding import AppearanceSettings, lambda_for_quality

        appearance = AppearanceSettings(lam=lambda_for_quality(args.quality))
    report_progress = lambda line: sys.stderr.write(f"sadm: {line}\n")  # noqa: E731
    layered = conventional = None
    if choice is not None:
        from codec.conventional.clip import encode_with_conventional

        conventional = encode_with_conventional(wire, values, settings, clip.fps, clip.frames, choice,
                                                codec=args.conventional_codec, shot_changes=tracked.shot_change,
                                                appearance=appearance, found=tracked.found, rate_kbps=args.rate,
                                                progress=report_progress, extra_layers=motion_layer,
                                                regions=None if plan is None else plan.boxes)
        data, encoded = conventional.data, conventional.encoded
    elif with_appearance:
        from codec.appearance.clip import encode_with_appearance

        layered = encode_with_appearance(wire, values, settings, clip.fps, clip.frames, tracked.found, appearance,
                                         shot_changes=tracked.shot_change, rate_kbps=args.rate,
                                         progress=report_progress, extra_layers=motion_layer)
        data, encoded = layered.data, layered.encoded
    if not faceless:
        shown = tracked.found if plan is None else tracked.found | plan.regions  # gap frames with a region
        warn_missing_faces(shown, clip.first, "repeat the last parameters in the stream"
                           if choice is None else "are coded by the conventional layer")
    with AtomicPath(args.output) as tmp, open(tmp.path, "wb") as handle:
        handle.write(data)
    coded_seconds = time.perf_counter() - started
    if layered is not None or conventional is not None or motion_layer:  # what the decoder draws: decode it
        # (motion_layer holds every extra layer: the camera motion's and the surround's)
        from codec.decoder import decode_bytes, render_clip

        local = render_clip(decode_bytes(data, wire=wire, where=args.output), strict=True)
    on_model = tracked.found if choice is None else tracked.found & ~choice.conventional
    account = encoded.account
    bits = account.bits_per_frame()
    seconds = len(clip.frames) / float(clip.fps)
    no_face = int((~tracked.found).sum())
    print(f"encoded {len(clip.frames)} frames to {args.output}: {len(data)} bytes "
          f"({account.model_bytes} of them the embedded model)"
          + (f"; {no_face} without a face repeat the last parameters" if no_face and choice is None else ""))
    print(f"  rate: {bits['total']:.1f} bits/frame = {bits['total'] * float(clip.fps) / 1000:.3f} kbit/s "
          f"without the model (symbols {bits['symbols']:.1f}, framing {bits['framing']:.1f}, "
          f"header+end {bits['stream']:.1f} bits/frame)")
    kbps = bits["total"] * float(clip.fps) / 1000
    if layered is not None and args.rate is not None and abs(kbps - args.rate) > RATE_BAR * args.rate:
        sys.stderr.write(f"sadm: warning: {args.video}: the stream is at {kbps:.2f} kbit/s, not within "
                         f"{RATE_BAR:.0%} of --rate {args.rate:g} (the lowest or highest this clip reaches"
                         + (", the surround layer included" if surround is not None else "") + ")\n")
    if choice is not None:
        _print_layers(choice, conventional, account, len(clip.frames), args.rate)
    if layered is not None:
        how = f", {layered.passes} rate passes" if args.rate else ""
        if layered.fallback:
            from codec.appearance.clip import describe

            how += f"; {describe(layered.settings)}, as the default settings missed the rate by over 10 %"
        _print_appearance(layered.report, layered.lam, how)
    elif conventional is not None and conventional.appearance is not None:
        shared = conventional.shared_quality
        _print_appearance(conventional.appearance, appearance.lam if shared is None else lambda_for_quality(shared),
                          "" if shared is None else f", shared quality {shared:.1f}")
    if whole is not None:
        print("  " + whole.line())
    if surround is not None:
        fmt = surround.fmt
        codec = {v: k for k, v in CODEC_NAMES.items()}[fmt.codec]
        print(f"  surround layer: {len(surround.report.pictures)} pictures (every {surround.period} frames, {codec} "
              f"quality {fmt.quality} at {fmt.width}x{fmt.height}, {len(surround.report.segments)} segments); "
              f"{surround.report.packet_bytes} + {surround.report.field_bytes} bytes")
    if motion is not None:
        print(f"  background layer: camera motion estimated on {motion.estimated} of the {motion.controls} control "
              f"frames of {motion.frames} (the rest interpolated), the body's motion on {motion.body_estimated}; "
              f"{motion.bytes} bytes of payload"
              + ("" if motion_layer else " (not sent: nothing estimated)"))
    if motion is not None and refresh is not None:
        spans = lambda runs: f"{len(runs)} ({sum(b - a for a, b in runs)} frames)"  # noqa: E731
        if refresh_quality is None:
            sent = f"none sent: even the cheapest does not fit --rate {args.rate:g}"
        else:
            sent = (f"{spans(refresh.persistent)} persistent segments, {spans(refresh.runs)} transient runs; "
                    f"{refresh.bytes} bytes of payload" + ("" if args.rate is None else
                                                            f" (at quality {refresh_quality} for --rate)"))
        print(f"  refresh layer: changes found on {refresh.detected} frames; {sent}")
    _print_scores(clip.frames, local, tracked.landmarks, on_model)
    print(f"  {seconds:.2f} s of video coded in {coded_seconds:.2f} s ({len(clip.frames) / coded_seconds:.0f} frames/s,"
          " tracking included" + (", refining included" if args.refine else "") + ")")
    return 0


RATE_BAR = 0.10
"""``--rate`` is met when the whole stream is within this fraction of the target; else a warning."""


def _whole_picture(args: argparse.Namespace) -> bool:
    """Check the whole-picture flags (one of ``--whole-picture``, ``--surround``,
    ``--camera-motion``; ``--surround-period`` only with a surround layer, ``--refresh`` only with
    the camera motion) and set ``args.surround``
    / ``args.camera_motion`` from ``--whole-picture``; True when the encoder is to choose."""
    given = [flag for flag, on in (("--whole-picture", args.whole_picture is not None), ("--surround", args.surround),
                                   ("--camera-motion", args.camera_motion)) if on]
    if len(given) > 1:
        raise SadmError(f"{' and '.join(given)}: give one of --whole-picture, --surround, --camera-motion (the "
                        "surround layer codes the scene itself; the camera motion moves the trained plate)")
    args.surround = args.surround or args.whole_picture == "surround"
    args.camera_motion = args.camera_motion or args.whole_picture == "camera-motion"
    auto = args.whole_picture == "auto"
    if args.surround_period is not None and not (args.surround or auto):
        raise SadmError("--surround-period sets the surround layer's period: give it with --surround or "
                        "--whole-picture auto")
    if args.refresh and not (args.camera_motion or auto):
        raise SadmError("--refresh refreshes the camera motion's plate: give it with --camera-motion or "
                        "--whole-picture auto")
    return auto


def _print_appearance(report, lam: float, how: str) -> None:
    """The appearance layer's line of `sadm encode`'s report (``how``: how lambda was chosen)."""
    kinds, parts = report.counts(), report.bytes_by_part
    print(f"  appearance layer (lambda {lam:.3g}{how}): {kinds.get('correction', 0)} corrections, "
          f"{kinds.get('innovation', 0)} innovations, {kinds.get('none', 0)} frames with SADM's prediction; "
          f"{parts['corrections']} + {parts['innovations']} bytes")


def _print_layers(choice, conventional, account, n_frames: int, rate) -> None:
    """Frames and bits per layer of a stream with the conventional layer (`sadm encode`'s report)."""
    from bitstream.layout import layer_name

    counts = choice.counts()
    why = ", ".join(f"{reason} {count}" for reason, count in counts.items() if reason not in ("model", "occluded"))
    fmt = conventional.fmt
    codec = {v: k for k, v in CODEC_NAMES.items()}[fmt.codec]
    occluded = counts.get("occluded", 0)
    print(f"  frames: {counts.get('model', 0) + occluded} by the model, {int(choice.conventional.sum())} by the "
          f"conventional layer ({why or 'none'}; {len(conventional.report.segments)} segments, {codec} quality "
          f"{fmt.quality} at {fmt.width}x{fmt.height}" + (f", {conventional.passes} rate passes" if rate else "")
          + ("" if conventional.shared_quality is None else f" on the quality all layers share, "
             f"{conventional.shared_quality:.1f}") + ")")
    if conventional.regions is not None:
        boxes = ", ".join(f"{box.width}x{box.height}" for _, _, box in conventional.regions.segments)
        print(f"  occluded: {occluded} of the model's frames carry a region over the face, coded conventionally "
              f"and composited ({len(conventional.regions.segments)} segments, boxes {boxes})")
    layers = account.layer_bits_per_frame()
    parts = [f"parameters {8 * (account.packet_bytes + account.header_bytes + account.end_bytes) / n_frames:.1f}"]
    parts += [f"{layer_name(layer)} {b['payload'] + b['framing']:.1f}" for layer, b in sorted(layers.items())]
    print("  bits/frame by layer: " + ", ".join(parts))
    if rate is not None and conventional.tried and min(kbps for _, _, kbps in conventional.tried) > rate:
        sys.stderr.write(f"sadm: warning: {rate:g} kbit/s is under what the conventional layer can reach on "
                         f"these frames (its coarsest setting at 1/{fmt.scale} size); the stream is over it\n")
    if "other person" in counts:
        sys.stderr.write(f"sadm: warning: {counts['other person']} frames show a face far from the model's "
                         "appearance (another person?); they are coded by the conventional layer\n")


def _print_scores(frames, local, landmarks, on_model) -> None:
    """Luma PSNR of the local reconstruction: face and head over the model's frames, full frame
    over every frame (the conventional layer's and the faceless ones scored on the full frame)."""
    from codec.metrics import clip_scores, psnr

    full = np.array([psnr(a[..., 0], b[..., 0]) for a, b in zip(frames, local, strict=True)])
    line = "  local reconstruction: "
    if on_model.any():
        scores = clip_scores(frames[on_model], local[on_model], landmarks[on_model])
        line += (f"face {scores['face_psnr'].mean():.2f} dB, head {scores['head_psnr'].mean():.2f} dB, full "
                 f"{scores['full_psnr'].mean():.2f} dB")
        if on_model.all():
            print(line + " (luma PSNR)")
            return
        line += f" over the model's {int(on_model.sum())} frames; "
    print(line + f"full {full.mean():.2f} dB over all {len(frames)} frames (luma PSNR)")


def cmd_decode(args: argparse.Namespace) -> int:
    from bitstream.output_bound import OutputLimits
    from codec.decoder import damage_report, decode_bytes, iter_frames
    from codec.progress import progress
    from codec.video import output_kind, write_video

    output_kind(args.output)
    data = _read_stream(args.stream)
    clip = decode_bytes(data, args.model, args.stream, limits=OutputLimits(args.max_frames, args.max_bytes))
    if len(clip.values) == 0:
        raise SadmError(f"{args.stream}: no decodable frame in the stream")
    notices: list[str] = []
    frames = progress(iter_frames(clip, strict=args.strict, notices=notices, where=args.stream), len(clip.values),
                      "decode")  # rendered one at a time
    count = write_video(args.output, frames, clip.stream.header.frame_rate)
    problems = damage_report(clip) + notices
    for line in problems:
        sys.stderr.write(f"sadm: warning: {args.stream}: {line}\n")
    concealed = f" ({clip.concealed} concealed)" if clip.concealed else ""
    print(f"decoded {count} frames to {args.output}{concealed}")
    if clip.capped:
        sys.stderr.write(f"sadm: warning: {args.output} holds the first {count} frames only: the stream goes on "
                         "past the cap (--max-frames / --max-bytes)\n")
        return 1
    return 1 if (args.strict and problems) else 0


def stream_info(data: bytes, where: str) -> dict:
    """Header fields and the bit accounting of a stream, as a JSON-ready dict."""
    from bitstream.errors import BitstreamError
    from bitstream.pipeline import decode_stream

    try:
        stream = decode_stream(data, tally=True)
    except BitstreamError as exc:  # an unusable stream header: name the file
        raise SadmError(f"{where}: {exc}") from None
    header = stream.header
    account = stream.account
    n_frames = stream.n_frames
    fps = float(header.frame_rate)
    duration = n_frames / fps if fps else 0.0
    n_s, n_g = header.n_shape, header.n_texture
    # Split the payload by group in proportion to the coder's ideal code lengths per component.
    split = _group_split(stream)
    bits = account.bits_per_frame()
    per_frame_total = bits["total"]
    model_bytes = account.model_bytes
    info = {
        "file": where,
        "format_version": header.version,
        "frame_rate": f"{header.fps_num}/{header.fps_den}",
        "fps": fps,
        "frame_size": [header.width, header.height],
        "components": {"pose": header.n_pose, "shape": n_s, "texture": n_g},
        "intra_period": header.intra_period,
        "frames_per_packet": header.frames_per_packet,
        "model_fingerprint": header.fingerprint.hex(),
        "model_embedded": header.model_embedded,
        "frames": n_frames,
        "frames_expected": stream.expected_frames,
        "momentum": header.prediction.tolist(),
        "duration_s": duration,
        "bytes": {"total": len(data), "header": account.header_bytes, "model": model_bytes,
                  "packets": account.packet_bytes, "end": account.end_bytes},
        "packets": account.n_packets,
        "bits_per_frame": {**split, "framing": bits["framing"], "header_and_end": bits["stream"],
                           "total": per_frame_total},
        "kbps": {
            "without_model": per_frame_total * fps / 1000,
            "with_model_over_clip": (per_frame_total * fps + (8 * model_bytes / duration if duration else 0)) / 1000,
            "with_model_over_10_min_call": (per_frame_total * fps + 8 * model_bytes / CALL_SECONDS) / 1000,
        },
        "events": [str(e) for e in stream.events],
    }
    info["layers"] = _layer_split(stream)
    return info


def _layer_split(stream) -> dict[str, dict[str, float]]:
    """Bits per frame of each layer by part: the appearance layer's setup, corrections,
    innovations and fields (its payload, read without the model), the conventional layer's codec
    packets and entry fields (and the frames and segments it codes), and every layer's item framing."""
    from bitstream.layout import APPEARANCE, CONVENTIONAL, REFRESH, REGION, SURROUND, layer_name
    from codec.appearance.coding import payload_parts
    from codec.conventional.layer import payload_bytes
    from codec.conventional.region_layer import payload_bytes as region_bytes
    from codec.motion.refresh import payload_bytes as refresh_bytes
    from codec.surround.layer import payload_bytes as surround_bytes

    n = max(stream.account.n_frames, 1)
    out = {}
    for layer, bits in stream.account.layer_bits_per_frame().items():
        entry = {"framing": bits["framing"], "payload": bits["payload"]}
        if layer == APPEARANCE:
            entry.update({part: 8 * size / n for part, size in payload_parts(stream.layers.get(layer, {})).items()})
        if layer in (CONVENTIONAL, REGION, REFRESH):
            header = stream.header
            parts = (payload_bytes(stream.layers.get(layer, {})) if layer == CONVENTIONAL
                     else (region_bytes if layer == REGION else refresh_bytes)(stream.layers.get(layer, {}),
                                                                               header.width, header.height))
            entry.update({"frames": parts["frames"], "segments": parts["segments"],
                          "packets": 8 * parts["packets"] / n, "fields": 8 * parts["fields"] / n})
        if layer == SURROUND:
            parts = surround_bytes(stream.layers.get(layer, {}))
            entry.update({"pictures": parts["pictures"], "segments": parts["segments"],
                          "packets": 8 * parts["packets"] / n, "fields": 8 * parts["fields"] / n})
        out[layer_name(layer)] = entry
    return out


def _group_split(stream) -> dict[str, float]:
    """Payload bits per frame attributed to pose / shape / texture by their ideal code lengths, over
    the packets that decoded (damaged ones are reported as events)."""
    header, tally = stream.header, stream.tally
    if tally is None:  # no packet decoder was set up
        return {"symbols": 0.0}
    frames = max(tally.frames, 1)
    ideal = tally.component_bits.sum()
    n_pose, n_shape = header.n_pose, header.n_shape
    groups = {"pose": tally.component_bits[:n_pose].sum(),
              "shape": tally.component_bits[n_pose : n_pose + n_shape].sum(),
              "texture": tally.component_bits[n_pose + n_shape :].sum()}
    if ideal <= 0:
        return {"symbols": tally.payload_bits / frames}
    # Scale ideal lengths so the groups add up to the real payload (the difference is the flush).
    return {k: float(v / ideal * tally.payload_bits / frames) for k, v in groups.items()}


def cmd_info(args: argparse.Namespace) -> int:
    data = _read_stream(args.stream)
    info = stream_info(data, args.stream)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    b, k = info["bits_per_frame"], info["kbps"]
    print(f"{args.stream}: sadm stream version {info['format_version']}, {info['frame_size'][0]}x"
          f"{info['frame_size'][1]} at {info['fps']:.3f} fps")
    print(f"  {info['frames']} frames ({info['duration_s']:.2f} s) in {info['packets']} packets; components "
          f"pose {info['components']['pose']}, shape {info['components']['shape']}, texture "
          f"{info['components']['texture']}; intra every {info['intra_period']} frames")
    if info["frames_expected"] is not None and info["frames_expected"] != info["frames"]:
        print(f"  the stream says it has {info['frames_expected']} frames: it is cut short")
    if any(info["momentum"]):
        print("  prediction momentum per component: " + " ".join(f"{a:g}" for a in info["momentum"]))
    print(f"  bytes: header {info['bytes']['header']}, model {info['bytes']['model']}, packets "
          f"{info['bytes']['packets']}, end {info['bytes']['end']}, total {info['bytes']['total']}")
    split = ", ".join(f"{name} {b[name]:.1f}" for name in ("pose", "shape", "texture", "symbols") if name in b)
    print(f"  bits/frame: {split}, framing {b['framing']:.1f}, header+end {b['header_and_end']:.1f}, "
          f"total {b['total']:.1f}")
    for name, parts in info["layers"].items():
        counted = ("payload", "frames", "segments", "pictures")
        detail = ", ".join(f"{part} {value:.1f}" for part, value in parts.items() if part not in counted)
        frames = (f" over {parts['frames']} of {info['frames']} frames in {parts['segments']} segments"
                  if "frames" in parts else "")
        if "pictures" in parts:
            frames = f": {parts['pictures']} pictures of {info['frames']} frames in {parts['segments']} segments"
        print(f"  {name} layer bits/frame: {detail} (payload {parts['payload']:.1f}){frames}")
    print(f"  kbit/s: {k['without_model']:.3f} without the model, {k['with_model_over_clip']:.3f} with it "
          f"amortised over this clip, {k['with_model_over_10_min_call']:.3f} over a 10-minute call")
    for event in info["events"]:
        print(f"  event: {event}")
    return 0
