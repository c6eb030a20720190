"""The live service end to end: a real server plays the sample clip in real time."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time

import cv2
import httpx
import numpy as np
import pytest
import websockets

from conftest import SAMPLE_CLIP, sample_truth


@pytest.fixture(autouse=True)
def playing_with_defaults(live_server):
    """Each test starts from default params and a playing source, whatever the last one did."""
    client = live_server.client
    if client.get("/api/source").json()["state"] != "playing":
        client.post("/api/source/control", json={"action": "resume"}).raise_for_status()
    client.post("/api/presets/default/apply").raise_for_status()
    yield


def next_frames(server, n: int, after: int | None = None, timeout_s: float = 10.0) -> list[dict]:
    """Poll /api/steering until ``n`` distinct newer frames were seen."""
    seen: dict[int, dict] = {}
    start = server.steering()["frame_index"] if after is None else after
    deadline = time.monotonic() + timeout_s
    while len(seen) < n and time.monotonic() < deadline:
        s = server.steering()
        if s["frame_index"] is not None and s["frame_index"] > start:
            seen[s["frame_index"]] = s
        time.sleep(0.01)
    assert len(seen) >= n, f"only {len(seen)} new frames in {timeout_s} s"
    return [seen[k] for k in sorted(seen)]


def test_steering_tracks_the_clip_truth(live_server):
    truth = sample_truth(SAMPLE_CLIP)
    frames = next_frames(live_server, 40)
    errors = []
    for s in frames:
        assert s["stale"] is False and s["age_ms"] < 500
        t = truth[s["source_frame"]]
        if t["has_target"]:
            assert s["found"], {k: s.get(k) for k in ("frame_index", "source_frame", "state", "votes", "total_points",
                                                     "rows_used", "rows_bypassed", "threshold", "polarity_used",
                                                     "params_version", "age_ms")}
            errors.append(abs(s["steering_x_px"] - t["steering_x_px"]))
    assert len(errors) >= 30
    assert np.median(errors) < 4.0 and max(errors) < 10.0, errors
    # Real-time pacing: 40 frames of a 30 fps clip take over a second.
    span_s = frames[-1]["captured_at"] - frames[0]["captured_at"]
    assert span_s > 0.9 * (frames[-1]["frame_index"] - frames[0]["frame_index"]) / 30


def test_patched_row_step_shows_in_rows_used(live_server):
    before = next_frames(live_server, 2)[-1]
    assert before["rows_used"] + before["rows_bypassed"] == 480
    response = live_server.client.patch("/api/params", json={"row_step": 4})
    assert response.status_code == 200, response.text
    version = response.json()["version"]
    assert response.json()["params"]["row_step"] == 4
    later = [s for s in next_frames(live_server, 8) if s["params_version"] >= version]
    assert later, "no frame with the new params version"
    assert all(s["rows_used"] + s["rows_bypassed"] == 120 for s in later)


def test_lighting_flips_polarity_used(live_server):
    assert all(s["polarity_used"] == "dark" for s in next_frames(live_server, 3))
    response = live_server.client.put("/api/lighting", json={"mode": "artificial"})
    assert response.status_code == 200 and response.json()["polarity"] == "bright"
    version = response.json()["version"]
    later = [s for s in next_frames(live_server, 6) if s["params_version"] >= version]
    assert later and all(s["polarity_used"] == "bright" for s in later)
    assert live_server.client.get("/api/params").json()["source"] == "lighting"
    live_server.client.put("/api/lighting", json={"mode": "natural"}).raise_for_status()
    assert live_server.client.get("/api/lighting").json() == {
        "mode": "natural", "polarity": "dark", "version": version + 1}


def test_websocket_delivers_frames_in_order(live_server):
    async def collect(n: int) -> list[dict]:
        url = live_server.url.replace("http", "ws") + "/api/ws"
        async with websockets.connect(url) as ws:
            return [json.loads(await asyncio.wait_for(ws.recv(), 5)) for _ in range(n)]
    messages = asyncio.run(collect(15))
    indices = [m["frame_index"] for m in messages]
    assert indices == sorted(indices) and len(set(indices)) == len(indices)
    assert indices[-1] - indices[0] <= 20  # a fast reader skips (almost) nothing
    for m in messages:
        assert {"frame_index", "captured_at", "params_version", "steering_x_px", "found", "votes"} <= set(m)


def test_websocket_with_arrays_carries_the_accumulator_and_histogram(live_server):
    async def first_messages(query: str, n: int) -> list[dict]:
        url = live_server.url.replace("http", "ws") + "/api/ws" + query
        async with websockets.connect(url, max_size=2**24) as ws:
            return [json.loads(await asyncio.wait_for(ws.recv(), 5)) for _ in range(n)]
    plain = asyncio.run(first_messages("", 1))[0]
    assert "accumulator" not in plain and "histogram" not in plain
    for m in asyncio.run(first_messages("?arrays=1", 3)):
        accumulator, angles, offsets = np.array(m["accumulator"]), np.array(m["angles_deg"]), np.array(m["offsets_px"])
        # The whole line space at the default angle_max_deg=90: angles (-90, 90], signed offsets.
        assert accumulator.shape == (len(angles), len(offsets))
        assert np.all(np.diff(angles) > 0) and -90.0 < angles[0] <= -85.0 and angles[-1] == 90.0
        assert offsets[0] < 0 < offsets[-1] and offsets[0] == pytest.approx(-offsets[-1])
        assert sum(m["histogram"]) == m["processing_shape"][0] * m["processing_shape"][1]
        assert accumulator.max() <= m["total_points"]
        if m["found"] and m["reliable"]:  # the hottest cell is the detected line
            i, j = np.unravel_index(accumulator.argmax(), accumulator.shape)
            assert abs(angles[i] - m["angle_deg"]) <= 2.0, (angles[i], m["angle_deg"])
            assert abs(offsets[j] - m["cross_track_px"]) <= 2 * (offsets[1] - offsets[0])


def test_mjpeg_parts_are_valid_jpegs(live_server):
    parts = []
    with httpx.stream("GET", live_server.url + "/api/stream.mjpg", timeout=10) as response:
        assert response.headers["content-type"].startswith("multipart/x-mixed-replace")
        buffer = b""
        for chunk in response.iter_bytes():
            buffer += chunk
            while True:
                head = buffer.find(b"\r\n\r\n")
                if head < 0 or not buffer.startswith(b"--frame"):
                    break
                headers = buffer[:head].decode()
                length = int(headers.split("Content-Length: ")[1].split("\r\n")[0])
                if len(buffer) < head + 4 + length + 2:
                    break
                parts.append(buffer[head + 4:head + 4 + length])
                buffer = buffer[head + 4 + length + 2:]
            if len(parts) >= 3:
                break
    for jpeg in parts:
        assert jpeg[:3] == b"\xff\xd8\xff" and jpeg[-2:] == b"\xff\xd9"
        image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (480, 640, 3)
        # The overlay is drawn: the frame is gray, so coloured pixels come from the annotations.
        b, g, r = image[..., 0].astype(int), image[..., 1].astype(int), image[..., 2].astype(int)
        assert (np.abs(r - g) + np.abs(g - b) > 120).sum() > 100


def test_paused_source_turns_steering_stale(live_server):
    client = live_server.client
    assert client.post("/api/source/control", json={"action": "pause"}).json()["state"] == "paused"
    paused_at = live_server.steering()["frame_index"]
    stale = live_server.wait_for(lambda: (s := live_server.steering())["stale"] and s, timeout_s=3,
                                 what="stale steering")
    assert stale["age_ms"] > 500 and stale["frame_index"] in (paused_at, paused_at + 1)
    # step processes exactly one frame, then stays paused
    status = client.post("/api/source/control", json={"action": "step"}).json()
    assert status["state"] == "paused"
    stepped = live_server.wait_for(lambda: (s := live_server.steering())["frame_index"] > stale["frame_index"] and s,
                                   timeout_s=3, what="the stepped frame")
    assert stepped["source_frame"] == stale["source_frame"] + 1 and stepped["stale"] is False
    # seek while paused shows the frame sought
    client.post("/api/source/control", json={"action": "seek", "frame": 100}).raise_for_status()
    sought = live_server.wait_for(lambda: (s := live_server.steering())["source_frame"] == 100 and s,
                                  timeout_s=3, what="frame 100")
    assert abs(sought["steering_x_px"] - sample_truth()[100]["steering_x_px"]) < 10
    client.post("/api/source/control", json={"action": "resume"}).raise_for_status()
    assert next_frames(live_server, 2)[-1]["stale"] is False


def test_source_control_errors(live_server):
    client = live_server.client
    response = client.post("/api/source/control", json={"action": "seek", "frame": 10_000})
    assert response.status_code == 422 and "frame" in response.text
    response = client.post("/api/source/control", json={"action": "jump"})
    assert response.status_code == 422
    response = client.post("/api/source/control", json={"action": "seek"})
    assert response.status_code == 422 and "needs a frame" in response.text


def test_metrics_report_sinks_and_latency(live_server):
    next_frames(live_server, 5)
    metrics = live_server.client.get("/api/metrics").json()
    assert metrics["frames"] > 5 and 20 < metrics["fps"] < 40 and metrics["source_fps"] == 30
    assert set(metrics["sinks"]) >= {"rerun", "stream"}
    for sink in metrics["sinks"].values():
        assert sink["alive"] and sink["errors"] == 0 and sink["dropped"] >= 0
    assert metrics["latency_ms"]["p50"] < 50 and metrics["rss_mb"] > 0
    # Each frame's capture->steering holds its decode, so every percentile of it is at least the decode's.
    decode, latency = metrics["decode_ms"], metrics["latency_ms"]
    assert 0 < decode["p50"] <= latency["p50"] and decode["p99"] <= latency["p99"] and decode["max"] <= latency["max"]


def test_ui_and_rerun_urls_are_the_bound_ones(live_server):
    ui = live_server.client.get("/api/ui").json()
    assert ui["rerun_grpc_url"] == f"rerun+http://127.0.0.1:{live_server.grpc_port}/proxy"
    assert ui["web_url"] == live_server.url + "/" and ui["rerun_web_url"] is None  # viewer off in tests
    info = live_server.client.get("/api/rerun").json()
    assert info["grpc_url"] == ui["rerun_grpc_url"] and info["memory_limit"]
    socket.create_connection(("127.0.0.1", live_server.grpc_port), timeout=2).close()  # it listens


def test_switching_sources(live_server):
    client = live_server.client
    # network clients play files from the data directory (tests/test_security.py has the rest)
    response = client.put("/api/source", json={"source": str(live_server.data_dir / "no/such/file.mp4")})
    assert response.status_code == 404 and "no such file" in response.json()["detail"]
    assert client.get("/api/source").json()["state"] == "playing"  # unchanged

    broken = live_server.data_dir / "broken.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypmp42 this is not really a video")
    status = client.put("/api/source", json={"source": str(broken)}).json()
    assert status["state"] == "error" and "cannot open" in status["message"]
    assert client.get("/api/health").json()["status"] == "ok"
    assert live_server.wait_for(lambda: live_server.steering()["stale"], timeout_s=3, what="stale")
    response = client.post("/api/source/control", json={"action": "pause"})
    assert response.status_code == 409 and "error" in response.json()["detail"]

    status = client.put("/api/source", json={"source": "synthetic:turbid"}).json()
    assert status["state"] == "playing" and status["kind"] == "synthetic" and not status["seekable"]
    assert client.post("/api/source/control", json={"action": "seek", "frame": 3}).status_code == 409
    assert next_frames(live_server, 3)[-1]["stale"] is False

    status = client.put("/api/source", json={"source": SAMPLE_CLIP}).json()
    assert status["state"] == "playing" and status["kind"] == "sample" and status["frame_count"] == 180


def test_shutdown_does_not_hang_with_stream_clients(start_server):
    server = start_server("--source", SAMPLE_CLIP)
    stop_reading = threading.Event()

    def hold_mjpeg():
        with httpx.stream("GET", server.url + "/api/stream.mjpg", timeout=30) as response:
            for _ in response.iter_bytes():
                if stop_reading.is_set():
                    break

    async def hold_ws():
        async with websockets.connect(server.url.replace("http", "ws") + "/api/ws") as ws:
            await ws.recv()
            await asyncio.sleep(30)  # never reads again; the server closes with 1012 when it stops

    def run_ws():
        try:
            asyncio.run(hold_ws())
        except websockets.ConnectionClosed:
            pass

    threads = [threading.Thread(target=hold_mjpeg, daemon=True),
               threading.Thread(target=run_ws, daemon=True)]
    for t in threads:
        t.start()
    server.wait_for(lambda: (m := server.client.get("/api/metrics").json()["sinks"]["stream"])["mjpeg_clients"]
                    and m["ws_clients"], what="both stream clients")
    took_s = server.stop()
    stop_reading.set()
    assert took_s < 6, f"shutdown took {took_s:.1f} s"
    # uvicorn re-raises the SIGTERM after its graceful shutdown, hence -15 rather than 0
    assert server.process.returncode in (0, -15) and "Application shutdown complete" in server.log()


def test_dropped_stream_is_retried_with_backoff(start_server):
    upstream = start_server("--source", SAMPLE_CLIP)
    server = start_server("--source", upstream.url + "/api/stream.mjpg")
    server.wait_for(lambda: (server.steering()["frame_index"] or 0) > 10, what="frames from the stream")
    status = server.client.get("/api/source").json()
    assert status["kind"] == "stream" and status["live"] and status["state"] == "playing"
    assert server.steering()["found"]
    upstream.stop()
    status = server.wait_for(lambda: (s := server.client.get("/api/source").json())["reconnect_attempts"] >= 2 and s,
                             timeout_s=10, what="reconnect attempts")
    assert status["state"] == "reconnecting" and "retry" in status["message"]
    assert server.steering()["stale"] is True
    assert "reconnecting" in server.log()


def test_root_serves_a_page(live_server):
    response = live_server.client.get("/")
    assert response.status_code == 200 and "text/html" in response.headers["content-type"]


def test_the_access_log_keeps_state_changes_and_errors_not_polls(live_server):
    already = len(live_server.log().splitlines())  # earlier tests' lines
    marker = "/api/source/samples?access-log-probe"
    for _ in range(5):
        assert live_server.client.get(marker).status_code == 200
        live_server.steering()
    assert live_server.client.get("/api/no-such-route").status_code == 404
    live_server.client.patch("/api/params", json={"row_step": 2}).raise_for_status()
    live_server.client.patch("/api/params", json={"row_step": 1}).raise_for_status()

    def logged() -> list[str]:
        return [line for line in live_server.log().splitlines()[already:] if "HTTP/1.1" in line]
    live_server.wait_for(lambda: sum("PATCH /api/params" in line for line in logged()) == 2,
                         what="the two PATCH lines in the server log")
    lines = logged()
    assert any("GET /api/no-such-route" in line and "404" in line for line in lines), lines
    assert not any("access-log-probe" in line or "GET /api/steering" in line for line in lines), lines


def test_the_opencv_baseline_can_drive_the_service_for_comparisons(start_server):
    # --detector opencv: the same pipeline, tracker and steering answer on the baseline's line
    # (an edge of the cable: about half its width off the truth).
    from conftest import frames_after
    server = start_server("--source", SAMPLE_CLIP, "--detector", "opencv")
    truth = sample_truth(SAMPLE_CLIP)
    frames = frames_after(server, 0, 40, timeout_s=20)
    errors = [abs(s["steering_x_px"] - truth[s["source_frame"]]["steering_x_px"]) for s in frames
              if truth[s["source_frame"]]["has_target"] and s["found"]]
    assert len(errors) >= 30 and np.median(errors) < 10.0, errors
    assert all(s["total_points"] == 0 and s["ends_px"] is None for s in frames)  # the baseline has neither
    assert any(s["state"] == "tracking" for s in frames)
    assert server.client.get("/api/metrics").json()["detector_errors"] == 0
