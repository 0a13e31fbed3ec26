"""A call with no model yet (``sadm stream send`` without ``-m``; issue 16 part 3): enrolment, then
the model-based stream on the same connection, as one session at the receiver.

Enrolment: every frame goes as a conventional picture (one low-delay segment of the conventional
codec, `codec.conventional.video`, over TCP: nothing is lost, so one key frame at the start) while
the first ``--enrol`` seconds are recorded; then the model is trained in a background process
(`codec.live.trainer`) while the pictures go on; then the model's compact bytes go out in parts of
``rate / fps`` bytes, one after each frame's picture (``--model-rate``, 256 kbit/s by default: a
bounded share of the link, never all at once); then ENROL_DONE and today's handshake, which the
receiver, now holding the model, answers HAVE_MODEL: the next frame is the stream's frame 0 and the
call's frame ``n`` (`codec.live.enrol_wire`). With ``--fast`` (no pacing) the sender waits for the
training instead of sending pictures meanwhile, telling the receiver it is alive every second.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from bitstream.transport import ControlKind, TransportError, encode_control, recv_control
from codec.errors import SadmError
from codec.live.enrol_report import DEFAULT_ENROL_S, DEFAULT_ENROL_TRIES, DEFAULT_MODEL_KBPS, EnrolReport
from codec.live.enrol_wire import EnrolStart, done_message, offer_message, part_message, picture_messages
from codec.live.figures import FigurePrinter
from codec.live.sender import Link, SendOptions, SendReport, connect, run_sender
from codec.live.trainer import MIN_FACES, BackgroundTrainer, TrainResult
from codec.wire import WireModel

WARM_FRAMES = 3
"""The stream's analyser analyses the last this many frames before the switch (`_Prepared`)."""

STATUS_PERIOD_S = 1.0
"""How often the sender tells the receiver what it is doing during enrolment (seconds; also what
keeps the receiver's packet deadline from expiring while ``--fast`` waits for the training)."""


@dataclass
class EnrolOptions:
    """How long to record (seconds), how fast to send the model (kbit/s), where to keep it, and how
    many windows to record before giving up when one has too few faces (``tries``)."""

    seconds: float = DEFAULT_ENROL_S
    model_kbps: float = DEFAULT_MODEL_KBPS
    save_model: str | None = None
    tries: int = DEFAULT_ENROL_TRIES


class _Pictures:
    """The enrolment's pictures: one segment of the conventional codec, one entry a frame."""

    def __init__(self, width: int, height: int, fps: Fraction, codec: str, quality: int):
        from codec.conventional import CODEC_NAMES
        from codec.conventional.video import SegmentFormat, VideoCodecError, open_encoder

        scale = 1 if width < 640 else 2  # a low-rate picture: webcam sizes at half size
        self.fmt = SegmentFormat.for_frame(CODEC_NAMES[codec], int(quality), scale, int(width), int(height))
        try:
            self.ctx = open_encoder(self.fmt, fps)
        except (VideoCodecError, ValueError) as exc:
            raise SadmError(f"enrolment: the {codec} encoder cannot start ({exc})") from None
        self.pts = 0
        self.bytes = 0

    def code(self, frame: np.ndarray) -> bytes:
        """Frame (H, W, 3) YCrCb -> its entry (`codec.conventional.layer.entry_fields` + packet)."""
        from codec.conventional.layer import entry_fields
        from codec.conventional.video import VideoCodecError, encode_at_once

        try:
            packet = encode_at_once(self.ctx, frame, self.fmt, self.pts)
        except VideoCodecError as exc:
            raise SadmError(f"enrolment: {exc}") from None
        entry = entry_fields(self.fmt if self.pts == 0 else None, 1) + packet
        self.pts += 1
        self.bytes += len(entry)
        return entry


class _Rest:
    """The frames after enrolment, as a source for `run_sender` (same size, rate and closing)."""

    def __init__(self, source, frames):
        self.source, self.frames = source, frames
        self.size, self.fps, self.path = source.size, source.fps, source.path
        self.realtime_capable = getattr(source, "realtime_capable", False)

    def __iter__(self):
        return self.frames

    def close(self) -> None:
        self.source.close()


def _bar(fraction: float, width: int = 20) -> str:
    full = int(round(max(0.0, min(1.0, fraction)) * width))
    return "[" + "#" * full + "." * (width - full) + "]"


