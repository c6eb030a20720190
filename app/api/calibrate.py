"""POST /api/calibrate: params proposed from the target under a click, with a preview; applied by
PATCH /api/params with the proposal's ``changes``."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, status

from cabletrack.app.api.deps import field_errors_response, get_service
from cabletrack.app.api.models import CalibrateRequest, CalibrateResponse
from cabletrack.app.calibration import CalibrationError
from cabletrack.app.service import Service

router = APIRouter(tags=["calibrate"])
_STATUS = {"no_frame": status.HTTP_409_CONFLICT, "bad_click": status.HTTP_422_UNPROCESSABLE_CONTENT,
           "no_target": status.HTTP_422_UNPROCESSABLE_CONTENT}


@router.post("/calibrate", response_model=CalibrateResponse,
             responses={409: {"description": "No frame yet"},
                        422: {"description": "The click lies outside the frame, no target lies under it, or the "
                                             "proposal cannot run on this source (one entry per field)"}})
def calibrate(body: CalibrateRequest, service: Service = Depends(get_service)):
    """Measure the target under ``(x, y)`` of the newest live frame (input px) and propose its
    polarity, width limits, contrast and angle band, with a preview detection on the same
    frame. Nothing is applied: to confirm, send ``changes`` to ``PATCH /api/params``."""
    try:
        return service.calibrate(body.x, body.y)
    except CalibrationError as exc:
        if exc.errors:
            raise field_errors_response(exc.errors, "proposal") from None
        raise HTTPException(_STATUS[exc.kind], str(exc)) from None
