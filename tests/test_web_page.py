"""The web page end to end: real headless Chromium (Debian's) against a real server playing a clip."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

from conftest import ROOT, SAMPLE_CLIP, ServerProcess, frames_after, on_the_cable, sample_truth

pytestmark = pytest.mark.browser
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
SCREENSHOT = ROOT / "artifacts" / "web_page.png"
VIEWPORT = {"width": 1600, "height": 1000}
TIMEOUT_MS = 8000

if not CHROMIUM.is_file():
    pytest.skip("no /usr/bin/chromium: install Debian's chromium package (apt-get install chromium)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extras")

@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = ServerProcess(tmp_path_factory.mktemp("web"), "--source", SAMPLE_CLIP)
    yield server
    server.kill()


@pytest.fixture(scope="module")
def page(server):
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        page.set_default_timeout(TIMEOUT_MS)
        page.script_errors = []
        page.on("pageerror", lambda error: page.script_errors.append(str(error)))
        page.goto(server.url + "/")
        yield page
        browser.close()


@pytest.fixture(autouse=True)
def defaults_and_no_script_errors(server, page):
    """Each test starts from the default params, whatever the last one did, and must leave
    no uncaught JavaScript error behind."""
    if server.process.poll() is None:
        server.client.post("/api/presets/default/apply").raise_for_status()
    yield
    assert page.script_errors == []


def frame_index(page) -> int:
    text = page.locator("#frame-index").inner_text()
    return int(text) if text.isdigit() else -1


def test_page_loads_and_frames_keep_arriving(page):
    page.wait_for_function("() => Number(document.getElementById('frame-index').textContent) > 0")
    first = frame_index(page)
    page.wait_for_function(f"() => Number(document.getElementById('frame-index').textContent) >= {first + 15}")
    assert page.locator("#link-state").inner_text() == "live", page.locator("#banner").inner_text()
    # The page's staleness limit is the server's (GET /api/ui), not one of its own.
    page.wait_for_function("() => document.getElementById('link-state').title.includes('500 ms')")
    # The MJPEG frames decode into the <img> at the clip's size.
    page.wait_for_function("() => document.getElementById('video').naturalWidth === 640")
    fps = float(page.locator("#fps").inner_text())
    assert 10 < fps < 45, f"{fps} fps from a 30 fps clip"
    # The heatmap saw an accumulator: its peak label names the votes.
    assert "votes" in page.locator("#peak-label").inner_text(), page.locator("#peak-label").inner_text()
    light = page.locator("#reliable-light").inner_text()
    assert light in ("RELIABLE", "UNRELIABLE", "NO LINE"), light
    # The tracker's view, which /api/steering tells the controller to act on, beside the raw line.
    page.wait_for_function("() => document.getElementById('track-state').textContent === 'tracking'")
    assert 0.0 < float(page.locator("#track-confidence").inner_text()) <= 1.0
    assert page.locator("#track-cross").inner_text().endswith(" px")


def test_row_step_slider_and_polarity_change_params_and_frames(page, server):
    slider = page.locator("[data-param=row_step][type=range]")
    slider.focus()
    for _ in range(3):  # keyboard-usable: 1 -> 4
        page.keyboard.press("ArrowRight")
    server.wait_for(lambda: server.client.get("/api/params").json()["params"]["row_step"] == 4,
                    what="row_step 4 in /api/params")
    version = server.client.get("/api/params").json()["version"]
    assert all(s["rows_used"] + s["rows_bypassed"] == 480 // 4 for s in frames_after(server, version, 5))
    page.wait_for_function("() => Number(document.getElementById('rows-used').textContent) <= 120")

    page.locator("label[for=param-polarity-bright]").click()
    server.wait_for(lambda: server.client.get("/api/params").json()["params"]["polarity"] == "bright",
                    what="polarity bright in /api/params")
    version = server.client.get("/api/params").json()["version"]
    assert all(s["polarity_used"] == "bright" for s in frames_after(server, version, 5))
    page.wait_for_function("() => document.getElementById('polarity-used').textContent === 'bright'")
    assert page.locator("#lighting-artificial").is_checked()


def test_invalid_value_shows_the_servers_message_inline(page, server):
    box = page.locator("[data-param=width_min_px].param-number")
    box.fill("1")
    box.press("Enter")
    error = page.locator("#param-width_min_px-error")
    error.wait_for(state="visible")
    assert "2" in error.inner_text()  # the bound the server names
    assert server.client.get("/api/params").json()["params"]["width_min_px"] == 2
    box.fill("3")
    box.press("Enter")
    error.wait_for(state="hidden")
    server.wait_for(lambda: server.client.get("/api/params").json()["params"]["width_min_px"] == 3,
                    what="width_min_px 3 once corrected")


def params_now(server) -> tuple[int, dict]:
    state = server.client.get("/api/params").json()
    return state["version"], state["params"]


def test_a_typed_value_applies_only_when_committed(page, server):
    """Typing at a person's pace (120 ms a key) sends nothing until Enter or leaving the box, so
    the detector never runs on the "1" or "11" of "110"; Esc takes an edit back; ArrowUp steps and applies."""
    version, params = params_now(server)
    box = page.locator("[data-param=width_max_px].param-number")
    box.fill("")
    box.press_sequentially("110", delay=120)
    page.wait_for_timeout(600)   # three times the page's coalescing delay
    assert params_now(server) == (version, params), "a half-typed value went out"
    assert page.locator("[data-row=width_max_px]").evaluate("row => row.classList.contains('editing')")
    box.press("Enter")
    server.wait_for(lambda: params_now(server)[1]["width_max_px"] == 110, what="width_max_px 110")
    assert params_now(server)[0] == version + 1, "one committed value, one change"
    page.wait_for_function("() => !document.querySelector('[data-row=width_max_px]').classList.contains('editing')")

    gap = page.locator("[data-param=gap_max_px].param-number")
    gap.fill("")
    gap.press_sequentially("12", delay=120)
    page.wait_for_timeout(600)
    assert params_now(server)[0] == version + 1
    gap.press("Tab")                # leaving the box commits it
    server.wait_for(lambda: params_now(server)[1]["gap_max_px"] == 12, what="gap_max_px 12")
    assert params_now(server)[0] == version + 2

    width_min = page.locator("[data-param=width_min_px].param-number")
    before = width_min.input_value()
    width_min.fill("7")
    width_min.press("Escape")
    assert width_min.input_value() == before
    width_min.press("Tab")
    page.wait_for_timeout(600)
    assert params_now(server)[0] == version + 2, "an edit taken back with Esc went out"

    row_step = page.locator("[data-param=row_step].param-number")
    start = params_now(server)[1]["row_step"]
    row_step.press("ArrowUp")
    server.wait_for(lambda: params_now(server)[1]["row_step"] == start + 1, what="row_step stepped up")


def test_the_preset_menu_shows_the_live_state(page, server):
    # The fixture applied "default": the menu says so, and one edit makes it "modified".
    live = page.locator("#preset-live")
    page.wait_for_function("() => document.getElementById('preset-live').textContent === 'live params: default'")
    assert page.locator("#preset-select").input_value() == "default"
    assert "default (built in, live)" in page.locator("#preset-select option[value=default]").inner_text()
    server.client.patch("/api/params", json={"row_step": 3}).raise_for_status()
    page.wait_for_function("() => document.getElementById('preset-live').textContent === 'live params: default (modified)'")
    assert "live, modified" in page.locator("#preset-select option[value=default]").inner_text()
    assert "live" not in page.locator("#preset-select option[value=paper]").inner_text()
    state = server.client.post("/api/presets/paper/apply").json()
    assert state["preset"] == "paper" and state["preset_modified"] is False
    page.wait_for_function("() => document.getElementById('preset-select').value === 'paper'")
    assert live.inner_text() == "live params: paper"


def test_changes_made_elsewhere_move_the_controls(page, server):
    server.client.patch("/api/params", json={"width_max_px": 31}).raise_for_status()
    page.wait_for_function("() => document.querySelector('[data-param=width_max_px][type=range]').value === '31'")
    server.client.put("/api/lighting", json={"mode": "artificial"}).raise_for_status()
    page.wait_for_function("() => document.getElementById('lighting-artificial').checked")
    assert page.locator("[data-param=polarity][value=bright]").is_checked()


def test_the_reliability_card_names_each_test_its_limit_and_why_not(page, server):
    # Reliable frames first: every test shown, each passed, and no reason.
    page.wait_for_function("() => document.querySelectorAll('#reliability-checks li').length === 5")
    page.wait_for_function("() => document.getElementById('reliable-light').textContent === 'RELIABLE'")
    assert page.locator("#reliability-checks li.check-fail").count() == 0
    assert page.locator("#unreliable-reason").inner_text() == ""
    # A min_votes no frame can reach: that test fails, with its limit, and the reason says so.
    server.client.patch("/api/params", json={"min_votes": 5000}).raise_for_status()
    failed = page.locator("#reliability-checks li.check-fail[data-check=votes]")
    failed.wait_for()
    assert "< 5000" in failed.inner_text()
    page.wait_for_function("() => document.getElementById('unreliable-reason').textContent.includes('min_votes 5000')")
    assert page.locator("#reliable-light").inner_text() == "UNRELIABLE"
    # Nothing on the scanned side: NO LINE, and the hint names the settings to look at.
    server.client.patch("/api/params", json={"min_votes": 12, "contrast_min_gray": 250}).raise_for_status()
    page.wait_for_function("() => document.getElementById('reliable-light').textContent === 'NO LINE'")
    page.wait_for_function("() => document.getElementById('unreliable-reason').textContent.startsWith('no feature points')")
    reason = page.locator("#unreliable-reason").inner_text()
    assert "other polarity" in reason and "contrast_min_gray" in reason
    assert page.locator("#reliability-checks li").count() == 0


def test_upload_shows_detection_or_the_servers_message(page, tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("not a picture")
    page.set_input_files("#upload", str(notes))
    result = page.locator("#detect-result")
    page.wait_for_function("() => document.getElementById('detect-result').classList.contains('error')")
    assert "not an image this endpoint reads" in result.inner_text()

    capture = cv2.VideoCapture(str(ROOT / "sample_videos" / f"{SAMPLE_CLIP}.mp4"))
    ok, frame = capture.read()
    capture.release()
    assert ok
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), frame)
    page.set_input_files("#upload", str(image))
    page.wait_for_function("() => document.getElementById('detect-result').textContent.includes('640×480')")
    assert "line found" in result.inner_text()
    assert "✓ vote_fraction" in result.inner_text() and "✓ line_score" in result.inner_text()
    # The image itself, with the live frame's overlays, drawn at its own size.
    page.wait_for_function("() => { const i = document.getElementById('detect-image');"
                           " return !i.hidden && i.complete && i.naturalWidth === 640 && i.naturalHeight === 480; }")
    page.set_input_files("#upload", str(notes))   # a bad file after a good one hides the old picture
    page.wait_for_function("() => document.getElementById('detect-result').classList.contains('error')")
    assert page.locator("#detect-image").is_hidden()


def test_a_path_the_server_may_not_play_points_to_the_upload_control(page, server):
    assert "Start here" in page.locator("#start-here").inner_text()
    page.locator("#source-input").fill("/etc/hostname")
    page.locator("#source-form button[type=submit]").click()
    error = page.locator("#source-error")
    error.wait_for(state="visible")
    assert '"play a video file" just below' in error.inner_text() and "/etc/hostname" in error.inner_text()
    assert server.client.put("/api/source", json={"source": "/etc/hostname"}).status_code == 403
    page.locator("#source-input").fill(SAMPLE_CLIP)   # a source it may play clears the message
    page.locator("#source-form button[type=submit]").click()
    error.wait_for(state="hidden")


def test_uploaded_video_plays_and_a_bad_one_shows_the_servers_message(page, server, tmp_path):
    notes = tmp_path / "notes.mp4"
    notes.write_text("not a video either")
    page.set_input_files("#source-upload", str(notes))
    page.locator("#source-error").wait_for(state="visible")
    assert "OpenCV can read" in page.locator("#source-error").inner_text()

    clip = ROOT / "sample_videos" / f"{SAMPLE_CLIP}.mp4"
    page.set_input_files("#source-upload", str(clip))
    page.wait_for_function("() => document.getElementById('source-detail').textContent.includes('upload:')")
    assert server.client.get("/api/source").json()["spec"].startswith("upload:video-")
    server.client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()


def test_screenshot(page):
    page.wait_for_function("() => Number(document.getElementById('frame-index').textContent) > 0")
    page.wait_for_timeout(500)  # a few more frames, so the timing plot has a history
    SCREENSHOT.parent.mkdir(exist_ok=True)
    page.screenshot(path=str(SCREENSHOT), full_page=True)
    assert SCREENSHOT.stat().st_size > 50_000


def test_click_to_calibrate_makes_a_wrongly_tuned_line_reliable(page, server):
    """Params set wrong (bright polarity, runs of at most 3 px, a contrast of 60 gray levels): the operator clicks the cable in the
    frame, reads the proposal and its preview, confirms, and the line is reliable again."""
    wrong = server.client.patch("/api/params", json={"polarity": "bright", "width_max_px": 3,
                                                     "background_window_px": 9, "contrast_min_gray": 60.0}).json()
    assert sum(s["reliable"] for s in frames_after(server, wrong["version"], 8)) <= 2
    server.client.post("/api/source/control", json={"action": "pause"}).raise_for_status()
    steering = server.steering()
    truth = sample_truth()[steering["source_frame"]]
    rows, cols = steering["frame_shape"]
    page.wait_for_function(f"() => document.getElementById('video').naturalWidth === {cols}")
    box = page.locator("#overlay").bounding_box()
    scale = min(box["width"] / cols, box["height"] / rows)
    left, top = (box["width"] - cols * scale) / 2, (box["height"] - rows * scale) / 2
    page.locator("#overlay").click(position={"x": left + truth["steering_x_px"] * scale,
                                             "y": top + rows / 2 * scale})

    confirm = page.locator("#calibrate-confirm")
    page.wait_for_function("() => !document.getElementById('calibrate-confirm').disabled")
    assert page.locator("#calibrate-error").is_hidden()
    status = page.locator("#calibrate-status").inner_text()
    assert "dark target" in status and "Preview: line reliable" in status, status
    assert page.locator("[data-calibrated=polarity] td").nth(2).inner_text() == "dark"
    assert int(page.locator("[data-calibrated=width_max_px] td").nth(2).inner_text().split()[0]) > 3
    assert server.client.get("/api/params").json()["version"] == wrong["version"], "applied before confirm"
    # The preview line is drawn over the frame, in the preview colour.
    drawn = page.evaluate("""() => {
        const c = document.getElementById('overlay');
        const data = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < data.length; i += 4) if (data[i] < 40 && data[i + 1] > 200 && data[i + 2] > 230) n++;
        return n; }""")
    assert drawn > 200, f"{drawn} preview-coloured pixels on the overlay"

    confirm.click()
    applied = server.wait_for(lambda: (p := server.client.get("/api/params").json())["version"] > wrong["version"]
                              and p, what="the confirmed calibration in /api/params")
    assert (applied["source"], applied["params"]["polarity"]) == ("ui", "dark")
    assert applied["params"]["width_max_px"] > 3 and applied["params"]["contrast_min_gray"] < 60
    page.wait_for_function("() => document.querySelector('[data-param=polarity][value=dark]').checked")
    page.wait_for_function("() => document.getElementById('calibrate-status').textContent.startsWith('Applied')")
    server.client.post("/api/source/control", json={"action": "resume"}).raise_for_status()
    right = on_the_cable(frames_after(server, applied["version"], 20))
    assert right >= 18, f"{right}/20 frames reliable and on the cable"
    page.wait_for_function("() => document.getElementById('reliable-light').textContent === 'RELIABLE'")


def test_a_click_off_the_target_shows_the_servers_reason(page, server):
    steering = server.wait_for(lambda: (s := server.steering())["frame_index"] is not None and s, what="a frame")
    truth = sample_truth()[steering["source_frame"]]
    rows, cols = steering["frame_shape"]
    box = page.locator("#overlay").bounding_box()
    scale = min(box["width"] / cols, box["height"] / rows)
    x = (truth["steering_x_px"] + cols / 2) % cols
    page.locator("#overlay").click(position={"x": (box["width"] - cols * scale) / 2 + x * scale,
                                             "y": (box["height"] - rows * scale) / 2 + rows / 2 * scale})
    error = page.locator("#calibrate-error")
    error.wait_for(state="visible")
    assert "no target under the click" in error.inner_text()
    assert page.locator("#calibrate-confirm").is_disabled()


def test_width_limits_say_what_they_mean_in_input_px(page):
    page.wait_for_function("() => document.getElementById('param-width_max_px-unit').textContent.includes('px')")
    # The sample clip is 640 px wide, the default processing width 640: the two units agree.
    assert "processing px = input px" in page.locator("#param-width_max_px-unit").inner_text()


def test_the_page_lists_the_reviews_and_opens_a_report(server, page):
    from cabletrack.review.run import main as review_main
    assert review_main([str(ROOT / "sample_videos" / "turbid.mp4"), "--out", str(server.data_dir / "reviews" / "dive-7"),
                        "--workers", "1", "--rrd-every", "0"]) == 0
    page.reload()
    item = page.locator("#review-list li", has_text="dive-7")
    item.wait_for()
    assert "1 videos" in item.inner_text()
    with page.context.expect_page() as opened:
        item.locator("a", has_text="open report").click()
    report = opened.value
    report.wait_for_load_state()
    assert report.locator("section#turbid svg[data-kind=steering] polyline").count() >= 1
    report.close()


def test_dead_source_then_dead_server_show_the_banner(page, server):
    broken = server.data_dir / "broken.mp4"  # a network client plays files from the data dir only
    broken.write_bytes(b"\x00not a video" * 100)
    server.client.put("/api/source", json={"source": str(broken)}).raise_for_status()
    banner = page.locator("#banner")
    banner.wait_for(state="visible")
    assert "STALE" in banner.inner_text()
    page.wait_for_function("() => document.getElementById('banner').textContent.includes('error')")
    assert page.locator("#reliable-light").inner_text() == "STALE"

    server.client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()
    banner.wait_for(state="hidden")
    assert page.locator("#link-state").inner_text() == "live"

    server.kill()
    page.wait_for_function("() => document.getElementById('banner').textContent.includes('SERVER GONE')")
    assert page.locator("#link-state").inner_text() == "offline"


def test_the_simulator_map_shows_the_cable_and_the_vehicles_track(page, tmp_path):
    import numpy as np
    pytest.importorskip("pymavlink", reason="the simulator needs the 'vehicle' extra")
    from conftest import free_port
    port = free_port()
    sim_server = ServerProcess(tmp_path / "sim", "--source", f"sim:curves?seed=2&port={port}",
                               "--mavlink", f"udpout:127.0.0.1:{port}")
    try:
        sim_page = page.context.browser.new_page(viewport=VIEWPORT)  # the module's browser
        errors = []
        sim_page.on("pageerror", lambda error: errors.append(str(error)))
        try:
            sim_page.goto(sim_server.url + "/")
            sim_page.locator("#sim-card").wait_for(state="visible", timeout=15000)
            sim_page.wait_for_function(
                "document.getElementById('sim-status').textContent.includes('MAVLink commands')", timeout=15000)
            sim_server.wait_for(lambda: sim_server.client.get("/api/sim").json()["travelled_m"] > 3.0,
                                timeout_s=40, what="3 m travelled")
            sim_page.wait_for_timeout(1500)  # the next poll draws it
            png = sim_page.locator("#sim-map").screenshot()
            status = sim_page.locator("#sim-status").inner_text()
        finally:
            sim_page.close()
        SCREENSHOT.parent.mkdir(exist_ok=True)
        (SCREENSHOT.parent / "sim_map.png").write_bytes(png)
        image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
        b, g, r = image[..., 0], image[..., 1], image[..., 2]
        cable = (b > 180) & (b > r + 80) & (b > g + 30)           # #50a0ff, antialiased
        tracked = (g > 150) & (g > r + 60) & (g > b + 40)          # #3cdc3c
        assert cable.sum() > 200, cable.sum()
        assert tracked.sum() > 10, tracked.sum()  # 3 m of track at this map's 6 px/m, less the vehicle
        assert "curves (seed 2)" in status and errors == []
    finally:
        sim_server.kill()

