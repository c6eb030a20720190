"""Scoring of one simulated run from its per-frame records (pure).

What counts
-----------
* Progress is the arc length ``s_m`` of the cable point nearest the vehicle. Only
  forward progress counts towards ``followed_fraction``: a frame-to-frame step
  ``max(0, s[i+1] - s[i])`` is *followed* when frame ``i`` had the cable in view and
  the service tracking it, and the fraction is followed over the forward progress
  made over unburied cable: nobody sees a buried cable, so a buried stretch cannot
  count against the run (what the vehicle does there is scored by the losses). For a
  run that only moves forward over visible cable, the denominator is ``path_length_m``.
* Cross-track error is taken over frames whose nearest cable point is not buried:
  where the cable exists under the vehicle. A buried stretch is excluded because the
  vehicle cannot see the cable there, and what it does (hold its course) is scored
  by the losses instead. Frames where the vehicle strayed from a visible cable do
  count, which is the point.
* A loss is a run of consecutive untracked frames lasting more than 0.5 s, from its
  first frame to the next tracked frame (or to the last record, for a run that does
  not end). Untracked frames at the start count like any other (acquisition).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cabletrack.detector.stats import gaps

from .vehicle import Pose

LOSS_MIN_S = 0.5
"""An untracked run must last longer than this to be a loss, s."""


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a run.

    Attributes
    ----------
    time_s : float
        Simulation time, s.
    pose : Pose
        The vehicle's pose.
    s_m : float
        Arc length of the cable point nearest the vehicle, m.
    lateral_offset_m : float
        Signed distance from the vehicle to that point, m (``CableView.lateral_offset_m``).
    in_view : bool
        Visible cable was in the camera's footprint (``CableView.visible``).
    tracked : bool
        The service reported the cable tracked (reliable) in this frame.
    buried : bool
        The cable is buried at ``s_m`` (``CableView.buried``).
    """

    time_s: float
    pose: Pose
    s_m: float
    lateral_offset_m: float
    in_view: bool
    tracked: bool
    buried: bool = False


@dataclass(frozen=True)
class FreezeOutcome:
    """What the vehicle was told while its camera hung.

    Attributes
    ----------
    start_s : float
        Simulation time of the last frame before the freeze, s.
    duration_s : float
        How long no frame came, s.
    neutral_after_s : float or None
        Real time from the last frame's capture to the first neutral MANUAL_CONTROL (no
        surge, sway or yaw) the vehicle received, s; None when none came during the freeze.
    travelled_m : float
        How far the vehicle moved while the camera hung, m.
    """

    start_s: float
    duration_s: float
    neutral_after_s: float | None
    travelled_m: float


@dataclass(frozen=True)
class RunSummary:
    """The figures of one run (see the module docstring for what counts).

    Attributes
    ----------
    frames : int
    duration_s : float
        Last record's time minus the first's, s.
    path_length_m : float
        Cable travelled along: ``s_m`` of the last record minus the first's, m.
    followed_fraction : float or None
        Share of the forward progress over unburied cable made with the cable in view
        and tracked, 0..1; None without such progress.
    cross_track_rms_m, cross_track_max_m : float or None
        RMS and largest ``|lateral_offset_m|`` over frames over unburied cable, m;
        None without such frames.
    losses : int
        Untracked runs longer than ``LOSS_MIN_S``.
    longest_loss_s : float
        The longest of them, s (0 without losses).
    reacquired : int
        Losses that ended with the cable tracked again.
    """

    frames: int
    duration_s: float
    path_length_m: float
    followed_fraction: float | None
    cross_track_rms_m: float | None
    cross_track_max_m: float | None
    losses: int
    longest_loss_s: float
    reacquired: int

    def to_dict(self) -> dict:
        """The summary as a JSON-safe dict (numbers as Python floats and ints, or None)."""
        return dataclasses.asdict(self)


def summarise(records: Sequence[FrameRecord]) -> RunSummary:
    """Score a run.

    Parameters
    ----------
    records : the frames in time order (at least one).

    Returns
    -------
    RunSummary
    """
    if not records:
        raise ValueError("a run needs at least one record")
    t = np.array([r.time_s for r in records], np.float64)
    s = np.array([r.s_m for r in records], np.float64)
    lateral = np.array([r.lateral_offset_m for r in records], np.float64)
    followed = np.array([r.in_view and r.tracked for r in records], bool)
    tracked = np.array([r.tracked for r in records], bool)
    over_cable = ~np.array([r.buried for r in records], bool)
    forward = np.maximum(np.diff(s), 0.0)
    total_forward = float(forward[over_cable[:-1]].sum())
    losses = [gap for gap in gaps(t, tracked) if gap.duration_s > LOSS_MIN_S]
    errors = np.abs(lateral[over_cable])
    return RunSummary(
        frames=len(records),
        duration_s=float(t[-1] - t[0]),
        path_length_m=float(s[-1] - s[0]),
        followed_fraction=float(forward[(followed & over_cable)[:-1]].sum() / total_forward) if total_forward > 0 else None,
        cross_track_rms_m=float(math.sqrt(np.mean(errors ** 2))) if errors.size else None,
        cross_track_max_m=float(errors.max()) if errors.size else None,
        losses=len(losses),
        longest_loss_s=max((gap.duration_s for gap in losses), default=0.0),
        reacquired=sum(1 for gap in losses if gap.ended),
    )
