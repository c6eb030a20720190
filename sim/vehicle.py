"""A kinematic ROV in the horizontal plane: surge, sway and yaw, each following its
command with a first-order lag.

Frames: world ``x`` east, ``y`` north (m). The heading is a compass heading: radians
clockwise from north, so the vehicle's forward axis is ``(sin h, cos h)`` and its
starboard (right-hand) axis is ``(cos h, -sin h)``. The command signs are those of
ArduSub's MANUAL_CONTROL: positive ``sway`` (its y) moves the vehicle to starboard,
positive ``yaw_rate`` (its r) turns it clockwise seen from above, i.e. to starboard,
which increases the heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Pose:
    """Where the vehicle is and which way it faces.

    Attributes
    ----------
    x_m, y_m : float
        Position, m (east, north).
    heading_rad : float
        Compass heading of the forward axis, radians clockwise from north (not wrapped).
    """

    x_m: float
    y_m: float
    heading_rad: float


@dataclass(frozen=True)
class VehicleCommand:
    """Normalised velocity demands, each clipped to [-1, 1] on construction (NaN reads as 0).

    Attributes
    ----------
    surge : float
        Forward (+) / backward (-), a fraction of ``VehicleLimits.surge_max_mps``.
    sway : float
        Starboard (+) / port (-), a fraction of ``sway_max_mps``.
    yaw_rate : float
        Clockwise seen from above (+) / anticlockwise (-), a fraction of ``yaw_rate_max_dps``.
    """

    surge: float = 0.0
    sway: float = 0.0
    yaw_rate: float = 0.0

    def __post_init__(self) -> None:
        """Clip every demand to [-1, 1]; a NaN demand (a broken controller) stops that axis."""
        for name in ("surge", "sway", "yaw_rate"):
            value = float(getattr(self, name))
            object.__setattr__(self, name, 0.0 if math.isnan(value) else min(1.0, max(-1.0, value)))


@dataclass(frozen=True)
class VehicleLimits:
    """Full-scale speeds and the response lag.

    Attributes
    ----------
    surge_max_mps, sway_max_mps : float
        Speed at a demand of 1, m/s.
    yaw_rate_max_dps : float
        Turn rate at a demand of 1, degrees/s.
    time_constant_s : float
        First-order time constant of every axis, s: a step demand reaches 63 % in it.
    """

    surge_max_mps: float = 0.5
    sway_max_mps: float = 0.3
    yaw_rate_max_dps: float = 30.0
    time_constant_s: float = 0.4


@dataclass(frozen=True)
class VehicleState:
    """The pose and the body-frame velocities.

    Attributes
    ----------
    pose : Pose
    surge_mps, sway_mps : float
        Forward and starboard speed, m/s.
    yaw_rate_rad_s : float
        Clockwise turn rate, rad/s.
    """

    pose: Pose
    surge_mps: float = 0.0
    sway_mps: float = 0.0
    yaw_rate_rad_s: float = 0.0


def _lagged(value: float, target: float, decay: float, mean_factor: float) -> tuple[float, float]:
    """One first-order step towards ``target``.

    ``decay = exp(-dt / tau)`` and ``mean_factor = tau / dt * (1 - decay)``. Returns the
    value at the end of the step and its exact mean over the step.
    """
    return target + (value - target) * decay, target + (value - target) * mean_factor


def step(state: VehicleState, command: VehicleCommand, dt_s: float,
         limits: VehicleLimits = VehicleLimits()) -> VehicleState:
    """Advance the vehicle by ``dt_s`` seconds under ``command``.

    Each body velocity relaxes towards its demand with the time constant of
    ``limits``; the pose moves with the velocities' exact means over the step, along
    the heading at mid-step.

    Parameters
    ----------
    state : VehicleState
    command : VehicleCommand
    dt_s : float
        Step, s (>= 0).
    limits : VehicleLimits

    Returns
    -------
    VehicleState
    """
    if dt_s < 0:
        raise ValueError("dt_s must be >= 0")
    if dt_s == 0:
        return state
    decay = math.exp(-dt_s / limits.time_constant_s)
    mean_factor = limits.time_constant_s / dt_s * (1.0 - decay)
    surge, surge_mean = _lagged(state.surge_mps, command.surge * limits.surge_max_mps, decay, mean_factor)
    sway, sway_mean = _lagged(state.sway_mps, command.sway * limits.sway_max_mps, decay, mean_factor)
    yaw, yaw_mean = _lagged(state.yaw_rate_rad_s, command.yaw_rate * math.radians(limits.yaw_rate_max_dps),
                            decay, mean_factor)
    pose = state.pose
    mid = pose.heading_rad + 0.5 * yaw_mean * dt_s
    dx = (surge_mean * math.sin(mid) + sway_mean * math.cos(mid)) * dt_s
    dy = (surge_mean * math.cos(mid) - sway_mean * math.sin(mid)) * dt_s
    moved = Pose(pose.x_m + dx, pose.y_m + dy, pose.heading_rad + yaw_mean * dt_s)
    return VehicleState(moved, surge, sway, yaw)