def run_enrolled(source, options: SendOptions, enrol: EnrolOptions, *, printer: FigurePrinter | None = None,
                 stop: threading.Event | None = None) -> SendReport:
    """Enrol (see the module docstring), then stream the rest of ``source`` with the trained model;
    the report's ``enrolment`` says what enrolment did. SadmError with one line on anything the
    user can fix (no face, too few frames, the source ending before the model is sent)."""
    printer = printer or FigurePrinter.silent()
    fps = Fraction(source.fps)
    window = max(1, int(round(enrol.seconds * float(fps))))
    if window < MIN_FACES:
        raise SadmError(f"--enrol {enrol.seconds:g}: {window} frames at {float(fps):.2f} frames/s; at least "
                        f"{MIN_FACES} are needed")
    if options.drop and not options.udp:
        raise SadmError("--drop needs --udp (TCP does not lose packets)")
    from codec.conventional import DEFAULT_CODEC
    from codec.conventional.clip import codec_quality_for

    codec = options.conventional or DEFAULT_CODEC
    width, height = source.size
    pictures = _Pictures(width, height, fps, codec, codec_quality_for(options.quality, codec))
    trainer = BackgroundTrainer()
    from codec.model.landmarks import preload

    preload()  # dlib's models for the tracker the stream will use: loading them later would stall a frame
    link: Link | None = None
    handed = False
    try:
        link = connect(options)
        state = _Enrolment(link, options, enrol, source, fps, window, pictures, trainer, printer, stop)
        wire, (analyser, header), report = state.run()
        handed = True
        sent = run_sender(wire, _Rest(source, state.frames), options, printer=printer, analyser=analyser, stop=stop,
                          link=link, pace_origin=state.started + report.frames / float(fps), header=header)
        sent.enrolment = report
        return sent
    except TransportError as exc:
        raise SadmError(f"enrolment: {exc}") from None
    finally:
        trainer.close()
        if not handed:
            if link is not None:
                link.close()
            source.close()
            printer.close()


class _Prepared(threading.Thread):
    """The model rebuilt from its bytes (0.1 s at 640x360), the stream's analyser (dlib's tracker,
    the Gauss-Newton fitter's precomputation: 0.4 s) and header (its entropy tables: 0.2 s), made
    in a thread while the model's parts go out, so none stalls a frame (numpy releases the GIL for
    most of it).

    Then the analyser is warmed on the call's frames that `offer` hands over (the transfer's first
    and its last `WARM_FRAMES`; one at a time, a frame that arrives while one is analysed replacing
    the one waiting). Why: the stream's first packet waits for its frames' analysis, and a cold
    analyser is slow on them: dlib's detector on the first frame (50-100 ms at 640x360) and the
    first fits. Warm, the first model frame is tracked from a frame or two before it, as every
    later one is; the warm-up's frames count in none of the stream's figures. Not every frame of
    the transfer: this thread's Python holds the GIL, and analysing every frame slowed the
    enrolment loop's pictures (a 2.4 s transfer took 6.8 s on the loaded 2-core VM).
    """

    def __init__(self, result: TrainResult, options: SendOptions, fps: Fraction):
        super().__init__(daemon=True)
        self.result_, self.options, self.fps = result, options, fps
        self.made = None
        self.error: BaseException | None = None
        self.warmed = 0
        """Frames the analyser analysed before the switch."""
        self._newest: np.ndarray | None = None  # offered, not yet analysed
        self._last: np.ndarray | None = None  # the last offered
        self._offered = threading.Event()
        self._switch = threading.Event()
        self.start()

    def offer(self, frame: np.ndarray) -> None:
        """The call's newest frame (YCrCb), for the analyser to follow until the switch."""
        self._newest = self._last = frame
        self._offered.set()

    def run(self) -> None:
        from codec.live.analyser import FrameAnalyser
        from codec.live.sender import stream_header

        try:
            wire = WireModel.from_bytes(self.result_.data, "the trained model")
            wire.model.training = self.result_.training  # as `WireModel.of` keeps them (entropy tables)
            analyser = FrameAnalyser(wire.model, float(self.fps), fitter=self.options.fitter,
                                     refine_iterations=self.options.refine_iterations)
            header = stream_header(wire, self.options, self.fps)
            while not self._switch.is_set():
                if not self._offered.wait(0.02):
                    continue
                self._offered.clear()
                frame, self._newest = self._newest, None
                if frame is not None and not self._switch.is_set():
                    analyser(frame)
                    self.warmed += 1
            if not self.warmed and self._last is not None:  # a transfer faster than the making (--fast)
                analyser(self._last)
                self.warmed = 1
            analyser.seconds, analyser.faces = 0.0, 0  # the stream's figures count its own frames
            self.made = (wire, analyser, header)
        except BaseException as exc:  # noqa: BLE001 - raised in the sender's thread by `result`
            self.error = exc

    def result(self):
        """(wire model, analyser, header), once made (the analyser stops following the call)."""
        self._switch.set()
        self.join()
        if self.error is not None:
            raise self.error
        return self.made


