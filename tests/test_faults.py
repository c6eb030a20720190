"""Faults on a real server: the source file vanishes or is truncated, a stream drops, frames are
corrupt, recordings cannot be written, the server is killed while recording.

In every case the server keeps answering (health, steering), reports the fault (source state and
message, stale steering, recording errors) and recovers once the fault is gone. Each test prints
its measured recovery time (run with ``-s`` to see them).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
import rerun as rr
from rerun_bindings import check_for_rrd_footer

from conftest import ROOT, SAMPLE_CLIP, MjpegCamera, ServerProcess, free_port
from test_app_rerun import read_rrd

CLIP = ROOT / "sample_videos" / f"{SAMPLE_CLIP}.mp4"
FAULT_TIMEOUT_S = 8.0     # the fault must be reported within this (generous: the cores are shared)
RECOVERY_TIMEOUT_S = 10.0  # and the source must play again within this once the fault is gone


# --- helpers --------------------------------------------------------------------------------------
def source(server) -> dict:
    response = server.client.get("/api/source")
    response.raise_for_status()
    return response.json()


def assert_serving(server) -> dict:
    """Health and steering answer; returns the steering."""
    health = server.client.get("/api/health")
    assert health.status_code == 200 and health.json()["status"] == "ok", health.text
    return server.steering()


def wait_state(server, state: str, timeout_s: float = FAULT_TIMEOUT_S) -> dict:
    return server.wait_for(lambda: (s := source(server))["state"] == state and s, timeout_s=timeout_s,
                           what=f"source state {state!r}")


def wait_stale(server) -> dict:
    return server.wait_for(lambda: (s := assert_serving(server))["stale"] and s, timeout_s=FAULT_TIMEOUT_S,
                           what="stale steering")


def wait_fresh(server, after_frame: int | None, timeout_s: float = RECOVERY_TIMEOUT_S) -> dict:
    """Steering from a frame processed after ``after_frame``, and not stale."""
    return server.wait_for(
        lambda: (s := assert_serving(server))["frame_index"] is not None
        and s["frame_index"] > (after_frame if after_frame is not None else -1) and not s["stale"] and s,
        timeout_s=timeout_s, what="fresh steering")


def fault_then_recovery(server, inject, repair, *, state: str, message: str, retried: str | None = None) -> float:
    """Inject a fault, check it is reported while the server keeps serving (with ``retried``:
    a retry failed with that message), repair it and return the recovery time, s (repair to
    the first fresh steering)."""
    before = wait_fresh(server, None)
    inject()
    faulty = wait_state(server, state)
    assert message in faulty["message"], faulty
    if retried is not None:
        failed = server.wait_for(lambda: (s := source(server))["reconnect_attempts"] >= 2 and s,
                                 timeout_s=FAULT_TIMEOUT_S, what="a failed retry")
        assert failed["state"] == state and retried in failed["message"], failed
    stale = wait_stale(server)
    assert stale["frame_index"] >= before["frame_index"]
    assert source(server)["state"] == state  # still reporting, not quietly playing something else
    repaired_at = time.monotonic()
    repair()
    wait_fresh(server, stale["frame_index"])
    recovery_s = time.monotonic() - repaired_at
    assert source(server)["state"] == "playing"
    return recovery_s


def report(fault: str, recovery_s: float) -> None:
    print(f"\nFAULT {fault}: recovered in {recovery_s:.2f} s")


# --- 1. the source file vanishes or is truncated ---------------------------------------------------------
@pytest.fixture(scope="module")
def player(tmp_path_factory):
    """One server for the source faults; each test switches it to its own source."""
    server = ServerProcess(tmp_path_factory.mktemp("player"), "--source", SAMPLE_CLIP)
    yield server
    server.kill()


def files_dir(server) -> Path:
    """A fresh folder in the server's data directory: a client may play files from there."""
    return Path(tempfile.mkdtemp(dir=server.data_dir))


