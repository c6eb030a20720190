"""The frame source: what plays, its state, and pause / resume / step / seek."""

from __future__ import annotations

import secrets
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Request, status
from starlette.concurrency import run_in_threadpool

from cabletrack.app.api.deps import field_errors_response, get_service, require_token
from cabletrack.app.api.detect import check_image_header, read_upload
from cabletrack.app.api.models import SampleList, SampleSource, SourceControl, SourceRequest, SourceStatus
from cabletrack.app.limits import FrameTooLarge, check_pixels, file_frame_size, image_kind
from cabletrack.app.service import Service
from cabletrack.app.sources import SourceForbidden, SourceNotFound, SourceSpec, resolve
from cabletrack.detector import as_gray
from cabletrack.detector.synthetic import VIDEO_SCENARIOS

UPLOAD_VIDEO_BODY = {"content": {
    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
    "multipart/form-data": {"schema": {"type": "object", "properties": {
        "file": {"type": "string", "format": "binary"}}}}},
    "description": "A video OpenCV reads (MP4, AVI, MKV, MOV...) or one image, as the raw body "
                   "or as one multipart file field", "required": True}

router = APIRouter(tags=["source"])


@router.get("/source", response_model=SourceStatus)
def get_source(service: Service = Depends(get_service)):
    """State is one of idle, opening, playing, paused, reconnecting, ended, error (see ``message``)."""
    return service.pipeline.status()


@router.get("/source/samples", response_model=SampleList)
def list_samples(service: Service = Depends(get_service)):
    """The sample clips (with their per-frame truth) and the live generated scenarios."""
    samples = []
    for name in service.samples.names():
        info = service.samples.info(name)
        samples.append(SampleSource(source=name, description=info.get("description", ""),
                                    frames=len(info.get("frames", [])) or None, fps=info.get("fps", 30.0)))
    samples += [SampleSource(source=f"synthetic:{name}", description=text, frames=None, fps=30.0)
                for name, text in VIDEO_SCENARIOS.items()]
    return SampleList(samples=samples)


def _first_video_frame(path: Path, max_pixels: int) -> np.ndarray | None:
    """The first frame of a video file, or None when OpenCV reads none; 413 before decoding
    when OpenCV reports frames of more than ``max_pixels``."""
    size = file_frame_size(path)
    if size is not None:
        try:
            check_pixels(*size, max_pixels, "the video's frames")
        except FrameTooLarge as exc:
            raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, str(exc)) from None
    capture = cv2.VideoCapture(str(path))
    ok, frame = capture.read() if capture.isOpened() else (False, None)
    capture.release()
    return frame if ok else None


def _store_upload(data: bytes, uploads: Path, max_pixels: int) -> SourceSpec:
    """Write an upload under the data directory and check OpenCV can read a frame of it.

    An image becomes a one-image folder (played in a loop); anything else must be a video.
    Frames of more than ``max_pixels`` are refused (413) before they are decoded.
    """
    # A random suffix: two uploads in one second must not share (and so delete) a file.
    stamp = f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"
    if image_kind(data) is not None:
        # refused before anything is written or decoded; a damaged image is 415, as OpenCV cannot read it
        check_image_header(data, max_pixels, status.HTTP_415_UNSUPPORTED_MEDIA_TYPE)
        folder = uploads / f"image-{stamp}"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "frame.png"
        path.write_bytes(data)
        spec = SourceSpec("folder", str(folder), f"upload:{folder.name}")
    else:
        uploads.mkdir(parents=True, exist_ok=True)
        path = uploads / f"video-{stamp}.bin"
        path.write_bytes(data)
        spec = SourceSpec("file", str(path), f"upload:{path.name}")
    try:
        frame = cv2.imread(str(path)) if spec.kind == "folder" else _first_video_frame(path, max_pixels)
        if frame is None:
            raise HTTPException(status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
                                "not a video or image OpenCV can read: send an MP4, AVI, MKV or MOV "
                                "video, or a PNG, JPEG, BMP or TIFF image")
        try:
            as_gray(frame)  # the detector would fail on every frame (e.g. 1 px wide)
        except ValueError as exc:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"unusable frames: {exc}") from None
    except HTTPException:
        path.unlink(missing_ok=True)
        if spec.kind == "folder":
            path.parent.rmdir()
        raise
    return spec


def _play_upload(service: Service, data: bytes) -> dict[str, Any]:
    """Store the upload (as :func:`_store_upload`), switch to it and return the source status."""
    spec = _store_upload(data, service.settings.data_dir / "uploads", service.settings.max_image_pixels)
    service.pipeline.switch(spec)
    return service.pipeline.status()


@router.post("/source/upload", response_model=SourceStatus, dependencies=[Depends(require_token)],
             openapi_extra={"requestBody": UPLOAD_VIDEO_BODY},
             responses={413: {"description": "Larger than --max-video-upload-mb, or frames with more "
                                              "pixels than --max-image-pixels"},
                        415: {"description": "Not a video or image OpenCV reads"},
                        422: {"description": "Frames the detector cannot use (e.g. under 2x2 px)"}})
async def upload_source(request: Request, service: Service = Depends(get_service)):
    """Upload a video (or one image) and play it. It is kept in the data directory's uploads/."""
    limit = int(service.settings.max_video_upload_mb * 2**20)
    data = await read_upload(request, limit, "--max-video-upload-mb")
    # Writing, decoding and the switch (up to 3 s while the worker finishes a slow read and
    # the new source opens) block: the event loop that answers /api/steering must not wait.
    return await run_in_threadpool(_play_upload, service, data)


@router.put("/source", response_model=SourceStatus, dependencies=[Depends(require_token)],
            responses={403: {"description": "A path outside the data directory and sample_videos/, "
                                            "or a URL that is not a network stream"},
                       404: {"description": "Nothing by that name"}})
def put_source(body: SourceRequest, service: Service = Depends(get_service)):
    """Switch to another source. A source that exists but is broken answers 200 with state error.

    Files and folders must lie in the data directory or sample_videos/ (the command line's
    ``--source`` may name any path), and URLs must be network streams (rtsp, http, udp...)."""
    try:
        spec = resolve(body.source, allowed_dirs=service.settings.source_dirs, samples=service.samples)
    except SourceForbidden as exc:
        raise HTTPException(status.HTTP_403_FORBIDDEN, str(exc)) from None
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
