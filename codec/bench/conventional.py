"""Conventional-codec baselines (H.264, HEVC, AV1, VP9) run in memory through PyAV.

Why this exists: the SADM codec sends a face at about 1 kbit/s, and the fair question is what a
conventional low-delay codec does at (or as near as it can get to) that rate.  This module encodes a
clip with libx264, libx265, libsvtav1 or libvpx-vp9, decodes it back, and reports the *achieved*
rate from the actual bytes, so that rate-distortion points can be compared with the SADM curve.

Design decisions (each one affects the rate that gets reported):

* **Low delay, no reordering.**  Every codec is configured IPPP...: no B-frames / alt-ref frames,
  no encoder lookahead (``rc-lookahead=0`` / ``lag-in-frames=0`` / SVT-AV1 low-delay prediction
  structure), one key frame at the start and no periodic intra refresh inside the clip.  A
  talking-head call cannot wait for future frames, and the SADM codec does not either.
* **One-pass rate control** (two-pass needs a stats file and gives the encoder knowledge of the
  future, which a live call does not have).  Two ways to meet a target (`encode_decode`'s
  ``rate_control``):
  ``"target"`` (default) - the codec's own rate control.  x264/x265: ABR without a VBV (the buffer
  is unconstrained, i.e. the largest possible); SVT-AV1: CBR (the only rate control its low-delay
  structure accepts) with SVT's largest buffer, ``buf-sz=10000`` ms, and its default 600 ms
  initial/optimal fullness (starting with a full 10 s buffer let CBR overspend a 4 s clip by 45%);
  VP9: one-pass VBR with libvpx's default 6 s buffer.  At these rates and lengths this misses the
  target by tens of percent, and x264's ABR starves its key frame: on carphone it lands 2.5-5 dB
  *below* x264's own constant-quality curve at the same achieved rate.
  ``"crf-search"`` - bisect the constant-quality knob (CRF) of one-pass low-delay encodes for the
  best run at or under the target: what a well-tuned live encoder would settle at, and close to
  the 2-pass runs the team used before.  Use it for rate-distortion curves.
  Either way `CodedClip.kbps` is computed from the bytes, never copied from the target.
* **Tuned for PSNR, slow presets**: x264/x265 ``tune=psnr`` (no psycho-visual tweaks that cost
  PSNR), SVT-AV1's default PSNR tune; presets x264/x265 ``veryslow``, SVT-AV1 ``4``, VP9
  ``cpu-used=1`` (the clips are tiny, and the baseline should be each codec at its best).
* **What is counted.**  `CodedClip.bytes` is the codec payload a transmission has to carry:
  H.264/HEVC NAL units *without* their Annex-B start codes, AV1 OBUs *without* temporal delimiters,
  VP9 frames as produced.  Per-frame framing (start codes, IVF frame headers, AV1 temporal
  delimiters) is container/transport overhead - RTP, MP4 and Matroska all replace or drop it -
  and is reported separately in ``settings["overhead_bytes"]``.  The SADM rate is likewise quoted
  "without framing".  Encoder "user data" SEI messages that only carry the encoder's name and
  options (x264 ~600 bytes, x265 ~2.3 kB: several kbit/s on a 4 s clip!) are turned off (x265
  ``info=0``) or removed from the stream before it is decoded (x264, which has no switch); the
  decode of the stream *without* them proves they are not needed.  Parameter sets (SPS/PPS/VPS,
  the AV1 sequence header) are in-band and counted.
* **Colour.**  Frames come in and go out as BGR uint8 (OpenCV order); the codecs see yuv420p
  8-bit (BT.601 limited range via swscale).  The colour conversion and 4:2:0 subsampling alone
  lose some chroma detail; luma is round-tripped almost exactly.
* **Crop.**  With ``crop=(x, y, w, h)`` only that fixed window is encoded, and
  `CodedClip.frames` holds the decoded *window only*, shape (N, h, w, 3), with `CodedClip.box`
  telling where it sits.  Score it against `CodedClip.reference(frames_bgr)`.  Nothing outside the
  window is invented.  If a codec needs a bigger or differently-sized picture (even sizes for
  4:2:0, x265 >= 16 px, SVT-AV1 >= 64 px) the window is edge-padded before encoding, the padding
  is coded and *counted*, and cut off again after decoding (``settings["coded_size"]``).
* **Single-threaded** encoders and decoders: deterministic output (tests compare byte counts) and
  per-frame timings that do not depend on the machine's core count.

Units: rates in kbit/s (1000 bit/s), sizes in bytes unless named ``bits``, times in seconds.
Each codec's options and payload parser are `codec.bench.codec_specs`'; this module runs them.
"""