class _Enrolment:
    """The sender's enrolment loop (`run_enrolled`): pictures, training, the model's parts."""

    def __init__(self, link: Link, options: SendOptions, enrol: EnrolOptions, source, fps: Fraction, window: int,
                 pictures: _Pictures, trainer: BackgroundTrainer, printer: FigurePrinter,
                 stop: threading.Event | None):
        self.link, self.options, self.enrol, self.source, self.fps = link, options, enrol, source, fps
        self.window, self.pictures, self.trainer, self.printer, self.stop = window, pictures, trainer, printer, stop
        self.where = f"{options.host}:{options.port}"
        self.per_frame = max(1, int(enrol.model_kbps * 1000 / 8 / float(fps)))
        self.frames = iter(source)
        self.started = time.monotonic()
        self.wire_bytes = 0
        self.next_status = 0.0
        self.last_why = ""  # why the window before the one being recorded was not trained on

    def _write(self, data: bytes) -> None:
        self.link.side.write(data)
        self.wire_bytes += len(data)

    def fail(self, reason: str) -> SadmError:
        """Tell the receiver why enrolment stops (if it still listens); the error to raise."""
        with contextlib.suppress(TransportError, OSError):
            self._write(encode_control(ControlKind.ENROL_FAILED, reason))
        return SadmError(reason)

    def _status(self, now: float, text: str, fraction: float | None) -> None:
        if now < self.next_status:
            return
        self.next_status = now + STATUS_PERIOD_S
        self._write(encode_control(ControlKind.ENROL_STATUS, text))
        self.printer.status(f"enrolment: {text}" + ("" if fraction is None else " " + _bar(fraction)))

    def _handshake(self) -> None:
        width, height = self.source.size
        start = EnrolStart(width, height, self.fps, self.window, self.options.frames_per_packet,
                           bool(self.options.realtime))
        self._write(start.encode())
        try:
            reply = recv_control(self.link.tcp, self.link.control, self.options.timeout, f"receiver at {self.where}")
        except TransportError as exc:
            if "closed the connection" in str(exc):
                raise SadmError(f"receiver at {self.where} closed the connection at enrolment (a receiver older "
                                "than enrolment, or one started with --key when this sender has none: give -m "
                                "MODEL or the same --key)") from None
            raise
        if reply.kind in (ControlKind.BUSY, ControlKind.REFUSED):
            raise SadmError(f"receiver at {self.where} refused the session: {reply.text}")
        if reply.kind != ControlKind.READY:
            raise SadmError(f"receiver at {self.where}: unexpected {reply.kind.name} message at enrolment")

    def _trained(self) -> TrainResult:
        """The training's result: waited for with ``--fast``, else only once it is done (None)."""
        while not self.trainer.done():
            if self.options.realtime:
                return None
            self._status(time.monotonic(), "training the model", None)
            time.sleep(0.05)
        result = self.trainer.result()
        if result.data is not None:
            self.trainer.release()
        return result

    def _why(self, result: TrainResult) -> str:
        """What went wrong with a window's training, in a few words for the user."""
        seconds, name = self.window / float(self.fps), self.source.path
        if result.error == "no face":
            return f"no face in {seconds:.1f} s of {name} ({self.window} frames)"
        if result.error == "too few faces":
            return f"a face on only {result.faces} of {self.window} frames of {name} (at least {MIN_FACES} needed)"
        return result.error

    def _refuse(self, result: TrainResult, attempt: int) -> SadmError:
        tries = f" on try {attempt} of {self.enrol.tries}" if attempt > 1 else ""
        advice = "; keep your face in view" if result.error in ("no face", "too few faces") else ""
        return self.fail(f"enrolment: {self._why(result)}{tries}{advice}")

    def _again(self, result: TrainResult, attempt: int, now: float) -> None:
        """Tell both ends that the window had too few faces and the next one is being recorded."""
        self.last_why = self._why(result)
        text = f"{self.last_why}; recording again (try {attempt + 1} of {self.enrol.tries})"
        self.printer.notice(f"enrolment: {text}; keep your face in view")
        self._write(encode_control(ControlKind.ENROL_STATUS, text))  # now, not at the next status period
        self.next_status = now + STATUS_PERIOD_S

    def run(self):
        """Enrol; returns (the trained wire model, (its live analyser, the stream header), EnrolReport)."""
        from bitstream.checksum import model_fingerprint

        self._handshake()
        fps, period = self.fps, 1.0 / float(self.fps)
        self.printer.notice(f"enrolment: recording {self.window / float(fps):.1f} s of {self.source.path} "
                            f"({self.window} frames) to train on; keep your face in view")
        pace = self.options.realtime and not getattr(self.source, "realtime_capable", False)
        self.started, cpu = time.monotonic(), time.thread_time()
        width, height = self.source.size
        kept = self.trainer.window((self.window, height, width, 3))  # the frames go straight to the trainer
        data = wire = analyser = header = result = prepared = None
        offset = parts = index = 0
        first, attempt = 0, 1  # the window being recorded starts at frame ``first``; which try it is
        last_sent, max_gap = time.monotonic(), (0.0, 0)
        transfer_started = 0.0
        for frame in self.frames:
            if self.stop is not None and self.stop.is_set():
                raise KeyboardInterrupt
            if pace:
                wait = self.started + index * period - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            if kept is not None and index - first < self.window:
                kept[index - first] = frame
            for message in picture_messages(index, self.pictures.code(frame)):
                self._write(message)
            index += 1
            now = time.monotonic()
            if now - last_sent > max_gap[0] and index > 1:
                max_gap = (now - last_sent, index - 1)
            last_sent = now
            if kept is not None and index - first == self.window:
                self.trainer.start(fps, self.enrol.save_model, first=first)
                kept = None
                self.printer.notice(f"enrolment: recorded {self.window} frames; training the model in the background")
            if self.trainer.started and data is None:
                result = self._trained()
                if result is not None and result.data is None:
                    retry = result.error in ("no face", "too few faces") and attempt < self.enrol.tries
                    if not retry:
                        raise self._refuse(result, attempt)
                    self._again(result, attempt, now)
                    self.trainer.discard()
                    kept = self.trainer.window((self.window, height, width, 3))
                    first, attempt, result = index, attempt + 1, None
                elif result is not None:
                    data = result.data
                    fingerprint = model_fingerprint(data)
                    prepared = _Prepared(result, self.options, fps)
                    self.printer.notice(f"enrolment: model trained on {result.faces} frames with a face in "
                                        f"{result.wall_s:.1f} s ({result.cpu_s:.1f} CPU s), {len(data)} bytes; "
                                        f"sending it at {self.enrol.model_kbps:g} kbit/s")
                    self._write(offer_message(len(data), fingerprint))
                    transfer_started = time.monotonic()
            if data is not None:
                if parts == 0 or len(data) - offset <= WARM_FRAMES * self.per_frame:
                    prepared.offer(frame)
                self._write(part_message(offset, data[offset:offset + self.per_frame]))
                offset = min(offset + self.per_frame, len(data))
                parts += 1
                if offset >= len(data):
                    wire, analyser, header = prepared.result()
                    self._write(done_message(index))
                    break
                self._status(now, f"sending the model, {100 * offset // len(data)} %", offset / len(data))
            elif self.trainer.started:
                self._status(now, f"training the model ({now - self.trainer.started_at:.0f} s)", None)
            else:
                recorded = (index - first) / float(fps)
                self._status(now, f"recording {recorded:.1f} of {self.window / float(fps):.1f} s"
                             + (f" (try {attempt} of {self.enrol.tries})" if attempt > 1 else ""),
                             (index - first) / self.window)
        else:
            if attempt > 1 and index - first < self.window:
                raise self.fail(f"enrolment: {self.source.path} ended after {index} frames, {index - first} into "
                                f"try {attempt} of {self.enrol.tries} (before it: {self.last_why}); keep your "
                                "face in view, or give -m MODEL")
            if index < self.window:
                raise self.fail(f"enrolment: {self.source.path} ended after {index} frames; --enrol "
                                f"{self.enrol.seconds:g} records {self.window} (a shorter --enrol, or -m MODEL)")
            raise self.fail(f"enrolment: {self.source.path} ended after {index} frames, before the model was "
                            "trained and sent (a longer clip, a shorter --enrol, or -m MODEL)")
        finished = time.monotonic()
        seconds = finished - self.started
        report = EnrolReport(frames=index, window=self.window, faces=result.faces, train_wall_s=result.wall_s,
                             train_cpu_s=result.cpu_s, model_bytes=len(data), model_parts=parts,
                             frames_during_transfer=parts, transfer_s=finished - transfer_started,
                             picture_bytes=self.pictures.bytes, wire_bytes=self.wire_bytes, seconds=seconds,
                             kbps=8 * self.wire_bytes / max(seconds, 1e-9) / 1000, saved=result.saved,
                             fingerprint=wire.fingerprint.hex(),
                             loop_cpu_ms=1000 * (time.thread_time() - cpu) / max(index, 1),
                             max_gap_ms=1000 * max_gap[0], max_gap_frame=max_gap[1], track_cpu_s=result.track_cpu_s,
                             warmed_frames=prepared.warmed, attempts=attempt, window_start=first)
        self.printer.notice(f"enrolment: model sent in {parts} parts over {report.transfer_s:.1f} s; switching to "
                            f"the model at frame {index}")
        return wire, (analyser, header), report
