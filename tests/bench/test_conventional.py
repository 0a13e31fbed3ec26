"""Round trips through the conventional codecs on a small synthetic clip (fast: tiny frames)."""

from fractions import Fraction

import numpy as np
import pytest

from codec.bench.conventional import (
    CODECS,
    CodecUnavailable,
    available_codecs,
    encode_decode,
    encode_decode_quality,
    face_crop_box,
    fps_fraction,
    lowest_reachable_rate,
)
from codec.errors import SadmError

N, H, W = 12, 72, 88  # not multiples of 16 on purpose; SVT-AV1 needs >= 64
FPS = 30.0
AVAILABLE = available_codecs()


def _luma_psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB) of BT.601 luma computed from BGR frames."""
    w = np.array([0.114, 0.587, 0.299])  # B, G, R
    ya, yb = a.astype(np.float64) @ w, b.astype(np.float64) @ w
    return float(10 * np.log10(255.0**2 / np.mean((ya - yb) ** 2)))


@pytest.fixture(scope="module")
def clip() -> np.ndarray:
    """A smooth moving scene: drifting colour gradients, a soft bright blob crossing it, and a
    mild panning texture, so that more bits buy visibly more quality."""
    t = np.arange(N, dtype=np.float64)[:, None, None]
    y = np.arange(H, dtype=np.float64)[None, :, None]
    x = np.arange(W, dtype=np.float64)[None, None, :]
    blob = 90 * np.exp(-((x - 20 - 4 * t) ** 2 + (y - 36 - np.sin(t / 2) * 6) ** 2) / 120)
    noise = np.random.default_rng(0).normal(0, 12, (H + N, W + N))
    noise = (noise + np.roll(noise, 1, 0) + np.roll(noise, 1, 1) + np.roll(noise, (1, 1), (0, 1))) / 2
    texture = np.stack([noise[k : k + H, k : k + W] for k in range(N)])  # pans 1 px/frame diagonally
    b = 60 + 80 * (x + 2 * t) / W + blob + texture
    g = 70 + 70 * y / H + 0.8 * blob + texture
    r = 110 + 50 * np.sin((x + y) / 25 + t / 6) + 0.5 * blob + texture
    return np.clip(np.stack([b, g, r], axis=-1), 0, 255).round().astype(np.uint8)


def test_all_four_codecs_present_in_this_pyav() -> None:
    # The PyAV wheels carry all four; if one disappears the benchmark silently loses a baseline.
    assert list(CODECS) == AVAILABLE


@pytest.mark.parametrize("codec", AVAILABLE)
def test_round_trip(clip: np.ndarray, codec: str) -> None:
    # 12 frames is too short for SVT-AV1's CBR and VP9's VBR to use much more than ~100-150 kbit/s
    # here, whatever the target: keep the high target where every codec still responds.
    low = encode_decode(clip, FPS, codec, 30.0)
    high = encode_decode(clip, FPS, codec, 150.0)
    for c in (low, high):
        assert c.frames.shape == clip.shape and c.frames.dtype == np.uint8
        assert c.bytes > 0 and c.bytes == int(c.frame_bytes.sum()) and len(c.frame_bytes) == N
        assert c.kbps == pytest.approx(c.bytes * 8 * FPS / N / 1000, rel=1e-12)
        assert c.bits_per_frame == pytest.approx(c.bytes * 8 / N)
        assert c.box == (0, 0, W, H)
        assert c.encode_seconds > 0 and c.decode_seconds > 0
        assert c.settings["fps"] == "30/1"
        assert all(v >= 0 for v in c.settings["overhead_bytes"].values())
    assert high.bytes > low.bytes
    assert _luma_psnr(high.frames, clip) > 30.0
    assert _luma_psnr(high.frames, clip) > _luma_psnr(low.frames, clip)
    # Frame i really is frame i: each decoded frame is closest to its own source frame.
    err = np.abs(high.frames[:, None].astype(int) - clip[None].astype(int)).mean(axis=(2, 3, 4))
    assert np.array_equal(err.argmin(axis=1), np.arange(N))


@pytest.mark.parametrize("codec", AVAILABLE)
def test_crop_returns_the_window_only(clip: np.ndarray, codec: str) -> None:
    box = (11, 6, 39, 29)  # odd, and below SVT-AV1's 64x64 minimum: padded internally, cut back
    c = encode_decode(clip, FPS, codec, 200.0, crop=box)
    assert c.box == box
    assert c.frames.shape == (N, 29, 39, 3)
    assert c.reference(clip).shape == c.frames.shape
    assert _luma_psnr(c.frames, c.reference(clip)) > 28.0
    cw, ch = c.settings["coded_size"]
    assert cw >= 40 and ch >= 30 and cw % 2 == 0 and ch % 2 == 0  # even, padding counted


@pytest.mark.parametrize("codec", AVAILABLE)
def test_floor_is_below_a_moderate_rate(clip: np.ndarray, codec: str) -> None:
    floor = lowest_reachable_rate(clip, FPS, codec)
    assert floor.frames.shape == clip.shape
    assert floor.bytes <= encode_decode(clip, FPS, codec, 200.0).bytes
    assert floor.settings["label"] in floor.settings["floor_candidates"]


def test_crf_search_meets_target(clip: np.ndarray) -> None:
    codec = "libx264" if "libx264" in AVAILABLE else AVAILABLE[0]
    c = encode_decode(clip, FPS, codec, 150.0, rate_control="crf-search")
    assert c.settings["target_reached"] is True
    assert c.kbps <= 150.0 and c.target_kbps == 150.0
    assert len(c.settings["crf_search"]) >= 3
    q = encode_decode_quality(clip, FPS, codec, 30)
    assert np.isnan(q.target_kbps) and q.bytes > 0


def test_unknown_codec_raises_codec_unavailable(clip: np.ndarray) -> None:
    with pytest.raises(CodecUnavailable, match="unknown codec"):
        encode_decode(clip, FPS, "libfoo", 10.0)
    with pytest.raises(CodecUnavailable):
        lowest_reachable_rate(clip, FPS, "mpeg1video")
    assert issubclass(CodecUnavailable, SadmError)
    assert "libfoo" not in available_codecs()


def test_bad_arguments(clip: np.ndarray) -> None:
    codec = AVAILABLE[0]
    with pytest.raises(ValueError, match="inside"):
        encode_decode(clip, FPS, codec, 50.0, crop=(60, 0, 40, 20))
    with pytest.raises(ValueError, match="uint8"):
        encode_decode(clip.astype(np.float32), FPS, codec, 50.0)
    with pytest.raises(ValueError, match="rate_control"):
        encode_decode(clip, FPS, codec, 50.0, rate_control="2pass")


def test_fps_fraction() -> None:
    assert fps_fraction(29.97) == Fraction(30000, 1001)
    assert fps_fraction(30000 / 1001) == Fraction(30000, 1001)
    assert fps_fraction(23.976) == Fraction(24000, 1001)
    assert fps_fraction(59.94) == Fraction(60000, 1001)
    assert fps_fraction(30.0) == 30 and fps_fraction(25) == 25 and fps_fraction(12.5) == Fraction(25, 2)


def test_face_crop_box_even_inside_and_covering() -> None:
    rng = np.random.default_rng(1)
    shape = (144, 176, 3)
    pts = rng.uniform([60, 40], [110, 100], size=(30, 68, 2))  # a clip of landmarks
    x, y, w, h = face_crop_box(pts, shape, margin=0.3)
    assert w % 2 == 0 and h % 2 == 0
    assert x >= 0 and y >= 0 and x + w <= 176 and y + h <= 144
    lo, hi = pts.reshape(-1, 2).min(0), pts.reshape(-1, 2).max(0)
    assert x <= lo[0] and y <= lo[1] and x + w >= hi[0] and y + h >= hi[1]
    assert w == pytest.approx(1.6 * (hi[0] - lo[0]), abs=3)
    # Near the border: clipped, still even and inside; odd frame sizes too.
    for frame in [(144, 176), (143, 175), (101, 99)]:
        bx, by, bw, bh = face_crop_box([[150.0, 2.0], [174.0, 60.0]], frame, margin=0.5, multiple=2)
        assert bw % 2 == 0 and bh % 2 == 0 and bw > 0 and bh > 0
        assert bx >= 0 and by >= 0 and bx + bw <= frame[1] and by + bh <= frame[0]
    bx, by, bw, bh = face_crop_box([[10, 10], [20, 20]], (144, 176), multiple=8)
    assert bw % 8 == 0 and bh % 8 == 0
    with pytest.raises(ValueError):
        face_crop_box(np.full((3, 2), np.nan), (144, 176))
