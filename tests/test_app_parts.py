"""The service's parts on their own: params store, presets, sources, sink queues, steering store."""

from __future__ import annotations

import asyncio
import dataclasses
import os
import threading
import time

import cv2
import numpy as np
import pytest

from conftest import free_port
from cabletrack.app.names import validate_preset_name
from cabletrack.app.params_store import ParamsError, ParamsStore, PresetStore
from cabletrack.app.pipeline import SteeringStore
from cabletrack.app.results import dumps, empty_summary
from cabletrack.app.sinks.base import SINK_NICE, QueuedSink, at_sink_priority
from cabletrack.app.sinks.rerun_sink import RerunSink
from cabletrack.app.sinks.stream import Latest
from cabletrack.app.sources import (FrameUnreadable, ImageFolderSource, SourceError, SourceNotFound, SyntheticSource,
                         VideoFileSource, open_source, resolve)
from cabletrack.detector import DetectorParams


# --- params -----------------------------------------------------------------------------------------

def test_store_versions_validates_and_notifies():
    store = ParamsStore(DetectorParams.default())
    seen = []
    unsubscribe = store.subscribe(seen.append)
    state = store.update({"row_step": 2, "angle_max_deg": 20}, "rest")
    assert state.version == 2 and state.params.row_step == 2 and state.source == "rest"
    assert isinstance(state.params.angle_max_deg, float) and state.changed == {"row_step": 2, "angle_max_deg": 20.0}
    with pytest.raises(ParamsError) as bad:
        store.update({"row_step": 0, "polarity": "up", "nope": 1}, "rest")
    assert {name for name, _ in bad.value.errors} == {"row_step", "polarity", "nope"}
    assert store.state is state and [s.version for s in seen] == [2]
    unsubscribe()
    store.update({"row_step": 3}, "viser")
    assert len(seen) == 1


def test_store_survives_a_broken_subscriber():
    store = ParamsStore(DetectorParams.default())
    store.subscribe(lambda state: 1 / 0)
    assert store.update({"row_step": 5}, "ui").params.row_step == 5


def test_concurrent_updates_each_get_their_own_version():
    store = ParamsStore(DetectorParams.default())
    threads = [threading.Thread(target=lambda k=k: [store.update({"row_step": k + 1}, "rest") for _ in range(50)])
               for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert store.state.version == 1 + 4 * 50


def test_presets_on_disk(tmp_path):
    presets = PresetStore(tmp_path / "presets")
    assert presets.names() == ["paper", "default"]
    assert presets.load("paper") == DetectorParams.paper()
    presets.save("night", DetectorParams.default(polarity="bright"))
    assert presets.load("night").polarity == "bright" and "night" in presets.names()
    (tmp_path / "presets" / "junk.json").write_text("{not json")
    with pytest.raises(ParamsError):
        presets.load("junk")
    with pytest.raises(KeyError):
        presets.load("missing")
    with pytest.raises(PermissionError):
        presets.delete("default")
    presets.delete("night")
    for name in ("../x", "a/b", "", "x" * 65, "a.b"):
        with pytest.raises(ValueError):
            validate_preset_name(name)


# --- sources ------------------------------------------------------------------------------------------

def write_clip(path, n_frames: int, fps: float = 20.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (64, 48))
    for k in range(n_frames):
        writer.write(np.full((48, 64, 3), (10 * k) % 256, np.uint8))
    writer.release()


def test_video_file_loops_seeks_and_reports_fps(tmp_path):
    clip = tmp_path / "clip.mp4"
    write_clip(clip, 5)
    source = open_source(resolve(str(clip)), loop=True)
    assert isinstance(source, VideoFileSource) and source.fps == 20 and source.frame_count == 5
    positions = [source.read().position for _ in range(7)]
    assert positions == [0, 1, 2, 3, 4, 0, 1]
    source.seek(3)
    frame = source.read()
    assert frame.position == 3 and frame.video_time_s == pytest.approx(0.15)
    with pytest.raises(ValueError):
        source.seek(5)
    once = open_source(resolve(str(clip)), loop=False)
    assert [once.read() is not None for _ in range(6)] == [True] * 5 + [False]


def test_broken_and_truncated_files_are_source_errors(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"definitely not a video" * 10)
    with pytest.raises(SourceError, match="cannot open"):
        open_source(resolve(str(junk)))
    clip = tmp_path / "long.mp4"
    write_clip(clip, 60)
    data = clip.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])  # the index (moov) is at the end: nothing opens
    with pytest.raises(SourceError):
        source = open_source(resolve(str(cut)))
        for _ in range(60):
            source.read()


