"""The simulated vehicle's camera as a source of the live service: ``sim:<scenario>``.

Each ``read`` moves the vehicle one frame period (1 / fps of simulated time) with the
newest MANUAL_CONTROL its autopilot received over MAVLink (``sim/autopilot.py``: the same
bytes a real ArduSub vehicle would get from ``--mavlink``), renders its down-looking
camera (``sim/camera.py``) and returns the frame with its truth. The worker paces it at
its fps, so simulated and real time run together and the loop has the service's real
latency. Where the scenario says the camera freezes, ``read`` hangs for the freeze's length in
real time while the vehicle moves on under the commands it receives, as a camera that stops
delivering would; each freeze's outcome (``freezes``) says how soon the commands went neutral.
The run ends (``read`` gives None) once the vehicle has travelled the scenario's
cruise length along the cable, after ``max_time_s`` (the length at 5 cm/s), or when it got no
further along the cable for ``NO_PROGRESS_END_S``: ``end_reason`` says which.

Spec: ``sim:<scenario>[?seed=N&port=P&fps=F&size=COLSxROWS&length=M]``; defaults seed 100 (the
first report seed), port 14551 (so ``--mavlink udpout:127.0.0.1:14551``), 30 fps, 640x480,
and the scenario's whole cruise length (``length`` cuts it short, m).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs

from cabletrack.app.sources import FrameSource, SourceFrame, SourceNotFound, SourceSpec
from cabletrack.sim.autopilot import SimAutopilot
from cabletrack.sim.camera import Camera, render
from cabletrack.sim.metrics import FrameRecord, FreezeOutcome
from cabletrack.sim.vehicle import VehicleState, step
from cabletrack.sim.world import REPORT_SEEDS, SCENARIOS, CameraFreeze, scenario

DEFAULT_PORT = 14551
SLOWEST_MEAN_SPEED_MPS = 0.05  # a run that has not covered its length at this mean speed ends
NO_PROGRESS_END_S = 60.0       # and so does one whose vehicle got no further along the cable in this long
PROGRESS_STEP_M = 0.1
_SIZES = {(640, 480), (1280, 720)}


@dataclass(frozen=True)
class SimOptions:
    """What a ``sim:`` spec asks for."""

    scenario: str
    seed: int = REPORT_SEEDS[0]
    port: int = DEFAULT_PORT
    fps: float = 30.0
    size: tuple[int, int] = (640, 480)  # cols, rows
    length_m: float | None = None       # None: the scenario's cruise length


def parse_options(target: str) -> SimOptions:
    """The :class:`SimOptions` of a spec's target ``<scenario>[?options]``; SourceNotFound
    saying what is accepted otherwise."""
    name, _, query = target.partition("?")
    if name not in SCENARIOS:
        raise SourceNotFound(f"unknown simulator scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    options: dict[str, Any] = {"scenario": name}
    for key, values in parse_qs(query, keep_blank_values=True).items():
        value = values[-1]
        try:
            if key in ("seed", "port"):
                options[key] = int(value)
            elif key == "fps":
                options[key] = float(value)
            elif key == "length":
                options["length_m"] = float(value)
            elif key == "size":
                cols, rows = (int(v) for v in value.lower().split("x"))
                options[key] = (cols, rows)
            else:
                raise SourceNotFound(f"unknown simulator option {key!r}: use seed, port, fps, size or length")
        except ValueError:
            raise SourceNotFound(f"simulator option {key}={value!r} is not a number (size: COLSxROWS)") from None
    parsed = SimOptions(**options)
    if not 1 <= parsed.port <= 65535:
        raise SourceNotFound(f"simulator port must lie in 1..65535, got {parsed.port}")
    if not 1.0 <= parsed.fps <= 60.0:
        raise SourceNotFound(f"simulator fps must lie in 1..60, got {parsed.fps}")
    if parsed.length_m is not None and not parsed.length_m > 0:
        raise SourceNotFound(f"simulator length must be positive, m, got {parsed.length_m}")
    if parsed.size not in _SIZES:
        raise SourceNotFound(f"simulator size must be one of {', '.join(f'{c}x{r}' for c, r in sorted(_SIZES))}")
    return parsed


class SimSource(FrameSource):
    """The camera of a simulated vehicle that the service's own MAVLink commands drive."""

    kind = "sim"

    def __init__(self, spec: SourceSpec):
        super().__init__(spec)
        self.options = parse_options(spec.target)
        self.fps = self.options.fps
        self.scenario = scenario(self.options.scenario, self.options.seed)
        self.camera = Camera(shape=(self.options.size[1], self.options.size[0]))
        self.length_m = self.scenario.cruise_length_m if self.options.length_m is None \
            else min(self.options.length_m, self.scenario.cruise_length_m)
        self.max_time_s = self.length_m / SLOWEST_MEAN_SPEED_MPS
        self._state = VehicleState(self.scenario.start)
        self._position = 0
        self._steps = 0  # of the vehicle, one per frame period, frozen or not
        self._freezes_due = list(self.scenario.camera_freezes)
        self.freezes: list[FreezeOutcome] = []
        self._captured_s = time.monotonic()
        self._records: list[FrameRecord] = []
        self._lock = threading.Lock()
        self._ended = False
        self.end_reason: str | None = None
        self._best_travelled_m, self._progress_time_s = 0.0, 0.0
        self.autopilot = SimAutopilot(self.options.port)

    @property
    def time_s(self) -> float:
        return self._steps / self.fps

    def read(self) -> SourceFrame | None:
        if self._ended:
            return None
        if self._position:
            self._advance()
        if self._freezes_due and self._records and self._records[-1].s_m >= self._freezes_due[0].at_m:
            self._hang(self._freezes_due.pop(0))
        captured_perf_s, self._captured_s = time.perf_counter(), time.monotonic()
        time_s = self.time_s
        gray, view = render(self.scenario, self._state.pose, self.camera, self._position, time_s)
        travelled_m = view.s_m - self.scenario.start_s_m
        if travelled_m >= self._best_travelled_m + PROGRESS_STEP_M:
            self._best_travelled_m, self._progress_time_s = travelled_m, time_s
        self.end_reason = self._end_reason(travelled_m, time_s)
        if self.end_reason is not None:
            self._ended = True
            return None
        record = FrameRecord(time_s, self._state.pose, view.s_m, view.lateral_offset_m, view.visible,
                             tracked=False, buried=view.buried)
        with self._lock:
            self._records.append(record)
        position = self._position
        self._position += 1
        return SourceFrame(gray, position, time_s, self._truth(view, record), captured_perf_s)

    def _advance(self) -> None:
        """Move the vehicle one frame period with the newest command it holds."""
        self._state = step(self._state, self.autopilot.command(), 1.0 / self.fps)
        self._steps += 1

    def _hang(self, freeze: CameraFreeze) -> None:
        """Deliver nothing for ``freeze.duration_s`` of real time while the vehicle moves on,
        and note what it was told meanwhile. A source switch waits for the hang to end, as
        it would for a real camera's read."""
        start_s, start = self._records[-1].time_s, self._state.pose
        steps = max(1, round(freeze.duration_s * self.fps))
        began = time.monotonic()
        for i in range(1, steps + 1):
            delay = began + i / self.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self._advance()
        neutral = next((c for c in self.autopilot.received_since(self._captured_s) if c.neutral), None)
        end = self._state.pose
        self.freezes.append(FreezeOutcome(
            start_s, steps / self.fps, None if neutral is None else neutral.received_s - self._captured_s,
            math.hypot(end.x_m - start.x_m, end.y_m - start.y_m)))

    def _end_reason(self, travelled_m: float, time_s: float) -> str | None:
        if travelled_m >= self.length_m:
            return "travelled the length"
        if time_s > self.max_time_s:
            return f"out of time ({self.max_time_s:.0f} s)"
        if time_s - self._progress_time_s > NO_PROGRESS_END_S:
            return f"no progress along the cable for {NO_PROGRESS_END_S:.0f} s"
        return None

    def _truth(self, view, record: FrameRecord) -> dict[str, Any]:
        """The frame's truth as the sinks draw it (``has_target``, ``angle_deg``,
        ``cross_track_px``, ``steering_x_px``), with the vehicle's state under ``sim``."""
        line = view.visible and view.angle_deg is not None
        return {"has_target": line, "angle_deg": view.angle_deg if line else None,
                "cross_track_px": view.cross_track_px if line else None,
                "steering_x_px": view.steering_x_px if line else None,
                "sim": {"scenario": self.scenario.name, "seed": self.scenario.seed, "time_s": record.time_s,
                        "x_m": record.pose.x_m, "y_m": record.pose.y_m,
                        "heading_deg": math.degrees(record.pose.heading_rad), "s_m": record.s_m,
                        "lateral_offset_m": record.lateral_offset_m, "in_view": record.in_view,
                        "buried": record.buried, "kind": view.kind, "lighting": view.lighting,
                        "turbidity": view.turbidity}}

    def records(self) -> list[FrameRecord]:
        """Every frame so far, in order (``tracked`` is the service's to fill in)."""
        with self._lock:
            return list(self._records)

    def status(self) -> dict[str, Any]:
        """Where the run is: the scenario, the vehicle and the last command it received."""
        with self._lock:
            last = self._records[-1] if self._records else None
        received = self.autopilot.latest
        s = self.scenario
        return {"scenario": s.name, "seed": s.seed, "description": s.description,
                "fps": self.fps, "frame_shape": list(self.camera.shape), "mavlink_port": self.options.port,
                "frames": len(self._records), "time_s": last.time_s if last else 0.0, "ended": self._ended,
                "end_reason": self.end_reason,
                "cruise_length_m": self.length_m,
                "travelled_m": (last.s_m - s.start_s_m) if last else 0.0,
                "lateral_offset_m": last.lateral_offset_m if last else None,
                "lighting": s.lighting_at(last.s_m if last else s.start_s_m),
                "commands_received": self.autopilot.received,
                "freezes": [dataclasses.asdict(f) for f in self.freezes],
                "last_command": None if received is None else dict(zip(("x", "y", "z", "r"), received.axes))}

    def close(self) -> None:
        self.autopilot.close()
