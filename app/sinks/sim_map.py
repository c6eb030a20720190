"""The top-down map of a simulated run for Rerun: the cable and the vehicle's track.

Entities under ``map/``, in world metres with north up (Rerun's 2D views put +y down, so
north is logged as -y): ``map/cable`` the cable (visible stretches in the truth colour,
buried ones dim), logged once per scenario; ``map/vehicle`` the vehicle each frame, green
while the service tracks the cable and red while it does not, so that the view's visible
time range (all frames up to the cursor) draws the whole track with its losses.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr

from cabletrack.app.sinks import palette
from cabletrack.sim.world import scenario

TRACKED = (60, 220, 60)
UNTRACKED = (255, 40, 40)
BURIED = (90, 90, 90)
CABLE_STEP_M = 0.25


def map_key(sim_truth: dict[str, Any]) -> tuple[str, int]:
    """What identifies the cable drawn: the scenario and its layout seed."""
    return sim_truth["scenario"], int(sim_truth["seed"])


def cable_strips(name: str, seed: int) -> rr.LineStrips2D:
    """The scenario's cable as strips, split where it goes under the sand."""
    points, buried = scenario(name, seed).polyline(CABLE_STEP_M)
    points = points * (1.0, -1.0)
    cuts = np.flatnonzero(np.diff(buried.astype(np.int8))) + 1
    strips, colors = [], []
    for start, stop in zip(np.r_[0, cuts], np.r_[cuts, len(points)]):
        strips.append(points[max(start - 1, 0):stop])  # each strip meets the next
        colors.append(BURIED if buried[start] else palette.TRUTH)
    return rr.LineStrips2D(strips, colors=colors, radii=0.03)


def vehicle_point(sim_truth: dict[str, Any], tracked: bool) -> rr.Points2D:
    return rr.Points2D([(sim_truth["x_m"], -sim_truth["y_m"])], colors=TRACKED if tracked else UNTRACKED, radii=0.06)
