"""The worker: read a frame, make it gray, detect, track, publish to the steering store and every sink.

Each frame's stages are timed (``FrameResult.stage_ms``): ``decode``, the source's read (for a
file: demux, decode and colour conversion in OpenCV; for the generated scene, its rendering;
for a camera or stream, also the wait for the device's next frame), ``gray``, ``detect`` (and
the track's update) and ``total``, capture to steering available. A frame is captured when
its read starts, so ``total`` counts the decode, except for live sources, whose read mostly
waits for the device: their frames are captured when the read returns, and ``total`` starts
there. A source that knows when it captured a frame says so (``SourceFrame.captured_perf_s``:
the simulator, whose camera can hang before it renders), and ``decode`` and ``total`` count
from there.

One thread owns the source and the detector, so neither needs a lock. Other threads
talk to it through commands (switch source, pause, step, seek) that it runs between
frames, and through the params store, whose version it checks before every frame.
Sources are opened (and reopened after a drop) in a thread of their own, so a camera or
stream slow to answer never holds the worker; a read that hangs is bounded by the
stream's read timeout (app/sources.py).

Frames are detected and tracked by a :class:`detector.sequence.SequenceAnalyser`, the same
one ``cabletrack review`` runs recorded videos through: after each detection its tracker is
updated with ``dt`` in scene time and the gray frame (for the line's look). Scene time is
the media time for files (so the track's motion model holds whatever the pace of playback:
real time, as fast as possible, or a slow worker). For live sources it is the read time, but
at least one frame interval (at the source's fps) after the previous frame: frames read in a
burst, as a network stream catching up delivers them, were captured a frame apart, not
microseconds. The track restarts when the source switches, on a seek, and as the analyser
says (a gap of more than ``TRACK_MAX_GAP_S``, a new frame shape, a polarity change). With
``track_priors`` (the default) its prediction goes into the next detection: the band
around the predicted line, the polarity (only when the params say ``auto``) and the
line's contrast. On the generator's hard streams that cut false-reliable frames from
171 to 0 of 509 and the jitter five-fold (README, "Tracking across frames"); without
it every frame is detected on its own.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from cabletrack.app.params_store import ParamsStore
from cabletrack.app.results import FrameResult, dumps, empty_summary, track_summary
from cabletrack.app.sinks.base import QueuedSink
from cabletrack.app.sources import (FrameSource, FrameUnreadable, SourceDropped, SourceError, SourceFrame, SourceSpec,
                         open_source)
from cabletrack.detector import Detector, DetectorParams, as_gray
from cabletrack.detector.sequence import SequenceAnalyser

log = logging.getLogger("cabletrack.pipeline")

SourceState = Literal["idle", "opening", "playing", "paused", "reconnecting", "ended", "error"]
RECONNECT_MAX_DELAY_S = 10.0


class SteeringStore:
    """The newest result as pre-serialized JSON, so a read costs a clock call and a format."""

    def __init__(self, stale_after_ms: float):
        self.stale_after_ms = stale_after_ms
        self._latest: tuple[str, float | None] = (dumps(empty_summary())[:-1], None)

    def update(self, result: FrameResult) -> None:
        # One tuple assignment: readers never see a body from one frame and a time from another.
        self._latest = (result.summary_json[:-1], result.captured_monotonic)

    def json(self) -> str:
        body, captured = self._latest
        if captured is None:
            return body + ',"age_ms":null,"stale":true}'
        age_ms = (time.perf_counter() - captured) * 1e3
        stale = "true" if age_ms > self.stale_after_ms else "false"
        return f'{body},"age_ms":{age_ms:.3f},"stale":{stale}}}'


@dataclass
class _Command:
    """A call for the worker to make between frames, and its outcome for the caller waiting on ``done``."""

    run: Callable[[], Any]
    done: threading.Event = field(default_factory=threading.Event)
    result: Any = None
    error: Exception | None = None


class _Opening:
    """``open_source`` in its own thread, so a camera or stream that is slow to answer never
    holds the worker (and the commands it runs). The worker takes the result once ``finished``
    or abandons it when a switch comes first; an abandoned source is closed by whoever has it."""

    def __init__(self, open_fn: Callable[..., FrameSource], spec: SourceSpec, options: dict[str, Any],
                 reconnect: bool, on_finished: Callable[[], None]):
        self.spec, self.reconnect = spec, reconnect
        self.taken = threading.Event()  # set by the worker once the result is applied (or abandoned)
        self._finished = threading.Event()
        self._source: FrameSource | None = None
        self._error: Exception | None = None
        self._abandoned = False
        self._lock = threading.Lock()  # the opening thread finishing vs. the worker abandoning
        threading.Thread(target=self._run, args=(open_fn, options, on_finished), name="source-open",
                         daemon=True).start()

    def _run(self, open_fn: Callable[..., FrameSource], options: dict[str, Any],
             on_finished: Callable[[], None]) -> None:
        source, error = None, None
        try:
            source = open_fn(self.spec, **options)
        except Exception as exc:
            error = exc
        with self._lock:
            if not self._abandoned:
                self._source, self._error = source, error
                self._finished.set()
                source = None
        if source is not None:
            source.close()
        on_finished()

    @property
    def finished(self) -> bool:
        return self._finished.is_set()

    @property
    def result(self) -> tuple[FrameSource | None, Exception | None]:
        return self._source, self._error

    def abandon(self) -> None:
        with self._lock:
            self._abandoned = True
            source, self._source = self._source, None
        if source is not None:
            source.close()
        self.taken.set()


class Pipeline:
    """Owns the worker thread. ``sinks`` receive every ``FrameResult`` through ``offer``."""

    def __init__(self, store: ParamsStore, *, stale_after_ms: float = 500.0,
                 as_fast_as_possible: bool = False, loop: bool = True, folder_fps: float = 10.0,
                 open_source_fn: Callable[..., FrameSource] = open_source,
                 track_priors: bool = True,
                 detector_factory: Callable[[DetectorParams], Detector] = Detector):
        self.store = store
        # Owned by the worker thread from start() on; params reach it between frames.
        self._analyser = SequenceAnalyser(store.state.params, track_priors=track_priors,
                                          detector_factory=detector_factory)
        self._params_version = store.state.version
        self.steering = SteeringStore(stale_after_ms)
        self.as_fast_as_possible = as_fast_as_possible
        self._open_options = {"loop": loop, "folder_fps": folder_fps}
        self._open_source = open_source_fn
        self._sinks: list[QueuedSink] = []
        self._commands: deque[_Command] = deque()
        self._wake = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None
        # Worker-owned state; the status fields are read by other threads without a lock.
        self._spec: SourceSpec | None = None
        self._source: FrameSource | None = None
        self._opening: _Opening | None = None
        self.state: SourceState = "idle"
        self.message: str | None = None
        self._step_pending = False
        self._reconnect_attempts = 0
        self._reconnect_at = 0.0
        self._clock: tuple[float, int] | None = None  # (perf_counter s, frames since) for pacing
        self._frame_index = 0
        self._last_position: int | None = None
        self._frame_times: deque[float] = deque(maxlen=120)
        # (total, detect, decode) ms of each recent frame: one deque, so that metrics() reads the
        # three of the same frames.
        self._frame_ms: deque[tuple[float, float, float]] = deque(maxlen=2000)
        self.detector_errors = 0
        self.corrupt_frames = 0  # frames of the current source that did not decode and were skipped

    # --- sinks -------------------------------------------------------------------------------
    def add_sink(self, sink: QueuedSink) -> None:
        self._sinks = [*self._sinks, sink]  # copy-on-write: the worker iterates without a lock

    def remove_sink(self, sink: QueuedSink) -> None:
        self._sinks = [s for s in self._sinks if s is not sink]

    @property
    def sinks(self) -> list[QueuedSink]:
        return self._sinks

    # --- lifecycle -----------------------------------------------------------------------------
    def start(self, spec: SourceSpec | None, error: str | None = None) -> None:
        """Run the worker on ``spec`` and wait (as ``switch`` does) until it opened, so a server
        that answers has its source playing or in error; without one, wait in the error state
        ``error`` for a switch."""
        if spec is None and error is not None:
            self._set_state("error", error)
        # Compile (or load from numba's disk cache) the kernels before a server that starts
        # the pipeline answers: /api/detect would otherwise wait for the compiler, about
        # 20 s on a fresh install, 0.7 s from the cache.
        try:
            Detector(self.store.state.params).warmup()
        except Exception:  # the first frames will show the same failure in detector_errors
            log.exception("detector warmup failed")
        self._thread = threading.Thread(target=self._run, name="pipeline", daemon=True)
        self._thread.start()
        if spec is not None:
            self.switch(spec)

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stopping = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    # --- commands (any thread) ---------------------------------------------------------------------
    def switch(self, spec: SourceSpec, wait_s: float = 3.0) -> None:
        """Play ``spec`` instead of the current source; waits up to ``wait_s`` until it opened
        (or failed)."""
        deadline = time.monotonic() + wait_s
        command = self._submit(functools.partial(self._do_switch, spec))
        if not command.done.wait(wait_s):
            return
        if command.error is not None:
            raise command.error
        command.result.taken.wait(max(0.0, deadline - time.monotonic()))

    def control(self, action: str, frame: int | None = None, wait_s: float = 3.0) -> None:
        """pause | resume | step | seek (to ``frame``). Raises ``RuntimeError`` (wrong state)
        or ``ValueError``."""
        commands = {"pause": self._do_pause, "resume": self._do_resume, "step": self._do_step,
                    "seek": functools.partial(self._do_seek, frame)}
        if action not in commands:
            raise ValueError(f"unknown source action {action!r}; known: {', '.join(commands)}")
        command = self._submit(commands[action])
        if command.done.wait(wait_s) and command.error is not None:
            raise command.error

    def _submit(self, run: Callable[[], Any]) -> _Command:
        """Queue ``run`` for the worker, which calls it between frames (so it needs no lock)."""
        command = _Command(run)
        self._commands.append(command)
        self._wake.set()
        return command

    @property
    def source(self) -> FrameSource | None:
        """The open source (read-only use from other threads: it may be switched at any time)."""
        return self._source

    def status(self) -> dict[str, Any]:
        reconnect_attempts = self._reconnect_attempts  # before the message: see _schedule_reconnect
        source, spec = self._source, self._spec
        return {
            "spec": spec.spec if spec else None, "kind": spec.kind if spec else None,
            "state": self.state, "message": self.message,
            "fps": source.fps if source else None,
            "frame_count": source.frame_count if source else None,
            "position": self._last_position,
            "seekable": bool(source and source.seekable),
            "live": bool(source and source.live),
            "paced": not self.as_fast_as_possible,
            "reconnect_attempts": reconnect_attempts,
            "corrupt_frames": self.corrupt_frames,
        }

    def metrics(self) -> dict[str, Any]:
        times = list(self._frame_times)
        fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and times[-1] > times[0] else 0.0
        frame_ms = np.array(self._frame_ms).reshape(-1, 3)
        latency, detect, decode = frame_ms.T
        frame_period_ms = 1e3 / fps if fps else None
        return {
            "frames": self._frame_index, "fps": fps, "detector_errors": self.detector_errors,
            "latency_ms": _percentiles(latency), "detect_ms": _percentiles(detect), "decode_ms": _percentiles(decode),
            "detector_share": float(detect.mean()) / frame_period_ms if len(detect) and frame_period_ms else None,
            "sinks": {s.name: s.metrics() for s in self._sinks},
        }

    # --- the worker ----------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stopping:
            try:
                self._step()
            except Exception:  # a bug here must not end the worker: log, breathe, go on
                log.exception("pipeline step failed")
                self._wait(0.1)
        self._abandon_opening()
        self._close_source()

    def _step(self) -> None:
        self._run_commands()
        self._take_opened()
        if not self._ready_to_read():
            self._wait(self._idle_wait_s())
            return
        if not self._paced_wait():
            return
        t_read = time.perf_counter()
        frame = self._read()
        if frame is not None:
            self._process(frame, t_read)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True if a command or stop woke us early."""
        woken = self._wake.wait(seconds)
        self._wake.clear()
        return woken

    def _idle_wait_s(self) -> float:
        if self.state == "reconnecting" and self._opening is None:
            return max(0.0, self._reconnect_at - time.perf_counter())
        return 1.0

    def _ready_to_read(self) -> bool:
        if self.state == "reconnecting" and self._opening is None and time.perf_counter() >= self._reconnect_at:
            self._open(self._spec, reconnect=True)
        if self.state == "playing":
            return True
        return self.state == "paused" and self._step_pending

    def _paced_wait(self) -> bool:
        """Hold the frame until its due time; False if a command arrived meanwhile."""
        source = self._source
        if self.as_fast_as_possible or source.live or self._step_pending:
            return True
        now = time.perf_counter()
        if self._clock is None or now - self._due_time() > 0.5:  # start, or too far behind to catch up
            self._clock = (now, 0)
        delay = self._due_time() - now
        if delay > 0 and self._wait(delay):
            return False
        return True

    def _due_time(self) -> float:
        start, frames = self._clock
        return start + frames / self._source.fps

    def _read(self) -> SourceFrame | None:
        try:
            frame = self._source.read()
        except FrameUnreadable as exc:
            self.corrupt_frames += 1
            if self.corrupt_frames <= 5:
                log.warning("%s", exc)
            self.message = str(exc)
            if self._clock is not None:  # the frame's time slot passes without a frame
                self._clock = (self._clock[0], self._clock[1] + 1)
            return None
        except SourceDropped as exc:
            self._close_source()
            self._schedule_reconnect(str(exc))
            return None
        except Exception as exc:  # SourceError or anything the decoder throws
            self._close_source()
            self._set_state("error", str(exc) if isinstance(exc, SourceError)
                            else f"{type(exc).__name__}: {exc}")
            return None
        if frame is None:
            self._set_state("ended", "the source has no more frames")
            return None
        if self._clock is not None:
            self._clock = (self._clock[0], self._clock[1] + 1)
        return frame

    def _process(self, frame: SourceFrame, t_read: float) -> None:
        """Detect, track and publish ``frame``, whose read started at ``t_read`` (perf_counter s)."""
        t_decoded = time.perf_counter()
        # See the module docstring: a live source's read is mostly the wait for its device.
        if frame.captured_perf_s is not None:
            t_read = t_captured = frame.captured_perf_s
        else:
            t_captured = t_decoded if self._source.live else t_read
        captured_at = time.time() - (t_decoded - t_captured)
        state = self.store.state
        if state.version != self._params_version:  # params apply between frames, never mid-frame
            self._analyser.params = state.params
            self._params_version = state.version
        try:
            gray = as_gray(frame.image)
            t_gray = time.perf_counter()
            analysis = self._analyser.analyse(gray, self._scene_time(frame, t_captured))
        except Exception as exc:
            self.detector_errors += 1
            if self.detector_errors <= 5:
                log.exception("detector failed on %s frame %d", self._spec.spec, frame.position)
            self.message = f"detector failed: {type(exc).__name__}: {exc}"
            return
        finally:
            if self._step_pending:
                self._step_pending = False
        t_detect = time.perf_counter()
        detection, track = analysis.detection, analysis.track
        index = self._frame_index
        summary = {"frame_index": index, "source_frame": frame.position, "captured_at": captured_at,
                   "video_time_s": frame.video_time_s, "source_fps": self._source.fps,
                   "params_version": state.version, **detection.to_dict(),
                   **track_summary(detection, track)}
        stage_ms = {"decode": (t_decoded - t_read) * 1e3, "gray": (t_gray - t_decoded) * 1e3,
                    "detect": (t_detect - t_gray) * 1e3}
        result = FrameResult(index, frame.position, captured_at, t_captured, frame.video_time_s,
                             self._source.fps, gray, detection, state.params, state.version,
                             frame.truth, stage_ms, summary, track)
        self.steering.update(result)
        stage_ms["total"] = (time.perf_counter() - t_captured) * 1e3
        for sink in self._sinks:
            sink.offer(result)
        self._frame_index = index + 1
        self._last_position = frame.position
        self._frame_times.append(t_captured)
        self._frame_ms.append((stage_ms["total"], stage_ms["detect"], stage_ms["decode"]))

    def _scene_time(self, frame: SourceFrame, t_captured: float) -> float:
        """The frame's scene time, s (see the module docstring)."""
        if frame.video_time_s is not None:
            return frame.video_time_s
        last, fps = self._analyser.last_scene_s, self._source.fps
        if last is None or not fps:
            return t_captured
        # After a gap the read time wins, and the analyser restarts the track. A source whose fps
        # is set too low runs this clock ahead of the reads; the track's motion is then per frame at
        # that fps, which is still self-consistent.
        return max(t_captured, last + 1.0 / fps)

    def _reset_track(self) -> None:
        self._analyser.restart()  # in the worker: the next frame resets the tracker

    # --- commands, in the worker -------------------------------------------------------------------------
    def _run_commands(self) -> None:
        while self._commands:
            command = self._commands.popleft()
            try:
                command.result = command.run()
            except Exception as exc:
                command.error = exc
            command.done.set()

    def _do_switch(self, spec: SourceSpec) -> _Opening:
        self._abandon_opening()
        self._close_source()
        self._spec = spec
        self._reconnect_attempts = 0
        self.corrupt_frames = 0
        self._reset_track()
        return self._open(spec, reconnect=False)

    def _do_pause(self) -> None:
        self._require_source("pause")
        if self.state == "playing":
            self._set_state("paused", None)

    def _do_resume(self) -> None:
        self._require_source("resume")
        if self.state == "ended":
            self._source.seek(0)
        if self.state in ("paused", "ended"):
            self._clock = None
            self._set_state("playing", None)

    def _do_step(self) -> None:
        self._require_source("step")
        if self.state == "ended":
            self._source.seek(0)
        self._set_state("paused", None)
        self._step_pending = True

    def _do_seek(self, frame: int | None) -> None:
        self._require_source("seek")
        if not self._source.seekable:
            raise RuntimeError(f"a {self._source.kind} source cannot seek")
        if frame is None:
            raise ValueError("seek needs a frame number")
        self._source.seek(frame)
        self._clock = None
        self._reset_track()
        if self.state != "playing":  # show the frame sought to
            self._set_state("paused", None)
            self._step_pending = True

    def _require_source(self, action: str) -> None:
        if self._source is None or self.state not in ("playing", "paused", "ended"):
            raise RuntimeError(f"cannot {action}: the source is {self.state}"
                               + (f" ({self.message})" if self.message else ""))

    # --- source state ----------------------------------------------------------------------------------------
    def _open(self, spec: SourceSpec, reconnect: bool) -> _Opening:
        """Start opening ``spec`` in its own thread; ``_take_opened`` picks up the result."""
        if not reconnect:
            self._set_state("opening", None)
        self._opening = _Opening(self._open_source, spec, self._open_options, reconnect, self._wake.set)
        return self._opening

    def _take_opened(self) -> None:
        """Apply an open that finished; a switch waiting for it then answers with the state."""
        opening = self._opening
        if opening is None or not opening.finished:
            return
        self._opening = None
        try:
            self._play_opened(opening)
        finally:  # the state is set: a waiting switch can answer with it
            opening.taken.set()

    def _play_opened(self, opening: _Opening) -> None:
        """Play the opened source. A source that played before keeps being retried with backoff
        when it fails to open (a file that vanished may come back); a new one that fails is an error."""
        source, exc = opening.result
        if isinstance(exc, (SourceDropped, SourceError)):
            if opening.reconnect or isinstance(exc, SourceDropped):
                self._schedule_reconnect(str(exc))
            else:
                self._set_state("error", str(exc))
            return
        if exc is not None:
            self._set_state("error", f"{type(exc).__name__}: {exc}")
            return
        self._source = source
        self._reconnect_attempts = 0
        self._clock = None
        self._set_state("playing", None)

    def _schedule_reconnect(self, message: str) -> None:
        delay = min(0.5 * 2 ** self._reconnect_attempts, RECONNECT_MAX_DELAY_S)
        attempt = self._reconnect_attempts + 1
        self._reconnect_at = time.perf_counter() + delay
        # The message goes out before the count, and status() reads the count first: a count
        # it reports comes with that attempt's message or a later one, never an older one.
        self._set_state("reconnecting", f"{message}; retry {attempt} in {delay:.1f} s")
        self._reconnect_attempts = attempt

    def _abandon_opening(self) -> None:
        if self._opening is not None:
            self._opening.abandon()
            self._opening = None

    def _close_source(self) -> None:
        if self._source is not None:
            try:
                self._source.close()
            finally:
                self._source = None

    def _set_state(self, state: SourceState, message: str | None) -> None:
        if (state, message) != (self.state, self.message):
            spec = self._spec.spec if self._spec else "-"
            level = logging.WARNING if state in ("error", "reconnecting") else logging.INFO
            log.log(level, "source %s: %s -> %s%s", spec, self.state, state,
                    f" ({message})" if message else "")
        self.state, self.message = state, message


def _percentiles(samples_ms: np.ndarray) -> dict[str, float] | None:
    if not len(samples_ms):
        return None
    p50, p95, p99 = np.percentile(samples_ms, [50, 95, 99])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99), "max": float(samples_ms.max())}
