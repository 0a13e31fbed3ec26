"""Training a model during a call (enrolment, issue 16 part 3) in a background process, so the
sender's capture and send loop never waits for it.

The child runs what ``sadm train`` runs (`codec.synthesis.track_clip` with dlib, then
`codec.model.face_model.train` with the default `TrainConfig`) and returns the compact wire bytes
(`codec.wire.WireModel.of`), so the sender uses exactly the model it sends. A separate process
(``spawn``: no fork of a process holding sockets and threads) rather than a thread: training is
numpy/dlib work that holds the GIL for long stretches, and on 2 cores a thread would slow the
sender's per-frame loop. The process is started, and its imports done, when the call starts
(`BackgroundTrainer.__init__`), so the training window does not wait for it.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from codec.model.face_model import TrainConfig

MIN_FACES = 10
"""Fewest frames with a face enrolment trains on (frames): fewer give a texture model of a handful
of components that barely moves (`codec.model.face_model.train` itself needs 3)."""


@dataclass
class TrainResult:
    """What the child did: the model's wire bytes (None on failure, with ``error``), the frames with
    a face, and its wall and CPU seconds (all its threads)."""

    data: bytes | None
    faces: int
    frames: int
    wall_s: float
    cpu_s: float
    error: str = ""
    saved: str | None = None
    training: object | None = None  # the model's training parameters: the sender fits its entropy tables on them
    track_cpu_s: float = 0.0  # of ``cpu_s``, dlib's landmarks (the rest: `train`, compaction)


TRAIN_NICE = 0
"""How much lower the training process's priority is than the call's (``os.nice`` steps): on a
loaded machine the capture and send loop must keep its frame rate; training may take longer."""


def _warm() -> bool:
    """Import what training needs (dlib, OpenCV, scikit-learn) while the window is recorded; one
    thread for BLAS and OpenCV, at a lower priority, so the child takes at most one core from the
    call (results do not depend on the thread count: README, figures on other machines)."""
    import cv2
    from threadpoolctl import threadpool_limits

    import codec.model.face_model  # noqa: F401
    import codec.synthesis  # noqa: F401
    import codec.wire  # noqa: F401

    global _LIMITS
    _LIMITS = threadpool_limits(1)
    sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - the child's for its life: the sender shows the progress
    os.environ["SADM_PROGRESS_SECONDS"] = "0"
    cv2.setNumThreads(1)
    with contextlib.suppress(OSError):
        os.nice(TRAIN_NICE)
    return True


_LIMITS = None


def enrolment_config(faces: int) -> TrainConfig:
    """`sadm train`'s default settings, with the component counts capped at what ``faces``
    training frames allow (a PCA of m frames has m - 1 components): a user of ``sadm train`` can
    pass fewer components, an enrolment window of 10-30 frames cannot (it failed with "30
    components asked, but 30 training frames allow 1 to 29")."""
    from codec.model.face_model import TrainConfig

    config = TrainConfig()
    most = max(1, int(faces) - 1)
    config.shape_components = min(config.shape_components, most)
    config.texture_components = min(config.texture_components, most)
    return config


def _train(name: str, shape: tuple[int, ...], fps: Fraction, save: str | None, first: int = 0) -> TrainResult:
    wall, cpu = time.perf_counter(), time.process_time()
    from multiprocessing import shared_memory

    memory = shared_memory.SharedMemory(name=name)  # the sender's (it unlinks it; the child shares its tracker)
    frames = np.array(np.ndarray(shape, np.uint8, buffer=memory.buf))
    memory.close()
    from codec.errors import SadmError
    from codec.model.face_model import train
    from codec.synthesis import track_clip
    from codec.wire import WireModel

    track_cpu = 0.0

    def done(data=None, faces=0, error="", saved=None, training=None) -> TrainResult:
        return TrainResult(data, faces, len(frames), time.perf_counter() - wall, time.process_time() - cpu,
                           error, saved, training, track_cpu)

    try:
        tracked = track_clip(frames, float(fps))
        track_cpu = time.process_time() - cpu
        faces = int(tracked.found.sum())
        if faces < MIN_FACES:
            return done(faces=faces, error="no face" if faces == 0 else "too few faces")
        model, _, _ = train(frames, tracked.landmarks, fps, enrolment_config(faces),
                            meta={"source": "enrolment", "frames": f"{first}:{first + len(frames)}"})
        if save is not None:
            model.save(save)
        return done(WireModel.of(model).data, faces, saved=save, training=model.training)
    except SadmError as exc:
        return done(error=str(exc))
    except (MemoryError, OSError) as exc:
        return done(error=f"training failed ({exc})")


class BackgroundTrainer:
    """One training job in a spawned child process: `start`, then poll `done` / take `result`."""

    def __init__(self) -> None:
        self._pool = concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        self._warm = self._pool.submit(_warm)
        self._job: concurrent.futures.Future | None = None
        self.started_at: float | None = None
        self._memory = None
        self._shape: tuple[int, ...] = ()

    def window(self, shape: tuple[int, int, int, int]) -> np.ndarray:
        """The frames to train on (N, H, W, 3) YCrCb uint8, to be filled before `start`: shared
        memory the child reads, so handing over a window (166 MB for 8 s of 640x360) copies and
        pickles nothing in the sender's loop."""
        from multiprocessing import shared_memory

        self._memory = shared_memory.SharedMemory(create=True, size=int(np.prod(shape)))
        self._shape = tuple(int(n) for n in shape)
        return np.ndarray(self._shape, np.uint8, buffer=self._memory.buf)

    def start(self, fps: Fraction, save: str | None = None, *, first: int = 0) -> None:
        """Train on the `window`'s frames; ``save``: also write the .npz there; ``first``: the
        call's frame the window starts at (the model's metadata says which frames it saw)."""
        self.started_at = time.monotonic()
        self._job = self._pool.submit(_train, self._memory.name, self._shape, Fraction(fps),
                                      None if save is None else os.path.abspath(save), int(first))

    def discard(self) -> None:
        """Forget a finished job and its window (one with too few faces), keeping the child process
        and its imports for the next `window` and `start`."""
        if self._job is not None and not self._job.done():
            raise RuntimeError("discard: the training job is still running")
        self._job, self.started_at = None, None
        self._free()

    @property
    def started(self) -> bool:
        return self._job is not None

    def done(self) -> bool:
        return self._job is not None and self._job.done()

    def result(self, timeout: float | None = None) -> TrainResult:
        """The child's result (waits up to ``timeout`` seconds); a crashed child is a failure."""
        try:
            return self._job.result(timeout)
        except concurrent.futures.TimeoutError:
            raise
        except Exception as exc:  # BrokenProcessPool: the child died (killed, out of memory)
            return TrainResult(None, 0, 0, 0.0, 0.0, f"the training process failed ({type(exc).__name__})")

    def release(self) -> None:
        """Let the child go once its result is taken, without waiting for it to exit."""
        if self._pool is not None and self.done():
            self._pool.shutdown(wait=False)
            self._free()

    def _free(self) -> None:
        if self._memory is not None:
            with contextlib.suppress(BufferError):  # a view still held (an error in the loop): freed with it
                self._memory.close()
            with contextlib.suppress(FileNotFoundError):
                self._memory.unlink()
            self._memory = None

    def close(self) -> None:
        """Stop the child (a job still running is abandoned) and wait for it; may be called again."""
        if self._pool is None:
            return
        if self._job is not None and not self._job.done():
            for process in list((getattr(self._pool, "_processes", None) or {}).values()):
                if process.is_alive():
                    process.terminate()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None
        self._free()