@pytest.fixture
def clip_copy(player) -> Path:
    """A copy of the sample clip, playing on ``player``."""
    path = files_dir(player) / "clip.mp4"
    shutil.copyfile(CLIP, path)
    player.client.put("/api/source", json={"source": str(path)}).raise_for_status()
    wait_state(player, "playing")
    return path


def test_deleted_moved_and_replaced_file_is_reopened(player, clip_copy):
    original = clip_copy.read_bytes()
    # deleted: the open handle still reads on Linux, so the path itself is watched
    recovery_s = fault_then_recovery(player, clip_copy.unlink, lambda: clip_copy.write_bytes(original),
                                     state="reconnecting", message="vanished", retried="cannot open")
    report("file deleted, then written again", recovery_s)

    moved = clip_copy.with_name("moved.mp4")
    recovery_s = fault_then_recovery(player, lambda: clip_copy.rename(moved), lambda: moved.rename(clip_copy),
                                     state="reconnecting", message="vanished")
    report("file moved away, then back", recovery_s)

    # replaced by another clip (renamed over it): reopened, the other clip plays
    before = wait_fresh(player, None)
    replacement = clip_copy.with_name("other.mp4")
    shutil.copyfile(ROOT / "sample_videos" / "lost_found.mp4", replacement)
    replaced_at = time.monotonic()
    os.replace(replacement, clip_copy)
    status = wait_state(player, "reconnecting")
    assert "replaced" in status["message"]
    wait_fresh(player, before["frame_index"])
    report("file replaced by another video (detect and reopen)", time.monotonic() - replaced_at)


