"""MAVLink output to an ArduSub vehicle (BlueROV2, BlueOS), with pymavlink (the ``vehicle`` extra).

The service speaks as a ground station: HEARTBEAT once a second (MAV_TYPE_GCS) and
MANUAL_CONTROL, the joystick message ArduSub takes from QGroundControl, in its ranges:
``x`` forward and ``y`` starboard in -1000..1000, ``z`` throttle 0..1000 with 500 neutral
(this service never changes depth), ``r`` yaw in -1000..1000, + clockwise. ArduSub acts on
MANUAL_CONTROL only from the system id in its ``SYSID_MYGCS`` parameter (default 255, the
default ``source_system`` here). MANUAL_CONTROL has a target system and no target component.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from cabletrack.app.guidance import MotionCommand

AXIS_FULL_SCALE = 1000
THROTTLE_NEUTRAL = 500
GCS_COMPONENT = 190  # MAV_COMP_ID_MISSIONPLANNER, what a ground station calls itself
_NETWORK_URL = re.compile(r"^(udpout|udpin|udp|udpbcast|tcp|tcpin):(?P<host>[^:]+|\[[0-9a-fA-F:]+\]):(?P<port>\d+)$")
_SERIAL_URL = re.compile(r"^(/dev/[\w./-]+|COM\d+)(,\d+)?$")


class MavlinkUnavailable(RuntimeError):
    """pymavlink is not installed."""


def validate_url(url: str) -> str:
    """``url`` if pymavlink can open it as a link to a vehicle, else ValueError saying what is accepted."""
    match = _NETWORK_URL.match(url)
    if match is not None and 1 <= int(match["port"]) <= 65535:
        return url
    if _SERIAL_URL.match(url):
        return url
    raise ValueError(f"{url!r} is not a MAVLink link: use udpout:HOST:PORT (for example "
                     "udpout:192.168.2.1:14550 for BlueOS), udpin:, tcp:HOST:PORT, or a serial device "
                     "such as /dev/ttyACM0,115200")


def manual_control_axes(command: MotionCommand) -> tuple[int, int, int, int]:
    """MANUAL_CONTROL's ``(x, y, z, r)`` for ``command``: each normalised axis times 1000,
    rounded and clipped; ``z`` stays at neutral throttle."""
    def axis(value: float) -> int:
        return max(-AXIS_FULL_SCALE, min(AXIS_FULL_SCALE, round(value * AXIS_FULL_SCALE)))
    return axis(command.surge), axis(command.sway), THROTTLE_NEUTRAL, axis(command.yaw_rate)


@dataclass(frozen=True)
class MavlinkTarget:
    """Where the commands go and who they say they come from."""

    url: str
    target_system: int = 1
    source_system: int = 255
    source_component: int = GCS_COMPONENT


class MavlinkLink:
    """One pymavlink connection. Not thread-safe: one thread sends."""

    def __init__(self, target: MavlinkTarget):
        # MAVLink 2, as ArduSub and BlueOS speak it; pymavlink reads this when first imported.
        os.environ.setdefault("MAVLINK20", "1")
        try:
            from pymavlink import mavutil
        except ImportError:
            raise MavlinkUnavailable("MAVLink output needs pymavlink: pip install 'cabletrack[vehicle]'") from None
        self.target = target
        self._mavlink = mavutil.mavlink
        self._connection = mavutil.mavlink_connection(validate_url(target.url), source_system=target.source_system,
                                                      source_component=target.source_component,
                                                      autoreconnect=True)

    def heartbeat(self) -> None:
        m = self._mavlink
        self._connection.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)

    def manual_control(self, command: MotionCommand) -> None:
        x, y, z, r = manual_control_axes(command)
        self._connection.mav.manual_control_send(self.target.target_system, x, y, z, r, 0)

    def close(self) -> None:
        self._connection.close()
