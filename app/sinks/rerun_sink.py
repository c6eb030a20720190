"""Rerun: the live gRPC stream for viewers, and ``.rrd`` recordings, logged from one thread.

One recording (one recording id) per server run. The live gRPC server and each ``.rrd``
file are fed by separate ``RecordingStream`` objects that share that recording id:
``set_sinks`` replaces a stream's sinks, so adding a file to the live stream would restart
the gRPC server and drop the buffer of late-joining viewers.

``set_time`` is per thread, so every ``log`` call for these streams happens in this sink's
thread; recording start/stop arrive as events and are answered through a future.

Memory. rerun 0.41's ``FileSink`` keeps per-chunk metadata in memory for the footer it writes
at the end (measured: ~1.7 KB per chunk, about 0.3 MB/s at this stream's ~140 chunks/s), so a
recording with a footer grows the server's RSS for as long as it runs. Recordings are therefore
written *without* a footer (``write_footer=False``; a killed server never wrote one anyway,
and such a file is a valid RRD that the viewer and ``RrdReader.stream()`` read), with coarser
chunks than the live stream (one batch per flush interval instead of every 200 ms). When a
recording stops, ``rerun rrd optimize`` rewrites it with its footer in a separate process
(and compacts its chunks), replacing the file atomically. A server killed while recording can
leave its last message half written, which ``RrdReader`` refuses; the next server start repairs
such files (no footer) the same way, one at a time in the background, dropping the cut message
(``--continue-on-error``). That rewrite holds the whole file in
memory (~1.5x its size), so files above ``FINALIZE_MAX_BYTES`` keep no footer: they stay
readable, only random access (``LazyStore``, ``rerun rrd verify``) needs ``rerun rrd optimize``
run by hand. The live gRPC buffer is bounded by ``memory_limit``.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rerun_bindings import check_for_rrd_footer

from cabletrack.app.names import SAFE_NAME
from cabletrack.app.params_store import ParamsState
from cabletrack.app.rerun_web import rerun_executable
from cabletrack.app.results import FrameResult
from cabletrack.app.sinks import palette
from cabletrack.app.sinks.reliability_text import reliability_markdown
from cabletrack.app.sinks import sim_map
from cabletrack.app.sinks.base import QueuedSink, at_sink_priority
from cabletrack.app.sinks.drawing import colormapped, frame_line, hough_peak
from cabletrack.detector import linespace

log = logging.getLogger("cabletrack.rerun")

APPLICATION_ID = "cabletrack"
MARKER_HEIGHT_STEP = 500  # counts; the marker's height follows the histogram peak in steps
FLUSH_INTERVAL_S = 1.0
FLUSH_TIMEOUT_S = 2.0
# The file stream batches once per flush interval: 5x fewer, bigger chunks on disk than rerun's
# 200 ms, and our own flush bounds what a kill loses.
FILE_FLUSH_NUM_BYTES = 8 * 2**20
# The live stream batches every 0.5 s. A web viewer's intake is set by the number of chunks, one
# per entity per batch: with rerun's 200 ms, a viewer joining late on this 2-core machine
# (SwiftShader, 640x400) became current 44-95 s after its first data; with 0.5 s, 16-21 s. The
# cost is up to 0.5 s more lag in the viewer.
LIVE_FLUSH_TICK_S = 0.5
FINALIZE_MAX_BYTES = 1_000_000_000  # the footer rewrite reads the whole file into memory
FINALIZE_WAIT_S = 8.0  # stop answers within this; a longer rewrite finishes in the background
FINALIZE_TIMEOUT_S = 900.0
SHUTDOWN_FINALIZE_S = 12.0  # at server shutdown, wait this long for a rewrite, then give it up
LIVE_DUE_TOLERANCE_S = 0.002  # frame times jitter: a frame this early still counts as due
HOUGH_VIEW_ASPECT = 4 / 3  # width / height the accumulator image is stretched towards
_CLEARED = ("camera/line", "camera/ends", "camera/steering", "camera/track")


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera: features, line, steering"),
                rrb.Horizontal(
                    rrb.TextDocumentView(origin="detection/reliability", name="reliability: tests and reason"),
                    rrb.TextLogView(origin="params", name="params changes"),
                ),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                rrb.Tabs(
                    rrb.Spatial2DView(origin="hough", name="Hough accumulator (down: angle deg, across: cross-track px)"),
                    rrb.Spatial2DView(origin="map", name="map (simulator): cable, vehicle track, red: not tracked",
                                      time_ranges=[rrb.VisibleTimeRange(
                                          "frame", start=rrb.TimeRangeBoundary.infinite(),
                                          end=rrb.TimeRangeBoundary.cursor_relative())]),
                ),
                rrb.BarChartView(origin="histogram", name="gray-level histogram (red: threshold)"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="stats", contents=["$origin/steering_x_px"], name="steering px"),
                    rrb.TimeSeriesView(origin="stats", contents=["$origin/cross_track_px", "$origin/tracked_cross_track_px"],
                                       name="cross-track px"),
                    rrb.TimeSeriesView(origin="stats", contents=["$origin/votes", "$origin/total_points"],
                                       name="votes / points"),
                    rrb.TimeSeriesView(origin="stats/ms", name="ms per stage"),
                    rrb.TimeSeriesView(origin="stats", contents=["$origin/fps"], name="fps"),
                    rrb.TimeSeriesView(origin="stats", contents=["$origin/threshold"], name="threshold"),
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame"),
        collapse_panels=False,
    )


def hough_repeats(shape: tuple[int, int], aspect: float = HOUGH_VIEW_ASPECT) -> tuple[int, int]:
    """Whole-number ``(row_repeat, col_repeat)`` that bring the accumulator image near ``aspect``
    (width / height), so the view is not a thin strip: 180 angles by 93 offsets is 3 times
    taller than wide. Whole repeats keep every cell a crisp block."""
    n_angles, n_offsets = shape
    return max(1, round(n_offsets / (aspect * n_angles))), max(1, round(aspect * n_angles / n_offsets))


def hough_image(accumulator: np.ndarray) -> rr.EncodedImage:
    """The accumulator as a viridis heatmap stretched by ``hough_repeats``, PNG-encoded: about
    10 KB where the raw RGB would be 110 KB per frame. PNG's per-row filters are off: they
    doubled the encoding time (180 x 202 px: 1.4 ms against 0.6 ms) and made the file larger."""
    row_repeat, col_repeat = hough_repeats(accumulator.shape)
    rgb = np.repeat(np.repeat(colormapped(accumulator), row_repeat, axis=0), col_repeat, axis=1)
    ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]),
                           [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return rr.EncodedImage(contents=png.tobytes(), media_type="image/png")


def hough_axes(angles_deg: np.ndarray, offsets_px: np.ndarray) -> rr.Points2D:
    """Tick labels for the accumulator image (``Detection.accumulator``, one row per angle,
    shown stretched by ``hough_repeats``): angles down the left edge (the ends, and the rows
    nearest 0 and +-45 deg that lie inside), cross-track offsets along the bottom."""
    n_angles, n_offsets = len(angles_deg), len(offsets_px)
    row_repeat, col_repeat = hough_repeats((n_angles, n_offsets))
    inside = [a for a in (-45.0, 0.0, 45.0) if angles_deg[0] <= a <= angles_deg[-1]]
    rows = sorted({0, n_angles - 1, *(int(np.argmin(np.abs(angles_deg - a))) for a in inside)})
    cols = np.linspace(0, n_offsets - 1, 5).round().astype(int)
    positions = ([(0.0, (i + 0.5) * row_repeat) for i in rows]
                 + [((j + 0.5) * col_repeat, float(n_angles * row_repeat)) for j in cols])
    labels = [f"{angles_deg[i]:+.0f} deg" for i in rows] + [f"{offsets_px[j]:+.0f} px" for j in cols]
    return rr.Points2D(positions, labels=labels, radii=0.3, colors=(255, 255, 255), show_labels=True)


def threshold_marker(n_bins: int, threshold_bin: int, height_steps: int) -> rr.BarChart:
    """A single red bar at the threshold, as tall as the histogram's peak."""
    marker = np.zeros(n_bins, np.uint32)
    marker[threshold_bin] = max(height_steps, 1) * MARKER_HEIGHT_STEP
    return rr.BarChart(marker, color=palette.THRESHOLD)