def test_truncated_file_is_retried_until_restored(player, clip_copy):
    original = clip_copy.read_bytes()

    def truncate():
        os.truncate(clip_copy, len(original) // 2)

    # half an MP4 has no index (it is at the end), so the retries fail until it is restored
    recovery_s = fault_then_recovery(player, truncate, lambda: clip_copy.write_bytes(original),
                                     state="reconnecting", message="truncated", retried="cannot open")
    status = source(player)
    assert status["frame_count"] == 180 and status["reconnect_attempts"] == 0
    report("file truncated to half, then restored", recovery_s)


def test_a_new_source_that_is_broken_is_an_error_not_retried(player):
    broken = files_dir(player) / "broken.mp4"
    broken.write_bytes(CLIP.read_bytes()[: CLIP.stat().st_size // 2])
    status = player.client.put("/api/source", json={"source": str(broken)}).json()
    assert status["state"] == "error" and "cannot open" in status["message"]
    time.sleep(1.0)
    assert source(player)["state"] == "error" and source(player)["reconnect_attempts"] == 0
    assert_serving(player)


# --- 2. a camera or stream drops and comes back ----------------------------------------------------------
def clip_jpegs() -> list[bytes]:
    capture = cv2.VideoCapture(str(CLIP))
    jpegs = []
    while (frame := capture.read())[0]:
        jpegs.append(cv2.imencode(".jpg", frame[1])[1].tobytes())
    capture.release()
    return jpegs


@pytest.fixture
def camera():
    cam = MjpegCamera(free_port(), clip_jpegs())
    cam.start()
    yield cam
    cam.stop()


def test_opencv_opens_the_test_camera(camera):
    capture = cv2.VideoCapture(f"http://127.0.0.1:{camera.port}/video.mjpg")
    try:
        ok, frame = capture.read()
        assert ok and frame.shape == (480, 640, 3)
    finally:
        capture.release()


def test_stream_that_drops_is_reconnected_when_it_returns(player, camera):
    server = player
    url = f"http://127.0.0.1:{camera.port}/video.mjpg"
    server.client.put("/api/source", json={"source": url}).raise_for_status()
    status = wait_state(server, "playing")
    assert status["kind"] == "stream" and status["live"]
    assert wait_fresh(server, None)["found"]

    recovery_s = fault_then_recovery(server, camera.stop, camera.start,
                                     state="reconnecting", message="retry")
    report("MJPEG camera killed, restarted on the same port", recovery_s)
    assert server.steering()["found"]

    # a camera that hangs without closing: FFmpeg's read timeout turns it into a drop
    recovery_s = fault_then_recovery(server, camera.stalled.set, camera.stalled.clear,
                                     state="reconnecting", message="stopped delivering")
    report("MJPEG camera stalled (connection open, no data), then resumed", recovery_s)


def test_a_camera_that_never_answers_does_not_hold_the_server(player):
    """Opening runs beside the worker: the server answers, and switching away from a camera
    that hangs is immediate. (Not to another video: OpenCV serialises FFmpeg opens, so that
    switch waits for the hung open's STREAM_OPEN_TIMEOUT_MS.)"""
    with socket.socket() as hung:  # accepts connections (the kernel does), never answers
        hung.bind(("127.0.0.1", 0))
        hung.listen(8)
        url = f"http://127.0.0.1:{hung.getsockname()[1]}/video.mjpg"
        assert player.client.put("/api/source", json={"source": url}).json()["state"] == "opening"
        wait_stale(player)
        assert player.client.post("/api/source/control", json={"action": "pause"}).status_code == 409
        switched_at = time.monotonic()
        status = player.client.put("/api/source", json={"source": "synthetic:sway_drift"}).json()
        switch_s = time.monotonic() - switched_at
        assert status["state"] == "playing" and switch_s < 1.0, (status, switch_s)
        wait_fresh(player, None)
    report("camera that accepts but never answers, switched away", switch_s)


def test_an_upload_switching_away_from_a_slow_camera_does_not_hold_steering(player):
    """A switch waits (up to 3 s) until the worker is done with its read, and a camera that
    sends a frame every 2 s holds that read for as long. An upload's switch meanwhile runs
    beside the event loop: /api/steering, polled by the vehicle, keeps answering at once."""
    camera = MjpegCamera(free_port(), clip_jpegs()[:1], fps=0.5)
    camera.start()
    try:
        url = f"http://127.0.0.1:{camera.port}/video.mjpg"
        player.client.put("/api/source", json={"source": url}).raise_for_status()
        wait_state(player, "playing")
        before = player.steering()["frame_index"]
        # Just after a frame the worker is back in the camera's read, for about 2 s.
        player.wait_for(lambda: player.steering()["frame_index"] != before, timeout_s=FAULT_TIMEOUT_S,
                        interval_s=0.01, what="a frame from the slow camera")
        upload: dict = {}

        def post_upload() -> None:
            with httpx.Client(base_url=player.url, timeout=10.0) as client:
                started = time.monotonic()
                upload["response"] = client.post("/api/source/upload", content=CLIP.read_bytes())
                upload["s"] = time.monotonic() - started

        uploader = threading.Thread(target=post_upload)
        uploader.start()
        slowest_s = 0.0
        while uploader.is_alive():
            started = time.monotonic()
            player.steering()
            slowest_s = max(slowest_s, time.monotonic() - started)
            time.sleep(0.02)
        uploader.join()
    finally:
        camera.stop()
    response = upload["response"]
    assert response.status_code == 200 and response.json()["state"] == "playing", response.text
    assert upload["s"] > 1.0, upload  # the switch did wait for the camera's read
    assert slowest_s < 0.5, f"/api/steering took {slowest_s:.2f} s during a {upload['s']:.2f} s upload"
    print(f"\nupload switching away from a 0.5 fps camera: {upload['s']:.2f} s; "
          f"slowest /api/steering meanwhile {slowest_s * 1e3:.0f} ms")


# --- 3. corrupt frames ------------------------------------------------------------------------------------
def corrupt_copy(path: Path, at_fractions=(0.33, 0.5), n_bytes: int = 20_000) -> Path:
    """Overwrite ``n_bytes`` at each of ``at_fractions`` of the file with random bytes: a few
    frames' worth, container headers included, so some frames no longer decode at all."""
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(0)
    for fraction in at_fractions:
        start = int(len(data) * fraction)
        data[start:start + n_bytes] = rng.integers(0, 256, n_bytes, dtype=np.uint8).tobytes()
    bad = path.with_name(f"corrupt-{path.name}")
    bad.write_bytes(bytes(data))
    return bad


def mjpeg_avi(path: Path) -> Path:
    capture = cv2.VideoCapture(str(CLIP))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    while (frame := capture.read())[0]:
        writer.write(frame[1])
    writer.release()
    capture.release()
    return path


@pytest.fixture(scope="module")
def fast_player(tmp_path_factory):
    """Unpaced, so a clip loops over its corrupt frames several times within a test."""
    server = ServerProcess(tmp_path_factory.mktemp("fast"), "--source", SAMPLE_CLIP, "--as-fast-as-possible")
    yield server
    server.kill()


@pytest.mark.parametrize("container", ["avi", "mp4"])
def test_corrupt_frames_are_skipped_and_counted(fast_player, container):
    server, folder = fast_player, files_dir(fast_player)
    clean = mjpeg_avi(folder / "clip.avi") if container == "avi" else shutil.copyfile(CLIP, folder / "clip.mp4")
    bad = corrupt_copy(Path(clean))
    server.client.put("/api/source", json={"source": str(bad)}).raise_for_status()
    frames_before = server.client.get("/api/metrics").json()["frames"]
    first = server.wait_for(lambda: (s := source(server))["corrupt_frames"] >= 2 and s,
                            timeout_s=FAULT_TIMEOUT_S, what="corrupt frames")
    assert first["state"] == "playing" and "unreadable" in first["message"], first
    positions: set[int] = set()
    server.wait_for(lambda: positions.add(assert_serving(server)["source_frame"]) or max(positions) > 170,
                    timeout_s=FAULT_TIMEOUT_S, what="the good frames after the corrupt ones")
    # two more loops: the same frames are skipped each time, the others keep playing (a check of
    # which frames, not of speed: 540 unpaced frames take a few seconds, more on a busy machine)
    server.wait_for(lambda: server.client.get("/api/metrics").json()["frames"] > frames_before + 3 * 180,
                    timeout_s=40, what="two more loops")
    looped, metrics = source(server), server.client.get("/api/metrics").json()
    assert looped["state"] == "playing" and looped["corrupt_frames"] >= 2 * first["corrupt_frames"], looped
    assert metrics["detector_errors"] == 0 and not assert_serving(server)["stale"]
    played = metrics["frames"] - frames_before
    loops = (played + looped["corrupt_frames"]) / 180
    print(f"\nFAULT corrupt {container}: {looped['corrupt_frames'] / loops:.0f} of 180 frames skipped per loop, "
          f"{played} played over {loops:.1f} loops")


# --- 4. recording to a read-only directory, a full disk, low disk space -------------------------------------
def recordings(server) -> dict:
    return server.client.get("/api/recordings").json()


def start_recording(server, name: str):
    return server.client.post("/api/recordings", json={"action": "start", "name": name})


def stop_recording(server) -> dict:
    response = server.client.post("/api/recordings", json={"action": "stop"})
    assert response.status_code == 200, response.text
    return response.json()


def assert_detector_unharmed(server, fps_before: float) -> None:
    """Frames keep coming at about the rate they came before the fault (20 % slack: the
    cores are shared with other test runs)."""
    before = wait_fresh(server, None)
    time.sleep(1.0)
    after = wait_fresh(server, before["frame_index"])
    assert after["frame_index"] - before["frame_index"] >= 0.8 * fps_before
    assert server.client.get("/api/metrics").json()["fps"] > 0.8 * fps_before


def record_and_read_back(server, name: str, repaired_at: float | None = None, min_frames: int = 30) -> dict:
    """Record ``min_frames`` (past a flush), stop and read the file back; with ``repaired_at``
    (monotonic s), report how long after the repair the recording started."""
    started = start_recording(server, name)
    assert started.status_code == 200 and started.json()["active"], started.text
    if repaired_at is not None:
        report(f"recording {name!r} starts again", time.monotonic() - repaired_at)
    server.wait_for(lambda: (recordings(server)["active"] or {"frames": min_frames})["frames"] >= min_frames,
                    timeout_s=RECOVERY_TIMEOUT_S, what=f"{min_frames} recorded frames")
    stopped = stop_recording(server)
    assert stopped["error"] is None and stopped["frames"] > 20, stopped
    data = read_rrd(stopped["path"])
    assert len(data["/camera/image"]) >= stopped["frames"] - 2
    return stopped


PR_CAPBSET_DROP, CAP_DAC_OVERRIDE = 24, 1  # linux/prctl.h, linux/capability.h


def without_dac_override() -> None:
    """In the server's child process, before exec: drop root's power to write where the
    permission bits say no, so a read-only folder is read-only for it (as for any other user)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_CAPBSET_DROP, CAP_DAC_OVERRIDE, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP, CAP_DAC_OVERRIDE)")


@pytest.fixture(scope="module")
def recorder(tmp_path_factory):
    """A server whose recordings folder obeys its permission bits, even when the tests run as root."""
    server = ServerProcess(tmp_path_factory.mktemp("recorder"), "--source", SAMPLE_CLIP,
                           preexec_fn=without_dac_override if os.geteuid() == 0 else None)
    (server.data_dir / "recordings").mkdir()
    yield server
    server.kill()


def test_read_only_recordings_folder(recorder):
    server, folder = recorder, recorder.data_dir / "recordings"
    fps = server.wait_for(lambda: server.client.get("/api/metrics").json()["fps"], what="fps")
    folder.chmod(0o555)
    response = start_recording(server, "ro")
    assert response.status_code == 507 and "Permission denied" in response.json()["detail"], response.text
    listing = recordings(server)
    assert listing["active"] is None and "cannot write" in listing["last_error"]
    assert_detector_unharmed(server, fps)

    repaired_at = time.monotonic()
    folder.chmod(0o755)
    stopped = record_and_read_back(server, "ro", repaired_at)  # the same name: the failed start left no file
    assert recordings(server)["last_error"] is None and stopped["id"] == "ro"


def test_full_disk_stops_the_recording_and_a_new_one_starts_after(recorder):
    server, folder = recorder, recorder.data_dir / "recordings"
    fps = server.wait_for(lambda: server.client.get("/api/metrics").json()["fps"], what="fps")
    (folder / "full.rrd").symlink_to("/dev/full")  # every write there fails with ENOSPC
    response = start_recording(server, "full")  # the file's header is written at once, and fails
    assert response.status_code == 507 and "No space left on device" in response.json()["detail"], response.text
    listing = recordings(server)
    assert listing["active"] is None and "No space left on device" in listing["last_error"], listing
    assert_detector_unharmed(server, fps)
    assert server.client.get("/api/metrics").json()["sinks"]["rerun"]["alive"]

    repaired_at = time.monotonic()
    (folder / "full.rrd").unlink()
    record_and_read_back(server, "full", repaired_at)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a recording stopped by a fault keeps none
def test_low_disk_space_refuses_and_stops_recordings(start_server, tmp_path):
    """The disk really loses space: a ballast file takes it below ``record_min_free_mb``."""
    ballast_mb, margin_mb = 1000, 300
    free_mb = shutil.disk_usage(tmp_path).free / 1e6
    server = start_server("--source", SAMPLE_CLIP, env={"CABLETRACK_RECORD_MIN_FREE_MB": str(free_mb - margin_mb)})
    fps = server.wait_for(lambda: server.client.get("/api/metrics").json()["fps"], what="fps")
    started = start_recording(server, "low")
    assert started.status_code == 200, started.text

    ballast = tmp_path / "ballast"
    with open(ballast, "wb") as f:
        os.posix_fallocate(f.fileno(), 0, ballast_mb * 10**6)
    try:
        server.wait_for(lambda: recordings(server)["last_error"], timeout_s=FAULT_TIMEOUT_S,
                        what="the low-space stop")
        listing = recordings(server)
        assert listing["active"] is None and "disk full" in listing["last_error"]
        stopped = next(r for r in listing["recordings"] if r["id"] == "low")
        assert stopped["frames"] > 0 and read_rrd(stopped["path"])["/camera/image"]  # kept, readable
        response = start_recording(server, "low2")
        assert response.status_code == 507 and "disk full" in response.json()["detail"], response.text
        assert_detector_unharmed(server, fps)
    finally:
        repaired_at = time.monotonic()
        ballast.unlink()
    record_and_read_back(server, "low2", repaired_at)


# --- 5. killed while recording ---------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # expected: the server never got to write it
def test_sigkill_while_recording_leaves_a_readable_file_and_a_clean_restart(start_server, tmp_path):
    data_dir = tmp_path / "data"
    server = start_server("--source", SAMPLE_CLIP, data_dir=data_dir)
    assert start_recording(server, "killed").status_code == 200
    active = server.wait_for(lambda: (a := recordings(server)["active"]) and a["frames"] > 75 and a,
                             timeout_s=10, what="75 recorded frames")
    last_frame = server.steering()["frame_index"]
    server.process.send_signal(signal.SIGKILL)
    server.process.wait()

    path = data_dir / "recordings" / "killed.rrd"
    assert path.stat().st_size > 0 and not check_for_rrd_footer(str(path))

    restarted_at = time.monotonic()
    again = start_server("--source", SAMPLE_CLIP, data_dir=data_dir)
    wait_fresh(again, None)
    report("SIGKILL while recording, restart on the same data dir", time.monotonic() - restarted_at)
    # The kill may cut the last message in half, which RrdReader refuses; the restart repairs it.
    again.wait_for(lambda: check_for_rrd_footer(str(path)), timeout_s=30, what="the killed recording repaired")
    images = read_rrd(path)["/camera/image"]
    # Flushed every second: at most ~1.5 s of frames (30 fps) are lost, and nothing after the kill.
    assert len(images) >= active["frames"] - 45, (len(images), active["frames"])
    assert max(images) <= last_frame + 5
    print(f"\nFAULT SIGKILL while recording: {len(images)} of >= {active['frames']} recorded frames read back")
    listing = recordings(again)
    assert [r["id"] for r in listing["recordings"]] == ["killed"] and listing["recordings"][0]["bytes"] > 0
    assert again.client.get("/api/recordings/killed").content == path.read_bytes()
    assert start_recording(again, "killed").status_code == 409  # not overwritten
    started = start_recording(again, "after")
    assert started.status_code == 200 and started.json()["active"], started.text


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the cut file, read on purpose
def test_a_recording_cut_mid_message_is_repaired_on_the_next_start(start_server, tmp_path):
    """What a SIGKILL during a write leaves: a file whose last message is cut off. RrdReader
    refuses it; the next server start drops the cut message and adds the footer."""
    recordings_dir = tmp_path / "data" / "recordings"
    recordings_dir.mkdir(parents=True)
    whole = tmp_path / "whole.rrd"
    stream = rr.RecordingStream("cabletrack", recording_id="cut-test")
    stream.set_sinks(rr.FileSink(str(whole), write_footer=False))
    rng = np.random.default_rng(0)
    for frame in range(40):
        stream.set_time("frame", sequence=frame)
        stream.log("camera/image", rr.Image(rng.integers(0, 255, (96, 128), dtype=np.uint8)))
        stream.flush()
    stream.disconnect()
    data = whole.read_bytes()
    cut = recordings_dir / "cut.rrd"
    cut.write_bytes(data[: len(data) * 3 // 4 + 17])  # inside a message: images are 12 KB each
    with pytest.raises(Exception, match="exceeds file size|unexpected end|EOF"):
        read_rrd(cut)

    server = start_server("--source", SAMPLE_CLIP, data_dir=tmp_path / "data")
    server.wait_for(lambda: check_for_rrd_footer(str(cut)), timeout_s=30, what="the cut recording repaired")
    images = read_rrd(cut)["/camera/image"]
    assert sorted(images) == list(range(len(images))) and 25 <= len(images) < 40
    assert [r["id"] for r in recordings(server)["recordings"]] == ["cut"]
    assert not list(recordings_dir.glob(".*"))  # no temporary file left
