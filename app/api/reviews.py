"""GET /api/reviews and the files of each: the ``cabletrack review`` runs in the data dir."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Path, status
from fastapi.responses import FileResponse

from cabletrack.app.api.deps import get_service
from cabletrack.app.api.models import ReviewList
from cabletrack.app.service import Service

router = APIRouter(tags=["reviews"])
MEDIA_TYPES = {".html": "text/html", ".json": "application/json", ".rrd": "application/octet-stream",
               ".parquet": "application/vnd.apache.parquet"}


@router.get("/reviews", response_model=ReviewList, summary="The review reports in the data dir")
def list_reviews(service: Service = Depends(get_service)):
    """Every ``<data-dir>/reviews/<run>`` with a report.html, newest first."""
    return {"folder": str(service.settings.reviews_dir), "reviews": service.reviews.runs()}


@router.get("/reviews/{run_id}/files/{name}", response_class=FileResponse, summary="A file of a review",
            responses={200: {"content": {"text/html": {}, "application/octet-stream": {}}}, 404: {}})
def review_file(run_id: str = Path(description="The review's folder name"),
                name: str = Path(description="report.html, or a video's .rrd, .parquet or .json"),
                service: Service = Depends(get_service)):
    path = service.reviews.file(run_id, name)
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"review {run_id!r} has no file {name!r} "
                            "(report.html, or a video's .rrd, .parquet or .json)")
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix])
