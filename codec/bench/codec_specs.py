"""How each conventional codec is configured and its bytes counted: low-delay options for one-pass
rate control, constant quality and the coarsest settings (the floor), and the payload parser that
strips container framing (NAL units, OBUs, frames) so only what a codec must send is counted."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class _Spec:
    """How to drive one encoder: muxer, matching decoder(s), size limits, option builders."""

    muxer: str  # raw elementary-stream muxer for the in-memory stream
    decoders: tuple[str, ...]  # tried in order; first one PyAV has wins
    min_size: int  # smallest width/height the encoder accepts (pixels)
    default_preset: str
    rate_options: Callable[[str], dict[str, str]]  # preset -> options for rate control at a target
    quality_options: Callable[[str, float], dict[str, str]]  # (preset, CRF-like q) -> options
    quality_range: tuple[float, float, float]  # (best q, worst q, step) of the constant-quality knob
    floor_options: Callable[[str], list[tuple[str, float, dict[str, str]]]]  # -> [(label, kbps, opts)]
    payload: Callable[[bytes], tuple[bytes, dict[str, int]]]  # packet -> (bytes to mux, byte accounting)


# -- bitstream accounting ----------------------------------------------------------------------


def _annexb_nals(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each NAL unit's bytes in an Annex-B packet, start codes excluded.

    Emulation prevention guarantees ``00 00 01`` never occurs inside a NAL unit, so splitting on
    it is exact; a zero byte just before a start code belongs to the 4-byte start code (or is a
    trailing_zero_8bits), i.e. to the framing, not to the NAL unit.
    """
    marks = []
    i = data.find(b"\x00\x00\x01")
    while i >= 0:
        marks.append(i)
        i = data.find(b"\x00\x00\x01", i + 3)
    out = []
    for k, m in enumerate(marks):
        end = marks[k + 1] if k + 1 < len(marks) else len(data)
        while end > m + 3 and data[end - 1] == 0 and k + 1 < len(marks):
            end -= 1  # zero bytes before the next start code: framing
        out.append((m + 3, end))
    return out


def _h264_payload(pkt: bytes) -> tuple[bytes, dict[str, int]]:
    """Drop x264's "user data unregistered" SEI (encoder name/options); count NALs sans start codes."""
    keep = bytearray()
    payload = 0
    sei = 0
    for s, e in _annexb_nals(pkt):
        nal_type = pkt[s] & 0x1F
        if nal_type == 6 and e - s > 1 and pkt[s + 1] == 5:  # SEI whose first message is type 5
            sei += e - s + 4
            continue
        keep += b"\x00\x00\x00\x01" + pkt[s:e]
        payload += e - s
    kept = bytes(keep)
    return kept, {"start_codes": len(kept) - payload, "info_sei_removed": sei, "_payload": payload}


def _hevc_payload(pkt: bytes) -> tuple[bytes, dict[str, int]]:
    """HEVC: count NAL units without their start codes (x265's info SEI is off via ``info=0``)."""
    payload = sum(e - s for s, e in _annexb_nals(pkt))
    return pkt, {"start_codes": len(pkt) - payload, "_payload": payload}


def _av1_payload(pkt: bytes) -> tuple[bytes, dict[str, int]]:
    """AV1: drop the leading temporal-delimiter OBU (0x12 0x00); Matroska/MP4/RTP drop it too."""
    if pkt[:2] == b"\x12\x00":
        return pkt, {"temporal_delimiters": 2, "_payload": len(pkt) - 2}
    return pkt, {"_payload": len(pkt)}


def _vp9_payload(pkt: bytes) -> tuple[bytes, dict[str, int]]:
    """VP9: the packet (frame or superframe with its index) is the payload."""
    return pkt, {"_payload": len(pkt)}


# -- option builders ---------------------------------------------------------------------------
# Each codec gets: low-delay options for one-pass rate control at a target ("rate"), the same with a
# constant-quality knob ("quality": CRF for x264/x265/SVT-AV1, VP9's constant-q crf), and the
# extra candidates tried for the floor (coarsest constant quantiser; rate control at 1 kbit/s).

