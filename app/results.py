"""What the worker knows about one processed frame, and how it goes out as JSON.

:class:`FrameResult` is what every sink receives; its ``summary`` is the JSON-safe part
that /api/steering, the WebSocket and the UDP datagrams carry. Sinks import this module,
never the worker.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from cabletrack.detector import Detection, DetectorParams
from cabletrack.detector.track import TrackState

_DETECTION_KEYS = tuple(k for k in Detection.__dataclass_fields__ if k not in Detection._ARRAYS)


def json_default(value: Any) -> Any:
    """numpy scalars and arrays as plain JSON."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def dumps(value: Any) -> str:
    return json.dumps(value, default=json_default, separators=(",", ":"), allow_nan=False)


@dataclass(frozen=True, eq=False)
class FrameResult:
    """Everything known about one processed frame. Sinks must treat it as read-only."""

    frame_index: int            # counts processed frames over the whole run
    source_frame: int           # position within the source (jumps on seek and loop)
    captured_at: float          # unix s, when its read started (a live source's: when the read returned)
    captured_monotonic: float   # perf_counter s of the same moment, for latencies
    video_time_s: float | None
    source_fps: float
    gray: np.ndarray
    detection: Detection
    params: DetectorParams
    params_version: int
    truth: dict[str, Any] | None
    stage_ms: dict[str, float]  # decode, gray, detect, total (capture to steering available; app/pipeline.py)
    summary: dict[str, Any]     # JSON-safe: frame fields, the detection dict and the track fields
    track: TrackState | None = None

    @functools.cached_property
    def summary_json(self) -> str:
        """``summary`` serialised once, in the worker (the steering store asks first), for
        every reader of the frame."""
        return dumps(self.summary)


def empty_summary() -> dict[str, Any]:
    """The steering answer before any frame: nothing found, every position null."""
    out: dict[str, Any] = {"frame_index": None, "source_frame": None, "captured_at": None,
                           "video_time_s": None, "source_fps": None, "params_version": None}
    out.update({k: None for k in _DETECTION_KEYS})
    out.update(found=False, reliable=False)
    out.update(track_summary(None, None))
    return out


def track_summary(detection: Detection | None, track: TrackState | None) -> dict[str, Any]:
    """The tracking fields of a summary: ``state`` and ``confidence`` of the tracker, the
    frame's own detection as ``raw_*`` and the tracker's smoothed line as ``tracked_*``
    (its angle and cross-track offset at any orientation; its steering column and offset
    None where the line misses the middle row)."""
    return {
        "state": track.state if track else "searching",
        "confidence": track.confidence if track else 0.0,
        "raw_steering_x_px": detection.steering_x_px if detection else None,
        "raw_steering_offset": detection.steering_offset if detection else None,
        "tracked_steering_x_px": track.steering_x_px if track else None,
        "tracked_steering_offset": track.steering_offset if track else None,
        "tracked_angle_deg": track.angle_deg if track else None,
        "tracked_cross_track_px": track.cross_track_px if track else None,
    }
