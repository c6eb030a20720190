"""The guidance thread: at a fixed rate, the newest steering through the controller to the vehicle.

It reads the same steering answer ``/api/steering`` serves (so it sees ``stale`` as a
polling controller would), runs :class:`~cabletrack.app.guidance.Controller` and, when a
MAVLink link is configured, sends the command and a heartbeat. An answer that will be stale
before the next tick counts as stale now: the command sent then holds until that tick, so
the vehicle is neutral by the stale limit, not up to a period after it. Any error in a tick is
counted and that tick's command is neutral; on close the link gets neutral commands before
it is shut. It runs at the worker's priority, not the sinks': it is on the vehicle's path.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

from cabletrack.app.guidance import Controller, MotionCommand, neutral
from cabletrack.app.mavlink_out import MavlinkLink

log = logging.getLogger("cabletrack.guidance")
HEARTBEAT_PERIOD_S = 1.0
NEUTRAL_ON_CLOSE = 3  # repeated: UDP may drop one


class GuidanceLoop:
    """``read_steering`` returns the steering answer as a dict; ``link`` may be None (commands
    are then only reported, for REST clients and the UIs)."""

    def __init__(self, read_steering: Callable[[], dict[str, Any]], controller: Controller,
                 link: MavlinkLink | None, rate_hz: float, stale_after_ms: float):
        self._read_steering = read_steering
        self.stale_after_ms = stale_after_ms
        self.controller = controller
        self.link = link
        self.period_s = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="guidance", daemon=True)
        self._lock = threading.Lock()
        self._command: MotionCommand = neutral("stale", "not started")
        self._sent = 0
        self._errors = 0
        self._last_error: str | None = None

    def start(self) -> None:
        self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)

    @property
    def command(self) -> MotionCommand:
        return self._command

    def status(self) -> dict[str, Any]:
        with self._lock:
            out = {"command": self._command.to_dict(), "rate_hz": 1.0 / self.period_s,
                   "sent": self._sent, "errors": self._errors, "last_error": self._last_error,
                   "alive": self._thread.is_alive()}
        out["mavlink"] = None if self.link is None else {
            "url": self.link.target.url, "target_system": self.link.target.target_system,
            "source_system": self.link.target.source_system, "source_component": self.link.target.source_component}
        return out

    def _run(self) -> None:
        next_tick = time.monotonic()
        next_heartbeat = next_tick
        while not self._stop.is_set():
            now = time.monotonic()
            self._tick(now, send_heartbeat=now >= next_heartbeat)
            if now >= next_heartbeat:
                next_heartbeat = now + HEARTBEAT_PERIOD_S
            # A fixed rate whatever a tick costs; after a stall it resumes, it does not burst.
            next_tick = max(next_tick + self.period_s, time.monotonic())
            self._stop.wait(max(0.0, next_tick - time.monotonic()))
        self._send_neutral_on_close()

    def _tick(self, now_s: float, send_heartbeat: bool) -> None:
        try:
            command = self.controller.update(self._stale_by_next_tick(self._read_steering()), now_s)
        except Exception as exc:
            self._error(f"controller: {exc}")
            command = neutral("stopped", "controller error")
        with self._lock:
            self._command = command
        if self.link is None:
            return
        try:
            if send_heartbeat:
                self.link.heartbeat()
            self.link.manual_control(command)
        except Exception as exc:
            self._error(f"send: {exc}")
            return
        with self._lock:
            self._sent += 1

    def _stale_by_next_tick(self, steering: dict[str, Any]) -> dict[str, Any]:
        age_ms = steering.get("age_ms")
        if steering.get("stale", True) or age_ms is None or age_ms + self.period_s * 1e3 <= self.stale_after_ms:
            return steering
        return {**steering, "stale": True}

    def _error(self, message: str) -> None:
        with self._lock:
            first = self._errors == 0
            self._errors += 1
            self._last_error = message
        if first:
            log.error("guidance: %s (later errors are counted in /api/guidance)", message)

    def _send_neutral_on_close(self) -> None:
        with self._lock:
            self._command = neutral("stopped", "service stopping")
        if self.link is None:
            return
        try:
            for _ in range(NEUTRAL_ON_CLOSE):
                self.link.manual_control(self._command)
        except Exception as exc:
            self._error(f"send on close: {exc}")
        finally:
            self.link.close()
