"""Splitting one long video into chunks that review in parallel, and joining them back.

A chunk reports the frames ``start <= frame < end``, but decodes from ``warmup_start``: the
tracker's state at a chunk's first frame depends on the frames before it, and after a few
seconds of the same frames a track started cold has caught up with the one that ran all along
(its Kalman filters forget their start: on the bundled clips the reported figures of the two
differ by 1e-5 px after 1 s and 1e-13 px after 5 s). :func:`splice_ok` checks that at each
boundary, on the last frames of the warm-up, against the previous chunk's own rows; a chunk
that fails it is run again with twice the warm-up, and at worst from frame 0, which is the
sequential run itself. So a chunked table equals the sequential one: discrete fields exactly,
floats within ``SPLICE_TOLERANCE``.

Pure: numbers in, dataclasses out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from .rows import rows_agree

SPLICE_TOLERANCE = 1e-6
"""Largest difference of a float field (px, degrees, ratios) at a boundary, between a chunk's
warm-up and the previous chunk."""

SPLICE_CHECK_FRAMES = 10
"""The warm-up's last frames that must agree with the previous chunk."""


@dataclass(frozen=True)
class Chunk:
    """A part of a video.

    Attributes
    ----------
    index : int
        Its place in the video, from 0.
    start : int
        First frame it reports.
    end : int or None
        First frame it does not report; None: to the end of the video.
    warmup_start : int
        First frame it decodes (``<= start``); the frames before ``start`` only warm the tracker up.
    """

    index: int
    start: int
    end: int | None
    warmup_start: int

    def widened(self) -> "Chunk":
        """The chunk with twice the warm-up (at least a frame more), down to frame 0."""
        warmup = max(1, 2 * (self.start - self.warmup_start))
        return replace(self, warmup_start=max(0, self.start - warmup))


def plan_chunks(frame_count: int | None, fps: float, chunk_s: float | None, warmup_s: float) -> list[Chunk]:
    """The chunks of a video.

    Parameters
    ----------
    frame_count : int or None
        Frames the video's header announces; None when it does not say (one chunk then).
    fps : float
        Its frame rate.
    chunk_s : float or None
        Media seconds per chunk; None: the whole video in one chunk.
    warmup_s : float
        Media seconds decoded before each chunk's first frame (>= 0).

    Returns
    -------
    list of Chunk
        In order; the last one runs to the end of the video, whatever its header said.
    """
    if chunk_s is None or not frame_count or frame_count <= 0:
        return [Chunk(0, 0, None, 0)]
    per_chunk = max(1, round(chunk_s * fps))
    warmup = max(0, round(warmup_s * fps))
    n = max(1, math.ceil(frame_count / per_chunk))
    return [Chunk(k, k * per_chunk, None if k == n - 1 else (k + 1) * per_chunk, max(0, k * per_chunk - warmup))
            for k in range(n)]


def splice_ok(previous_rows: Mapping[int, dict[str, Any]], warmup_rows: Sequence[dict[str, Any]],
              chunk: Chunk) -> bool:
    """Whether a chunk's warm-up caught up with the previous chunk.

    Parameters
    ----------
    previous_rows : the previous chunk's rows by frame.
    warmup_rows : this chunk's rows before its ``start``, in order.
    chunk : this chunk.

    Returns
    -------
    bool
        True when the chunk decodes from frame 0 (nothing to catch up with), or when its last
        ``SPLICE_CHECK_FRAMES`` warm-up rows (all of them, if fewer) each agree with the previous
        chunk's row of the same frame within ``SPLICE_TOLERANCE``.
    """
    if chunk.warmup_start == 0:
        return True
    checked = warmup_rows[-SPLICE_CHECK_FRAMES:]
    return bool(checked) and all(
        r["frame"] in previous_rows and rows_agree(r, previous_rows[r["frame"]], SPLICE_TOLERANCE) for r in checked)