_X264_LOW_DELAY = "bframes=0:rc-lookahead=0:sync-lookahead=0:keyint=infinite:sliced-threads=0:threads=1"
_X265_LOW_DELAY = (
    "bframes=0:rc-lookahead=0:keyint=-1:info=0:log-level=error"  # info=0: no encoder-info SEI
    ":pools=1:frame-threads=1:lookahead-slices=0"
)
_SVT_LOW_DELAY = "pred-struct=1:lp=1"
# CBR is the only rate control SVT-AV1 accepts with its low-delay structure.  buf-sz is SVT's maximum
# (10 s); the initial/optimal fullness stay at SVT's 600 ms defaults: starting with a full 10 s
# buffer lets CBR overspend a 4 s clip by ~45% (measured on carphone), which is no rate control.
# SVT also insists on a finite key-frame interval under rate control; 100000 frames means "never" here.
_SVT_CBR = "rc=2:buf-sz=10000:keyint=100000"
_VP9_LOW_DELAY = {
    "lag-in-frames": "0",
    "auto-alt-ref": "0",
    "g": "100000",
    "threads": "1",
    "row-mt": "0",
    "deadline": "good",
}


def _x264_rate(preset: str) -> dict[str, str]:
    return {"preset": preset, "tune": "psnr", "x264-params": _X264_LOW_DELAY}


def _x264_quality(preset: str, q: float) -> dict[str, str]:
    return {**_x264_rate(preset), "crf": f"{q:g}"}


def _x264_floor(preset: str) -> list[tuple[str, float, dict[str, str]]]:
    return [
        ("qp51", math.nan, {**_x264_rate(preset), "qp": "51"}),
        ("abr1k", 1.0, {**_x264_rate(preset), "x264-params": _X264_LOW_DELAY + ":qpmax=51"}),
    ]


def _x265_rate(preset: str) -> dict[str, str]:
    return {"preset": preset, "tune": "psnr", "x265-params": _X265_LOW_DELAY}


def _x265_quality(preset: str, q: float) -> dict[str, str]:
    return {**_x265_rate(preset), "crf": f"{q:g}"}


def _x265_floor(preset: str) -> list[tuple[str, float, dict[str, str]]]:
    return [
        ("qp51", math.nan, {**_x265_rate(preset), "qp": "51"}),
        ("abr1k", 1.0, {**_x265_rate(preset), "x265-params": _X265_LOW_DELAY + ":qpmax=51"}),
    ]


def _svt_rate(preset: str) -> dict[str, str]:
    return {"preset": preset, "svtav1-params": f"{_SVT_LOW_DELAY}:{_SVT_CBR}"}


def _svt_quality(preset: str, q: float) -> dict[str, str]:
    return {"preset": preset, "svtav1-params": f"{_SVT_LOW_DELAY}:rc=0:crf={q:g}:keyint=-1"}


def _svt_floor(preset: str) -> list[tuple[str, float, dict[str, str]]]:
    return [
        ("cqp70", math.nan, {"preset": preset, "svtav1-params": f"{_SVT_LOW_DELAY}:rc=0:cqp=70:keyint=-1"}),
        ("cbr1k", 1.0, {"preset": preset, "svtav1-params": f"{_SVT_LOW_DELAY}:{_SVT_CBR}:max-qp=63"}),
    ]


def _vp9_rate(preset: str) -> dict[str, str]:
    return {**_VP9_LOW_DELAY, "cpu-used": preset, "qmin": "0", "qmax": "63"}


def _vp9_quality(preset: str, q: float) -> dict[str, str]:
    # crf with no bit rate selects libvpx's constant-quality (VPX_Q) end usage.
    return {**_VP9_LOW_DELAY, "cpu-used": preset, "crf": f"{int(round(q))}", "qmin": "0", "qmax": "63"}


def _vp9_floor(preset: str) -> list[tuple[str, float, dict[str, str]]]:
    return [
        ("q63", math.nan, {**_VP9_LOW_DELAY, "cpu-used": preset, "crf": "63", "qmin": "63", "qmax": "63"}),
        ("vbr1k", 1.0, _vp9_rate(preset)),
    ]


SPECS: dict[str, _Spec] = {
    "libx264": _Spec(
        "h264",
        ("h264",),
        2,
        "veryslow",
        _x264_rate,
        _x264_quality,
        (0.0, 51.0, 0.25),
        _x264_floor,
        _h264_payload,
    ),
    "libx265": _Spec(
        "hevc",
        ("hevc",),
        16,
        "veryslow",
        _x265_rate,
        _x265_quality,
        (0.0, 51.0, 0.25),
        _x265_floor,
        _hevc_payload,
    ),
    "libsvtav1": _Spec(
        "ivf",
        ("libdav1d", "libaom-av1"),
        64,
        "4",
        _svt_rate,
        _svt_quality,
        (1.0, 70.0, 0.25),
        _svt_floor,
        _av1_payload,
    ),
    "libvpx-vp9": _Spec(
        "ivf",
        ("vp9", "libvpx-vp9"),
        2,
        "1",
        _vp9_rate,
        _vp9_quality,
        (0.0, 63.0, 1.0),
        _vp9_floor,
        _vp9_payload,
    ),
}
