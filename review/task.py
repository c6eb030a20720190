"""One review task: decode a chunk of a video, detect and track every frame, and return its rows.

A task is a plain function of a :class:`ChunkTask`, so the same one runs in this process, in a
process pool and as a Ray task. It reads its video from a path or an fsspec URL and writes its
part of the video's ``.rrd`` (when asked) itself; everything else comes back in the
:class:`ChunkResult`. A video that cannot be reviewed gives a result with ``error`` set, never
an exception, so the other videos of a batch go on.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

import cv2

from cabletrack.detector import DetectorParams, as_gray
from cabletrack.detector.sequence import FrameAnalysis, SequenceAnalyser

from . import storage
from .chunks import Chunk
from .rows import frame_row, params_version

RRD_JPEG_QUALITY = 80
DEFAULT_FPS = 30.0  # a video whose header gives no frame rate plays at this, as in the live service


@dataclass(frozen=True)
class ChunkTask:
    """What one task reviews.

    Attributes
    ----------
    video : str
        Path or fsspec URL of the video.
    chunk : Chunk
    params : dict
        ``DetectorParams.to_dict()`` of the params to run.
    rrd_part : str or None
        Where to write this chunk's part of the recording (path or URL); None: no recording.
    rrd_every : int
        Log one frame in this many to the recording (>= 1).
    recording_id : str
        The video's Rerun recording id, shared by its parts.
    start_unix_s : float
        Wall-clock time given to frame 0 on the recording's ``capture_time`` timeline, unix s.
    decoder_threads : int
        Threads of the video decoder; 0: OpenCV's choice (one per core). Tasks that run side by
        side take one each: a 1080p frame then costs 5.8 ms of CPU to decode instead of 7.0.
    """

    video: str
    chunk: Chunk
    params: dict[str, Any]
    rrd_part: str | None = None
    rrd_every: int = 1
    recording_id: str = ""
    start_unix_s: float = 0.0
    decoder_threads: int = 0


@dataclass(frozen=True)
class ChunkResult:
    """What one task found.

    Attributes
    ----------
    chunk : Chunk
        The chunk as run (its warm-up may have been widened).
    rows : list of dict
        One row (``rows.SCHEMA``) per frame the chunk reports, in order.
    warmup_rows : list of dict
        The rows of the warm-up frames, to check the splice with the previous chunk.
    fps : float
    header_frames : int or None
        Frames the video's header announces.
    reached_end : bool
        The decoder ran out of frames inside this chunk (the video's end, or where it is cut off).
    wall_s : float
        Time the task took, s.
    error : str or None
        Why the video could not be reviewed; None when it could.
    """

    chunk: Chunk
    rows: list[dict[str, Any]] = field(default_factory=list)
    warmup_rows: list[dict[str, Any]] = field(default_factory=list)
    fps: float = DEFAULT_FPS
    header_frames: int | None = None
    reached_end: bool = False
    wall_s: float = 0.0
    error: str | None = None


def review_chunk(task: ChunkTask) -> ChunkResult:
    """Run one task (see the module docstring)."""
    started = time.perf_counter()
    if not storage.exists(task.video):
        return ChunkResult(task.chunk, error=f"{task.video}: no such file")
    try:
        with storage.local_input(task.video) as local:
            result = _review_local(task, local)
    except Exception as exc:  # a broken file must not take the batch down: it is this video's error
        return ChunkResult(task.chunk, error=f"{task.video}: {type(exc).__name__}: {exc}")
    return ChunkResult(**{**result.__dict__, "wall_s": time.perf_counter() - started})


def _review_local(task: ChunkTask, path: str) -> ChunkResult:
    cap = cv2.VideoCapture(path, cv2.CAP_ANY, [cv2.CAP_PROP_N_THREADS, task.decoder_threads]) \
        if task.decoder_threads else cv2.VideoCapture(path)
    if not cap.isOpened():
        return ChunkResult(task.chunk, error=f"{task.video}: not a video OpenCV can read")
    try:
        fps = cap.get(cv2.CAP_PROP_FPS) or DEFAULT_FPS
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        header_frames = count if count > 0 else None
        chunk = task.chunk
        if chunk.warmup_start > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, chunk.warmup_start)
        params = DetectorParams.from_dict(task.params)
        version = params_version(params)
        analyser = SequenceAnalyser(params)
        rows: list[dict[str, Any]] = []
        warmup: list[dict[str, Any]] = []
        position, reached_end = chunk.warmup_start, False
        with ExitStack() as stack:
            recorder = None
            if task.rrd_part is not None:
                recorder = _Recorder(stack.enter_context(storage.local_output(task.rrd_part)), task, fps)
                stack.callback(recorder.close)  # before the output lands; on failure nothing lands
            while chunk.end is None or position < chunk.end:
                ok, image = cap.read()
                if not ok:
                    reached_end = True
                    break
                gray = as_gray(image)
                time_s = position / fps
                analysis = analyser.analyse(gray, time_s)
                row = frame_row(position, time_s, analysis, version)
                if position < chunk.start:
                    warmup.append(row)
                else:
                    rows.append(row)
                    if recorder is not None and position % task.rrd_every == 0:
                        recorder.log(position, time_s, gray, analysis, params)
                position += 1
        if position == 0:
            return ChunkResult(chunk, fps=fps, header_frames=header_frames, reached_end=True,
                               error=f"{task.video}: opens as a video but holds no frame OpenCV can decode")
        return ChunkResult(chunk, rows, warmup, fps, header_frames, reached_end)
    finally:
        cap.release()


class _Recorder:
    """This chunk's part of the video's recording, with the live service's entities and blueprint."""

    def __init__(self, local_path: str, task: ChunkTask, fps: float):
        import rerun as rr
        from cabletrack.app.sinks.rerun_sink import APPLICATION_ID, ColumnWriter, blueprint
        self._start_unix_s, self._fps = task.start_unix_s, fps
        self._stream = rr.RecordingStream(APPLICATION_ID, recording_id=task.recording_id)
        self._stream.set_sinks(rr.FileSink(local_path), default_blueprint=blueprint())
        self._writer = ColumnWriter(self._stream)

    def log(self, position: int, time_s: float, gray, analysis: FrameAnalysis, params: DetectorParams) -> None:
        from cabletrack.app.results import FrameResult
        from cabletrack.app.sinks.rerun_sink import frame_log
        captured_at = self._start_unix_s + time_s
        result = FrameResult(position, position, captured_at, captured_at, time_s, self._fps, gray,
                             analysis.detection, params, 0, None, {}, {}, analysis.track)
        self._writer.log_frame(frame_log(result, self._fps, RRD_JPEG_QUALITY))

    def close(self) -> None:
        from cabletrack.app.sinks.rerun_sink import close_stream
        self._writer.flush()
        if not close_stream(self._stream, timeout_s=60.0):
            raise RuntimeError("the recording did not finish writing within 60 s")