def test_resolve_names_what_is_missing(tmp_path):
    with pytest.raises(SourceNotFound, match="no such file"):
        resolve(str(tmp_path / "nothing.mp4"))
    with pytest.raises(SourceNotFound, match="choose one of"):
        resolve("synthetic:nowhere")
    with pytest.raises(SourceNotFound, match="no sample clip"):
        resolve("sample:nowhere")
    assert resolve("3").kind == "camera" and resolve("rtsp://cam/1").kind == "stream"
    assert resolve("sway_drift").kind == "sample" and resolve("synthetic:turbid").kind == "synthetic"


def test_image_folder_and_synthetic_sources(tmp_path):
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), np.full((20, 30), k * 50, np.uint8))
    (tmp_path / "notes.txt").write_text("ignored")
    folder = open_source(resolve(str(tmp_path)), folder_fps=5.0)
    assert isinstance(folder, ImageFolderSource) and folder.frame_count == 3
    assert [int(folder.read().image.mean()) for _ in range(4)] == [0, 50, 100, 0]
    (tmp_path / "f1.png").write_bytes(b"broken")
    folder.seek(1)
    with pytest.raises(FrameUnreadable, match="not a readable image; skipped"):
        folder.read()
    assert int(folder.read().image.mean()) == 100  # the next image plays
    synthetic = open_source(resolve("synthetic:sway_drift"))
    assert isinstance(synthetic, SyntheticSource) and not synthetic.seekable
    frame = synthetic.read()
    assert frame.image.shape == (480, 640) and frame.truth["has_target"]


# --- sinks and channels ----------------------------------------------------------------------------------

class SlowSink(QueuedSink):
    def __init__(self):
        super().__init__("slow", max_frames=3)
        self.handled = []
        self.release = threading.Event()

    def handle_frame(self, frame):
        self.release.wait(5)
        if frame == "boom":
            raise RuntimeError("bad frame")
        self.handled.append(frame)


def test_a_slow_sink_drops_its_oldest_frames_without_blocking():
    sink = SlowSink()
    sink.start()
    start = time.perf_counter()
    for k in range(100):
        sink.offer(k)
    assert time.perf_counter() - start < 0.05  # offering never waits for the sink
    sink.offer("boom")
    sink.release.set()
    deadline = time.monotonic() + 5
    while sink.metrics()["queued"] and time.monotonic() < deadline:
        time.sleep(0.01)
    sink.close()
    metrics = sink.metrics()
    assert metrics["dropped"] >= 96 and metrics["errors"] == 1 and "bad frame" in metrics["last_error"]
    assert sink.handled[-2:] == [98, 99]  # the newest survive
    assert not metrics["alive"]


def test_sink_threads_yield_the_cpu_to_the_worker():
    class NiceProbe(QueuedSink):
        def handle_frame(self, frame):
            self.nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    probe = NiceProbe("probe")
    probe.start()
    probe.offer(0)
    deadline = time.monotonic() + 5
    while probe.delivered == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    probe.close()
    base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())  # this thread's, unchanged
    assert probe.nice == min(base + SINK_NICE, 19) and base == os.getpriority(os.PRIO_PROCESS, 0)


def thread_nice_by_id() -> dict[int, tuple[str, int]]:
    """This process's threads: native id -> (name, nice), from /proc (Linux)."""
    threads = {}
    for task in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{task}/stat") as f:
                stat = f.read()
        except FileNotFoundError:  # it ended meanwhile
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        threads[int(task)] = (name, int(stat[stat.rindex(")") + 2:].split()[16]))  # field 19: nice
    return threads


def test_objects_built_at_sink_priority_start_their_threads_below_the_worker():
    base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    def build():
        started = threading.Event()
        child = threading.Thread(target=lambda: (setattr(child, "nice", os.getpriority(
            os.PRIO_PROCESS, threading.get_native_id())), started.set()))
        child.start()
        started.wait(5)
        return child

    child = at_sink_priority(build)
    assert child.nice == min(base + SINK_NICE, 19)
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == base
    with pytest.raises(ZeroDivisionError):
        at_sink_priority(lambda: 1 / 0)


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="reads thread priorities from /proc")
def test_rerun_live_streams_native_threads_run_below_the_worker(tmp_path):
    before = thread_nice_by_id()
    sink = RerunSink(bind_host="127.0.0.1", grpc_port=free_port(), memory_limit="8MB", recordings_dir=tmp_path)
    try:
        new = {tid: v for tid, v in thread_nice_by_id().items() if tid not in before}
        base = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        rerun_threads = {tid: (name, nice) for tid, (name, nice) in new.items()
                         if name.startswith(("ChunkBatcher", "RecordingStream", "message_proxy"))}
        assert any(name.startswith("ChunkBatcher") for name, _ in rerun_threads.values()), new
        assert all(nice == min(base + SINK_NICE, 19) for _, nice in rerun_threads.values()), rerun_threads
    finally:
        sink.start()
        sink.close()


