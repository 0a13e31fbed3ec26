"""Where the sender's frames come from: a clip (`ClipSource`) or a camera (`CameraSource`), in YCrCb."""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction

import numpy as np

from codec.errors import SadmError


class ClipSource:
    """Frames of a video file (YCrCb), paced by the caller; ``fps`` is the clip's frame rate."""

    realtime_capable = False

    def __init__(self, path: str, frame_range: str | None = None):
        from codec.video import read_video

        clip = read_video(path, frame_range)
        self.frames = clip.frames
        self.fps = clip.fps
        self.path = path

    @classmethod
    def from_frames(cls, frames: np.ndarray, fps: Fraction | float, name: str = "array") -> ClipSource:
        """A source over frames already in memory (YCrCb, (N, H, W, 3))."""
        source = cls.__new__(cls)
        source.frames, source.fps, source.path = frames, fps, name
        return source

    @property
    def size(self) -> tuple[int, int]:
        return int(self.frames.shape[2]), int(self.frames.shape[1])

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self.frames)

    def close(self) -> None:
        """Nothing to release."""


class CameraSource:
    """Frames from camera ``index`` through OpenCV, converted to YCrCb; the camera paces them.

    ``frame_range`` ``A:B`` skips A frames and stops after frame B (B empty: until Ctrl-C).
    """

    realtime_capable = True

    def __init__(self, index: int, frame_range: str | None = None):
        import cv2

        self._cv2 = cv2
        self.capture = cv2.VideoCapture(int(index))
        if not self.capture.isOpened():
            raise SadmError(f"--camera {index}: cannot open the camera")
        ok, frame = self.capture.read()
        if not ok:
            self.capture.release()
            raise SadmError(f"--camera {index}: the camera gives no frames")
        self._first = frame
        rate = self.capture.get(cv2.CAP_PROP_FPS) or 30.0
        self.fps = Fraction(rate).limit_denominator(1001) if rate > 0 else Fraction(30)
        start, stop = 0, None
        if frame_range:
            a, _, b = frame_range.partition(":")
            try:
                start, stop = int(a or 0), (int(b) if b.strip() else None)
            except ValueError:
                raise SadmError(f"--frames {frame_range!r}: expected A:B with whole numbers") from None
            if start < 0 or (stop is not None and stop <= start):
                raise SadmError(f"--frames {frame_range!r}: a camera range must be A:B with 0 <= A < B")
        self.start, self.stop = start, stop
        self.path = f"camera {index}"

    @property
    def size(self) -> tuple[int, int]:
        return int(self._first.shape[1]), int(self._first.shape[0])

    def __iter__(self) -> Iterator[np.ndarray]:
        index = 0
        frame = self._first
        while self.stop is None or index < self.stop:
            if frame is None:
                ok, frame = self.capture.read()
                if not ok:
                    return
            if index >= self.start:
                yield self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2YCrCb)
            frame = None
            index += 1

    def close(self) -> None:
        self.capture.release()
