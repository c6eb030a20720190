"""``.rrd`` recordings of the Rerun stream: start, stop, list and download."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends, HTTPException, Path, status
from fastapi.responses import FileResponse

from cabletrack.app.api.deps import field_errors_response, get_service, require_token
from cabletrack.app.api.models import RecordingInfo, RecordingList, RecordingRequest
from cabletrack.app.names import SAFE_NAME
from cabletrack.app.service import Service

router = APIRouter(tags=["recordings"])


@router.get("/recordings", response_model=RecordingList)
def list_recordings(service: Service = Depends(get_service)):
    rerun = service.rerun
    return {"active": rerun.active_recording, "last_error": rerun.last_recording_error,
            "recordings": rerun.recordings() + service.reviews.recordings()}


@router.post("/recordings", response_model=RecordingInfo, dependencies=[Depends(require_token)],
             responses={409: {"description": "Already recording (start) or not recording (stop)"},
                        507: {"description": "The file cannot be written"}})
def control_recording(body: RecordingRequest, service: Service = Depends(get_service)):
    """Start writing the stream to ``<data-dir>/recordings/<name>.rrd``, or stop. The file is
    flushed every second, so it stays readable even if the server is killed."""
    rerun = service.rerun
    try:
        if body.action == "stop":
            return rerun.stop_recording()
        name = body.name or time.strftime("rec-%Y%m%d-%H%M%S")
        if rerun.recording_path(name) is not None:
            raise HTTPException(status.HTTP_409_CONFLICT, f"recording {name!r} exists; pick another name")
        return rerun.start_recording(service.settings.recordings_dir / f"{name}.rrd")
    except (RuntimeError, LookupError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except OSError as exc:
        raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, str(exc)) from None


@router.get("/recordings/{recording_id}", response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}}}, 404: {}})
def download_recording(recording_id: str = Path(description="The recording's name"),
                       service: Service = Depends(get_service)):
    if not SAFE_NAME.match(recording_id):
        raise field_errors_response([("recording_id", "use 1-64 letters, digits, '_' or '-'")], "path")
    path = service.rerun.recording_path(recording_id) or service.reviews.recording_path(recording_id)
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no recording {recording_id!r}")
    return FileResponse(path, media_type="application/octet-stream", filename=f"{recording_id}.rrd")
