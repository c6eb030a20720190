"""Health, metrics and the URLs of the viewers."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends

from cabletrack.app.api.deps import get_service
from cabletrack.app.api.models import Health, Metrics, RerunInfo, UiUrls
from cabletrack.app.service import Service

router = APIRouter(tags=["system"])


@router.get("/health", response_model=Health)
def health(service: Service = Depends(get_service)):
    """The server answers; the source may still be in error (see ``source_state``)."""
    return {"status": "ok" if service.pipeline.alive else "degraded", "source_state": service.pipeline.state,
            "uptime_s": time.time() - service.started_at, "frames": service.pipeline.metrics()["frames"]}


@router.get("/metrics", response_model=Metrics)
def metrics(service: Service = Depends(get_service)):
    """Throughput, latencies and, per sink, how many frames it delivered and dropped."""
    return service.metrics()


@router.get("/ui", response_model=UiUrls)
def ui(service: Service = Depends(get_service)):
    """The URLs as actually bound, and the staleness limit the page shares with the server."""
    return service.urls()


@router.get("/rerun", response_model=RerunInfo)
def rerun_info(service: Service = Depends(get_service)):
    rerun = service.rerun
    return {"grpc_url": rerun.grpc_url, "web_viewer_url": service.rerun_web_url,
            "web_viewer_ready": service.web_assets.ready, "web_viewer_error": service.web_assets.error,
            "memory_limit": rerun.memory_limit, "recording_id": rerun.recording_id,
            "active_recording": rerun.active_recording}
