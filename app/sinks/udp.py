"""Push steering to a vehicle controller: one UDP JSON datagram per processed frame.

Off by default; ``--udp-target HOST:PORT`` (or ``CABLETRACK_UDP_TARGET``) turns it on.
Each datagram is one UTF-8 JSON object (no trailing newline). This is version 2 of the
datagram (``DATAGRAM_VERSION``): it carries ``"version": 2``; version 1 had no
``version`` key, so a receiver tells the two apart by that key, and a version-1
receiver that ignores unknown keys keeps working (every version-1 key is still sent,
with the same meaning, but ``steering_offset`` is now also null for a found line that
does not cross the middle row inside the frame, near horizontal). Keys:

``version`` (int)
    2. Absent in version 1.
``frame_index`` (int)
    Frames processed this run before this one; rises by one per frame (a gap means
    the sink dropped frames because sending fell behind).
``captured_at`` (float)
    Unix time the frame was read, s.
``state`` ("searching" | "tracking" | "coasting" | "lost")
    The tracker's state. Act on the steering only while ``tracking``.
``confidence`` (float, 0..1)
    The tracker's confidence.
``stale`` (bool)
    Always false: a datagram is only sent for a new frame. No datagram for longer
    than the controller's own timeout means the steering is stale.
``steering_offset`` (float | null)
    This frame's detection where the line crosses the middle row, in [-1, 1],
    negative when the target is left of centre; null when nothing was found or the
    line does not cross the middle row inside the frame.
``tracked_steering_offset`` (float | null)
    The tracker's smoothed steering, same scale, null in the same cases.
``angle_deg`` (float | null)
    This frame's detected angle from vertical, degrees in (-90, 90], positive when
    the lower end lies further right; 90 is horizontal.
``cross_track_px`` (float | null)
    This frame's signed distance from the frame centre to the line, px, along the
    normal (cos a, -sin a) in (col, row), a = ``angle_deg``: positive when a
    near-vertical line lies right of centre. Defined at any orientation; it flips
    sign when the angle wraps from 90 to -89.
``tracked_angle_deg``, ``tracked_cross_track_px`` (float | null)
    The tracker's smoothed angle and cross-track offset, same conventions.
``votes``, ``total_points`` (int | null)
    Feature points on the line and in the frame.
``reliable`` (bool)
    This frame's detection passed the reliability tests.
``params_version`` (int)
    Version of the detector params the frame was processed with.

Sending happens in the sink's own thread with a bounded drop-oldest queue, so a slow
or failing network never slows the detector; socket errors (unresolvable host, full
buffer, unreachable network) are counted in ``/api/metrics`` (``sinks.udp``), never raised.
"""

from __future__ import annotations

import socket
from typing import Any

from cabletrack.app.names import parse_target
from cabletrack.app.results import FrameResult, dumps
from cabletrack.app.sinks.base import QueuedSink

DATAGRAM_VERSION = 2

#: The keys taken from a frame's summary (``version`` and ``stale`` are set here).
SUMMARY_KEYS = ("frame_index", "captured_at", "state", "confidence", "steering_offset",
                "tracked_steering_offset", "angle_deg", "cross_track_px", "tracked_angle_deg",
                "tracked_cross_track_px", "votes", "total_points", "reliable", "params_version")

DATAGRAM_KEYS = ("version", "stale", *SUMMARY_KEYS)


def datagram(summary: dict[str, Any]) -> bytes:
    """One frame's datagram, from its ``FrameResult.summary``."""
    return dumps({"version": DATAGRAM_VERSION, "stale": False,
                  **{k: summary.get(k) for k in SUMMARY_KEYS}}).encode()


class UdpSink(QueuedSink):
    def __init__(self, target: str, max_frames: int = 4):
        super().__init__("udp", max_frames=max_frames)
        self.target = target
        self.host, self.port = parse_target(target)
        self.sent = 0
        self.send_errors = 0
        self._socket: socket.socket | None = None
        self._address: Any = None

    def _connect(self) -> None:
        family, kind, proto, _, address = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)[0]
        sock = socket.socket(family, kind, proto)
        sock.setblocking(False)  # a full send buffer is an error to count, not a wait
        self._socket, self._address = sock, address

    def handle_frame(self, result: FrameResult) -> None:
        try:
            if self._socket is None:
                self._connect()
            self._socket.sendto(datagram(result.summary), self._address)
            self.sent += 1
        except OSError as exc:  # socket.gaierror included
            self.send_errors += 1
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def on_stop(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def metrics(self) -> dict[str, Any]:
        return {**super().metrics(), "target": self.target, "sent": self.sent, "send_errors": self.send_errors}
