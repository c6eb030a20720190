"""The simulated vehicle's MAVLink side: it takes MANUAL_CONTROL as ArduSub does.

:class:`SimAutopilot` listens on a UDP port (pymavlink ``udpin``) for the ground station's
MANUAL_CONTROL addressed to its system id, answers with its own HEARTBEAT (a submarine,
ArduPilot) once a second, and turns the newest command into a
:class:`~cabletrack.sim.vehicle.VehicleCommand`: ``x``/``y``/``r`` over 1000. Like
ArduSub's pilot-input failsafe, a command older than ``command_timeout_s`` is no command:
the vehicle stops rather than run on.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from dataclasses import dataclass

from cabletrack.sim.vehicle import VehicleCommand

COMMAND_TIMEOUT_S = 0.5
RECENT_COMMANDS = 1000  # 50 s of commands at 20 Hz: longer than any camera freeze
HEARTBEAT_PERIOD_S = 1.0
AXIS_FULL_SCALE = 1000.0


@dataclass(frozen=True)
class ReceivedCommand:
    """The newest MANUAL_CONTROL: its axes (x, y, z, r) and when it arrived (monotonic s)."""

    axes: tuple[int, int, int, int]
    received_s: float

    @property
    def neutral(self) -> bool:
        """No surge, sway or yaw asked for (z, the heave, at any level)."""
        x, y, _, r = self.axes
        return x == 0 and y == 0 and r == 0


class SimAutopilot:
    """MANUAL_CONTROL in, on ``udpin:HOST:PORT``; its own thread; ``close`` ends it."""

    def __init__(self, port: int, host: str = "127.0.0.1", system_id: int = 1,
                 command_timeout_s: float = COMMAND_TIMEOUT_S):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil  # the 'vehicle' extra
        self._mavlink = mavutil.mavlink
        self.system_id = system_id
        self.command_timeout_s = command_timeout_s
        self._connection = mavutil.mavlink_connection(f"udpin:{host}:{port}", source_system=system_id,
                                                      source_component=1)
        self._latest: ReceivedCommand | None = None
        self._recent: deque[ReceivedCommand] = deque(maxlen=RECENT_COMMANDS)
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"sim-autopilot-{port}", daemon=True)
        self._thread.start()

    def command(self, now_s: float | None = None) -> VehicleCommand:
        """The vehicle's demand now: the newest command, or none (all 0) once it is too old."""
        latest = self._latest
        now_s = time.monotonic() if now_s is None else now_s
        if latest is None or now_s - latest.received_s > self.command_timeout_s:
            return VehicleCommand()
        x, y, _, r = latest.axes
        return VehicleCommand(x / AXIS_FULL_SCALE, y / AXIS_FULL_SCALE, r / AXIS_FULL_SCALE)

    @property
    def latest(self) -> ReceivedCommand | None:
        return self._latest

    def received_since(self, since_s: float) -> list[ReceivedCommand]:
        """The commands received after ``since_s`` (monotonic s), oldest first."""
        return [c for c in list(self._recent) if c.received_s > since_s]

    def _run(self) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            message = self._connection.recv_match(type="MANUAL_CONTROL", blocking=True, timeout=0.05)
            now = time.monotonic()
            if message is not None and message.target == self.system_id:
                self._latest = ReceivedCommand((message.x, message.y, message.z, message.r), now)
                self._recent.append(self._latest)
                self.received += 1
            # Only once a ground station has spoken: udpin answers the last sender.
            if self._latest is not None and now >= next_heartbeat:
                self._heartbeat()
                next_heartbeat = now + HEARTBEAT_PERIOD_S

    def _heartbeat(self) -> None:
        m = self._mavlink
        try:
            self._connection.mav.heartbeat_send(m.MAV_TYPE_SUBMARINE, m.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                m.MAV_MODE_FLAG_SAFETY_ARMED, 0, m.MAV_STATE_ACTIVE)
        except OSError:
            pass  # the ground station went away; it is heard again when it sends

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._connection.close()
