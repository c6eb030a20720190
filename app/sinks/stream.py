"""Frames for browsers: one JSON message per frame over WebSocket, annotated JPEGs over MJPEG.

The sink thread does the expensive part once per frame (JSON, drawing, JPEG) and only
for channels that have clients. Each channel keeps just its newest value: a slow client
skips to the newest frame instead of queueing, so memory does not grow with a client
that never reads.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

import cv2

from cabletrack.app.results import FrameResult, dumps
from cabletrack.app.sinks.base import QueuedSink
from cabletrack.app.sinks.drawing import annotate

class Latest:
    """The newest value for any number of asyncio readers, published from the event loop."""

    def __init__(self) -> None:
        self._seq = 0
        self._value: Any = None
        self._changed = asyncio.Event()
        self._closed = False
        self.readers = 0

    def publish(self, value: Any) -> None:
        self._seq += 1
        self._value = value
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()

    def close(self) -> None:
        self._closed = True
        self._changed.set()

    async def follow(self) -> AsyncIterator[Any]:
        """Yield each new value; a reader that falls behind gets only the newest."""
        self.readers += 1
        try:
            seen = self._seq
            while not self._closed:
                if self._seq == seen:
                    await self._changed.wait()
                    continue
                seen = self._seq
                yield self._value
        finally:
            self.readers -= 1


class StreamHub(QueuedSink):
    """The WebSocket and MJPEG channels. Call ``bind_loop`` from the event loop before start."""

    def __init__(self, jpeg_quality: int = 80, preview_width_px: int | None = None, max_frames: int = 2):
        super().__init__("stream", max_frames)
        self.jpeg_quality = jpeg_quality
        self.preview_width_px = preview_width_px  # the annotated JPEGs' width at most (drawing.annotate)
        self.messages = Latest()  # str: one JSON object per frame
        self.messages_with_arrays = Latest()  # str: the same plus the detector's arrays
        self.jpegs = Latest()     # bytes: annotated JPEG
        self._loop: asyncio.AbstractEventLoop | None = None

    def bind_loop(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def handle_frame(self, result: FrameResult) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        if self.messages.readers:
            loop.call_soon_threadsafe(self.messages.publish, result.summary_json)
        if self.messages_with_arrays.readers:
            d = result.detection
            arrays = {"histogram": d.histogram, "accumulator": d.accumulator,
                      "angles_deg": d.angles_deg, "offsets_px": d.offsets_px}
            loop.call_soon_threadsafe(self.messages_with_arrays.publish,
                                      result.summary_json[:-1] + "," + dumps(arrays)[1:])
        if self.jpegs.readers:
            image = annotate(result.gray, result.detection, result.track, self.preview_width_px)
            ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if ok:
                loop.call_soon_threadsafe(self.jpegs.publish, jpeg.tobytes())

    def shutdown_clients(self) -> None:
        """End every open WebSocket and MJPEG response so the server can stop promptly."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self.messages.close)
            loop.call_soon_threadsafe(self.messages_with_arrays.close)
            loop.call_soon_threadsafe(self.jpegs.close)

    def metrics(self) -> dict[str, Any]:
        return {**super().metrics(),
                "ws_clients": self.messages.readers + self.messages_with_arrays.readers,
                "mjpeg_clients": self.jpegs.readers}
