"""The steering contract end to end: REST, WebSocket and the UDP push carry the tracker's view."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time

import cv2
import numpy as np
import pytest
import websockets

from cabletrack.app.sinks.udp import DATAGRAM_KEYS, DATAGRAM_VERSION
from cabletrack.detector.track import aligned
from conftest import SAMPLE_CLIP, ServerProcess

STATES = {"searching", "tracking", "coasting", "lost"}
TRACK_KEYS = ("state", "confidence", "raw_steering_x_px", "raw_steering_offset", "tracked_steering_x_px",
              "tracked_steering_offset", "tracked_angle_deg", "tracked_cross_track_px", "params_version")
ROWS, COLS = 480, 640


@pytest.fixture(scope="module")
def udp_socket():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    yield sock
    sock.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory, udp_socket):
    port = udp_socket.getsockname()[1]
    server = ServerProcess(tmp_path_factory.mktemp("contract"), "--source", SAMPLE_CLIP,
                           "--udp-target", f"127.0.0.1:{port}", "--stale-after-ms", "300")
    yield server
    server.kill()


@pytest.fixture(autouse=True)
def playing(server):
    if server.client.get("/api/source").json()["state"] != "playing":
        server.client.post("/api/source/control", json={"action": "resume"}).raise_for_status()


def receive(sock: socket.socket, n: int) -> list[dict]:
    # Drop what queued up before, so the datagrams are of frames from now on.
    sock.setblocking(False)
    try:
        while True:
            sock.recv(65536)
    except BlockingIOError:
        pass
    sock.settimeout(5.0)
    return [json.loads(sock.recv(65536)) for _ in range(n)]


def check_track_fields(s: dict) -> None:
    for key in TRACK_KEYS:
        assert key in s, (key, s)
    assert s["state"] in STATES
    assert 0.0 <= s["confidence"] <= 1.0
    assert s["raw_steering_x_px"] == s["steering_x_px"]
    assert s["raw_steering_offset"] == s["steering_offset"]
    if s["tracked_steering_offset"] is not None:
        assert -1.0 <= s["tracked_steering_offset"] <= 1.0


def test_udp_datagrams_follow_the_schema_in_frame_order(server, udp_socket):
    datagrams = receive(udp_socket, 30)
    for d in datagrams:
        assert set(d) == set(DATAGRAM_KEYS), d
        assert d["version"] == DATAGRAM_VERSION == 2
        assert d["stale"] is False and d["state"] in STATES and 0.0 <= d["confidence"] <= 1.0
        if d["steering_offset"] is not None:  # the near-vertical clip: the offset is the column's
            column = COLS / 2 * (1 + d["steering_offset"])
            assert d["cross_track_px"] == pytest.approx(
                (column - COLS / 2) * math.cos(math.radians(d["angle_deg"])), abs=0.01)
        assert isinstance(d["frame_index"], int) and isinstance(d["params_version"], int)
        assert isinstance(d["reliable"], bool) and isinstance(d["captured_at"], float)
    indices = [d["frame_index"] for d in datagrams]
    assert indices == sorted(indices) and len(set(indices)) == len(indices), indices
    assert indices[-1] - indices[0] == len(indices) - 1, "datagrams were lost on loopback"
    assert any(d["state"] == "tracking" and d["tracked_steering_offset"] is not None for d in datagrams)
    assert any(d["state"] == "tracking" and d["tracked_cross_track_px"] is not None
               and d["tracked_angle_deg"] is not None for d in datagrams)
    udp = server.client.get("/api/metrics").json()["sinks"]["udp"]
    assert udp["sent"] > 0 and udp["send_errors"] == 0 and udp["alive"]


def test_rest_reaches_tracking_with_tracked_close_to_raw(server):
    first = server.steering()
    check_track_fields(first)
    tracking = server.wait_for(lambda: (s := server.steering())["state"] == "tracking" and s,
                               timeout_s=2.0, what="state tracking")
    assert tracking["stale"] is False and tracking["confidence"] >= 0.6
    diffs = []
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        s = server.steering()
        check_track_fields(s)
        if s["state"] == "tracking" and s["found"]:
            diffs.append(abs(s["tracked_steering_x_px"] - s["raw_steering_x_px"]))
        time.sleep(0.03)
    assert len(diffs) >= 10 and max(diffs) < 3.0, diffs


def test_websocket_messages_carry_the_track_fields(server):
    async def read(n):
        async with websockets.connect(server.url.replace("http", "ws") + "/api/ws") as ws:
            return [json.loads(await asyncio.wait_for(ws.recv(), 5)) for _ in range(n)]
    messages = asyncio.run(read(10))
    for m in messages:
        check_track_fields(m)
    assert any(m["state"] == "tracking" for m in messages)


def test_paused_source_turns_stale_and_stays_stale(server):
    server.wait_for(lambda: server.steering()["state"] == "tracking", timeout_s=3.0, what="tracking")
    server.client.post("/api/source/control", json={"action": "pause"}).raise_for_status()
    last = server.wait_for(lambda: (s := server.steering())["stale"] and s, timeout_s=2.0, what="stale")
    for _ in range(10):
        time.sleep(0.1)
        s = server.steering()
        assert s["stale"] is True and s["frame_index"] == last["frame_index"], s
        assert s["state"] == last["state"] and s["age_ms"] > 300
    server.client.post("/api/source/control", json={"action": "resume"}).raise_for_status()
    server.wait_for(lambda: not server.steering()["stale"], timeout_s=3.0, what="fresh again")


def test_udp_target_is_validated():
    from cabletrack.app.settings import Settings
    with pytest.raises(ValueError):
        Settings(udp_target="nohost")
    with pytest.raises(ValueError):
        Settings(udp_target="127.0.0.1:70000")
    assert Settings(udp_target="[::1]:9000").udp_target == "[::1]:9000"


# --- a line that does not cross the middle row: steering null, the line still there ----------------

#: A dark cable lying flat across the frame on row 140, 100 px above the centre: at 90 deg its
#: cross-track offset is 100 px (n = (0, -1) in (col, row)).
FLAT_ROW, FLAT_OFFSET_PX = 140, 100.0


@pytest.fixture(scope="module")
def flat_server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("flat_frames")
    rng = np.random.default_rng(0)
    for k in range(30):
        gray = np.full((ROWS, COLS), 120.0) + rng.normal(0.0, 2.0, (ROWS, COLS))
        gray[FLAT_ROW - 4:FLAT_ROW + 4, :] -= 45.0
        cv2.imwrite(str(folder / f"f{k:03d}.png"), np.clip(gray, 0, 255).astype(np.uint8))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    server = ServerProcess(tmp_path_factory.mktemp("flat"), "--source", str(folder), "--udp-target",
                           f"127.0.0.1:{sock.getsockname()[1]}", env={"CABLETRACK_FOLDER_FPS": "30"})
    yield server, sock
    server.kill()
    sock.close()


def test_a_flat_line_has_no_steering_column_but_a_cross_track_offset(flat_server):
    server, sock = flat_server
    s = server.wait_for(lambda: (s := server.steering())["state"] == "tracking" and s, timeout_s=5.0,
                        what="tracking the flat line")
    check_track_fields(s)
    assert s["found"] and s["reliable"] and s["stale"] is False
    assert s["steering_x_px"] is None and s["steering_offset"] is None
    assert s["tracked_steering_x_px"] is None and s["tracked_steering_offset"] is None
    for angle, offset in ((s["angle_deg"], s["cross_track_px"]),
                          (s["tracked_angle_deg"], s["tracked_cross_track_px"])):
        assert -90.0 < angle <= 90.0
        assert aligned(angle, offset, 90.0) == (pytest.approx(90.0, abs=1.0), pytest.approx(FLAT_OFFSET_PX, abs=3.0))
    datagrams = [d for d in receive(sock, 10) if d["state"] == "tracking"]
    assert datagrams
    for d in datagrams:
        assert d["version"] == 2 and set(d) == set(DATAGRAM_KEYS)
        assert d["steering_offset"] is None and d["tracked_steering_offset"] is None
        assert aligned(d["tracked_angle_deg"], d["tracked_cross_track_px"], 90.0)[1] \
            == pytest.approx(FLAT_OFFSET_PX, abs=3.0)