from __future__ import annotations

import io
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cache

import av
import numpy as np

from codec.bench.codec_specs import SPECS
from codec.errors import SadmError

__all__ = [
    "CODECS",
    "CodecUnavailable",
    "CodedClip",
    "available_codecs",
    "RATE_CONTROLS",
    "encode_decode",
    "encode_decode_quality",
    "face_crop_box",
    "fps_fraction",
    "lowest_reachable_rate",
]

# SVT-AV1 prints a banner and "info" lines to stderr from C; keep errors only unless the user set it.
os.environ.setdefault("SVT_LOG", "1")

CODECS: tuple[str, ...] = ("libx264", "libx265", "libsvtav1", "libvpx-vp9")
"""The encoders this module knows how to configure, in the order benchmarks list them."""


class CodecUnavailable(SadmError):  # noqa: N818 - the benchmark's agreed name
    """The requested encoder (or its decoder) is unknown or not built into this PyAV.

    Benchmarks catch this one type to skip a codec with a warning instead of failing.
    """


@dataclass
class CodedClip:
    """One encode/decode run of a conventional codec.

    Attributes:
        codec: encoder name (``"libx264"``...).
        target_kbps: the requested rate, kbit/s; ``nan`` for a fixed-quality/quantiser run.
        bytes: codec payload bytes (see module docstring for what is and is not counted).
        kbps: achieved rate, ``bytes * 8 / (frames / fps) / 1000`` kbit/s.
        bits_per_frame: ``bytes * 8 / frames``.
        frames: decoded frames, (N, H, W, 3) uint8 BGR, frame i decoded from input frame i; with a
            crop, (N, h, w, 3) holding the crop window only.
        encode_seconds: wall time of colour conversion + encoding + muxing, whole clip.
        decode_seconds: wall time of demuxing + decoding + colour conversion, whole clip.
        settings: everything needed to reproduce the run (options passed, rate-control mode,
            coded size, fps as a fraction, per-kind overhead bytes, container bytes ...).
        box: ``(x, y, w, h)`` of the encoded window in the input frames; the full frame if no crop.
        frame_bytes: payload bytes of each coded frame in decode order (the first one is the key
            frame, usually most of a low-rate clip).
    """

    codec: str
    target_kbps: float
    bytes: int
    kbps: float
    bits_per_frame: float
    frames: np.ndarray
    encode_seconds: float
    decode_seconds: float
    settings: dict
    box: tuple[int, int, int, int] = (0, 0, 0, 0)
    frame_bytes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def reference(self, frames_bgr: np.ndarray) -> np.ndarray:
        """The region of the *original* frames that `frames` reconstructs (a view, no copy)."""
        x, y, w, h = self.box
        return np.asarray(frames_bgr)[:, y : y + h, x : x + w]

    @property
    def encode_ms_per_frame(self) -> float:
        """Encode time per frame, milliseconds."""
        return 1000.0 * self.encode_seconds / max(len(self.frames), 1)

    @property
    def decode_ms_per_frame(self) -> float:
        """Decode time per frame, milliseconds."""
        return 1000.0 * self.decode_seconds / max(len(self.frames), 1)


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------


def fps_fraction(fps: float | Fraction) -> Fraction:
    """Exact frame rate: NTSC-style rates (29.97, 23.976, 59.94 ...) become n*1000/1001.

    Codecs and muxers want a rational time base; 29.97 read from a file is really 30000/1001, and
    using 2997/100 instead would make every duration (and so every kbit/s figure) off by 1e-5.
    """
    if isinstance(fps, Fraction):
        return fps
    fps = float(fps)
    if not fps > 0 or not math.isfinite(fps):
        raise ValueError(f"fps must be a positive finite number, got {fps}")
    n = round(fps * 1.001)
    if abs(fps - round(fps)) > 1e-3 and abs(fps - n * 1000 / 1001) < 5e-3:
        return Fraction(n * 1000, 1001)
    return Fraction(fps).limit_denominator(1001)


