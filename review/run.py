"""``cabletrack review VIDEO... --out DIR``: batch reports of recorded survey videos.

Every video runs through the live service's detector and tracker
(:class:`~cabletrack.detector.sequence.SequenceAnalyser`) with the same params, as fast as
the machine allows. A long video is split into chunks (``--chunk-s``) that run in parallel,
each warmed up on the frames before it (``review/chunks.py``). For each video ``DIR`` gets:

* ``<name>.parquet``: one row per decoded frame (``review/rows.py``);
* ``<name>.rrd``: a Rerun recording with the live view's entities and blueprint, every
  ``--rrd-every``-th frame (default every frame up to ``LONG_VIDEO_S``, then about 10 a second);
* ``<name>.json``: frames, duration, the tracked fraction and each loss, or the video's error;

and ``DIR/report.html`` covers them all (``review/report.py``). A video that fails (not a video,
truncated to nothing, unreadable) is reported and the others finish; the exit status is then 1.
``--resume`` skips the videos whose outputs a previous run with the same params completed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
import uuid
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from cabletrack.detector import DetectorParams
from cabletrack.detector.__main__ import params_from_args
from cabletrack.detector.params import FIELD_NAMES, PRESETS

from . import storage
from .chunks import Chunk, plan_chunks, splice_ok
from .pools import LocalPool, RayPool
from .report import write_report
from .rows import params_version, to_table
from .survey import summarise_survey
from .task import DEFAULT_FPS, ChunkResult, ChunkTask, review_chunk

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".ts", ".webm")
LONG_VIDEO_S = 300.0      # longer videos log about RRD_LONG_FPS frames a second to their .rrd by default
RRD_LONG_FPS = 10.0
DEFAULT_CHUNK_S = 60.0
DEFAULT_WARMUP_S = 5.0


@dataclass
class VideoJob:
    """One video of the batch and what has come back for it."""

    name: str
    video: str
    chunks: list[Chunk] = field(default_factory=list)
    results: dict[int, ChunkResult] = field(default_factory=dict)  # by chunk index, spliced or not
    spliced: set[int] = field(default_factory=set)  # chunks whose warm-up caught up with the one before
    error: str | None = None
    skipped: bool = False           # --resume found it complete
    summary: dict[str, Any] | None = None
    rrd_every: int = 1
    recording_id: str = ""
    start_unix_s: float = 0.0       # capture_time of frame 0 in the .rrd: the file's modification time
    retries: int = 0


@dataclass(frozen=True)
class ReviewOptions:
    out: str
    params: DetectorParams
    preset: str
    chunk_s: float | None = DEFAULT_CHUNK_S
    warmup_s: float = DEFAULT_WARMUP_S
    rrd_every: int | None = None    # None: the default rule; 0: no .rrd
    resume: bool = False


@dataclass(frozen=True)
class ProbeResult:
    fps: float
    frame_count: int | None
    mtime_unix_s: float | None
    error: str | None = None


def probe_video(video: str) -> ProbeResult:
    """A video's frame rate and announced frame count (a task, so it runs where the video is)."""
    import cv2
    if not storage.exists(video):
        return ProbeResult(DEFAULT_FPS, None, None, f"{video}: no such file")
    try:
        with storage.local_input(video) as local:
            cap = cv2.VideoCapture(local)
            try:
                if not cap.isOpened():
                    return ProbeResult(DEFAULT_FPS, None, None, f"{video}: not a video OpenCV can read")
                count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
                fps = cap.get(cv2.CAP_PROP_FPS) or DEFAULT_FPS
            finally:
                cap.release()
            mtime = None if storage.is_url(video) else os.stat(local).st_mtime
    except Exception as exc:
        return ProbeResult(DEFAULT_FPS, None, None, f"{video}: {type(exc).__name__}: {exc}")
    return ProbeResult(fps, count if count > 0 else None, mtime)


def output_names(videos: Sequence[str]) -> list[str]:
    """A file-safe, distinct output name per video: its file name's stem (``a.mp4``, ``a-2``...)."""
    names: list[str] = []
    for video in videos:
        stem = re.sub(r"[^A-Za-z0-9_-]", "_", Path(video.rstrip("/").rsplit("/", 1)[-1]).stem)[:60] or "video"
        name, n = stem, 1
        while name in names:
            n += 1
            name = f"{stem}-{n}"
        names.append(name)
    return names


