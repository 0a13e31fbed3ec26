"""Video input and output (codec/video.py): round trips, frame ranges, atomic writes, bad files."""

from __future__ import annotations

import os
from fractions import Fraction

import numpy as np
import pytest

from codec.errors import SadmError
from codec.video import (
    AtomicPath,
    VideoWriter,
    bgr_to_ycc,
    carphone_path,
    output_kind,
    parse_frame_range,
    read_video,
    write_video,
)


def _random_frames(count=5, height=13, width=17, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (count, height, width, 3), dtype=np.uint8)


def _in_gamut_frames(count=4, height=12, width=20, seed=1):
    """YCrCb frames that come from real BGR colours (so YCrCb -> BGR -> YCrCb loses only rounding)."""
    bgr = np.random.default_rng(seed).integers(0, 256, (count, height, width, 3), dtype=np.uint8)
    return bgr_to_ycc(bgr)


# ------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fps", [Fraction(30000, 1001), Fraction(25), Fraction(15, 2)])
def test_y4m_round_trip_is_exact(tmp_path, fps):
    frames = _random_frames()
    path = tmp_path / "clip.y4m"
    assert write_video(path, frames, fps) == len(frames)
    clip = read_video(path)
    np.testing.assert_array_equal(clip.frames, frames)
    assert clip.fps == fps
    assert (clip.width, clip.height) == (17, 13)
    assert os.listdir(tmp_path) == ["clip.y4m"]  # no temporary files left behind


def test_y4m_header_is_444_full_range(tmp_path):
    path = tmp_path / "clip.y4m"
    write_video(path, _random_frames(1), 30)
    header = path.read_bytes().split(b"\n", 1)[0]
    assert header.startswith(b"YUV4MPEG2 W17 H13 F30:1")
    assert b"C444" in header and b"XCOLORRANGE=FULL" in header


def test_y4m_float_fps_snaps_to_ntsc(tmp_path):
    path = tmp_path / "clip.y4m"
    write_video(path, _random_frames(2), 29.97002997)
    assert read_video(path).fps == Fraction(30000, 1001)


def test_y4m_frame_range_on_read(tmp_path):
    frames = _random_frames(10)
    path = tmp_path / "clip.y4m"
    write_video(path, frames, 30)
    np.testing.assert_array_equal(read_video(path, "3:7").frames, frames[3:7])
    np.testing.assert_array_equal(read_video(path, "-2:").frames, frames[8:])


def test_png_folder_round_trip_keeps_fps(tmp_path):
    frames = _in_gamut_frames()
    folder = tmp_path / "frames"
    write_video(folder, frames, Fraction(30000, 1001))
    names = sorted(os.listdir(folder))
    assert names == ["000000.png", "000001.png", "000002.png", "000003.png", "fps.txt"]
    clip = read_video(folder)
    assert clip.fps == Fraction(30000, 1001)
    assert clip.frames.shape == frames.shape and clip.frames.dtype == np.uint8
    # PNG holds BGR: the YCrCb -> BGR -> YCrCb round trip loses at most rounding.
    assert np.abs(clip.frames.astype(int) - frames).max() <= 2
    assert os.listdir(tmp_path) == ["frames"]


def test_png_folder_replaces_an_existing_folder(tmp_path):
    folder = tmp_path / "frames"
    write_video(folder, _in_gamut_frames(4), 30)
    write_video(folder, _in_gamut_frames(2), 25)
    clip = read_video(folder)
    assert len(clip.frames) == 2 and clip.fps == 25


def test_mp4_round_trip_is_close(tmp_path):
    frames = np.repeat(_in_gamut_frames(1, 32, 48), 3, axis=0)
    frames[:] = frames[0].mean(axis=(0, 1)).astype(np.uint8)  # flat colour: H.264 keeps it nearly exactly
    path = tmp_path / "clip.mp4"
    write_video(path, frames, 30)
    clip = read_video(path)
    assert clip.frames.shape == frames.shape
    assert np.abs(clip.frames.astype(int) - frames).mean() < 3
    assert clip.fps == 30


def test_carphone_reads(tmp_path):
    clip = read_video(carphone_path(), "0:3")
    assert clip.frames.shape == (3, 144, 176, 3) and clip.fps == Fraction(30000, 1001)


# ----------------------------------------------------------------------------- frame ranges


@pytest.mark.parametrize(("text", "expected"), [
    ("72:120", (72, 120)),
    (":10", (0, 10)),
    ("-5:", (115, 120)),
    (":", (0, 120)),
    (None, (0, 120)),
    ("", (0, 120)),
    ("0:120", (0, 120)),
    ("-120:-1", (0, 119)),
    (" 3 : 7 ", (3, 7)),
    ("119:", (119, 120)),
])
def test_parse_frame_range(text, expected):
    assert parse_frame_range(text, 120) == expected


@pytest.mark.parametrize("text", ["abc", "5", "1:2:3", "a:b", "1.5:3", "5:5", "7:3", "0:121", "120:", "-121:",
                                  ":-120", "200:300"])
def test_parse_frame_range_errors(text):
    with pytest.raises(SadmError) as info:
        parse_frame_range(text, 120)
    assert "--frames" in str(info.value) and repr(text) in str(info.value)


def test_parse_frame_range_names_the_clip_length():
    with pytest.raises(SadmError, match="120 frames"):
        parse_frame_range("0:500", 120)


