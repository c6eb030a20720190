"""What a survey reviewer asks of one video: where the cable was tracked, and where it was lost.

Pure: arrays in, dataclasses out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from cabletrack.detector.stats import gaps

LOSS_MIN_S = 0.5
"""An untracked stretch must last longer than this to be a loss, s (as in ``cabletrack sim``)."""


@dataclass(frozen=True)
class Loss:
    """A stretch of the video without a tracked line.

    Attributes
    ----------
    start_s : float
        Media time of its first untracked frame, s.
    end_s : float
        Media time of the next tracked frame, or the video's end, s.
    duration_s : float
    reacquired : bool
        Tracking came back before the video ended.
    """

    start_s: float
    end_s: float
    duration_s: float
    reacquired: bool


@dataclass(frozen=True)
class SurveySummary:
    """One video's figures.

    Attributes
    ----------
    frames : int
        Frames decoded (one table row each).
    duration_s : float
        Frames over the frame rate, s.
    fps : float
        The video's frame rate.
    tracked_fraction : float or None
        Share of frames whose state is ``tracking``; None without frames.
    losses : list of Loss
        Untracked stretches longer than ``LOSS_MIN_S``, in order.
    """

    frames: int
    duration_s: float
    fps: float
    tracked_fraction: float | None
    losses: list[Loss]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def summarise_survey(times_s: np.ndarray, states: np.ndarray, fps: float) -> SurveySummary:
    """Summarise a video from its rows' ``time_s`` and ``state``.

    Parameters
    ----------
    times_s : (N,) float array
        Media time of each frame, s, increasing.
    states : (N,) str array
        The tracker's state of each frame.
    fps : float
        Frames per second (> 0).
    """
    times_s = np.asarray(times_s, np.float64)
    n = len(times_s)
    if n == 0:
        return SurveySummary(0, 0.0, fps, None, [])
    tracked = np.asarray(states) == "tracking"
    # An untracked frame appended at the video's end: a loss that runs to the end lasts to the
    # end of its last frame, and one that ended with a tracked frame is unchanged.
    ends = np.append(times_s, times_s[-1] + 1.0 / fps)
    losses = [Loss(g.start_s, g.end_s, g.duration_s, g.ended)
              for g in gaps(ends, np.append(tracked, False)) if g.duration_s > LOSS_MIN_S]
    return SurveySummary(n, n / fps, fps, float(tracked.mean()), losses)