def _decoder_for(codec: str) -> str:
    for name in SPECS[codec].decoders:
        try:
            av.codec.Codec(name, "r")
        except Exception:  # noqa: BLE001 - PyAV raises several types for "not built in"
            continue
        return name
    raise CodecUnavailable(f"no decoder for {codec} in this PyAV (tried {', '.join(SPECS[codec].decoders)})")


@cache
def _probe(codec: str) -> str | None:
    """None if `codec` can encode a tiny clip here and be decoded, else the reason it cannot."""
    if codec not in SPECS:
        return f"unknown codec {codec!r}; known: {', '.join(CODECS)}"
    try:
        av.codec.Codec(codec, "w")
    except Exception as exc:  # noqa: BLE001
        return f"PyAV has no encoder {codec!r}: {exc}"
    try:
        _decoder_for(codec)
        ctx = av.CodecContext.create(codec, "w")
        ctx.width = ctx.height = 64
        ctx.pix_fmt = "yuv420p"
        ctx.time_base = Fraction(1, 30)
        ctx.framerate = Fraction(30)
        ctx.options = SPECS[codec].rate_options(SPECS[codec].default_preset)
        ctx.bit_rate = 100_000
        ctx.open()
        del ctx  # PyAV frees the context when it is collected
    except CodecUnavailable as exc:
        return str(exc)
    except Exception as exc:  # noqa: BLE001
        return f"{codec} would not open: {exc}"
    return None


def available_codecs() -> list[str]:
    """Those of `CODECS` this PyAV can open for encoding (and decode back), in `CODECS` order."""
    return [c for c in CODECS if _probe(c) is None]


def _require(codec: str) -> None:
    reason = _probe(codec)
    if reason is not None:
        raise CodecUnavailable(reason)


def _coded_size(codec: str, w: int, h: int) -> tuple[int, int]:
    """Picture size the encoder is given: even (4:2:0) and at least the codec's minimum."""
    m = SPECS[codec].min_size
    return max(w + (w & 1), m), max(h + (h & 1), m)


def _as_frames(frames_bgr: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames_bgr)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or len(frames) == 0:
        raise ValueError(f"frames must be (N, H, W, 3) uint8 BGR, N >= 1; got {frames.shape} {frames.dtype}")
    return frames


