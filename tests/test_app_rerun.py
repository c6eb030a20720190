"""Rerun: recordings read back with the rerun SDK, failures while recording, the web viewer."""

from __future__ import annotations

import asyncio
import json
import resource
import signal
import subprocess
import threading
import time
from pathlib import Path

import httpx
import pyarrow as pa
import pytest
import websockets
from rerun.chunk import RrdReader

from cabletrack.app.rerun_web import rerun_executable
from cabletrack.app.sinks.reliability_text import check_text

EXPECTED_ENTITIES = {
    "/camera/image", "/camera/features", "/camera/line", "/camera/ends", "/camera/steering", "/camera/truth",
    "/hough/accumulator", "/hough/peak", "/hough/axes", "/histogram/counts", "/histogram/threshold",
    "/params", "/stats/steering_x_px", "/stats/votes", "/stats/total_points", "/stats/threshold",
    "/stats/fps", "/stats/ms/total", "/stats/ms/hough", "/stats/cross_track_px", "/stats/tracked_cross_track_px",
    "/stats/tracked_angle_deg", "/camera/track", "/detection/reliability",
}


def read_rrd(path) -> dict[str, dict[int, dict]]:
    """entity path -> frame index -> {column: value} for every temporal row."""
    out: dict[str, dict[int, dict]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        record_batch = chunk.to_record_batch()
        # Times are ns; pyarrow will not turn them into datetimes without pandas.
        batch = {name: (column.cast(pa.int64()) if pa.types.is_temporal(column.type) else column).to_pylist()
                 for name, column in zip(record_batch.schema.names, record_batch.columns)}
        frames = batch.get("frame")
        rows = out.setdefault(chunk.entity_path, {})
        if frames is None:
            continue
        for i, frame in enumerate(frames):  # a frame's components can lie in several chunks
            rows.setdefault(frame, {}).update({k: v[i] for k, v in batch.items()})
    return out


class WsCollector:
    """Every WebSocket message of the run, by frame index, gathered in a thread."""

    def __init__(self, url: str):
        self.messages: dict[int, dict] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run(url)), daemon=True)
        self._thread.start()

    async def _run(self, url: str) -> None:
        async with websockets.connect(url) as ws:
            while not self._stop.is_set():
                try:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    continue
                self.messages[message["frame_index"]] = message

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def test_recording_reads_back_with_the_detections(start_server):
    server = start_server("--source", "sway_drift")
    collector = WsCollector(server.url.replace("http", "ws") + "/api/ws")
    server.wait_for(lambda: collector.messages, what="WebSocket frames")
    started = server.client.post("/api/recordings", json={"action": "start", "name": "run1"})
    assert started.status_code == 200 and started.json()["active"], started.text
    time.sleep(1.2)
    server.client.patch("/api/params", json={"row_step": 2}).raise_for_status()
    time.sleep(0.6)
    stopped = server.client.post("/api/recordings", json={"action": "stop"}).json()
    collector.close()
    assert not stopped["active"] and stopped["frames"] > 30 and stopped["error"] is None

    listing = server.client.get("/api/recordings").json()
    assert listing["active"] is None and [r["id"] for r in listing["recordings"]] == ["run1"]
    download = server.client.get("/api/recordings/run1")
    assert download.status_code == 200 and download.content[:4] == b"RRF2"
    path = server.data_dir / "recordings" / "run1.rrd"
    assert download.content == path.read_bytes()
    verify = subprocess.run([rerun_executable(), "rrd", "verify", str(path)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr  # complete, with its footer

    data = read_rrd(path)
    assert EXPECTED_ENTITIES <= set(data), EXPECTED_ENTITIES - set(data)
    steering = data["/stats/steering_x_px"]
    common = [f for f in steering if f in collector.messages]
    assert len(common) > 20
    for frame in common:
        sent = collector.messages[frame]
        assert steering[frame]["Scalars:scalars"] == [pytest.approx(sent["steering_x_px"])]
        assert data["/stats/cross_track_px"][frame]["Scalars:scalars"] == [pytest.approx(sent["cross_track_px"])]
        if sent["tracked_cross_track_px"] is not None:
            assert data["/stats/tracked_cross_track_px"][frame]["Scalars:scalars"] \
                == [pytest.approx(sent["tracked_cross_track_px"])]
        assert data["/stats/votes"][frame]["Scalars:scalars"] == [sent["votes"]]
        n_points = len(data["/camera/features"][frame]["Points2D:positions"])
        assert n_points == sent["total_points"]
        # Why the frame is (un)reliable, as the page and the viser panel say it.
        said = data["/detection/reliability"][frame]["TextDocument:text"][0]
        verdict = "**RELIABLE**" if sent["reliable"] else "**UNRELIABLE**" if sent["found"] else "**NO LINE**"
        assert said.startswith(verdict), said
        for check in sent["reliability_checks"]:
            assert check_text(check) in said, (check, said)
        if sent["unreliable_reason"]:
            assert sent["unreliable_reason"] in said
    image = data["/camera/image"][common[0]]
    assert bytes(image["EncodedImage:blob"][0][:3]) == b"\xff\xd8\xff"
    assert image["EncodedImage:media_type"] == ["image/jpeg"]
    # The heatmap's axes: angles from vertical down the side, cross-track offsets along the bottom.
    axes = next(iter(data["/hough/axes"].values()))["Points2D:labels"]
    assert any(label.endswith(" deg") for label in axes) and any(label.endswith(" px") for label in axes)
    assert "+0 deg" in axes
    texts = [row["TextLog:text"][0] for row in data["/params"].values()]
    assert any("from rest: row_step=2" in t for t in texts), texts
    assert {"frame", "capture_time", "video_time"} <= set(steering[common[0]])


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # expected: the server never got to write it
def test_killed_server_leaves_a_readable_recording(start_server, tmp_path):
    path = tmp_path / "whole-run.rrd"
    server = start_server("--source", "sway_drift", "--record", str(path))
    server.wait_for(lambda: (server.steering()["frame_index"] or 0) > 40, timeout_s=10, what="40 frames")
    assert server.client.get("/api/recordings").json()["active"]["path"] == str(path)
    time.sleep(1.5)  # at least one flush
    server.process.send_signal(signal.SIGKILL)
    server.process.wait()
    data = read_rrd(path)
    assert len(data["/camera/image"]) > 20 and len(data["/stats/steering_x_px"]) > 20


def _limit_file_size():
    # Files this process writes stop growing at 3 MB, as on a full disk; EFBIG instead of a signal.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (3_000_000, resource.RLIM_INFINITY))


def test_disk_full_stops_the_recording_not_the_stream(start_server):
    server = start_server("--source", "sway_drift", preexec_fn=_limit_file_size)
    assert server.client.post("/api/recordings", json={"action": "start", "name": "big"}).status_code == 200
    listing = server.wait_for(lambda: (r := server.client.get("/api/recordings").json())["last_error"] and r,
                              timeout_s=20, what="the recording to fail")
    assert listing["active"] is None and "write failed" in listing["last_error"]
    assert listing["recordings"][0]["error"] == listing["last_error"]
    before = server.steering()["frame_index"]
    time.sleep(0.5)
    after = server.steering()
    assert after["frame_index"] > before + 5 and not after["stale"]
    assert server.client.get("/api/metrics").json()["sinks"]["rerun"]["alive"]
    # a new recording can start again (and fail again) without harming anything
    assert server.client.post("/api/recordings", json={"action": "start", "name": "again"}).status_code in (200, 507)
    assert server.stop() < 10


def test_low_disk_space_and_unwritable_paths(start_server, tmp_path):
    server = start_server("--source", "sway_drift", env={"CABLETRACK_RECORD_MIN_FREE_MB": "1e12"})
    response = server.client.post("/api/recordings", json={"action": "start", "name": "low"})
    assert response.status_code == 507 and "disk full" in response.json()["detail"]
    listing = server.client.get("/api/recordings").json()
    assert listing["active"] is None and "disk full" in listing["last_error"]
    assert server.client.post("/api/recordings", json={"action": "stop"}).status_code == 409

    blocked = tmp_path / "blocked"
    (blocked / "recordings").parent.mkdir()
    (blocked / "recordings").write_text("a file where the folder should be")
    server = start_server("--source", "sway_drift", "--record", "/proc/no/such.rrd", data_dir=blocked)
    listing = server.client.get("/api/recordings").json()
    assert listing["active"] is None and "cannot write /proc/no/such.rrd" in listing["last_error"]
    response = server.client.post("/api/recordings", json={"action": "start", "name": "x"})
    assert response.status_code == 507 and "cannot write" in response.json()["detail"]
    server.wait_for(lambda: server.steering()["frame_index"] is not None, what="frames")  # streaming carries on


def test_web_viewer_is_served_by_the_app(start_server):
    server = start_server("--source", "sway_drift", "--rerun-web-viewer")
    info = server.wait_for(lambda: (r := server.client.get("/api/rerun").json())["web_viewer_ready"] and r,
                           timeout_s=60, what="the viewer files")
    assert info["web_viewer_url"].startswith(server.url + "/rerun/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A")
    page = server.client.get("/rerun/")
    assert page.status_code == 200 and "re_viewer.js" in page.text
    wasm = server.client.get("/rerun/re_viewer_bg.wasm")
    assert wasm.headers["content-type"] == "application/wasm" and wasm.content[:4] == b"\0asm"
    assert server.client.get("/rerun/nope.js").status_code == 404
    raw = httpx.get(server.url + "/rerun/..%2F..%2Fserver.log")
    assert raw.status_code == 404


def test_a_flat_line_is_drawn_across_and_its_steering_marker_cleared(tmp_path):
    """A cable lying flat on row 140: the line spans the frame's width on that row, the tracked
    line with it, and the steering marker (no crossing of the middle row) is cleared; read back
    from an .rrd written with the sink's own entities."""
    import cv2
    import numpy as np
    import rerun as rr

    from cabletrack.app.results import FrameResult
    from cabletrack.app.sinks.rerun_sink import APPLICATION_ID, frame_entities
    from cabletrack.detector import Detector, DetectorParams
    from cabletrack.detector.track import Tracker

    rng = np.random.default_rng(0)
    gray = np.clip(np.full((480, 640), 120.0) + rng.normal(0.0, 2.0, (480, 640)), 0, 255)
    gray[136:144, :] -= 45.0
    gray = gray.astype(np.uint8)
    detector, tracker = Detector(DetectorParams.default()), Tracker()
    path = tmp_path / "flat.rrd"
    stream = rr.RecordingStream(APPLICATION_ID, recording_id="flat")
    stream.set_sinks(rr.FileSink(str(path)))
    for k in range(4):
        d = detector.detect(gray, polarity="dark", prior=tracker.prior())
        track = tracker.update(d, 1 / 30, gray=gray)
        result = FrameResult(k, k, 0.0, 0.0, None, 30.0, gray, d, detector.params, 1, None, {}, {}, track)
        stream.set_time("frame", sequence=k)
        ok, jpeg = cv2.imencode(".jpg", gray)
        for entity_path, entity in frame_entities(result, jpeg.tobytes(), None):
            stream.log(entity_path, entity)
    stream.flush(timeout_sec=5.0)
    stream.disconnect()
    assert d.found and d.steering_x_px is None and track.state == "tracking"
    data = read_rrd(path)
    last = max(data["/camera/line"])
    (x0, y0), (x1, y1) = data["/camera/line"][last]["LineStrips2D:strips"][0]
    assert sorted((x0, x1)) == [pytest.approx(0.5, abs=1.0), pytest.approx(639.5, abs=1.0)]
    assert y0 == pytest.approx(140.0, abs=1.5) and y1 == pytest.approx(140.0, abs=1.5)
    (tx0, ty0), (tx1, ty1) = data["/camera/track"][last]["LineStrips2D:strips"][0]
    assert abs(tx1 - tx0) > 630 and ty0 == pytest.approx(140.0, abs=1.5)
    steering = data["/camera/steering"][last]
    assert steering.get("Clear:is_recursive") == [False] and "Points2D:positions" not in steering, steering
    assert data["/stats/cross_track_px"][last]["Scalars:scalars"] == [pytest.approx(d.cross_track_px)]
    assert abs(d.cross_track_px) == pytest.approx(100.0, abs=2.0)
    assert "/stats/steering_x_px" not in data or last not in data["/stats/steering_x_px"]


def test_the_column_writer_stores_what_the_stream_writer_does(tmp_path):
    """Recordings of review runs are written in columns; read back, they hold the same rows,
    components and values as one ``log`` per entity, across several flushes and with lines
    that come and go (Clear rows)."""
    import cv2
    import numpy as np
    import rerun as rr

    from cabletrack.app.results import FrameResult
    from cabletrack.app.sinks.rerun_sink import APPLICATION_ID, ColumnWriter, StreamWriter, frame_log
    from cabletrack.detector import DetectorParams, as_gray
    from cabletrack.detector.sequence import SequenceAnalyser

    capture = cv2.VideoCapture(str(Path(__file__).resolve().parents[1] / "sample_videos" / "chain_seafloor.mp4"))
    clip = [as_gray(capture.read()[1]) for _ in range(24)]
    blank = np.full_like(clip[0], 120)
    grays = clip[:12] + [blank] * 5 + clip[12:]
    params = DetectorParams.default()
    analyser = SequenceAnalyser(params)
    logs = []
    for k, gray in enumerate(grays):
        analysis = analyser.analyse(gray, k / 30)
        result = FrameResult(k, k, 1.7e9 + k / 30, 1.7e9 + k / 30, k / 30, 30.0, gray, analysis.detection, params, 0,
                             None, {}, {}, analysis.track)
        logs.append(frame_log(result, 30.0, 80))
    read = {}
    for name, make in (("rows", StreamWriter), ("columns", lambda stream: ColumnWriter(stream, flush_frames=7))):
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=name)
        stream.set_sinks(rr.FileSink(str(tmp_path / f"{name}.rrd")))
        writer = make(stream)
        for log in logs:
            writer.log_frame(log)
        if isinstance(writer, ColumnWriter):  # it holds what it has not sent
            writer.flush()
        stream.flush(timeout_sec=5.0)
        stream.disconnect()
        read[name] = {entity: {frame: {k: v for k, v in row.items() if ":" in k} for frame, row in frames.items()}
                      for entity, frames in read_rrd(tmp_path / f"{name}.rrd").items() if not entity.startswith("/__")}
    cleared = {frame for frame, row in read["rows"]["/camera/line"].items() if "Clear:is_recursive" in row}
    assert cleared and len(cleared) < len(grays)       # the line went and came back
    assert read["columns"].keys() == read["rows"].keys()
    for entity, frames in read["rows"].items():
        assert read["columns"][entity] == frames, entity
