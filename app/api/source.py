"""The frame source: what plays, its state, and pause / resume / step / seek."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, status

from app.api.deps import field_errors_response, get_service, require_token
from app.api.models import SourceControl, SourceRequest, SourceStatus
from app.service import Service
from app.sources import SourceNotFound, resolve

router = APIRouter(tags=["source"])


@router.get("/source", response_model=SourceStatus)
def get_source(service: Service = Depends(get_service)):
    """State is one of idle, opening, playing, paused, reconnecting, ended, error (see ``message``)."""
    return service.pipeline.status()


@router.put("/source", response_model=SourceStatus, dependencies=[Depends(require_token)],
            responses={404: {"description": "Nothing by that name"}})
def put_source(body: SourceRequest, service: Service = Depends(get_service)):
    """Switch to another source. A source that exists but is broken answers 200 with state error."""
    try:
        spec = resolve(body.source)
    except SourceNotFound as exc:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(exc)) from None
    service.pipeline.switch(spec)
    return service.pipeline.status()


@router.post("/source/control", response_model=SourceStatus, dependencies=[Depends(require_token)],
             responses={409: {"description": "Not possible in the source's state or kind"}})
def control_source(body: SourceControl, service: Service = Depends(get_service)):
    try:
        service.pipeline.control(body.action, body.frame)
    except ValueError as exc:
        raise field_errors_response([("frame", str(exc))]) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return service.pipeline.status()