def expand_inputs(inputs: Sequence[str]) -> list[str]:
    """Files and URLs as given; a local folder gives its video files, sorted."""
    out: list[str] = []
    for item in inputs:
        if not storage.is_url(item) and Path(item).is_dir():
            out.extend(str(p) for p in sorted(Path(item).iterdir()) if p.suffix.lower() in VIDEO_SUFFIXES)
        else:
            out.append(item)
    return out


def default_rrd_every(frame_count: int | None, fps: float) -> int:
    """Every frame for a video up to ``LONG_VIDEO_S``; about ``RRD_LONG_FPS`` frames a second beyond."""
    if frame_count is not None and frame_count / fps <= LONG_VIDEO_S:
        return 1
    return max(1, round(fps / RRD_LONG_FPS))


class Progress:
    """One status line on stderr: videos done, frames, frames per second and times real time."""

    def __init__(self, jobs: Sequence[VideoJob], stream=sys.stderr):
        self.jobs, self.stream, self.started = jobs, stream, time.perf_counter()
        self.frames, self.media_s = 0, 0.0
        self._tty = stream.isatty()

    def chunk_done(self, result: ChunkResult) -> None:
        self.frames += len(result.rows)
        self.media_s += len(result.rows) / result.fps
        self.show()

    def show(self, final: bool = False) -> None:
        wall = max(time.perf_counter() - self.started, 1e-9)
        done = sum(1 for j in self.jobs if j.summary is not None or j.error is not None or j.skipped)
        line = (f"review: {done}/{len(self.jobs)} videos · {self.frames} frames · {self.frames / wall:.0f} frames/s · "
                f"{self.media_s / wall:.1f}x real time")
        if self._tty:
            print("\r" + line, end="\n" if final else "", file=self.stream, flush=True)
        elif final or done:
            print(line, file=self.stream, flush=True)


