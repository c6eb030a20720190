"""One row per frame of a reviewed video: its fields, and the Parquet table they make.

The fields are those of the live service's steering answer (``/api/steering``) that a
survey reviewer reads, named as there, so a review and the live service speak alike:
``steering_x_px``, ``steering_offset``, ``angle_deg`` and ``cross_track_px`` are the frame's
own detection, ``tracked_*`` the tracker's smoothed line, and ``state`` and ``confidence``
the tracker's verdict (only ``tracking`` is a line to steer on).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any

import pyarrow as pa

from cabletrack.detector import DetectorParams
from cabletrack.detector.sequence import FrameAnalysis

SCHEMA = pa.schema([
    pa.field("frame", pa.int64(), nullable=False),        # position in the video, from 0
    pa.field("time_s", pa.float64(), nullable=False),     # media time, frame / fps
    pa.field("found", pa.bool_(), nullable=False),
    pa.field("reliable", pa.bool_(), nullable=False),
    pa.field("state", pa.string(), nullable=False),       # searching, tracking, coasting or lost
    pa.field("confidence", pa.float64(), nullable=False),
    pa.field("steering_x_px", pa.float64()),
    pa.field("steering_offset", pa.float64()),
    pa.field("angle_deg", pa.float64()),
    pa.field("cross_track_px", pa.float64()),
    pa.field("tracked_steering_x_px", pa.float64()),
    pa.field("tracked_steering_offset", pa.float64()),
    pa.field("tracked_angle_deg", pa.float64()),
    pa.field("tracked_cross_track_px", pa.float64()),
    pa.field("votes", pa.int64(), nullable=False),
    pa.field("total_points", pa.int64(), nullable=False),
    pa.field("polarity_used", pa.string(), nullable=False),
    pa.field("threshold", pa.float64(), nullable=False),
    pa.field("unreliable_reason", pa.string()),
    pa.field("params_version", pa.string(), nullable=False),
])
"""The Parquet schema of a review table: one row per decoded frame, in frame order."""

FIELDS: tuple[str, ...] = tuple(SCHEMA.names)
DISCRETE_FIELDS: tuple[str, ...] = tuple(f.name for f in SCHEMA if not pa.types.is_floating(f.type))


def params_version(params: DetectorParams) -> str:
    """A review's params version: ``sha256:`` and 12 hex digits of the params' JSON, so two
    tables made with the same params say so, whoever made them."""
    text = json.dumps(params.to_dict(), sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:12]


def frame_row(frame: int, time_s: float, analysis: FrameAnalysis, version: str) -> dict[str, Any]:
    """The row of one analysed frame.

    Parameters
    ----------
    frame : int
        Position in the video, from 0.
    time_s : float
        Media time, s.
    analysis : FrameAnalysis
    version : str
        From :func:`params_version`.
    """
    d, track = analysis.detection, analysis.track
    return {"frame": frame, "time_s": time_s, "found": bool(d.found), "reliable": bool(d.reliable),
            "state": track.state, "confidence": float(track.confidence),
            "steering_x_px": d.steering_x_px, "steering_offset": d.steering_offset,
            "angle_deg": d.angle_deg, "cross_track_px": d.cross_track_px,
            "tracked_steering_x_px": track.steering_x_px, "tracked_steering_offset": track.steering_offset,
            "tracked_angle_deg": track.angle_deg, "tracked_cross_track_px": track.cross_track_px,
            "votes": int(d.votes), "total_points": int(d.total_points), "polarity_used": d.polarity_used,
            "threshold": float(d.threshold), "unreliable_reason": d.unreliable_reason, "params_version": version}


def to_table(rows: Sequence[dict[str, Any]]) -> pa.Table:
    """The rows as a table with :data:`SCHEMA`."""
    return pa.Table.from_pylist(list(rows), schema=SCHEMA)


def rows_agree(a: dict[str, Any], b: dict[str, Any], tolerance: float) -> bool:
    """Whether two rows of the same frame agree: every discrete field equal, every float within
    ``tolerance`` (px, degrees or their ratios) or both None."""
    for name in FIELDS:
        x, y = a[name], b[name]
        if name in DISCRETE_FIELDS or x is None or y is None:
            if x != y:
                return False
        elif abs(x - y) > tolerance:
            return False
    return True