def test_latest_gives_slow_readers_only_the_newest():
    async def scenario():
        channel = Latest()
        got = []

        async def reader():
            async for value in channel.follow():
                got.append(value)
                await asyncio.sleep(0.05)  # slower than the publisher

        task = asyncio.create_task(reader())
        await asyncio.sleep(0)
        for k in range(20):
            channel.publish(k)
            await asyncio.sleep(0.005)
        await asyncio.sleep(0.1)
        channel.close()
        await asyncio.wait_for(task, 1)
        return got, channel.readers
    got, readers = asyncio.run(scenario())
    assert got[0] == 0 and got[-1] == 19 and len(got) < 10 and got == sorted(got) and readers == 0


def test_steering_store_goes_stale_by_age():
    store = SteeringStore(stale_after_ms=50)
    import json
    first = json.loads(store.json())
    assert first["stale"] is True and first["age_ms"] is None and first["found"] is False

    class Result:
        summary = {**empty_summary(), "frame_index": 7, "found": True, "steering_x_px": np.float64(12.5)}
        summary_json = dumps(summary)
        captured_monotonic = time.perf_counter()
    store.update(Result)
    fresh = json.loads(store.json())
    assert fresh["stale"] is False and fresh["frame_index"] == 7 and fresh["steering_x_px"] == 12.5
    time.sleep(0.08)
    assert json.loads(store.json())["stale"] is True
    assert dumps({"n": np.int64(3), "a": np.arange(2)}) == '{"n":3,"a":[0,1]}'


# --- the worker feeds the tracker's prior back ----------------------------------------------------

class _Collect(QueuedSink):
    def __init__(self, wanted: int):
        super().__init__("collect", max_frames=1000)
        self.results: list = []
        self.done = threading.Event()
        self._wanted = wanted

    def handle_frame(self, frame):
        self.results.append(frame)
        if len(self.results) >= self._wanted:
            self.done.set()


def _far_from_line_px(result) -> float:
    """Largest distance across the frame's detected line (any orientation) of a feature point."""
    d = result.detection
    if not d.found or len(d.features) == 0:
        return 0.0
    (n_rows, n_cols), a = d.frame_shape, np.radians(d.angle_deg)
    rows, cols = d.features[:, 0], d.features[:, 1]
    offsets = (cols - n_cols / 2) * np.cos(a) - (rows - n_rows / 2) * np.sin(a)
    return float(np.abs(offsets - d.cross_track_px).max())


def _first_results(source: str, n: int, **pipeline_args) -> list:
    """The first ``n`` results of a real, unpaced pipeline on ``source`` with default params."""
    from cabletrack.app.pipeline import Pipeline
    pipeline = Pipeline(ParamsStore(DetectorParams.default()), as_fast_as_possible=True, **pipeline_args)
    sink = _Collect(wanted=n)
    sink.start()
    pipeline.add_sink(sink)
    pipeline.start(resolve(source))
    try:
        assert sink.done.wait(60), pipeline.status()
    finally:
        pipeline.stop()
        sink.close()
    return sink.results[:n]


@pytest.mark.parametrize("track_priors", [True, False])
def test_worker_feeds_the_track_back_only_when_asked(track_priors):
    results = _first_results("synthetic:crossing_rope", 120, track_priors=track_priors)
    # Frames detected while a track already stood (its prior existed when they were detected).
    tracked = [r for before, r in zip(results, results[1:])
               if before.track.state == "tracking" and r.track.state == "tracking"]
    assert len(tracked) >= 10
    far = [_far_from_line_px(r) for r in tracked]
    if track_priors:
        # Only the band around the predicted line votes: marine snow and the rope elsewhere don't.
        assert max(far) < 150.0, far
    else:
        assert sum(f > 150.0 for f in far) >= len(far) // 4, far


class _UnevenSource:
    """A real source whose reads arrive unevenly, as a worker that falls behind, a loaded
    machine or a network stream catching up delivers them; ``live`` drops the media time, as
    a camera or stream gives none."""

    def __init__(self, source, pauses_s: tuple[float, ...], live: bool):
        self._source, self._pauses_s, self._live = source, pauses_s, live
        self._reads = 0

    def __getattr__(self, name):
        return getattr(self._source, name)

    def read(self):
        time.sleep(self._pauses_s[self._reads % len(self._pauses_s)])
        self._reads += 1
        frame = self._source.read()
        return dataclasses.replace(frame, video_time_s=None) if self._live and frame is not None else frame


