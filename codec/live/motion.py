"""The camera-motion layer in a live call (``sadm stream send --camera-motion``): the plate moves
with the camera and the shoulders with the person, as in a file (`codec.motion`).

The file encoder estimates a whole clip's control frames and codes them at once
(`codec.motion.clip.code_motion`); a call has its frames one by one, so the sender here runs the
same estimator (`codec.motion.clip.MotionEstimator`) on each control frame as it comes and codes a
packet group's item (`codec.motion.coding.MotionItemEncoder`) when the group's last frame is in:
that frame is a control, so the item goes out just ahead of the packet that carries the group's
frames, and the receiver has every control it interpolates between before it draws a frame of the
group. Same estimates, same closed loop, same items as the file encoder's on the same frames
(a test holds the two to the same bytes).

Why a worker thread: the estimate costs about 35 ms a control frame at 640x360 (two fits of ECC
at half size), two in every ten frames, on top of the tracker's 25 ms a frame, which the sender's
33 ms at 30 frames/s cannot hold on one thread. OpenCV's ECC and warps release the GIL, so the
worker fits the control frames while the main thread tracks the next ones; the group's item waits
only for its last control's fit. ``threaded=False`` runs them inline (tests, benchmarks that time
the stages).

Receiver (`MotionReceiver`): each item through the decoder's walk
(`codec.motion.coding.MotionWalk`, the file decoder's), the controls kept in a bounded window, and
per frame the `PlateMotion` the model's render applies. An item lost on UDP breaks the chain until
the next intra item (one every intra period): meanwhile the plate holds the last motion decoded,
so a loss costs a moment's fit, never a lasting drift.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from codec.motion.body import PlateMotion, body_points, body_weight
from codec.motion.clip import MotionEstimator, frame_band
from codec.motion.coding import (
    N_CAMERA,
    N_PARAMS,
    MotionItemEncoder,
    MotionWalk,
    control_offsets,
    interpolate,
)

#: When this many control frames (a second at 30 frames/s and 10 frames a packet) gave neither a
#: camera nor a body fit, the sender says so once: the layer goes on, each item holding the motion.
NOTICE_AFTER_CONTROLS = 6
#: Controls the receiver keeps (about 25 packet groups): frames are drawn in order, within a
#: playout delay of the newest, so older controls are never asked for.
KEPT_CONTROLS = 64


def _optimized() -> bool:
    import cv2

    return bool(cv2.useOptimized())


def _same_arithmetic(optimized: bool) -> None:
    """The worker computes as the thread that made it: OpenCV keeps part of ``setUseOptimized``
    (its IPP switch) per thread, so with the optimised paths turned off in the caller (a test of
    another CPU's arithmetic) a new thread still took IPP's and fitted other motions (0.59 px off
    on carphone), and the items were no longer the file encoder's."""
    import cv2

    cv2.setUseOptimized(optimized)


class _Inline:
    """A stand-in for the worker: runs each call at once (``threaded=False``)."""

    def submit(self, fn, *args) -> Future:
        future: Future = Future()
        future.set_result(fn(*args))
        return future

    def shutdown(self, wait: bool = True) -> None:
        """Nothing runs in the background."""


@dataclass
class MotionCounts:
    """What the sender's layer did: control frames fitted (and with a camera / body fit), items and
    their bytes (framing included), and the main thread's time waiting for a group's last fit (s)."""

    controls: int = 0
    estimated: int = 0
    body_estimated: int = 0
    items: int = 0
    item_bytes: int = 0
    wait_s: float = 0.0


class MotionSender:
    """The sender's camera-motion layer: `frame` per coded frame, `items` after it (the items of
    groups now complete, to go ahead of the packets), `finish` at the end of the stream."""

    def __init__(self, model, frames_per_item: int, intra_period: int, *, threaded: bool = True,
                 notice: Callable[[str], None] | None = None):
        self.model = model
        self.notice = notice
        self.told = False
        self.frames_per_item = frames_per_item
        self.estimator = MotionEstimator(model)
        self.encoder = MotionItemEncoder(frames_per_item, intra_period)
        self.worker = (ThreadPoolExecutor(1, thread_name_prefix="sadm-motion", initializer=_same_arithmetic,
                                          initargs=(_optimized(),)) if threaded else _Inline())
        self.controls = set(int(k) for k in control_offsets(frames_per_item))
        self.key = 0  # first frame of the open group
        self.pending: list[Future] = []  # the open group's control estimates, in order
        self.last: tuple[int, np.ndarray, np.ndarray] | None = None  # the last frame: index, luma, band
        self.ready: list[tuple[int, bytes]] = []
        self.counts = MotionCounts()

    def frame(self, index: int, frame: np.ndarray, values: np.ndarray) -> None:
        """Frame ``index`` (YCrCb (H, W, 3)) with its tracked parameters ``values`` (D,): its fit is
        started when it is a control frame; its group's item is made when it closes the group."""
        offset = index - self.key
        band = frame_band(self.model, values)
        luma = np.ascontiguousarray(frame[..., 0])
        self.last = (index, luma, band)
        if offset in self.controls:
            self.pending.append(self.worker.submit(self.estimator.control, luma, band))
        if offset == self.frames_per_item - 1:
            self._close(self.frames_per_item)

    def finish(self) -> None:
        """The stream ended: the open group's item (a short group's last frame is a control,
        `control_offsets`, fitted now)."""
        n = 0 if self.last is None else self.last[0] + 1 - self.key
        if n <= 0:
            return
        if len(self.pending) < len(control_offsets(n)):
            self.pending.append(self.worker.submit(self.estimator.control, self.last[1], self.last[2]))
        self._close(n)

    def _close(self, n: int) -> None:
        started = time.perf_counter()
        results = [future.result() for future in self.pending]
        self.counts.wait_s += time.perf_counter() - started
        count = len(control_offsets(n))
        values, valid = np.zeros((count, N_PARAMS)), np.zeros((count, N_PARAMS), bool)
        for k, (row, estimated) in enumerate(results[:count]):
            values[k], valid[k] = row, estimated
        self.counts.estimated += int(valid[:, 0].sum())
        self.counts.body_estimated += int(valid[:, N_CAMERA].sum())
        self.counts.controls += count
        c = self.counts
        nothing = not (c.estimated or c.body_estimated)
        if self.notice and not self.told and c.controls >= NOTICE_AFTER_CONTROLS and nothing:
            self.told = True
            self.notice(f"camera motion: none of the first {c.controls} control frames' background or body could be "
                        "matched to the plate better than with no motion (too little of it shows, it has no detail, "
                        "or nothing moved); the layer goes on, holding the plate where it is")
        payload, _ = self.encoder.item(self.key, n, values, valid)
        self.ready.append((self.key, payload))
        self.key += n
        self.pending = []

    def items(self) -> list[tuple[int, bytes]]:
        """The items made since the last call: (first frame of the group, payload)."""
        ready, self.ready = self.ready, []
        self.counts.items += len(ready)
        return ready

    def close(self) -> None:
        """Stop the worker (after `finish`: nothing is pending)."""
        self.worker.shutdown(wait=True)


class MotionReceiver:
    """The receiver's camera-motion layer: `item` per BACKGROUND item, `plate_motion` per frame drawn."""

    def __init__(self, model, frames_per_item: int, intra_period: int):
        self.walk = MotionWalk(frames_per_item, intra_period)
        self.weight = body_weight(model)
        self.points = body_points(self.weight)
        self.width, self.height = model.width, model.height
        self.controls: deque[tuple[int, np.ndarray]] = deque(maxlen=KEPT_CONTROLS)
        self.items = 0
        self.keys: list[int] = []  # the groups whose item gave controls, in order
        self.problems_told = 0

    @property
    def active(self) -> bool:
        """A control has decoded: frames are drawn on the moved plate."""
        return bool(self.controls)

    def item(self, frame: int, payload: bytes) -> None:
        """The item for the packet group starting at ``frame``."""
        self.items += 1
        controls = self.walk.add(frame, payload)
        if controls:
            self.keys.append(frame)
        self.controls.extend(controls)

    def new_problems(self) -> list[str]:
        """What went wrong since the last call (a lost or damaged item), once each."""
        told, self.problems_told = self.problems_told, len(self.walk.problems)
        return self.walk.problems[told:]

    def values(self, index: int) -> np.ndarray | None:
        """Frame ``index``'s decoded values (12,) pixels: interpolated between the controls on either
        side, the last one held past it; None before any control decoded."""
        if not self.controls:
            return None
        at = np.array([frame for frame, _ in self.controls])
        if index >= at[-1]:
            return self.controls[-1][1]
        controls = np.array([value for _, value in self.controls])
        return interpolate(at - index, controls, 1)[0]  # the file decoder's interpolation, at frame 0 = index

    def plate_motion(self, index: int) -> PlateMotion | None:
        """How the render moves the plate for frame ``index`` (None: as it is)."""
        row = self.values(index)
        if row is None:
            return None
        return PlateMotion.of_values(row, self.width, self.height, self.points, self.weight)