# --------------------------------------------------------------------------- atomic writing


@pytest.mark.parametrize("name", ["out.y4m", "out.mp4", "out_frames"])
def test_writer_that_raises_leaves_no_file(tmp_path, name):
    target = tmp_path / name
    frames = _in_gamut_frames(3, 16, 16)
    with pytest.raises(RuntimeError, match="boom"), VideoWriter(target, 30) as writer:
        writer.write(frames[0])
        writer.write(frames[1])
        raise RuntimeError("boom")
    assert not target.exists()
    assert os.listdir(tmp_path) == []  # nor a temporary file beside it


def test_writer_that_raises_keeps_an_older_file(tmp_path):
    target = tmp_path / "out.y4m"
    old = _random_frames(2)
    write_video(target, old, 30)
    with pytest.raises(RuntimeError), VideoWriter(target, 30) as writer:
        writer.write(_random_frames(1, seed=5)[0])
        raise RuntimeError("interrupted")
    np.testing.assert_array_equal(read_video(target).frames, old)
    assert os.listdir(tmp_path) == ["out.y4m"]


def test_bad_frame_leaves_no_file(tmp_path):
    target = tmp_path / "out.y4m"
    with pytest.raises(ValueError), VideoWriter(target, 30) as writer:
        writer.write(np.zeros((8, 8, 3), np.float32))
    assert os.listdir(tmp_path) == []


def test_generator_that_raises_leaves_no_file(tmp_path):
    def frames():
        yield _random_frames(1)[0]
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_video(tmp_path / "out.y4m", frames(), 30)
    assert os.listdir(tmp_path) == []


def test_writer_into_a_missing_folder_is_a_sadm_error(tmp_path):
    with pytest.raises(SadmError, match="does not exist"):
        VideoWriter(tmp_path / "nowhere" / "out.y4m", 30)


@pytest.mark.parametrize(("name", "kind"), [("a.y4m", "y4m"), ("a.MP4", "mp4"), ("a.mkv", "mp4"), ("frames", "png"),
                                            ("frames.png", "png")])
def test_output_kind(name, kind):
    assert output_kind(name) == kind


@pytest.mark.parametrize("name", ["a.avi", "a.txt", "a.npz"])
def test_output_kind_rejects_other_names(name):
    with pytest.raises(SadmError, match=name):
        output_kind(name)


# -------------------------------------------------------------------------------- bad inputs


def test_read_missing_file(tmp_path):
    path = tmp_path / "missing.mp4"
    with pytest.raises(SadmError) as info:
        read_video(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name", ["notes.mp4", "notes.y4m", "notes.avi"])
def test_read_text_file_posing_as_video(tmp_path, name):
    path = tmp_path / name
    path.write_text("this is not a video\n" * 10)
    with pytest.raises(SadmError) as info:
        read_video(path)
    assert str(path) in str(info.value)


def test_read_truncated_y4m(tmp_path):
    path = tmp_path / "clip.y4m"
    write_video(path, _random_frames(3), 30)
    raw = path.read_bytes()
    path.write_bytes(raw[:-10])
    with pytest.raises(SadmError, match="truncated"):
        read_video(path)


def test_read_empty_png_folder(tmp_path):
    with pytest.raises(SadmError, match="no PNG"):
        read_video(tmp_path)


def test_read_y4m_420_studio_range(tmp_path):
    """A 4:2:0 studio-range y4m (what ffmpeg writes by default) is read and expanded to full range."""
    width, height = 4, 2
    y = np.array([16, 235, 126, 16, 16, 16, 16, 16], np.uint8)
    chroma = np.array([128, 128], np.uint8)
    path = tmp_path / "studio.y4m"
    path.write_bytes(b"YUV4MPEG2 W4 H2 F25:1 C420jpeg\nFRAME\n" + y.tobytes() + chroma.tobytes() + chroma.tobytes())
    clip = read_video(path)
    assert clip.frames.shape == (1, height, width, 3) and clip.fps == 25
    np.testing.assert_array_equal(clip.frames[0, 0, :3, 0], [0, 255, 128])
    np.testing.assert_array_equal(clip.frames[0, ..., 1:], 128)


# ------------------------------------------------------------------------------- file modes


@pytest.fixture
def umask():
    """Set a umask for the test and restore the old one."""
    old = os.umask(0o022)
    try:
        yield lambda mask: os.umask(mask)
    finally:
        os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_outputs_get_the_ordinary_mode_of_a_new_file(tmp_path, umask, mask):
    """Files written under a temporary name (mkstemp: 0600, mkdtemp: 0700) end up as any new file
    would: 0666 / 0777 less the umask, whatever the kind of output."""
    umask(mask)
    frames = _random_frames(2)
    write_video(tmp_path / "clip.y4m", frames, 30)
    write_video(tmp_path / "frames", frames, 30)
    with AtomicPath(tmp_path / "stream.sadm") as tmp, open(tmp.path, "wb") as handle:
        handle.write(b"SADM")
    plain = tmp_path / "plain"
    plain.write_bytes(b"")  # what open() makes under this umask
    for name in ("clip.y4m", "stream.sadm"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == 0o666 & ~mask == os.stat(plain).st_mode & 0o777
    assert os.stat(tmp_path / "frames").st_mode & 0o777 == 0o777 & ~mask