class Reviewer:
    """Runs a batch on a pool: probes, chunk tasks, splices, outputs."""

    def __init__(self, videos: Sequence[str], options: ReviewOptions, pool: LocalPool | RayPool):
        self.options, self.pool = options, pool
        self.version = params_version(options.params)
        self.jobs = [VideoJob(name, video) for name, video in zip(output_names(videos), videos)]
        self.progress = Progress(self.jobs)

    def run(self) -> list[VideoJob]:
        storage.make_folder(self.options.out)
        pending: dict[Any, tuple[str, VideoJob, Any]] = {}
        for job in self.jobs:
            if self.options.resume and self._complete(job):
                job.skipped = True
                continue
            pending[self.pool.submit(probe_video, job.video)] = ("probe", job, None)
        while pending:
            for done in self.pool.next_done(pending):
                kind, job, _ = pending.pop(done.handle)
                if done.error is not None:
                    if job.error is None:
                        self._fail(job, f"{job.video}: its {kind} task failed in the worker: "
                                        f"{type(done.error).__name__}: {done.error}")
                elif kind == "probe":
                    self._planned(job, done.result, pending)
                else:
                    self._chunk_done(job, done.result, pending)
        self.progress.show(final=True)
        return self.jobs

    # --- steps --------------------------------------------------------------------------------
    def _planned(self, job: VideoJob, probe: ProbeResult, pending: dict) -> None:
        if probe.error is not None:
            self._fail(job, probe.error)
            return
        o = self.options
        job.chunks = plan_chunks(probe.frame_count, probe.fps, o.chunk_s, o.warmup_s)
        job.rrd_every = default_rrd_every(probe.frame_count, probe.fps) if o.rrd_every is None else o.rrd_every
        job.recording_id = str(uuid.uuid4())
        job.start_unix_s = probe.mtime_unix_s or time.time()
        for chunk in job.chunks:
            self._submit(job, chunk, pending)

    def _submit(self, job: VideoJob, chunk: Chunk, pending: dict) -> None:
        part = None if job.rrd_every == 0 else storage.join(self.options.out, f".{job.name}.part-{chunk.index:05d}.rrd")
        task = ChunkTask(job.video, chunk, self.options.params.to_dict(), part, max(job.rrd_every, 1),
                         job.recording_id, job.start_unix_s, decoder_threads=1 if self.pool.workers > 1 else 0)
        pending[self.pool.submit(review_chunk, task)] = ("chunk", job, chunk)

    def _chunk_done(self, job: VideoJob, result: ChunkResult, pending: dict) -> None:
        if job.error is not None:  # another chunk failed it: drop what this one wrote
            storage.remove(storage.join(self.options.out, f".{job.name}.part-{result.chunk.index:05d}.rrd"))
            return
        if result.error is not None:
            self._fail(job, result.error)
            return
        job.results[result.chunk.index] = result
        self.progress.chunk_done(result)
        # Splices are checked in order: a chunk against a predecessor that is itself right
        # (the first chunk, or one already spliced).
        for index in sorted(job.results):
            if index == 0 or index in job.spliced or index - 1 not in job.results \
                    or (index - 1 > 0 and index - 1 not in job.spliced):
                continue
            current, before = job.results[index], job.results[index - 1]
            previous = {r["frame"]: r for r in [*before.warmup_rows, *before.rows]}
            # A chunk after the video's real end (its header over-counted) reports nothing anyway.
            if before.reached_end or splice_ok(previous, current.warmup_rows, current.chunk):
                job.spliced.add(index)
            else:  # the warm-up did not catch up: run it again with twice the warm-up
                del job.results[index]
                job.retries += 1
                self.progress.frames -= len(current.rows)
                self.progress.media_s -= len(current.rows) / current.fps
                self._submit(job, current.chunk.widened(), pending)
        if len(job.results) == len(job.chunks) and len(job.spliced) == len(job.chunks) - 1:
            self._finish(job)

    def _finish(self, job: VideoJob) -> None:
        o = self.options
        results = [job.results[i] for i in sorted(job.results)]
        rows = [row for r in results for row in r.rows]  # chunks past a short video's end report none
        fps, header = results[0].fps, results[0].header_frames
        try:
            with storage.local_output(storage.join(o.out, f"{job.name}.parquet")) as local:
                pq.write_table(to_table(rows), local)
            rrd = self._merge_rrd(job) if job.rrd_every else None
        except Exception as exc:
            self._fail(job, f"cannot write its outputs to {o.out}: {type(exc).__name__}: {exc}")
            return
        survey = summarise_survey(np.array([r["time_s"] for r in rows]), np.array([r["state"] for r in rows]), fps)
        warnings = []
        if header is not None and len(rows) < header - 1:  # headers can over-count by one
            warnings.append(f"decoded {len(rows)} of the {header} frames its header announces: the file is "
                            "truncated or has unreadable frames; every decoded frame has its row")
        job.summary = {"name": job.name, "video": job.video, "complete": True, **survey.to_dict(),
                       "header_frames": header, "warnings": warnings, "parquet": f"{job.name}.parquet",
                       "rrd": rrd, "rrd_every": job.rrd_every or None, "chunks": len(results),
                       "chunk_retries": job.retries, "wall_s": sum(r.wall_s for r in results),
                       "params_version": self.version, "preset": o.preset, "params": o.params.to_dict(),
                       "source": _source_identity(job.video)}
        storage.write_bytes(storage.join(o.out, f"{job.name}.json"), json.dumps(job.summary, indent=1).encode())

    def _merge_rrd(self, job: VideoJob) -> str:
        """The video's ``.rrd`` from its chunks' parts (``rerun rrd merge``: they share a recording id)."""
        from cabletrack.app.rerun_web import rerun_executable
        out = self.options.out
        names = [storage.join(out, f".{job.name}.part-{k:05d}.rrd") for k in range(len(job.chunks))]
        with ExitStack() as stack:  # a local part is read where it is; a remote one is fetched
            local_parts = [stack.enter_context(storage.local_input(name)) for name in names]
            with storage.local_output(storage.join(out, f"{job.name}.rrd")) as target:
                if len(local_parts) == 1:
                    os.replace(local_parts[0], target)
                else:
                    done = subprocess.run([rerun_executable(), "rrd", "merge", *local_parts, "-o", target],
                                          capture_output=True, text=True, timeout=3600)
                    if done.returncode != 0:
                        raise RuntimeError(f"rerun rrd merge failed: {done.stderr[-400:]}")
        for name in names:
            storage.remove(name)
        return f"{job.name}.rrd"

    def _fail(self, job: VideoJob, message: str) -> None:
        job.error = message
        job.summary = None
        for chunk in job.chunks:  # parts its finished chunks wrote; the others are still to come
            storage.remove(storage.join(self.options.out, f".{job.name}.part-{chunk.index:05d}.rrd"))
        record = {"name": job.name, "video": job.video, "complete": False, "error": message,
                  "params_version": self.version}
        try:
            storage.write_bytes(storage.join(self.options.out, f"{job.name}.json"), json.dumps(record, indent=1).encode())
        except Exception:
            pass  # the error is still reported on the console and in the exit status
        self.progress.show()

    def _complete(self, job: VideoJob) -> bool:
        """Whether a previous run left this video's outputs complete, with these params, for this file."""
        try:
            summary = json.loads(storage.read_bytes(storage.join(self.options.out, f"{job.name}.json")))
        except Exception:
            return False
        if not (summary.get("complete") and summary.get("params_version") == self.version
                and summary.get("source") == _source_identity(job.video)
                and storage.exists(storage.join(self.options.out, summary["parquet"]))):
            return False
        job.summary = summary
        return True


