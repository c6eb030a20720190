"""The annotated preview scaled down to ``preview_width_px``: its size, and its overlays where the
line is, on the drawing alone and through a real server's MJPEG stream."""

from __future__ import annotations

import threading
import time

import cv2
import httpx
import numpy as np
import pytest

from cabletrack.app.sinks.drawing import LINE_BGR, STEERING_BGR, annotate, preview_shape
from cabletrack.detector import Detector, DetectorParams
from conftest import SAMPLE_CLIP


def _red(image: np.ndarray) -> np.ndarray:
    """LINE_BGR's pixels (antialiased over the gray)."""
    b, g, r = (image[..., k].astype(int) for k in range(3))
    return (r > 150) & (g < 90) & (b < 90)


def test_preview_shape_keeps_the_aspect_and_never_enlarges():
    assert preview_shape((1080, 1920), 960) == (540, 960)
    assert preview_shape((2160, 3840), 960) == (540, 960)
    assert preview_shape((480, 640), 960) == (480, 640)
    assert preview_shape((1080, 1920), None) == (1080, 1920)


def test_the_overlay_is_drawn_at_the_preview_scale():
    rng = np.random.default_rng(0)
    gray = np.clip(np.full((1080, 1920), 120.0) + rng.normal(0.0, 2.0, (1080, 1920)), 0, 255)
    gray[:, 1200:1216] -= 45.0  # a dark vertical cable around column 1208 of the input
    gray = gray.astype(np.uint8)
    d = Detector(DetectorParams.default()).detect(gray, polarity="dark")
    assert d.found and abs(d.steering_x_px - 1207.5) < 4
    image = annotate(gray, d, width_px=960)
    assert image.shape == (540, 960, 3)
    columns = np.flatnonzero(_red(image)[270])  # the middle row
    assert columns.size and abs(columns.mean() - d.steering_x_px / 2) < 3
    marker = np.all(image == STEERING_BGR, axis=2)
    _, cols = np.nonzero(marker[250:300])
    assert abs(np.median(cols) - d.steering_x_px / 2) < 4  # the steering marker on the line


def test_the_mjpeg_stream_is_scaled_down_with_its_overlay_on_the_line(start_server):
    server = start_server("--source", SAMPLE_CLIP, env={"CABLETRACK_PREVIEW_WIDTH_PX": "320"})
    client = server.client
    client.post("/api/source/control", json={"action": "pause"}).raise_for_status()
    before = server.steering()["frame_index"]
    parts: list[tuple[float, bytes]] = []  # (arrival, JPEG)
    stop = threading.Event()

    def read_parts() -> None:
        buffer = b""
        try:
            with httpx.stream("GET", server.url + "/api/stream.mjpg", timeout=10) as response:
                for chunk in response.iter_bytes():
                    buffer += chunk
                    while (start := buffer.find(b"\xff\xd8")) >= 0 and (end := buffer.find(b"\xff\xd9", start)) > 0:
                        parts.append((time.monotonic(), buffer[start:end + 2]))
                        buffer = buffer[end + 2:]
                    if stop.is_set():
                        return
        except httpx.HTTPError:
            pass  # the server stopped at the test's end

    reader = threading.Thread(target=read_parts, daemon=True)
    reader.start()
    # A new client first gets the paused frame; the part that arrives after the step is the
    # stepped frame, which /api/steering then describes.
    time.sleep(1.0)
    stepped_at = time.monotonic()
    client.post("/api/source/control", json={"action": "step"}).raise_for_status()
    deadline = time.monotonic() + 5
    while not [p for t, p in parts if t > stepped_at] and time.monotonic() < deadline:
        time.sleep(0.02)
    stop.set()
    jpeg = next(p for t, p in parts if t > stepped_at)
    steering = server.steering()
    assert steering["frame_index"] == before + 1 and steering["found"]
    assert steering["frame_shape"] == [480, 640]  # positions stay in input px
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (240, 320, 3)
    # A 1 px line at 320 px keeps little of its red through JPEG's halved chroma: its redness
    # (red over the other channels), not its full colour, near the middle row.
    b, g, r = (image[..., k].astype(int) for k in range(3))
    columns = np.flatnonzero(((r - np.maximum(g, b)) > 40)[116:125].any(axis=0))
    assert columns.size, "the detected line crosses the middle row"
    assert abs(np.median(columns) - steering["steering_x_px"] / 2) < 3
    assert LINE_BGR[2] > 150 and max(LINE_BGR[:2]) < 90
