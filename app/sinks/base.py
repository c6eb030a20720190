"""The sink contract: ``offer`` never blocks the worker; a full queue drops its oldest frame.

A sink subclasses :class:`QueuedSink` and implements ``handle_frame`` (and, if it wants
them, ``handle_event`` for params changes and commands, and ``tick`` for periodic work).
Everything a sink does happens in its one thread, so per-thread state such as Rerun's
``set_time`` stays consistent. That thread runs at nice ``SINK_NICE``, below the worker.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from typing import Any, Callable, TypeVar

log = logging.getLogger("cabletrack.sinks")
# Sink threads run at a lower CPU priority than the worker and the event loop. At 1080p with
# the web page open on the same 2 cores (bench-live), the machine is at 165 % of 200 % and the
# steering path's tail is time spent waiting for a core: sinks at nice 10 cut capture ->
# steering p95 from 17.2 to 14.6 ms (means of 3 runs each). A sink that falls behind drops
# frames, which is its contract anyway.
SINK_NICE = 10
T = TypeVar("T")


class QueuedSink:
    #: seconds between ``tick`` calls, also when no frame arrives
    tick_interval_s: float = 0.5

    def __init__(self, name: str, max_frames: int = 4):
        self.name = name
        self._frames: deque[Any] = deque(maxlen=max_frames)
        # Events (params changes, commands) are rare and must not be dropped for a frame.
        self._events: deque[Any] = deque(maxlen=10_000)
        self._wake = threading.Condition()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self.delivered = 0
        self.dropped = 0
        self.errors = 0
        self.last_error: str | None = None

    # --- called from other threads --------------------------------------------------------
    def offer(self, frame: Any) -> None:
        with self._wake:
            if len(self._frames) == self._frames.maxlen:
                self.dropped += 1
            self._frames.append(frame)
            self._wake.notify()

    def notify(self, event: Any) -> None:
        with self._wake:
            self._events.append(event)
            self._wake.notify()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"sink-{self.name}", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 3.0) -> None:
        with self._wake:
            self._stopping = True
            self._wake.notify()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("sink %s did not stop within %.1f s", self.name, timeout_s)

    def metrics(self) -> dict[str, Any]:
        return {"queued": len(self._frames), "delivered": self.delivered, "dropped": self.dropped,
                "errors": self.errors, "last_error": self.last_error,
                "alive": self._thread is not None and self._thread.is_alive()}

    # --- the sink's own thread ---------------------------------------------------------------
    def handle_frame(self, frame: Any) -> None:
        raise NotImplementedError

    def handle_event(self, event: Any) -> None:
        pass

    def tick(self) -> None:
        pass

    def on_stop(self) -> None:
        pass

    def _run(self) -> None:
        _lower_this_threads_priority(SINK_NICE)
        next_tick = time.monotonic() + self.tick_interval_s
        while True:
            with self._wake:
                while not (self._stopping or self._events or self._frames):
                    if not self._wake.wait(max(0.0, next_tick - time.monotonic())):
                        break
                if self._stopping:
                    break
                event = self._events.popleft() if self._events else None
                frame = self._frames.popleft() if event is None and self._frames else None
            if event is not None:
                self._guard(self.handle_event, event)
            elif frame is not None:
                if self._guard(self.handle_frame, frame):
                    self.delivered += 1
            if time.monotonic() >= next_tick:
                self._guard(self.tick)
                next_tick = time.monotonic() + self.tick_interval_s
        self._guard(self.on_stop)

    def _guard(self, fn, *args) -> bool:
        """Run one step; a failure is counted and logged, and the sink goes on."""
        try:
            fn(*args)
            return True
        except Exception as exc:
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            if self.errors <= 5 or self.errors % 100 == 0:
                log.exception("sink %s: %s failed (%d errors so far)", self.name,
                              getattr(fn, "__name__", fn), self.errors)
            return False


def at_sink_priority(build: Callable[[], T]) -> T:
    """Call ``build`` in a short-lived thread at nice ``SINK_NICE`` and return its result.

    For objects that start their own native threads (Rerun's batcher and gRPC server): on
    Linux a new thread inherits its creator's nice value, so they run below the worker too.
    """
    box: dict[str, Any] = {}

    def run() -> None:
        _lower_this_threads_priority(SINK_NICE)
        try:
            box["result"] = build()
        except BaseException as exc:  # re-raised in the caller's thread
            box["error"] = exc

    thread = threading.Thread(target=run, name="sink-build", daemon=True)
    thread.start()
    thread.join()
    if "error" in box:
        raise box["error"]
    return box["result"]


def _lower_this_threads_priority(increment: int) -> None:
    """Raise the calling thread's nice value by ``increment`` (Linux: nice is per thread).
    Best effort: where a thread id is not a process id (macOS), the thread keeps its priority."""
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(os.getpriority(os.PRIO_PROCESS, tid) + increment, 19))
    except OSError as exc:
        log.debug("sink thread priority unchanged: %s", exc)
