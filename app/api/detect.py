"""POST /api/detect: run the detector on one uploaded image."""

from __future__ import annotations

import base64
import threading
from typing import Any

import cv2
import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Request, status
from starlette.concurrency import run_in_threadpool
from starlette.formparsers import MultiPartException

from cabletrack.app.api.deps import field_errors_response, get_service
from cabletrack.app.api.models import DetectResponse
from cabletrack.app.limits import FrameTooLarge, accumulator_errors, check_pixels, image_kind, image_size
from cabletrack.app.params_store import ParamsError, build_params
from cabletrack.app.service import Service
from cabletrack.app.sinks.drawing import annotate
from cabletrack.detector import Detector, DetectorParams, as_gray
from cabletrack.detector.params import FIELD_NAMES, field_specs

router = APIRouter(tags=["detect"])
_SPECS = {s["name"]: s for s in field_specs()}
_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}
_EXPECTED = {"int": "an integer", "float": "a number", "bool": "true or false"}
UPLOAD_BODY = {"content": {
    "image/png": {"schema": {"type": "string", "format": "binary"}},
    "image/jpeg": {"schema": {"type": "string", "format": "binary"}},
    "multipart/form-data": {"schema": {"type": "object", "properties": {
        "file": {"type": "string", "format": "binary"}}}}},
    "description": "A PNG, JPEG, BMP or TIFF image, as the raw body or as one multipart file field",
    "required": True}


class _DetectorCache:
    """One detector for uploads, rebuilt only when the params change; a lock serializes use
    because a Detector keeps buffers between calls."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._detector: Detector | None = None

    def detect(self, gray: np.ndarray, params: DetectorParams):
        with self._lock:
            if self._detector is None:
                self._detector = Detector(params)
            elif self._detector.params != params:
                self._detector.params = params
            return self._detector.detect(gray)


_detectors = _DetectorCache()


def parse_overrides(query: dict[str, str]) -> dict[str, Any]:
    """Query strings to typed params; raises ``ParamsError`` naming every bad one."""
    values, errors = {}, []
    for name, raw in query.items():
        spec = _SPECS.get(name)
        if spec is None:
            errors.append((name, f"unknown parameter; known: {', '.join(FIELD_NAMES)}"))
            continue
        text = raw.strip().lower()
        try:
            if spec["nullable"] and text in ("", "none", "null"):
                values[name] = None
            elif spec["type"] == "int":
                values[name] = int(text)
            elif spec["type"] == "float":
                values[name] = float(text)
            elif spec["type"] == "bool":
                if text not in _TRUE | _FALSE:
                    raise ValueError
                values[name] = text in _TRUE
            else:
                values[name] = raw
        except ValueError:
            errors.append((name, f"must be {_EXPECTED[spec['type']]}, got {raw!r}"))
    if errors:
        raise ParamsError(errors)
    return values


def check_image_header(data: bytes, max_pixels: int,
                       unreadable_status: int = status.HTTP_422_UNPROCESSABLE_CONTENT) -> str:
    """The image's kind, once its header shows it is within ``max_pixels``: 415 for data that
    is no PNG/JPEG/BMP/TIFF, ``unreadable_status`` when the size cannot be read (an image
    whose size is unknown is not decoded), 413 when it is too large."""
    kind = image_kind(data)
    if kind is None:
        raise HTTPException(status.HTTP_415_UNSUPPORTED_MEDIA_TYPE,
                            "not an image this endpoint reads: send a PNG, JPEG, BMP or TIFF file"
                            + (" (the body is empty)" if not data else ""))
    size = image_size(data)
    if size is None:
        raise HTTPException(unreadable_status,
                            f"the {kind} header is truncated or corrupt: its width and height cannot be read")
    try:
        check_pixels(*size, max_pixels, f"the {kind} image")
    except FrameTooLarge as exc:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, str(exc)) from None
    return kind


def decode_image(data: bytes, max_pixels: int) -> np.ndarray:
    """Gray uint8 frame from PNG/JPEG/BMP/TIFF bytes, refused before decoding as
    :func:`check_image_header` says; 422 if it is damaged."""
    kind = check_image_header(data, max_pixels)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            f"the {kind} image could not be decoded: it is truncated or corrupt")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype.kind == "f" and image.size and float(np.nanmax(image)) <= 1.0:
        image = np.nan_to_num(image) * 255.0
    try:
        return as_gray(image)
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"unusable {kind} image: {exc}") from None


async def read_upload(request: Request, limit_bytes: int, limit_flag: str = "--max-upload-mb") -> bytes:
    too_large = HTTPException(status.HTTP_413_CONTENT_TOO_LARGE,
                              f"the upload exceeds the {limit_bytes / 2**20:.0f} MiB limit ({limit_flag})")
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit_bytes:
        raise too_large
    if request.headers.get("content-type", "").startswith("multipart/form-data"):
        try:
            form = await request.form(max_files=1, max_fields=16, max_part_size=limit_bytes)
        except MultiPartException as exc:
            if "size" in str(exc).lower():
                raise too_large from None
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, f"bad multipart body: {exc}") from None
        files = [v for v in form.values() if hasattr(v, "read")]
        if not files:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                                "the multipart body has no file field: send the image as a file")
        data = await files[0].read()
        await form.close()
        if len(data) > limit_bytes:
            raise too_large
        return data
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit_bytes:
            raise too_large
        chunks.append(chunk)
    return b"".join(chunks)


@router.post("/detect", response_model=DetectResponse, openapi_extra={"requestBody": UPLOAD_BODY},
             responses={413: {"description": "Larger than --max-upload-mb, or more pixels than --max-image-pixels"},
                        415: {"description": "Not a PNG, JPEG, BMP or TIFF"},
                        422: {"description": "Damaged image, or bad query overrides (one entry per field, "
                                               "also when the params' accumulator is too large for the image)"}})
async def detect(request: Request, service: Service = Depends(get_service)):
    """Detect the line in an uploaded image with the live params, or with params overridden
    in the query (e.g. ``?row_step=4&polarity=bright``); ``?annotated=true`` also returns the
    image with the live frame's overlays."""
    query = dict(request.query_params)
    annotated = query.pop("annotated", "false").strip().lower()
    if annotated not in _TRUE | _FALSE:
        raise field_errors_response([("annotated", "must be true or false")], "query")
    try:
        overrides = parse_overrides(query)
        state = service.store.state
        params = build_params(state.params, overrides) if overrides else state.params
    except ParamsError as exc:
        raise field_errors_response(exc.errors, "query") from None
    data = await read_upload(request, int(service.settings.max_upload_mb * 2**20))
    gray = await run_in_threadpool(decode_image, data, service.settings.max_image_pixels)
    errors = accumulator_errors(params, *gray.shape, "the uploaded")
    if errors:
        raise field_errors_response(errors, "query")
    detection = await run_in_threadpool(_detectors.detect, gray, params)
    image = await run_in_threadpool(annotated_jpeg_base64, gray, detection) \
        if annotated in _TRUE else None
    return {**detection.to_dict(), "image_shape": list(gray.shape),
            "params_version": None if overrides else state.version, "overrides": overrides,
            "annotated_jpeg_base64": image}


def annotated_jpeg_base64(gray: np.ndarray, detection: Any) -> str:
    """``gray`` with the overlays of the live stream (``drawing.annotate``), as base64 JPEG."""
    ok, jpeg = cv2.imencode(".jpg", annotate(gray, detection), [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return base64.b64encode(jpeg.tobytes()).decode("ascii")
