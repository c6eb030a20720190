"""The Rerun web viewer served by the app, in real headless Chromium: a viewer that joins a
server which has streamed for a while shows the current frame, camera image included.

What the viewer shows is read from the viewer itself: ``viewer_state()`` of the page's
``WebHandle`` (``window._handle``, the viewer's own control API) gives the newest frame it
holds on each timeline, and a screenshot shows whether the camera image is drawn.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT

pytestmark = pytest.mark.browser
CHROMIUM = Path("/usr/bin/chromium")
# WebGL through SwiftShader, since the viewer renders with wgpu/WebGL.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
SCREENSHOT = ROOT / "artifacts" / "rerun_viewer.png"
STREAMED_BEFORE_S = 30.0  # the live buffer (8 MB) is full and dropping its oldest data by then
CURRENT_WITHIN_S = 2.0    # the bound for the newest frame a joining viewer shows
# On this 2-core machine the viewer renders on SwiftShader, a software rasteriser, and its
# drawing, not the stream, sets how fast it takes in data; its intake goes by the number of
# chunks, so the live stream batches every 0.5 s (measured 2026-12-22, 10 live frames a
# second): at 640x400 it became current 16-21 s after its first data (three runs; 44-95 s with
# rerun's 200 ms batches); at 1280x800 it had not caught up after 240 s. A browser with a GPU
# should not have this limit, but none is measured here. So the test checks that a late viewer
# does get current and draws the image, at the smaller size, within VIEWER_START_S.
VIEWPORT = {"width": 640, "height": 400}
VIEWER_START_S = 240.0

if not CHROMIUM.is_file():
    pytest.skip("no /usr/bin/chromium: install Debian's chromium package (apt-get install chromium)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extras")


# --- the viewer's state: protobuf wire format, read without the .proto ----------------------------
def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def _fields(data: bytes) -> list[tuple[int, int | bytes]]:
    """Top-level ``(field number, value)`` pairs of one protobuf message."""
    out, i = [], 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
        elif wire == 1:
            value, i = data[i:i + 8], i + 8
        elif wire == 5:
            value, i = data[i:i + 4], i + 4
        elif wire == 2:
            length, i = _varint(data, i)
            value, i = data[i:i + length], i + length
        else:
            raise ValueError(f"protobuf wire type {wire} in the viewer state")
        out.append((number, value))
    return out


def newest_times(state: bytes) -> dict[str, int]:
    """Timeline name -> the newest time the viewer holds on it, for the active recording.

    Read off rerun 0.41's ``GetStateResponse``: field 3 is the active recording, its field 2
    one entry per timeline (1: name, 3: the loaded range, whose field 2 is the maximum).
    """
    out: dict[str, int] = {}
    for number, recording in _fields(state):
        if number != 3:
            continue
        for field, timeline in _fields(recording):
            if field != 2:
                continue
            entry = dict(_fields(timeline))
            name = dict(_fields(entry.get(1, b""))).get(1, b"").decode()
            out[name] = dict(_fields(entry.get(3, b""))).get(2, 0)
    return out


def textured_gray_fraction(png: bytes) -> float:
    """The share of the screenshot in gray, textured pixels: the camera frame (the viewer's
    panels are near black, text and the heatmap are not mid-gray areas)."""
    import cv2
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)
    b, g, r = image[..., 0], image[..., 1], image[..., 2]
    gray = (np.abs(r - g) < 10) & (np.abs(g - b) < 10) & (g > 45) & (g < 235)
    # textured: not a flat UI fill, i.e. the gray level varies within 5 px
    local = cv2.blur(image[..., 1].astype(np.float32), (5, 5))
    sq = cv2.blur(image[..., 1].astype(np.float32) ** 2, (5, 5))
    textured = np.sqrt(np.maximum(sq - local ** 2, 0)) > 2.0
    return float((gray & textured).mean())


def test_a_late_viewer_shows_the_current_frame_with_its_image(start_server):
    started = time.monotonic()
    server = start_server("--source", "sway_drift", "--rerun-web-viewer")
    info = server.wait_for(lambda: (lambda i: i if i["web_viewer_ready"] else None)(
        server.client.get("/api/rerun").json()), timeout_s=60, what="viewer files ready")
    assert info["web_viewer_url"].startswith(server.url + "/rerun/")
    time.sleep(max(0.0, STREAMED_BEFORE_S - (time.monotonic() - started)))
    responses: list[tuple[str, int]] = []
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        page.on("response", lambda response: responses.append((response.url, response.status)))
        opened = time.monotonic()
        page.goto(info["web_viewer_url"])
        first_data = current = None
        lags: list[float] = []
        while time.monotonic() - opened < VIEWER_START_S and current is None:
            page.wait_for_timeout(250)
            state = page.evaluate("window._handle ? Array.from(window._handle.viewer_state()) : null")
            newest = newest_times(bytes(state)).get("capture_time") if state else None
            if not newest:
                continue
            first_data = first_data or time.monotonic()
            lag_s = time.time() - newest / 1e9
            lags.append(lag_s)
            if lag_s <= CURRENT_WITHIN_S:
                current = time.monotonic()
        assert current is not None, f"the viewer never got within {CURRENT_WITHIN_S} s of the server: lags {lags}"
        page.wait_for_timeout(1000)  # the frame it now holds, drawn
        shot = page.screenshot(timeout=60_000)
        SCREENSHOT.parent.mkdir(exist_ok=True)
        SCREENSHOT.write_bytes(shot)
        final_state = newest_times(bytes(page.evaluate("Array.from(window._handle.viewer_state())")))
        browser.close()
    drawn = textured_gray_fraction(shot)
    print(f"viewer: started in {first_data - opened:.1f} s, current {current - first_data:.1f} s after its "
          f"first data; lags s {[round(x, 2) for x in lags]}; camera image {drawn:.1%} of the page")
    # 9.3 % measured with the image drawn, 0.0 % on the viewer's loading screen
    assert drawn > 0.03, drawn
    # the newest frame the viewer holds is the server's (live frames are at most 10 a second)
    server_frame = server.steering()["frame_index"]
    assert 0 <= server_frame - final_state["frame"] <= 30 * (CURRENT_WITHIN_S + 2), (server_frame, final_state)
    ours = [(url, status) for url, status in responses if url.startswith(server.url)]
    assert any(url.endswith(".wasm") and status == 200 for url, status in ours), ours
    assert all(status < 400 for _, status in ours), ours
    assert any(f"127.0.0.1:{server.grpc_port}" in url and status == 200 for url, status in responses), \
        "the viewer never read the live gRPC stream"
    # a viewer drawing slowly costs the live stream frames, never the worker or the recording
    metrics = server.client.get("/api/metrics").json()
    assert metrics["sinks"]["rerun"]["live"]["alive"] and metrics["sinks"]["rerun"]["errors"] == 0