def _check_box(box: Sequence[int], shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    x, y, w, h = (int(v) for v in box)
    H, W = shape[1], shape[2]
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise ValueError(f"crop {(x, y, w, h)} is not inside the {W}x{H} frame")
    return x, y, w, h


# ----------------------------------------------------------------------------------------------
# Encode / decode
# ----------------------------------------------------------------------------------------------


def _run(
    frames_bgr: np.ndarray,
    fps: float | Fraction,
    codec: str,
    target_kbps: float,
    options: dict[str, str],
    crop: Sequence[int] | None,
    label: str,
) -> CodedClip:
    """Encode `frames_bgr` (or its crop) with `options`, decode it back, account for the bytes."""
    _require(codec)
    spec = SPECS[codec]
    frames = _as_frames(frames_bgr)
    n = len(frames)
    box = _check_box(crop, frames.shape) if crop is not None else (0, 0, frames.shape[2], frames.shape[1])
    x, y, w, h = box
    cw, ch = _coded_size(codec, w, h)
    src = frames[:, y : y + h, x : x + w]
    if (cw, ch) != (w, h):  # edge-pad to what the codec accepts; the padding is coded and counted
        src = np.pad(src, ((0, 0), (0, ch - h), (0, cw - w), (0, 0)), mode="edge")
    src = np.ascontiguousarray(src)
    rate = fps_fraction(fps)
    tb = 1 / rate

    overhead: dict[str, int] = {}
    frame_bytes: list[int] = []
    buf = io.BytesIO()
    t0 = time.perf_counter()
    out = av.open(buf, mode="w", format=spec.muxer)
    try:
        stream = out.add_stream(codec, rate=rate, options=dict(options))
        stream.width, stream.height = cw, ch
        stream.pix_fmt = "yuv420p"
        stream.time_base = tb
        if math.isfinite(target_kbps):
            stream.bit_rate = max(int(round(target_kbps * 1000)), 1)

        def mux(packets: list[av.Packet]) -> None:
            for pkt in packets:
                raw = bytes(pkt)
                to_mux, acct = spec.payload(raw)
                frame_bytes.append(acct.pop("_payload"))
                for k, v in acct.items():
                    overhead[k] = overhead.get(k, 0) + v
                if to_mux is not raw:
                    new = av.Packet(to_mux)
                    new.pts, new.dts, new.time_base = pkt.pts, pkt.dts, pkt.time_base
                    new.is_keyframe = pkt.is_keyframe
                    new.stream = stream
                    pkt = new
                out.mux(pkt)

        for i in range(n):
            vf = av.VideoFrame.from_ndarray(src[i], format="bgr24").reformat(format="yuv420p")
            vf.pts = i
            vf.time_base = tb
            mux(stream.encode(vf))
        mux(stream.encode(None))  # flush: encoders with internal delay release their last frames
    except av.error.FFmpegError as exc:
        raise SadmError(f"{codec} failed to encode with {options}: {exc}") from exc
    finally:
        out.close()
    encode_seconds = time.perf_counter() - t0
    data = buf.getvalue()

    t0 = time.perf_counter()
    decoded = np.empty((n, ch, cw, 3), dtype=np.uint8)
    count = 0
    dec = av.CodecContext.create(_decoder_for(codec), "r")
    dec.thread_count = 1
    inp = av.open(io.BytesIO(data), mode="r", format=spec.muxer)
    try:
        packets = [p for p in inp.demux(inp.streams.video[0]) if p.size > 0] + [None]
        for pkt in packets:
            for vf in dec.decode(pkt):
                if count >= n:
                    raise SadmError(f"{codec}: decoder returned more than the {n} frames encoded")
                decoded[count] = vf.to_ndarray(format="bgr24")
                count += 1
    finally:
        inp.close()
    decode_seconds = time.perf_counter() - t0
    if count != n:
        raise SadmError(f"{codec}: {n} frames encoded but {count} decoded (dropped frames?)")
    if len(frame_bytes) != n:
        raise SadmError(f"{codec}: {n} frames encoded but {len(frame_bytes)} packets came out")

    payload = int(sum(frame_bytes))
    seconds = n / rate
    framing = sum(v for k, v in overhead.items() if k != "info_sei_removed")  # in `data` but not payload
    overhead["container"] = len(data) - payload - framing
    settings = {
        "label": label,
        "options": dict(options),
        "rate_control": "target" if math.isfinite(target_kbps) else "fixed quality/quantiser",
        "bit_rate": int(stream.bit_rate or 0),
        "fps": f"{rate.numerator}/{rate.denominator}",
        "coded_size": (cw, ch),
        "pix_fmt": "yuv420p",
        "muxer": spec.muxer,
        "decoder": dec.name,
        "stream_bytes": len(data),
        "overhead_bytes": overhead,
    }
    return CodedClip(
        codec=codec,
        target_kbps=float(target_kbps),
        bytes=payload,
        kbps=float(payload * 8 / seconds / 1000),
        bits_per_frame=payload * 8 / n,
        frames=np.ascontiguousarray(decoded[:, :h, :w]) if (cw, ch) != (w, h) else decoded,
        encode_seconds=encode_seconds,
        decode_seconds=decode_seconds,
        settings=settings,
        box=box,
        frame_bytes=np.asarray(frame_bytes, dtype=np.int64),
    )


RATE_CONTROLS: tuple[str, ...] = ("target", "crf-search")
"""How `encode_decode` meets a target rate; see its docstring."""


def encode_decode(
    frames_bgr: np.ndarray,
    fps: float | Fraction,
    codec: str,
    target_kbps: float,
    *,
    crop: tuple[int, int, int, int] | None = None,
    rate_control: str = "target",
    preset: str | None = None,
    extra_options: dict[str, str] | None = None,
) -> CodedClip:
    """Encode a clip with low-delay settings at about `target_kbps`, decode it, account the bytes.

    Args:
        frames_bgr: (N, H, W, 3) uint8 BGR frames (as cv2.VideoCapture gives them).
        fps: frame rate, frames/s (29.97 is taken as 30000/1001, see `fps_fraction`).
        codec: one of `CODECS`.
        target_kbps: target rate, kbit/s.  The achieved rate is `CodedClip.kbps`, from the bytes.
        crop: ``(x, y, w, h)`` window to encode instead of the full frame (module docstring).
        rate_control:
            ``"target"`` (default): the codec's own one-pass rate control at the target (x264/x265
            ABR, SVT-AV1 CBR, VP9 VBR; see module docstring).  What a live encoder does, but at
            these rates and clip lengths it can miss the target by tens of percent, and x264's ABR
            in particular starves the key frame: on carphone it is ~2.5 dB below x264's own
            constant-quality curve at the same achieved rate.
            ``"crf-search"``: bisect the codec's constant-quality knob (CRF; VP9 constant-q crf),
            still one pass and low delay per encode, for the best-quality run whose achieved rate is
            <= the target (``settings["crf_search"]`` lists every run).  Comparable to the 2-pass
            runs the team used before; it costs ~8 encodes.  If even the coarsest setting exceeds
            the target, the floor runs of `lowest_reachable_rate` are tried too; if none of them
            meets it either, the lowest-rate run is returned and ``settings["target_reached"]``
            is False.
        preset: encoder speed preset; default is a slow, strong one per codec (x264/x265
            ``veryslow``, SVT-AV1 ``4``, VP9 ``cpu-used=1``): these clips are tiny, and the baseline
            should be the codec at its best, not at its fastest.
        extra_options: encoder options merged over the defaults (PyAV/FFmpeg option names;
            replacing ``x264-params``/``x265-params``/``svtav1-params`` replaces the whole string).

    Raises:
        CodecUnavailable: `codec` is unknown or not built into this PyAV.
        SadmError: the encoder refused the options or frames were lost.
    """
    _require(codec)
    if not target_kbps > 0:
        raise ValueError(f"target_kbps must be > 0, got {target_kbps}")
    if rate_control not in RATE_CONTROLS:
        raise ValueError(f"rate_control must be one of {RATE_CONTROLS}, got {rate_control!r}")
    spec = SPECS[codec]
    preset = preset or spec.default_preset
    if rate_control == "target":
        options = {**spec.rate_options(preset), **(extra_options or {})}
        return _run(frames_bgr, fps, codec, float(target_kbps), options, crop, "target")

    best_q, worst_q, step = spec.quality_range
    runs: dict[float, CodedClip] = {}

    def at(q: float) -> CodedClip:
        q = float(np.clip(round(q / step) * step, min(best_q, worst_q), max(best_q, worst_q)))
        if q not in runs:
            options = {**spec.quality_options(preset, q), **(extra_options or {})}
            runs[q] = _run(frames_bgr, fps, codec, math.nan, options, crop, f"crf{q:g}")
        return runs[q]

    # Rate falls as q rises.  Keep lo = a q known to exceed the target, hi = one known to meet it.
    lo, hi = best_q, worst_q
    if at(hi).kbps <= target_kbps:
        while abs(hi - lo) > step * 1.01:
            mid = (lo + hi) / 2
            if at(mid).kbps <= target_kbps:
                hi = mid
            else:
                lo = mid
    tried = {f"crf{q:g}": c for q, c in sorted(runs.items())}
    if at(worst_q).kbps > target_kbps:
        # Even the coarsest CRF overshoots (VP9's crf keeps its key frame fine): try the floor runs.
        for label, kbps, options in spec.floor_options(preset):
            tried[label] = _run(frames_bgr, fps, codec, kbps, options, crop, label)
    under = [c for c in tried.values() if c.kbps <= target_kbps]
    chosen = max(under, key=lambda c: c.kbps) if under else min(tried.values(), key=lambda c: c.bytes)
    chosen.settings["target_reached"] = bool(under)
    chosen.settings["crf_search"] = {label: round(c.kbps, 3) for label, c in tried.items()}
    chosen.settings["rate_control"] = "crf-search"
    chosen.target_kbps = float(target_kbps)
    return chosen


def encode_decode_quality(
    frames_bgr: np.ndarray,
    fps: float | Fraction,
    codec: str,
    quality: float,
    *,
    crop: tuple[int, int, int, int] | None = None,
    preset: str | None = None,
    extra_options: dict[str, str] | None = None,
) -> CodedClip:
    """One low-delay encode at a fixed constant-quality setting (CRF; VP9 constant-q crf).

    `quality` is on the codec's own scale (x264/x265 CRF 0-51, SVT-AV1 CRF 1-70, VP9 0-63; larger
    = coarser).  For rate-distortion sweeps: a CRF ladder gives each codec its best curve without
    any rate-control transient.  `CodedClip.target_kbps` is ``nan``.
    """
    _require(codec)
    spec = SPECS[codec]
    preset = preset or spec.default_preset
    options = {**spec.quality_options(preset, float(quality)), **(extra_options or {})}
    return _run(frames_bgr, fps, codec, math.nan, options, crop, f"crf{float(quality):g}")


def lowest_reachable_rate(
    frames_bgr: np.ndarray,
    fps: float | Fraction,
    codec: str,
    *,
    crop: tuple[int, int, int, int] | None = None,
    preset: str | None = None,
) -> CodedClip:
    """The codec's floor: the fewest bytes it produces for this clip under the low-delay settings.

    Tries the coarsest constant-quality setting (x264/x265 CRF 51, SVT-AV1 CRF 70, VP9 crf 63),
    the coarsest constant quantiser (x264/x265 QP 51, SVT-AV1 CQP 70, VP9 q 63) and the rate
    control asked for 1 kbit/s with the quantiser cap at its maximum, and returns whichever run has
    the fewest payload bytes (``settings["label"]`` says which; ``settings["floor_candidates"]``
    gives the kbit/s of each).  Below this the codec cannot go without dropping frames or
    resolution, which these settings do not allow.  The key frame is typically a large share of
    the floor (`CodedClip.frame_bytes[0]`), so a shorter clip has a higher floor.
    """
    _require(codec)
    spec = SPECS[codec]
    preset = preset or spec.default_preset
    worst_q = spec.quality_range[1]
    candidates = [(f"crf{worst_q:g}", math.nan, spec.quality_options(preset, worst_q))]
    candidates += spec.floor_options(preset)
    best: CodedClip | None = None
    tried: dict[str, float] = {}
    last_error: SadmError | None = None
    for label, kbps, options in candidates:
        try:
            clip = _run(frames_bgr, fps, codec, kbps, options, crop, label)
        except SadmError as exc:
            tried[label] = math.nan
            last_error = exc
            continue
        tried[label] = round(clip.kbps, 3)
        if best is None or clip.bytes < best.bytes:
            best = clip
    if best is None:
        assert last_error is not None
        raise last_error
    best.settings["floor_candidates"] = tried
    return best


# ----------------------------------------------------------------------------------------------
# Face crop
# ----------------------------------------------------------------------------------------------


def face_crop_box(
    points: np.ndarray | Sequence[Sequence[float]],
    frame_shape: Sequence[int],
    margin: float = 0.3,
    *,
    multiple: int = 2,
) -> tuple[int, int, int, int]:
    """A fixed ``(x, y, w, h)`` window holding the face in every frame of a clip.

    Args:
        points: face points in pixels, ``(..., 2)`` as (x, y): landmarks (N, 68, 2) of a whole clip,
            or just two corners ``[[left, top], [right, bottom]]`` of a detector box.
        frame_shape: ``(H, W, ...)`` of the frames.
        margin: fraction of the points' bounding box added on *each* side (0.3 = 1.6x enlargement),
            so the window also holds forehead, chin and some background around the landmarks.
        multiple: width and height are made multiples of this (2: 4:2:0 codecs need even sizes).
            The window is clipped to the frame; codecs with a minimum picture size (SVT-AV1: 64)
            are served by padding inside `encode_decode`, not by growing the box.

    Returns:
        ``(x, y, w, h)`` integers, ``0 <= x``, ``x + w <= W`` (same for y), ``w % multiple == 0``.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError("face_crop_box needs at least one finite point")
    H, W = int(frame_shape[0]), int(frame_shape[1])
    if multiple < 1 or min(W, H) < multiple:
        raise ValueError(f"cannot fit a multiple-of-{multiple} box in a {W}x{H} frame")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = margin * (hi - lo)
    x0, y0 = np.floor(lo - pad).astype(int)
    x1, y1 = np.ceil(hi + pad).astype(int)

    def fit(a: int, b: int, size: int) -> tuple[int, int]:
        a, b = max(a, 0), min(b, size)
        length = max(b - a, multiple)
        length = min(-(-length // multiple) * multiple, size - size % multiple)  # round up, fit
        centre = (a + b) / 2
        start = int(round(centre - length / 2))
        start = min(max(start, 0), size - length)
        return start, length

    x, w = fit(int(x0), int(x1), W)
    y, h = fit(int(y0), int(y1), H)
    return x, y, w, h
