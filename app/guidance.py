"""Guidance: the steering answer the REST endpoint serves, turned into motion commands.

:class:`Controller` is plain logic with no I/O: it maps one steering answer (the
``/api/steering`` JSON as a dict, ``age_ms`` and ``stale`` included) and the time to a
:class:`MotionCommand`. Commands are in the vehicle's frame and ArduSub's MANUAL_CONTROL
signs, each normalised to [-1, 1]: ``surge`` + forward, ``sway`` + to starboard, ``yaw_rate``
+ clockwise seen from above. The camera looks down at the seabed (or forward at a vertical
mooring line: the same geometry) with image up = forward and image right = starboard, so

- a line right of the frame centre (``cross_track_px`` > 0 when near vertical) asks for sway
  towards it, along the line's normal n = (cos a, -sin a) in (col, row): its col part is
  starboard and its row part, rows counting aft, is aft;
- a line whose lower end lies right (``angle_deg`` > 0) runs ahead to port: yaw to port,
  ``yaw_rate`` < 0, until the line is vertical in the image.

The controller follows the tracker's smoothed line (``tracked_*``) only while the tracker
says ``tracking``. Otherwise, in order, it holds heading and slows down (``hold_s``), stops,
and, when configured, searches by turning slowly on the spot. Steering that is stale (no
frame within the service's stale limit) is neutral at once: the vehicle never runs on an
old answer.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

MODES = ("following", "holding", "stopped", "searching", "stale")


@dataclass(frozen=True)
class GuidanceConfig:
    """Gains and limits, all in fractions of the vehicle's full command unless stated.

    Attributes
    ----------
    cruise_surge : forward command while following a line that is straight ahead.
    turn_in_place_deg : heading error (the line's angle from vertical), degrees, at which
        the cruise surge has fallen linearly to 0: a line far off the heading is turned to
        before it is followed.
    sway_gain : sway per unit of cross-track offset, the offset as a fraction of half the
        frame's width.
    yaw_gain : yaw rate per radian of heading error.
    surge_max, sway_max, yaw_rate_max : limits of each command's magnitude, 0..1.
    hold_s : seconds after the line was last followed during which the vehicle holds its
        heading at ``hold_surge``; then it stops. The default carries a vehicle with a
        0.5 m/s full surge 3 m on, over a cable buried for 3 m beyond the camera's view
        (about 1.5 m ahead of a camera 2 m up with a 90 deg field of view); 0 stops at once.
    hold_surge : forward command while holding, at most ``cruise_surge``.
    search_after_s : seconds after the line was last followed when searching starts, if
        ``search`` is on (at least ``hold_s``).
    search_yaw_rate : yaw rate while searching; its sign gives the direction.
    """

    cruise_surge: float = 0.4
    turn_in_place_deg: float = 45.0
    sway_gain: float = 1.5
    yaw_gain: float = 1.2
    surge_max: float = 0.8
    sway_max: float = 0.6
    yaw_rate_max: float = 0.6
    hold_s: float = 24.0
    hold_surge: float = 0.25
    search: bool = False
    search_after_s: float = 30.0
    search_yaw_rate: float = 0.2

    def __post_init__(self) -> None:
        for name in ("surge_max", "sway_max", "yaw_rate_max"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in 0..1, got {getattr(self, name)}")
        if not 0.0 <= self.hold_surge <= self.cruise_surge <= 1.0:
            raise ValueError("need 0 <= hold_surge <= cruise_surge <= 1, got "
                             f"{self.hold_surge} and {self.cruise_surge}")
        if not 0.0 < self.turn_in_place_deg <= 90.0:
            raise ValueError(f"turn_in_place_deg must lie in (0, 90], got {self.turn_in_place_deg}")
        if self.hold_s < 0 or self.search_after_s < self.hold_s:
            raise ValueError(f"need 0 <= hold_s <= search_after_s, got {self.hold_s} and {self.search_after_s}")
        if not -1.0 <= self.search_yaw_rate <= 1.0:
            raise ValueError(f"search_yaw_rate must lie in -1..1, got {self.search_yaw_rate}")


@dataclass(frozen=True)
class MotionCommand:
    """One command to the vehicle, each axis in [-1, 1] (signs in the module docstring)."""

    surge: float
    sway: float
    yaw_rate: float
    mode: str           # one of MODES
    reason: str         # why this mode, in a few words
    frame_index: int | None = None  # the frame whose steering it came from

    @property
    def neutral(self) -> bool:
        return self.surge == 0.0 and self.sway == 0.0 and self.yaw_rate == 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def neutral(mode: str, reason: str, frame_index: int | None = None) -> MotionCommand:
    return MotionCommand(0.0, 0.0, 0.0, mode, reason, frame_index)


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def follow_command(angle_deg: float, cross_track_px: float, frame_cols: int,
                   config: GuidanceConfig) -> tuple[float, float, float]:
    """``(surge, sway, yaw_rate)`` that bring a line at ``angle_deg`` (degrees from vertical,
    the detector's convention) and ``cross_track_px`` (px, along its normal) under the
    vehicle and along its heading; before the limits are applied."""
    a = math.radians(angle_deg)
    offset = cross_track_px / (frame_cols / 2.0)
    forward = config.cruise_surge * max(0.0, 1.0 - abs(angle_deg) / config.turn_in_place_deg)
    # Along n: its col part is starboard (+sway), its row part aft, so forward is +sin a.
    surge = forward + config.sway_gain * offset * math.sin(a)
    sway = config.sway_gain * offset * math.cos(a)
    return surge, sway, -config.yaw_gain * a


class Controller:
    """Steering answers in, motion commands out; keeps only when the line was last followed."""

    def __init__(self, config: GuidanceConfig | None = None):
        self.config = config or GuidanceConfig()
        self._last_followed_s: float | None = None

    def update(self, steering: dict[str, Any], now_s: float) -> MotionCommand:
        """The command for the newest steering answer ``steering`` at monotonic time ``now_s``, s."""
        frame = steering.get("frame_index")
        if steering.get("stale", True):
            age = steering.get("age_ms")
            why = "no frame yet" if age is None else f"no new frame for {age:.0f} ms"
            return neutral("stale", why, frame)
        angle, cross, shape = (steering.get("tracked_angle_deg"), steering.get("tracked_cross_track_px"),
                               steering.get("frame_shape"))
        if steering.get("state") == "tracking" and angle is not None and cross is not None and shape:
            self._last_followed_s = now_s
            c = self.config
            surge, sway, yaw = follow_command(angle, cross, int(shape[1]), c)
            return MotionCommand(_clip(surge, c.surge_max), _clip(sway, c.sway_max), _clip(yaw, c.yaw_rate_max),
                                 "following", "line tracked", frame)
        return self._without_line(steering.get("state") or "searching", now_s, frame)

    def _without_line(self, track_state: str, now_s: float, frame: int | None) -> MotionCommand:
        c = self.config
        since = None if self._last_followed_s is None else now_s - self._last_followed_s
        why = f"tracker {track_state}"
        if since is not None and since < c.hold_s:
            return MotionCommand(c.hold_surge, 0.0, 0.0, "holding", f"{why} for {since:.1f} s", frame)
        if c.search and (since is None or since >= c.search_after_s):
            return MotionCommand(0.0, 0.0, c.search_yaw_rate, "searching", why, frame)
        return neutral("stopped", why, frame)
