"""The receiver's output video: every session's frames, in order, in one file."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from bitstream.format import StreamHeader

DEFAULT_MAX_OUTPUT_BYTES = 64 * 1024**3
"""Most raw frame bytes one receiver run writes (64 GiB: 15 hours of QCIF); ``--max-output-bytes``."""


class OutputSink:
    """The receiver's output video: the frames of every session, in order, in one file.

    Opened at the first frame (its frame rate is the first session's); sessions whose frame size or
    rate differ are refused. ``close`` finishes the file, so after Ctrl-C the frames so far form a
    valid file; with no frame at all nothing is written. ``abort`` discards it (a second signal).

    ``max_bytes`` bounds the output over the whole run, counted as raw frames (width x height x 3
    bytes each, what a .y4m holds; an .mp4 is smaller): ``write`` returns False once it is reached.
    """

    def __init__(self, path: str, max_bytes: int = DEFAULT_MAX_OUTPUT_BYTES):
        from codec.video import output_kind

        output_kind(path)  # refuse a bad extension before listening
        self.path = path
        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self.full = False
        self.writer = None
        self.size: tuple[int, int] | None = None
        self.fps: Fraction | None = None

    @property
    def count(self) -> int:
        return 0 if self.writer is None else self.writer.count

    def refuses(self, header: StreamHeader) -> str | None:
        """Why a stream cannot go into this output (None: it can)."""
        return self.refuses_format(header.width, header.height, header.frame_rate)

    def refuses_format(self, width: int, height: int, fps: Fraction) -> str | None:
        """Why frames of this size and rate cannot go into this output (None: they can)."""
        if self.size is not None and (width, height) != self.size:
            return f"frame size {width}x{height} differs from the output's {self.size[0]}x{self.size[1]}"
        if self.fps is not None and fps != self.fps:
            return f"frame rate {fps} differs from the output's {self.fps}"
        return None

    def start(self, header: StreamHeader) -> None:
        self.start_format(header.width, header.height, header.frame_rate)

    def start_format(self, width: int, height: int, fps: Fraction) -> None:
        if self.size is None:
            self.size = (width, height)
            self.fps = Fraction(fps)

    def write(self, frame: np.ndarray) -> bool:
        """Append a frame; False (and nothing written) once ``max_bytes`` is reached."""
        if self.bytes + frame.nbytes > self.max_bytes:
            self.full = True
            return False
        if self.writer is None:
            from codec.video import VideoWriter

            self.writer = VideoWriter(self.path, self.fps)
        self.writer.write(frame)
        self.bytes += frame.nbytes
        return True

    def close(self) -> int:
        if self.writer is None:
            return 0
        count = self.writer.count
        self.writer.close()
        return count

    def abort(self) -> None:
        """Discard the output (nothing is left under the name, nor a hidden partial file)."""
        if self.writer is not None:
            self.writer.abort()
            self.writer = None
