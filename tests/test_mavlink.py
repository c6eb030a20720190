"""MAVLink output on loopback: a real server sends to a pymavlink listener (issue 14, item 3).

The server reads an MJPEG camera (``conftest.MjpegCamera``) whose frames show a cable off
the centre; the listener decodes what arrives with pymavlink, as an ArduSub vehicle would.
"""

from __future__ import annotations

import threading
import time

import cv2
import pytest

mavutil = pytest.importorskip("pymavlink.mavutil", reason="pymavlink is the 'vehicle' extra: pip install "
                              "'cabletrack[vehicle]'")

from conftest import MjpegCamera, free_port  # noqa: E402
from cabletrack.detector.scene import SceneSpec, render_scene  # noqa: E402

STALE_AFTER_MS = 300.0
RATE_HZ = 20.0
# Stale once no frame came for STALE_AFTER_MS; then the next guidance tick (1 / RATE_HZ)
# sends neutral. The rest covers a frame in flight when the camera stalls and the scheduling
# of two busy processes on 2 cores.
NEUTRAL_WITHIN_S = STALE_AFTER_MS / 1e3 + 1.0 / RATE_HZ + 0.3


def cable_jpegs(steering_x_px: float, angle_deg: float, n: int = 30) -> list[bytes]:
    frames = []
    for seed in range(n):
        gray, _ = render_scene(SceneSpec(steering_x_px=steering_x_px, angle_deg=angle_deg, contrast=60.0,
                                         width_px=10.0, seed=seed, layout_seed=1))
        frames.append(cv2.imencode(".jpg", cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))[1].tobytes())
    return frames


class Listener:
    """Everything a pymavlink ``udpin`` endpoint receives, with its arrival time."""

    def __init__(self, port: int):
        self.connection = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1)
        self.messages: list[tuple[float, object]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            message = self.connection.recv_match(blocking=True, timeout=0.1)
            if message is not None and message.get_type() != "BAD_DATA":
                with self._lock:
                    self.messages.append((time.monotonic(), message))

    def of_type(self, kind: str, since: float = 0.0) -> list[tuple[float, object]]:
        with self._lock:
            return [(t, m) for t, m in self.messages if m.get_type() == kind and t >= since]

    def wait_for(self, predicate, timeout_s: float, what: str, since: float = 0.0):
        """The first MANUAL_CONTROL since ``since`` that satisfies ``predicate``: (time, message)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, m in self.of_type("MANUAL_CONTROL", since):
                if predicate(m):
                    return t, m
            time.sleep(0.05)
        last = [m.to_dict() for _, m in self.of_type("MANUAL_CONTROL")[-3:]]
        raise AssertionError(f"no MANUAL_CONTROL {what} within {timeout_s} s; last: {last}")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.connection.close()


def is_neutral(m) -> bool:
    return (m.x, m.y, m.r) == (0, 0, 0) and m.z == 500


@pytest.fixture
def cameras():
    right = MjpegCamera(free_port(), cable_jpegs(steering_x_px=450.0, angle_deg=10.0))
    left = MjpegCamera(free_port(), cable_jpegs(steering_x_px=190.0, angle_deg=-10.0))
    for camera in (right, left):
        camera.start()
    yield right, left
    for camera in (right, left):
        camera.stop()


def test_mavlink_commands_steer_towards_the_line_and_go_neutral_when_frames_stop(start_server, cameras):
    right, left = cameras
    port = free_port()
    listener = Listener(port)
    try:
        server = start_server("--source", f"http://127.0.0.1:{right.port}/video.mjpg",
                              "--mavlink", f"udpout:127.0.0.1:{port}", "--guidance-rate-hz", str(RATE_HZ),
                              "--stale-after-ms", str(STALE_AFTER_MS))
        # A line right of centre whose lower end lies right: towards starboard, yaw to port.
        _, m = listener.wait_for(lambda m: m.y > 0, 30, "towards starboard")
        assert m.r < 0 and m.x > 0 and m.z == 500 and m.target == 1
        assert m.get_srcSystem() == 255 and m.get_srcComponent() == 190

        window_start = time.monotonic()
        time.sleep(2.0)
        commands = listener.of_type("MANUAL_CONTROL", since=window_start)
        beats = listener.of_type("HEARTBEAT", since=window_start)
        # A fixed rate: about 40 in 2 s, never a burst per frame (30 fps would give 60).
        assert 30 <= len(commands) <= 44, len(commands)
        assert 1 <= len(beats) <= 3 and all(b.type == mavutil.mavlink.MAV_TYPE_GCS for _, b in beats)
        assert all(c.y > 0 and c.r < 0 for _, c in commands), [c.to_dict() for _, c in commands if c.y <= 0]
        status = server.client.get("/api/guidance").json()
        assert status["command"]["mode"] == "following" and status["sent"] >= len(commands)
        assert status["mavlink"]["url"] == f"udpout:127.0.0.1:{port}" and status["errors"] == 0

        # The camera hangs: commands go neutral within the stale limit, and stay neutral.
        stalled_at = time.monotonic()
        right.stalled.set()
        first_neutral, _ = listener.wait_for(is_neutral, 5, "neutral after the stall", since=stalled_at)
        assert first_neutral - stalled_at <= NEUTRAL_WITHIN_S, first_neutral - stalled_at
        time.sleep(1.0)
        after = listener.of_type("MANUAL_CONTROL", since=first_neutral)
        assert after and all(is_neutral(c) for _, c in after)
        assert server.client.get("/api/guidance").json()["command"]["mode"] == "stale"

        # Another camera, its line left of centre, lower end left: towards port, yaw to starboard.
        switched_at = time.monotonic()
        server.client.put("/api/source", json={"source": f"http://127.0.0.1:{left.port}/video.mjpg"}
                          ).raise_for_status()
        listener.wait_for(lambda m: m.y < 0 and m.r > 0, 30, "towards port", since=switched_at)
        # Until the new camera's line is tracked the controller holds heading (no sway, no yaw);
        # never a command towards starboard.
        after_switch = [c for _, c in listener.of_type("MANUAL_CONTROL", since=switched_at)]
        assert not [c.to_dict() for c in after_switch if c.y > 0 or (c.y == 0 and c.r != 0)]

        # Shutdown: the last word to the vehicle is neutral.
        stopping_at = time.monotonic()
        server.stop()
        time.sleep(0.3)
        last = listener.of_type("MANUAL_CONTROL", since=stopping_at)[-3:]
        assert len(last) == 3 and all(is_neutral(c) for _, c in last)
    finally:
        listener.close()


def test_a_bad_mavlink_link_is_refused_at_start(tmp_path):
    import subprocess
    import sys
    result = subprocess.run([sys.executable, "-m", "cabletrack", "serve", "--mavlink", "udp://vehicle",
                             "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "udpout:HOST:PORT" in result.stderr
