"""GET /api/guidance: the motion command the controller gives for the newest steering."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from cabletrack.app.api.deps import get_service
from cabletrack.app.api.models import GuidanceStatus
from cabletrack.app.service import Service

router = APIRouter(tags=["guidance"])


@router.get("/guidance", response_model=GuidanceStatus, summary="The controller's newest command")
def get_guidance(service: Service = Depends(get_service)):
    """The command computed at ``rate_hz`` from the same steering ``/api/steering`` serves:
    surge, sway and yaw rate in -1..1 (ArduSub's MANUAL_CONTROL signs) and the mode that
    chose them. With ``--mavlink`` the same command goes to the vehicle; ``sent`` counts it."""
    return service.guidance_status()