def _source_identity(video: str) -> dict[str, Any]:
    """What tells a video file from another at the same place: its size and modification time."""
    if storage.is_url(video):
        return {"location": video}
    stat = os.stat(video)
    return {"location": os.path.abspath(video), "size_bytes": stat.st_size, "mtime_unix_s": stat.st_mtime}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cabletrack review", description=(
        "Review recorded survey videos as fast as the machine allows, with the live service's detector, "
        "tracker and params: a Parquet table, a Rerun recording and a JSON summary per video, and "
        "report.html over them all. Exit status 1 when any video failed, 2 for bad arguments."))
    parser.add_argument("videos", nargs="+", metavar="VIDEO",
                        help="video files, folders of them, or fsspec URLs (s3://..., with the 'cluster' extra)")
    parser.add_argument("--out", required=True, help="output folder or fsspec URL; "
                        "<data-dir>/reviews/NAME makes the live app list it")
    parser.add_argument("--preset", choices=PRESETS, default="default", help="params to start from (default: default)")
    parser.add_argument("--preset-file", type=Path, metavar="FILE.json", help="params saved by the server")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help=f"one parameter (repeatable, applied last). Names: {', '.join(FIELD_NAMES)}")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="parallel tasks (default: the core count)")
    parser.add_argument("--chunk-s", type=float, default=DEFAULT_CHUNK_S,
                        help=f"split videos into chunks of this many media seconds (default {DEFAULT_CHUNK_S:.0f}; "
                             "0: never split)")
    parser.add_argument("--warmup-s", type=float, default=DEFAULT_WARMUP_S,
                        help=f"media seconds each chunk decodes first to warm the tracker up (default {DEFAULT_WARMUP_S:.0f})")
    parser.add_argument("--rrd-every", type=int, metavar="N",
                        help=f"log every Nth frame to the .rrd; 0: no .rrd (default 1 up to {LONG_VIDEO_S:.0f} s "
                             f"of video, then about {RRD_LONG_FPS:.0f} frames a second)")
    parser.add_argument("--ray", metavar="ADDRESS",
                        help="run the tasks on Ray: auto starts a local Ray, HOST:PORT or ray://HOST:10001 joins "
                             "a cluster (the 'cluster' extra)")
    parser.add_argument("--resume", action="store_true",
                        help="skip the videos a previous run with the same params completed")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        params = params_from_args(args.preset, args.preset_file, args.param)
    except ValueError as exc:
        parser.exit(2, f"cabletrack review: {exc}\n")
    if args.workers < 1:
        parser.exit(2, "cabletrack review: --workers must be at least 1\n")
    if args.chunk_s < 0 or args.warmup_s < 0 or (args.rrd_every is not None and args.rrd_every < 0):
        parser.exit(2, "cabletrack review: --chunk-s, --warmup-s and --rrd-every cannot be negative\n")
    videos = expand_inputs(args.videos)
    if not videos:
        parser.exit(2, "cabletrack review: no video files in the inputs\n")
    options = ReviewOptions(args.out, params, args.preset, args.chunk_s or None, args.warmup_s, args.rrd_every,
                            args.resume)
    try:
        pool = RayPool(args.ray, args.workers) if args.ray else LocalPool(args.workers)
    except RuntimeError as exc:
        parser.exit(2, f"cabletrack review: {exc}\n")
    try:
        storage.make_folder(args.out)
        jobs = Reviewer(videos, options, pool).run()
        write_report(args.out, jobs)
    except OSError as exc:
        parser.exit(2, f"cabletrack review: cannot write to --out {args.out}: {exc}\n")
    finally:
        pool.close()
    problems = 0
    for job in jobs:
        if job.error is not None:
            problems += 1
            print(f"FAILED {job.name}: {job.error}", file=sys.stderr)
            continue
        s = job.summary
        tracked = "n/a" if s["tracked_fraction"] is None else f"{s['tracked_fraction']:.3f}"
        print(f"{job.name}: {s['frames']} frames, {s['duration_s']:.1f} s, tracked {tracked}, "
              f"{len(s['losses'])} losses{' (resumed: done before)' if job.skipped else ''}")
        for warning in s.get("warnings", []):  # a truncated file: its decoded frames are kept
            problems += 1
            print(f"TRUNCATED {job.name}: {warning}", file=sys.stderr)
    print(f"report: {storage.join(args.out, 'report.html')}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
