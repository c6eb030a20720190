"""The Rerun web viewer served by the app, in real headless Chromium: it loads and connects
to the app's live gRPC stream."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from conftest import ROOT

pytestmark = pytest.mark.browser
CHROMIUM = Path("/usr/bin/chromium")
# WebGL through SwiftShader, since the viewer renders with wgpu/WebGL.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
SCREENSHOT = ROOT / "artifacts" / "rerun_viewer.png"

if not CHROMIUM.is_file():
    pytest.skip("no /usr/bin/chromium: install Debian's chromium package (apt-get install chromium)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extras")


def test_served_viewer_loads_and_reads_the_live_stream(start_server):
    server = start_server("--source", "sway_drift", "--rerun-web-viewer")
    info = server.wait_for(lambda: (lambda i: i if i["web_viewer_ready"] else None)(
        server.client.get("/api/rerun").json()), timeout_s=60, what="viewer files ready")
    assert info["web_viewer_url"].startswith(server.url + "/rerun/")
    grpc_origin = f"127.0.0.1:{server.grpc_port}"
    responses: list[tuple[str, int]] = []
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.on("response", lambda response: responses.append((response.url, response.status)))
        page.goto(info["web_viewer_url"])
        deadline = time.monotonic() + 45
        while time.monotonic() < deadline and not any(
                grpc_origin in url and status == 200 for url, status in responses):
            page.wait_for_timeout(500)
        page.wait_for_timeout(3000)  # let it draw a few frames for the screenshot
        SCREENSHOT.parent.mkdir(exist_ok=True)
        page.screenshot(path=str(SCREENSHOT))
        browser.close()
    ours = [(url, status) for url, status in responses if url.startswith(server.url)]
    assert any(url.endswith(".wasm") and status == 200 for url, status in ours), ours
    assert all(status < 400 for _, status in ours), ours
    assert any(grpc_origin in url and status == 200 for url, status in responses), \
        "the viewer never read the live gRPC stream"