def _line_entity(path: str, angle_deg: float, cross_track_px: float, shape: tuple[int, int], color: Any,
                 radius: float, label: str) -> tuple[str, Any]:
    """A line across the frame at any orientation, on pixel centres; cleared when it misses the frame."""
    ends = frame_line(angle_deg, cross_track_px, shape)
    if ends is None:
        return path, rr.Clear(recursive=False)
    return path, rr.LineStrips2D([ends + 0.5], colors=color, radii=radius, labels=[label])


def frame_entities(r: FrameResult, jpeg: bytes, fps: float | None) -> list[tuple[str, Any]]:
    """Every entity logged for one frame, built once and logged to each stream."""
    d = r.detection
    rows, cols = r.gray.shape
    out: list[tuple[str, Any]] = [("camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))]
    # Points sit on pixel centres: pixel (r, c) spans [c, c+1) x [r, r+1) in the 2D view.
    xy = d.features[:, ::-1] + 0.5
    colors = np.where(d.voter_mask[:, None], np.array(palette.VOTER, np.uint8), np.array(palette.OTHER_POINT, np.uint8))
    out.append(("camera/features", rr.Points2D(xy, colors=colors, radii=1.5)))
    cleared = set(_CLEARED)
    if d.found:
        out.append(_line_entity("camera/line", d.angle_deg, d.cross_track_px, (rows, cols), palette.LINE, 1.0,
                                f"{d.angle_deg:+.1f} deg, cross-track {d.cross_track_px:+.1f} px"))
        cleared.discard("camera/line")
        if d.ends_px is not None:
            (r0, c0), (r1, c1) = d.ends_px
            out.append(("camera/ends", rr.Points2D([(c0 + 0.5, r0 + 0.5), (c1 + 0.5, r1 + 0.5)],
                                                   colors=palette.END, radii=5.0, labels=["first voter", "last voter"])))
            cleared.discard("camera/ends")
        if d.steering_x_px is not None:  # None: the line does not cross the middle row in the frame
            out.append(("camera/steering", rr.Points2D(
                [(d.steering_x_px + 0.5, rows / 2)], colors=palette.STEERING, radii=7.0,
                labels=[f"steer {d.steering_offset:+.2f}{'' if d.reliable else ' (unreliable)'}"])))
            cleared.discard("camera/steering")
    track = r.track
    if track is not None and track.angle_deg is not None:
        out.append(_line_entity("camera/track", track.angle_deg, track.cross_track_px, (rows, cols), palette.STEERING,
                                0.5, f"track: {track.state}"))
        cleared.discard("camera/track")
    out.extend((path, rr.Clear(recursive=False)) for path in sorted(cleared))
    truth = r.truth
    if truth and truth.get("has_target") and truth.get("angle_deg") is not None:
        offset = truth.get("cross_track_px")
        if offset is None:  # truth written before lines had a cross-track offset (the bundled clips)
            offset = linespace.cross_track_px(linespace.Line(
                truth["angle_deg"], truth["slope"], truth["intercept_px"], (0.0, truth["intercept_px"])), (rows, cols))
        out.append(_line_entity("camera/truth", truth["angle_deg"], offset, (rows, cols), palette.TRUTH, 0.5, "truth"))
    elif truth is not None:
        out.append(("camera/truth", rr.Clear(recursive=False)))

    if truth is not None and "sim" in truth:
        out.append(("map/vehicle", sim_map.vehicle_point(truth["sim"], track is not None and track.state == "tracking")))

    out.append(("hough/accumulator", hough_image(d.accumulator)))
    peak = hough_peak(d.accumulator)
    if peak is not None and d.accumulator[peak] > 0:
        i, j = peak
        row_repeat, col_repeat = hough_repeats(d.accumulator.shape)
        out.append(("hough/peak", rr.Points2D(
            [((j + 0.5) * col_repeat, (i + 0.5) * row_repeat)], radii=1.2 * min(row_repeat, col_repeat),
            colors=(255, 60, 60),
            labels=[f"peak {d.angles_deg[i]:+.0f} deg, {d.offsets_px[j]:+.0f} px: {int(d.accumulator[i, j])} votes"])))
    else:
        out.append(("hough/peak", rr.Clear(recursive=False)))

    out.append(("detection/reliability", rr.TextDocument(reliability_markdown(d),
                                                         media_type=rr.MediaType.MARKDOWN)))
    # uint32 counts: the SDK converts int64 tensors about three times slower
    out.append(("histogram/counts", rr.BarChart(d.histogram.astype(np.uint32), color=(180, 180, 180))))

    scalars: dict[str, float | None] = {
        "stats/steering_x_px": d.steering_x_px, "stats/steering_offset": d.steering_offset,
        "stats/angle_deg": d.angle_deg, "stats/cross_track_px": d.cross_track_px,
        "stats/tracked_cross_track_px": r.track.cross_track_px if r.track is not None else None,
        "stats/tracked_angle_deg": r.track.angle_deg if r.track is not None else None,
        "stats/votes": d.votes, "stats/total_points": d.total_points,
        "stats/threshold": d.threshold, "stats/rows_used": d.rows_used, "stats/fps": fps,
        **{f"stats/ms/{stage}": ms for stage, ms in d.timings_ms.items()},
        "stats/ms/capture_to_steering": r.stage_ms.get("total"),
    }
    out.extend((path, rr.Scalars(float(v))) for path, v in scalars.items() if v is not None)
    return out


@dataclass(frozen=True, eq=False)
class FrameLog:
    """One frame's entities, built once and logged to every stream at the frame's times.

    ``occasional`` entities change rarely (the heatmap's axes, the threshold marker): each is
    ``(path, key, make)`` and is logged only when its key differs from the last one logged.
    The viewer shows the latest value at any time, so the timeline stays right at a fraction
    of the cost.
    """

    frame_index: int
    captured_at: float          # unix s
    video_time_s: float | None
    entities: list[tuple[str, Any]]
    occasional: tuple[tuple[str, tuple, Callable[[], Any]], ...] = ()


def frame_log(r: FrameResult, fps: float | None, jpeg_quality: int) -> FrameLog:
    """The frame's entities for every stream, its image JPEG-encoded once (``jpeg_quality`` 1..100)."""
    ok, jpeg = cv2.imencode(".jpg", r.gray, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    d = r.detection
    histogram = d.histogram
    marker_key = (len(histogram), int(np.clip(round(d.threshold), 0, len(histogram) - 1)),
                  max(int(histogram.max()), 1) // MARKER_HEIGHT_STEP)
    axes_key = (d.accumulator.shape, float(d.angles_deg[0]), float(d.offsets_px[0]))
    occasional = [("hough/axes", axes_key, lambda: hough_axes(d.angles_deg, d.offsets_px)),
                  ("histogram/threshold", marker_key, lambda: threshold_marker(*marker_key))]
    if r.truth is not None and "sim" in r.truth:
        cable_key = sim_map.map_key(r.truth["sim"])
        occasional.append(("map/cable", cable_key, lambda: sim_map.cable_strips(*cable_key)))
    return FrameLog(r.frame_index, r.captured_at, r.video_time_s, frame_entities(r, jpeg.tobytes(), fps),
                    tuple(occasional))


class StreamWriter:
    """Logs frames to one ``RecordingStream``, one ``log`` per entity. Call it from one thread
    only: ``set_time`` is per thread, and the keys of the occasional entities are this stream's."""

    def __init__(self, stream: rr.RecordingStream):
        self.stream = stream
        self._logged: dict[str, tuple] = {}

    def _entities(self, frame: FrameLog) -> list[tuple[str, Any]]:
        """The frame's entities, with the occasional ones whose key changed first."""
        changed = []
        for path, key, make in frame.occasional:
            if self._logged.get(path) != key:
                changed.append((path, make()))
                self._logged[path] = key
        return changed + frame.entities

    def log_frame(self, frame: FrameLog) -> None:
        stream = self.stream
        stream.set_time("frame", sequence=frame.frame_index)
        stream.set_time("capture_time", timestamp=frame.captured_at)
        if frame.video_time_s is not None:
            stream.set_time("video_time", duration=frame.video_time_s)
        for path, entity in self._entities(frame):
            stream.log(path, entity)


class _ConcatenatedBatch:
    """One component's arrow arrays of many frames, as one batch for ``rr.ComponentColumn``."""

    def __init__(self, descriptor: Any, arrays: list[Any]):
        import pyarrow as pa
        self._descriptor, self._array = descriptor, pa.concat_arrays(arrays)

    def component_descriptor(self) -> Any:
        return self._descriptor

    def as_arrow_array(self) -> Any:
        return self._array


@dataclass
class _Column:
    """What a ``ColumnWriter`` holds of one entity's component: its rows and their times."""

    descriptor: Any
    arrays: list[Any] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    captured_at: list[float] = field(default_factory=list)
    video_time_s: list[float] = field(default_factory=list)


class ColumnWriter(StreamWriter):
    """Logs frames to one ``RecordingStream`` in columns: each entity's components are held
    and sent with one ``send_columns`` per component every ``flush_frames`` frames (and at
    ``flush``). The stored data is the same as ``StreamWriter``'s, one row per logged frame and
    component, at less cost (measured on 540 frames of the bundled clips: 4.8 ms of CPU a frame to
    build and write a 640x480 recording, against 5.7 ms with ``StreamWriter``), so it serves
    recordings whose frames need not reach a viewer at once. Frames logged without a video
    time are not batched with ones that have it."""

    def __init__(self, stream: rr.RecordingStream, flush_frames: int = 300):
        super().__init__(stream)
        self.flush_frames = flush_frames
        self._columns: dict[tuple[str, str, bool], _Column] = {}
        self._held = 0

    def log_frame(self, frame: FrameLog) -> None:
        timed = frame.video_time_s is not None
        for path, entity in self._entities(frame):
            for batch in entity.as_component_batches():
                descriptor = batch.component_descriptor()
                column = self._columns.setdefault((path, str(descriptor), timed), _Column(descriptor))
                column.arrays.append(batch.as_arrow_array())
                column.frames.append(frame.frame_index)
                column.captured_at.append(frame.captured_at)
                if timed:
                    column.video_time_s.append(frame.video_time_s)
        self._held += 1
        if self._held >= self.flush_frames:
            self.flush()

    def flush(self) -> None:
        for (path, _, timed), column in self._columns.items():
            indexes = [rr.TimeColumn("frame", sequence=column.frames),
                       rr.TimeColumn("capture_time", timestamp=column.captured_at)]
            if timed:
                indexes.append(rr.TimeColumn("video_time", duration=column.video_time_s))
            lengths = [len(a) for a in column.arrays]
            self.stream.send_columns(path, indexes, [rr.ComponentColumn(
                column.descriptor, _ConcatenatedBatch(column.descriptor, column.arrays), lengths=lengths)])
        self._columns.clear()
        self._held = 0


class LiveWriter(QueuedSink):
    """The live gRPC stream, logged in a thread of its own and newest frame first.

    A viewer slow to read blocks rerun's sender: a web viewer joining a busy server held
    ``log`` for 21 s while it caught up. Here that block holds only this thread; frames that
    arrive meanwhile replace each other (counted as ``dropped``), so the viewer resumes at the
    newest one. Recordings are written from the sink's own thread and miss nothing; the
    worker never waits on either (``rr.log`` releases the GIL while it blocks: measured, the
    other threads ran on with at most a 37 ms gap).
    """

    tick_interval_s = 1.0

    def __init__(self, stream: rr.RecordingStream):
        super().__init__("rerun-live", max_frames=1)
        self.writer = StreamWriter(stream)

    def handle_frame(self, frame: FrameLog) -> None:
        self.writer.log_frame(frame)

    def handle_event(self, event: tuple[str, Any]) -> None:
        path, entity = event
        self.writer.stream.log(path, entity)


@dataclass
class Recording:
    id: str
    path: Path
    started_at: float
    stopped_at: float | None = None
    frames: int = 0
    error: str | None = None
    writer: StreamWriter | None = field(default=None, repr=False)
    last_flush: float = 0.0
    finalizer: _Finalizer | None = field(default=None, repr=False)

    @property
    def active(self) -> bool:
        return self.writer is not None

    def to_dict(self) -> dict[str, Any]:
        try:
            size = self.path.stat().st_size
        except OSError:
            size = None
        return {"id": self.id, "path": str(self.path), "active": self.active, "started_at": self.started_at,
                "stopped_at": self.stopped_at, "frames": self.frames, "bytes": size, "error": self.error}


class _Finalizer:
    """Adds the footer to a stopped recording: ``rerun rrd optimize`` into a temporary file in
    the same folder, checked, then renamed over the original, so readers never see half a file.
    A message cut off by a killed server is dropped (``--continue-on-error``); complete files
    lose nothing."""

    def __init__(self, rec: Recording, on_done: Future | None):
        self.rec = rec
        self.tmp = rec.path.with_name(f".{rec.path.name}.finalizing")
        self.done = threading.Event()
        self._on_done = on_done
        self._process: subprocess.Popen | None = None
        self._abandoned = False
        self._lock = threading.Lock()  # abandoning and the final rename exclude each other
        self._thread = threading.Thread(target=self._run, name=f"rerun-finalize-{rec.id}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        rec, started = self.rec, time.monotonic()
        try:
            self._process = subprocess.Popen(
                [rerun_executable(), "rrd", "optimize", "--continue-on-error", str(rec.path), "-o", str(self.tmp)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            try:  # the rewrite must not take CPU from the detector
                os.setpriority(os.PRIO_PROCESS, self._process.pid, 10)
            except OSError:
                pass
            try:
                _, stderr = self._process.communicate(timeout=FINALIZE_WAIT_S)
            except subprocess.TimeoutExpired:
                log.info("recording %s: footer still being written; the file is readable meanwhile", rec.id)
                self._resolve()
                _, stderr = self._process.communicate(timeout=FINALIZE_TIMEOUT_S)
            with self._lock:
                if self._abandoned:
                    return
                if self._process.returncode != 0 or not check_for_rrd_footer(str(self.tmp)):
                    raise RuntimeError(f"rerun rrd optimize failed: {stderr.decode(errors='replace')[-500:]}")
                os.replace(self.tmp, rec.path)
            log.info("recording %s: footer written in %.1f s (%s)", rec.id, time.monotonic() - started, rec.path)
        except Exception as exc:
            if self._process is not None and self._process.poll() is None:
                self._process.kill()
            log.warning("recording %s keeps no footer (%s); it is still readable, or add one with "
                        "'rerun rrd optimize'", rec.id, exc)
        finally:
            self.tmp.unlink(missing_ok=True)
            self.done.set()
            self._resolve()

    def _resolve(self) -> None:
        if self._on_done is not None and not self._on_done.done():
            self._on_done.set_result(self.rec.to_dict())

    def wait_or_abandon(self, timeout_s: float) -> None:
        """At shutdown: wait a bounded time, then stop the rewrite and keep the footerless file."""
        if self.done.wait(timeout_s):
            return
        with self._lock:
            self._abandoned = True
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
        self.done.wait(5.0)
        log.warning("recording %s: footer rewrite given up; the file is readable without it",
                    self.rec.id)


@dataclass
class _RecordingCommand:
    action: str  # start | stop
    path: Path | None = None
    result: Future = field(default_factory=Future)


class RerunSink(QueuedSink):
    tick_interval_s = 0.25

    def __init__(self, *, bind_host: str, grpc_port: int, memory_limit: str, recordings_dir: Path,
                 min_free_mb: float = 64.0, jpeg_quality: int = 80, cors_origins: list[str] | None = None,
                 max_frames: int = 4, live_fps_max: float = 10.0):
        super().__init__("rerun", max_frames)
        self.recording_id = str(uuid.uuid4())
        self.recordings_dir = recordings_dir
        self.min_free_mb = min_free_mb
        self.jpeg_quality = jpeg_quality
        self.memory_limit = memory_limit
        self.live, self._server = at_sink_priority(
            lambda: self._live_stream(bind_host, grpc_port, memory_limit, cors_origins or []))
        self.grpc_url = self._server.uri
        self._live = LiveWriter(self.live)
        self.live_period_s = 1.0 / live_fps_max
        self._live_due_monotonic = 0.0
        self._recordings: dict[str, Recording] = {}
        self._active: Recording | None = None
        self._last_rate: tuple[int, float] | None = None  # (frame_index, captured_monotonic)
        self.last_recording_error: str | None = None
        self._last_params: ParamsState | None = None
        self._closing = False
        self._repair_lock = threading.Lock()  # no repair starts once shutdown has begun
        threading.Thread(target=self._repair_interrupted, name="rerun-repair", daemon=True).start()

    def _live_stream(self, bind_host: str, grpc_port: int, memory_limit: str,
                     cors_origins: list[str]) -> tuple[rr.RecordingStream, rr.GrpcServerSink]:
        """The live stream and its gRPC server; their native threads start here."""
        live = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id,
                                  batcher_config=rr.ChunkBatcherConfig(flush_tick=LIVE_FLUSH_TICK_S))
        # Newest first: a viewer that joins late draws the current frame before the history.
        server = rr.GrpcServerSink(bind_ip=bind_host, port=grpc_port, server_memory_limit=memory_limit,
                                   newest_first=True, cors_allow_origin=cors_origins)
        live.set_sinks(server, default_blueprint=blueprint())
        return live, server

    # --- API side (other threads) --------------------------------------------------------------
    def start(self) -> None:
        self._live.start()
        super().start()

    def metrics(self) -> dict[str, Any]:
        """This sink's queue, plus the live stream's: its drops are frames a slow viewer skipped."""
        return {**super().metrics(), "live": self._live.metrics()}

    def start_recording(self, path: Path, timeout_s: float = 10.0) -> dict[str, Any]:
        return self._command(_RecordingCommand("start", path), timeout_s)

    def stop_recording(self, timeout_s: float = 10.0) -> dict[str, Any]:
        return self._command(_RecordingCommand("stop"), timeout_s)

    def _command(self, command: _RecordingCommand, timeout_s: float) -> dict[str, Any]:
        self.notify(command)
        return command.result.result(timeout_s)

    def recordings(self) -> list[dict[str, Any]]:
        """This run's recordings plus any ``.rrd`` already in the recordings folder."""
        known = dict(self._recordings)
        if self.recordings_dir.is_dir():
            for path in sorted(self.recordings_dir.glob("*.rrd")):
                if path.stem not in known and SAFE_NAME.match(path.stem):
                    known[path.stem] = Recording(path.stem, path, path.stat().st_mtime, path.stat().st_mtime)
        return [rec.to_dict() for rec in known.values()]

    def recording_path(self, recording_id: str) -> Path | None:
        """The file of a recording, if it exists (a start that failed leaves none)."""
        rec = self._recordings.get(recording_id)
        path = rec.path if rec is not None else self.recordings_dir / f"{recording_id}.rrd"
        return path if path.is_file() else None

    @property
    def active_recording(self) -> dict[str, Any] | None:
        rec = self._active
        return rec.to_dict() if rec is not None else None

    def _repair_interrupted(self) -> None:
        """Give every recording a killed server left behind (no footer) its footer, one at a time."""
        for path in sorted(self.recordings_dir.glob("*.rrd")) if self.recordings_dir.is_dir() else []:
            try:
                interrupted = (SAFE_NAME.match(path.stem) is not None and path.stem not in self._recordings
                               and path.stat().st_size <= FINALIZE_MAX_BYTES
                               and not check_for_rrd_footer(str(path)))
            except Exception as exc:  # unreadable: leave it as it is
                log.warning("recording %s: cannot check for a footer: %s", path.stem, exc)
                continue
            if not interrupted:
                continue
            with self._repair_lock:
                if self._closing:
                    return
                log.info("recording %s has no footer (a server stopped while writing it): repairing", path.stem)
                modified = path.stat().st_mtime
                rec = Recording(path.stem, path, modified, modified)
                rec.finalizer = _Finalizer(rec, None)
                self._recordings[rec.id] = rec
            rec.finalizer.done.wait()

    # --- the sink thread ---------------------------------------------------------------------------
    def handle_frame(self, r: FrameResult) -> None:
        fps = None
        if self._last_rate is not None and r.captured_monotonic > self._last_rate[1]:
            fps = (r.frame_index - self._last_rate[0]) / (r.captured_monotonic - self._last_rate[1])
        self._last_rate = (r.frame_index, r.captured_monotonic)
        live_due = self._live_due(r.captured_monotonic)
        if not live_due and self._active is None:
            return  # neither stream takes this frame: nothing to encode
        frame = frame_log(r, fps, self.jpeg_quality)
        if live_due:
            self._live.offer(frame)
        if self._active is not None:
            self._active.writer.log_frame(frame)
            self._active.frames += 1

    def _live_due(self, now: float) -> bool:
        """Whether the live stream takes a frame captured at ``now`` (monotonic s); if so, the
        next one is due a period later."""
        due = self._live_due_monotonic
        if now < due - LIVE_DUE_TOLERANCE_S:
            return False
        # Due times step by the period, so 30 fps thins evenly to 10; after a pause the
        # schedule restarts from now rather than bursting to catch up.
        self._live_due_monotonic = due + self.live_period_s if now - due < self.live_period_s \
            else now + self.live_period_s
        return True

    def handle_event(self, event: Any) -> None:
        if isinstance(event, ParamsState):
            self._last_params = event
            self._log_params(event)
        elif isinstance(event, _RecordingCommand):
            try:
                if event.action == "start":
                    event.result.set_result(self._start(event.path))
                else:  # answered once the footer is written, or after FINALIZE_WAIT_S
                    self._stop(event.result)
            except Exception as exc:
                event.result.set_exception(exc)

    def tick(self) -> None:
        rec = self._active
        if rec is None or time.monotonic() - rec.last_flush < FLUSH_INTERVAL_S:
            return
        rec.last_flush = time.monotonic()
        if (problem := self._space_problem(rec.path.parent)) is not None:
            self._fail(rec, problem, writable=True)
            return
        try:
            # Regular flushes keep the file readable up to the last second if the server is killed.
            rec.writer.stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as exc:
            self._fail(rec, f"write failed (disk full or unwritable?): {exc}")

    def on_stop(self) -> None:
        if self._active is not None:
            self._stop()
        self._live.close()
        self.live.flush(timeout_sec=1.0)
        self.live.disconnect()
        with self._repair_lock:
            self._closing = True
        for rec in list(self._recordings.values()):
            if rec.finalizer is not None:
                rec.finalizer.wait_or_abandon(SHUTDOWN_FINALIZE_S)

    def close(self, timeout_s: float = SHUTDOWN_FINALIZE_S + 8.0) -> None:
        super().close(timeout_s)  # long enough for a recording's footer to be written

    # --- recordings, in the sink thread -----------------------------------------------------------------
    def _space_problem(self, folder: Path) -> str | None:
        free_mb = shutil.disk_usage(folder).free / 1e6
        if free_mb < self.min_free_mb:
            return f"disk full: {free_mb:.0f} MB free, below the {self.min_free_mb:.0f} MB kept free"
        return None

    def _start(self, path: Path) -> dict[str, Any]:
        if self._active is not None:
            raise RuntimeError(f"recording {self._active.id!r} is running; stop it first")
        for old in list(self._recordings.values()):  # the file is overwritten: an old rewrite must not land on it
            if old.path == path and old.finalizer is not None:
                old.finalizer.wait_or_abandon(0.0)
        rec = Recording(path.stem, path, time.time())
        batcher = rr.ChunkBatcherConfig(flush_tick=FLUSH_INTERVAL_S, flush_num_bytes=FILE_FLUSH_NUM_BYTES)
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id, batcher_config=batcher)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if (problem := self._space_problem(path.parent)) is not None:  # it would stop within a second
                raise OSError(problem)
            # No footer while recording: the footer's index would grow in memory for the whole run.
            stream.set_sinks(rr.FileSink(str(path), write_footer=False), default_blueprint=blueprint())
        except Exception as exc:
            rec.error = self.last_recording_error = f"cannot write {path}: {exc}"
            rec.stopped_at = time.time()
            self._recordings[rec.id] = rec
            log.error("recording %s: %s", rec.id, rec.error)
            raise OSError(rec.error) from None
        rec.writer, rec.last_flush = StreamWriter(stream), time.monotonic()
        if self._last_params is not None:  # the file starts with the params it was made with
            rec.writer.stream.log("params", params_entry(self._last_params))
        self._recordings[rec.id] = self._active = rec
        self.last_recording_error = None
        log.info("recording %s started: %s", rec.id, path)
        return rec.to_dict()

    def _stop(self, result: Future | None = None) -> None:
        """Close the file, then add its footer in the background; ``result`` gets the recording."""
        rec = self._active
        if rec is None:
            raise LookupError("no recording is running")
        self._active = None
        stream, rec.writer = rec.writer.stream, None
        rec.stopped_at = time.time()
        log.info("recording %s stopped: %d frames, %s", rec.id, rec.frames, rec.path)
        if not close_stream(stream):
            rec.error = self.last_recording_error = "the file did not finish writing in time"
        else:
            try:
                size = rec.path.stat().st_size
            except OSError as exc:
                size, rec.error = None, f"the file is gone: {exc}"
            if size is not None and size > FINALIZE_MAX_BYTES:
                log.warning("recording %s: %.0f MB, too big to add a footer in memory; it is readable "
                            "as it is, or run 'rerun rrd optimize' on it", rec.id, size / 1e6)
            elif size is not None:
                rec.finalizer = _Finalizer(rec, result)
                return
        if result is not None:
            result.set_result(rec.to_dict())

    def _fail(self, rec: Recording, message: str, writable: bool = False) -> None:
        """Stop a recording that can no longer (``writable``: should no longer) write; the live
        stream carries on. The error is reported once the file is as complete as it will be."""
        log.error("recording %s stopped: %s", rec.id, message)
        self._active = None
        stream, rec.writer = rec.writer.stream, None
        rec.stopped_at = time.time()
        if writable:  # what is still batched fits in the space kept free: write it out
            close_stream(stream)
        else:  # a sink that failed to write may never finish closing: abandon it in a daemon thread
            threading.Thread(target=stream.disconnect, name="rerun-abandon", daemon=True).start()
        rec.error = self.last_recording_error = message

    def _log_params(self, state: ParamsState) -> None:
        entry = params_entry(state)
        self._live.notify(("params", entry))
        if self._active is not None:
            self._active.writer.stream.log("params", entry)


def params_entry(state: ParamsState) -> rr.TextLog:
    """One line in the params log: the version, who changed it and what."""
    changes = ", ".join(f"{k}={v!r}" for k, v in state.changed.items()) or "no change"
    return rr.TextLog(f"v{state.version} from {state.source}: {changes}", level="INFO")


def close_stream(stream: rr.RecordingStream, timeout_s: float = 5.0) -> bool:
    """Flush and close a file stream (writing its footer) without hanging on a broken disk."""
    closer = threading.Thread(target=stream.disconnect, name="rerun-close", daemon=True)
    closer.start()
    closer.join(timeout_s)
    return not closer.is_alive()
