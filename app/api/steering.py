"""GET /api/steering: the newest result, for the vehicle controller."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response

from cabletrack.app.api.deps import get_service
from cabletrack.app.api.models import SteeringResponse
from cabletrack.app.service import Service

router = APIRouter(tags=["steering"])


@router.get("/steering", response_model=SteeringResponse, summary="Latest steering, with its age")
def get_steering(service: Service = Depends(get_service)) -> Response:
    """The latest frame's detection, pre-serialized by the worker, plus ``age_ms`` and ``stale``.

    The frame's own detection is in the detection fields (also as ``raw_steering_*``); the
    tracker's smoothed line is in ``tracked_*``, with its ``state`` and ``confidence``.
    Ignore the steering when ``stale`` is true (no fresh frame) or ``state`` is not
    ``tracking`` (``reliable`` is the single frame's own verdict). At any orientation the
    line is ``angle_deg`` and ``cross_track_px`` (``tracked_angle_deg``,
    ``tracked_cross_track_px``); ``steering_x_px`` and ``steering_offset`` (and their
    ``tracked_`` twins) are null where the line does not cross the middle row inside the
    frame, e.g. a pipe seen side-on.
    """
    # A ready-made body skips model validation: this is the hot path of a 100 Hz poller.
    return Response(service.pipeline.steering.json(), media_type="application/json")
