"""Live frames for browsers: JSON over WebSocket and annotated MJPEG."""

from __future__ import annotations

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect
from fastapi.responses import StreamingResponse

from cabletrack.app.api.deps import get_service
from cabletrack.app.service import Service

router = APIRouter(tags=["stream"])
BOUNDARY = "frame"


@router.websocket("/ws")
async def frames_ws(websocket: WebSocket, arrays: bool = False):
    """One JSON message per processed frame: the detection plus ``frame_index``, ``captured_at``,
    ``params_version`` and the tracker's fields (``state``, ``tracked_*``; ``steering_x_px``,
    ``steering_offset`` and their tracked twins are null where the line misses the middle row,
    ``cross_track_px`` and ``angle_deg`` are set at any orientation). A client that reads slowly
    skips to the newest frame. With ``?arrays=1`` each message also carries ``histogram`` (256
    counts), ``accumulator`` (n_angles x n_offsets votes over the whole line space), ``angles_deg``
    and ``offsets_px`` (its axes: degrees from vertical, cross-track px)."""
    hub = websocket.app.state.service.stream
    channel = hub.messages_with_arrays if arrays else hub.messages
    await websocket.accept()
    try:
        async for message in channel.follow():
            await websocket.send_text(message)
        await websocket.close(1001, "server shutting down")
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client went away


@router.get("/stream.mjpg", response_class=StreamingResponse,
            responses={200: {"content": {f"multipart/x-mixed-replace; boundary={BOUNDARY}": {}}}})
async def mjpeg(service: Service = Depends(get_service)):
    """The annotated frames: features (voters green, others orange), the line (red) at any
    orientation, its ends (yellow) and, where the line crosses the middle row, the steering
    marker (magenta) there; scaled down to at most ``preview_width_px`` wide (960 by default),
    so a frame px is ``frame_shape[1] / width`` input px."""
    async def parts():
        async for jpeg in service.stream.jpegs.follow():
            yield (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode()
                   + jpeg + b"\r\n")
    return StreamingResponse(parts(), media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
                             headers={"Cache-Control": "no-store"})
