"""GET /api/sim and /api/sim/records: the simulated vehicle's run, when the source is ``sim:``."""

from __future__ import annotations

import math

from fastapi import APIRouter, Depends, HTTPException, Query, status

from cabletrack.app.api.deps import get_service
from cabletrack.app.api.models import SimMap, SimRecord, SimStatus
from cabletrack.app.service import Service
from cabletrack.app.sim_source import SimSource

router = APIRouter(tags=["simulator"])
MAP_STEP_M = 0.25


def _simulation(service: Service = Depends(get_service)) -> SimSource:
    try:
        return service.simulation()
    except LookupError as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None


@router.get("/sim", response_model=SimStatus, summary="The simulated vehicle now")
def get_sim(sim: SimSource = Depends(_simulation)):
    return sim.status()


@router.get("/sim/records", response_model=list[SimRecord], summary="The simulated frames so far")
def get_sim_records(sim: SimSource = Depends(_simulation),
                    since: int = Query(0, ge=0, description="First frame to return (a poller's next)")):
    """One record per frame the simulator rendered, in order: the vehicle's pose and where it
    was against the cable (the truth the run's figures come from)."""
    return [{"frame": i, "time_s": r.time_s, "x_m": r.pose.x_m, "y_m": r.pose.y_m,
             "heading_deg": math.degrees(r.pose.heading_rad), "s_m": r.s_m,
             "lateral_offset_m": r.lateral_offset_m, "in_view": r.in_view, "buried": r.buried}
            for i, r in enumerate(sim.records()[since:], start=since)]


@router.get("/sim/map", response_model=SimMap, summary="The cable of the simulated run, for a map")
def get_sim_map(sim: SimSource = Depends(_simulation)):
    points, buried = sim.scenario.polyline(MAP_STEP_M)
    return {"step_m": MAP_STEP_M, "points_m": points.tolist(), "buried": buried.tolist()}