@pytest.mark.parametrize("pauses_s, live", [
    ((0.0, 0.3, 0.0, 0.0, 0.12, 0.0, 0.25, 0.0, 0.0, 0.0), False),  # a file read back-to-back and after stalls
    ((0.16, 0.001, 0.002, 0.001, 0.002), True),                    # a live stream arriving in bursts of five
], ids=["file, stalls", "live, bursts"])
def test_the_track_runs_on_scene_time_whatever_the_pace_of_the_reads(pauses_s, live):
    """A file's track runs on its media time; a live source's on its read times, but its frames
    at least a frame interval apart: bursts were captured a frame apart, not microseconds.
    On read times alone, the first stall or burst made the track's speed absurd and its band
    missed the cable."""
    from conftest import sample_truth
    truth = sample_truth()
    results = _first_results("sway_drift", 40, open_source_fn=lambda spec, **kwargs: _UnevenSource(
        open_source(spec, **kwargs), pauses_s, live))
    errors = [abs(r.detection.steering_x_px - truth[r.source_frame]["steering_x_px"])
              if r.detection.found else float("inf") for r in results]
    assert max(errors) < 10.0, errors
    assert sum(r.track.state == "tracking" for r in results) >= 35


# --- the annotated frame at any orientation -----------------------------------------------------

def test_the_overlay_draws_the_tracked_line_and_state_also_while_coasting():
    import dataclasses
    from cabletrack.app.sinks.drawing import STEERING_BGR, annotate
    from cabletrack.detector import Detector
    from cabletrack.detector.track import Tracker
    rng = np.random.default_rng(1)
    gray = np.clip(np.full((480, 640), 120.0) + rng.normal(0.0, 2.0, (480, 640)), 0, 255)
    gray[:, 200:208] -= 45.0
    gray = gray.astype(np.uint8)
    detector, tracker = Detector(DetectorParams.default()), Tracker()
    for _ in range(5):
        track = tracker.update(detector.detect(gray, polarity="dark"), 1 / 30)
    assert track.state == "tracking" and track.angle_deg is not None
    # A frame with no line: the tracker's line is still drawn, with its state.
    empty = detector.detect(np.full((480, 640), 120, np.uint8), polarity="dark")
    coasting = dataclasses.replace(track, state="coasting")
    def magenta(image):  # STEERING_BGR, antialiased over the gray
        b, g, r = (image[..., k].astype(int) for k in range(3))
        return (r - g > 40) & (b - g > 40)
    assert STEERING_BGR == (255, 0, 255)
    drawn = magenta(annotate(np.full((480, 640), 120, np.uint8), empty, coasting))
    column = round(track.steering_x_px)
    assert abs(column - 203.5) < 3
    assert drawn[:, column - 2:column + 3].any(axis=1).sum() > 400, "the tracked line, top to bottom"
    assert drawn[:30, 400:].any(), "its state, top right"
    assert not magenta(annotate(np.full((480, 640), 120, np.uint8), empty)).any()


def test_the_overlay_draws_a_flat_line_across_and_no_steering_marker():
    from cabletrack.app.sinks.drawing import LINE_BGR, STEERING_BGR, annotate, frame_line
    from cabletrack.detector import Detector
    assert frame_line(0.0, 0.0, (480, 640)).tolist() == [[320.0, 0.0], [320.0, 479.0]]
    assert frame_line(90.0, 100.0, (480, 640)) == pytest.approx(np.array([[0.0, 140.0], [639.0, 140.0]]))
    assert frame_line(45.0, 500.0, (480, 640)) is None  # beyond the frame's corner
    rng = np.random.default_rng(0)
    gray = np.clip(np.full((480, 640), 120.0) + rng.normal(0.0, 2.0, (480, 640)), 0, 255)
    gray[136:144, :] -= 45.0
    d = Detector(DetectorParams.default()).detect(gray.astype(np.uint8), polarity="dark")
    assert d.found and d.steering_x_px is None
    image = annotate(gray.astype(np.uint8), d)
    b, g, r = (image[..., k].astype(int) for k in range(3))
    red = (r > 150) & (g < 90) & (b < 90)  # the line (antialiased) as LINE_BGR, not orange points
    assert LINE_BGR[2] > 150 and max(LINE_BGR[:2]) < 90
    assert red[137:144].any(axis=0).sum() > 600 and not red[:130].any() and not red[150:].any()
    marker = np.all(image == STEERING_BGR, axis=2)
    assert not marker[230:270].any()  # nothing on the middle row
    assert marker[:30].any()          # the cross-track label instead
