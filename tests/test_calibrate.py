"""Click to calibrate: propose() on generated frames with a known target, and POST /api/calibrate
through a real server (uvicorn on loopback) playing a sample clip with params set wrong."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector.calibrate import processing_scale, propose
from conftest import SAMPLE_CLIP, ServerProcess, frames_after, on_the_cable, sample_truth

# Params set wrong the way a new camera finds them: runs far too short for the target, a contrast
# far above its own. Each case adds the wrong polarity.
WRONG = {"width_max_px": 3, "width_min_px": 2, "background_window_px": 9, "contrast_min_gray": 60.0}
OPPOSITE = {"dark": "bright", "bright": "dark", "pipe": "dark"}


def scene(shape: tuple[int, int], angle_deg: float, width_px: float, kind: str, *, seed: int = 0,
          offset_px: float = 0.0, taper: float = 0.0, noise_gray: float = 3.0) -> np.ndarray:
    """A seabed-like frame with one straight target through ``offset_px`` across its axis from the
    frame centre: a gradient, blotchy texture, noise, and the target ``width_px`` wide (input px).

    kind: "dark" (cable in natural light), "bright" (rope in a spotlight), or "pipe": lit on one
    side of its axis and shadowed on the other, with a specular stripe on the lit side.
    ``taper`` narrows the target towards the top (perspective): the width changes by that share
    of itself per frame height.
    """
    import cv2

    rows, cols = shape
    rng = np.random.default_rng(seed)
    r, c = np.mgrid[0:rows, 0:cols].astype(np.float32)
    texture = cv2.resize(rng.normal(0, 6, (max(2, rows // 40), max(2, cols // 40))).astype(np.float32),
                         (cols, rows), interpolation=cv2.INTER_CUBIC)
    image = 110 + 30 * c / cols + 15 * r / rows + texture
    a = math.radians(angle_deg)
    across = (c - cols / 2) * math.cos(a) - (r - rows / 2) * math.sin(a) - offset_px
    along = (c - cols / 2) * math.sin(a) + (r - rows / 2) * math.cos(a)
    half = 0.5 * width_px * (1 + taper * along / rows)
    inside = np.clip(half + 0.5 - np.abs(across), 0, 1)
    if kind == "dark":
        image -= 45 * inside
    elif kind == "bright":
        image += 55 * inside
    else:
        t = np.clip(across / np.maximum(half, 1), -1, 1)
        image += inside * (-40 * t + 40 * np.exp(-0.5 * ((t + 0.45) / 0.08) ** 2))
    image += rng.normal(0, noise_gray, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def on_line(shape: tuple[int, int], angle_deg: float, offset_px: float, along_px: float = 0.0) -> tuple[float, float]:
    """``(x, y)`` of the point ``along_px`` along the target of :func:`scene` from its foot nearest the centre."""
    rows, cols = shape
    a = math.radians(angle_deg)
    return (cols / 2 + offset_px * math.cos(a) + along_px * math.sin(a),
            rows / 2 - offset_px * math.sin(a) + along_px * math.cos(a))


def angle_error_deg(a: float, b: float) -> float:
    return abs((a - b + 90.0) % 180.0 - 90.0)


def correct(d, angle_deg: float, offset_px: float, cols: int) -> bool:
    """Found, reliable, at the true angle and on the target's axis (cross-track = its offset, up to
    the sign a 90-degree line's two names give it)."""
    if not (d.found and d.reliable) or angle_error_deg(d.angle_deg, angle_deg) > 2.0:
        return False
    flipped = abs(d.angle_deg - angle_deg) > 90.0
    return abs((-d.cross_track_px if flipped else d.cross_track_px) - offset_px) <= max(3.0, 0.006 * cols)


CASES = {
    # name: (shape, angle, width in input px, kind, offset)
    "dark_cable_vga": ((480, 640), 6.0, 9.0, "dark", 40.0),
    "dark_cable_hd": ((1080, 1920), -12.0, 22.0, "dark", -150.0),
    "bright_rope_720p": ((720, 1280), 18.0, 16.0, "bright", 90.0),
    "half_lit_pipe_hd": ((1080, 1920), 8.0, 190.0, "pipe", 60.0),
    "wide_angle_60": ((720, 1280), 60.0, 14.0, "dark", -30.0),
    "shallow_80_bright": ((480, 640), -80.0, 10.0, "bright", 25.0),
    "horizontal": ((720, 1280), 90.0, 16.0, "dark", 70.0),
}


def calibrated(name: str):
    """The case's frame, the wrong params, and the proposal from a click near its target."""
    shape, angle, width, kind, offset = CASES[name]
    gray = scene(shape, angle, width, kind, seed=len(name), offset_px=offset)
    wrong = DetectorParams.default(**WRONG, polarity=OPPOSITE[kind])
    x, y = on_line(shape, angle, offset, along_px=0.1 * shape[0])
    return gray, wrong, propose(gray, x + 2.0, y, wrong)  # an operator's click lands near, not on, the axis


@pytest.mark.parametrize("name", list(CASES))
def test_the_proposal_measures_the_target(name):
    shape, angle, width, kind, offset = CASES[name]
    gray, wrong, c = calibrated(name)
    assert c.polarity == {"dark": "dark", "bright": "bright", "pipe": "auto"}[kind], c.explanation
    assert angle_error_deg(c.angle_deg, angle) <= 1.5, c.explanation
    scale = processing_scale(wrong, shape[1])
    assert c.processing_scale == scale
    narrow, wide = c.width_input_px
    assert narrow <= width + 2 and width - 2 <= wide <= 1.25 * width + 3, c.width_input_px
    assert c.width_processing_px == pytest.approx((narrow * scale, wide * scale), abs=0.11)
    p = c.params
    assert p.width_min_px <= max(2, 0.5 * width * scale) and p.width_max_px >= wide * scale, c.changes
    assert p.width_max_px <= 4 * wide * scale + 8, "limits so wide they would let clutter in"
    assert p.background_window_px > p.width_max_px
    assert p.angle_max_deg >= abs(angle) + 10 or p.angle_max_deg == 90.0
    assert 1.0 <= p.contrast_min_gray <= c.contrast_gray
    assert c.contrast_gray > 20
    # The centre it reports is the target's axis (for the pipe: its centre line, not an edge).
    centre_row, centre_col = c.centre_px
    a = math.radians(angle)
    across = (centre_col - shape[1] / 2) * math.cos(a) - (centre_row - shape[0] / 2) * math.sin(a) - offset
    assert abs(across) <= max(2.0, 0.08 * width), c.centre_px
    assert p == wrong.replace(**c.changes)
    assert all(getattr(wrong, k) != v for k, v in c.changes.items()), "only real changes are proposed"


PIPE_AXIS = pytest.mark.xfail(strict=True, reason=(
    "with polarity auto, the better of the dark and bright candidates wins: the dark one (the "
    "shadowed half) is centred to within 10 px of the axis, but on 4 of these 6 frames the bright "
    "one (the lit half, with its specular stripe) wins, and its chunks take the pipe's sharp outer "
    "outline for the fading side or find none, so its line stays on the lit half, about 60 px off "
    "the axis (issue 12, item 3)"))


@pytest.mark.parametrize("name", [pytest.param(n, marks=PIPE_AXIS) if CASES[n][3] == "pipe" else n for n in CASES])
def test_detection_with_the_proposal_is_reliable_and_right(name):
    shape, angle, width, kind, offset = CASES[name]
    gray, wrong, c = calibrated(name)
    assert not correct(Detector(wrong).detect(gray), angle, offset, shape[1]), "the wrong params must fail first"
    detector = Detector(c.params)
    hits = [correct(detector.detect(scene(shape, angle, width, kind, seed=seed, offset_px=offset)),
                    angle, offset, shape[1]) for seed in (len(name), 100, 101, 102, 103, 104)]
    assert hits[0], f"the calibrated frame itself with {c.changes}"
    assert sum(hits) >= 5, f"{sum(hits)}/6 frames right with {c.changes}"


def test_a_target_narrowing_with_range_widens_the_limits():
    shape, angle, width = (720, 1280), 4.0, 24.0
    tapered = propose(scene(shape, angle, width, "dark", taper=0.8), 640, 360, DetectorParams.default())
    even = propose(scene(shape, angle, width, "dark"), 640, 360, DetectorParams.default())
    assert tapered.width_input_px[1] - tapered.width_input_px[0] >= even.width_input_px[1] - even.width_input_px[0] + 3
    assert tapered.params.width_max_px >= even.params.width_max_px


def test_params_that_already_fit_change_nothing_that_matters():
    gray = scene((480, 640), 3.0, 9.0, "dark")
    first = propose(gray, 320, 240, DetectorParams.default())
    again = propose(gray, 320, 240, first.params)
    assert again.changes == {}
    assert "Proposed" in again.explanation


def test_a_click_at_the_frame_edge_still_measures():
    shape = (480, 640)
    gray = scene(shape, 5.0, 10.0, "dark")
    x, _ = on_line(shape, 5.0, 0.0, along_px=-240.0)  # the target's top end, on row 0
    c = propose(gray, x, 0.0, DetectorParams.default())
    assert c.polarity == "dark" and angle_error_deg(c.angle_deg, 5.0) <= 2.0


@pytest.mark.parametrize("x, y, message", [
    (40.0, 40.0, "no target under the click"),     # plain seabed
    (640.0, 10.0, "outside"),                       # one past the last column
    (-1.0, 10.0, "outside"),
    (float("nan"), 10.0, "outside"),
])
def test_clicks_off_any_target_are_refused_with_a_reason(x, y, message):
    gray = scene((480, 640), 5.0, 10.0, "dark")
    with pytest.raises(ValueError, match=message):
        propose(gray, x, y, DetectorParams.default())


def test_tiny_and_flat_frames_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="at least 16 px"):
        propose(np.zeros((8, 8), np.uint8), 4, 4, DetectorParams.default())
    with pytest.raises(ValueError, match="no target under the click"):
        propose(np.full((16, 16), 100, np.uint8), 8, 8, DetectorParams.default())
    with pytest.raises(ValueError, match="2-D"):
        propose(np.zeros((20, 20, 3), np.uint8), 4, 4, DetectorParams.default())
    tiny = scene((24, 32), 0.0, 4.0, "dark")
    assert propose(tiny, 16, 12, DetectorParams.default()).polarity == "dark"


# --- the REST API, through a real server -------------------------------------------------------------

@pytest.fixture(scope="module")
def server(tmp_path_factory):
    server = ServerProcess(tmp_path_factory.mktemp("calibrate"), "--source", SAMPLE_CLIP)
    yield server
    server.kill()


def paused_frame(server, params_version: int) -> tuple[dict, dict]:
    """Once a frame was detected with ``params_version``, pause the clip; the steering answer
    of the frame it holds, and that frame's truth. (A frame detected just before a change
    would otherwise be held with the params before it.)"""
    server.wait_for(lambda: server.steering()["params_version"] == params_version,
                    what=f"a frame detected with params version {params_version}")
    server.client.post("/api/source/control", json={"action": "pause"}).raise_for_status()
    steering = server.wait_for(lambda: (s := server.steering())["frame_index"] is not None and s, what="a frame")
    assert steering["params_version"] == params_version
    return steering, sample_truth()[steering["source_frame"]]


def test_calibrate_proposes_previews_and_applies_only_on_confirm(server):
    wrong = server.client.patch("/api/params", json={**WRONG, "polarity": "bright"})
    wrong.raise_for_status()
    steering, truth = paused_frame(server, wrong.json()["version"])
    before = server.client.get("/api/params").json()
    rows = steering["frame_shape"][0]
    response = server.client.post("/api/calibrate", json={"x": truth["steering_x_px"], "y": rows / 2})
    assert response.status_code == 200, response.text
    proposal = response.json()
    assert proposal["frame_index"] == steering["frame_index"] and proposal["base_version"] == before["version"]
    assert proposal["changes"]["polarity"] == "dark" and proposal["changes"]["width_max_px"] > 4
    assert proposal["measured"]["polarity"] == "dark"
    assert abs(proposal["measured"]["width_input_px"][1] - truth["width_px"]) <= 4
    assert proposal["current"]["reliable"] is False  # the wrong params on this frame
    preview = proposal["preview"]
    assert preview["reliable"] and abs(preview["steering_x_px"] - truth["steering_x_px"]) < 6, preview
    assert proposal["confirm"] == {"method": "PATCH", "path": "/api/params", "body": proposal["changes"]}
    assert server.client.get("/api/params").json()["version"] == before["version"], "applied before confirm"

    applied = server.client.patch("/api/params", json=proposal["confirm"]["body"])
    assert applied.status_code == 200, applied.text
    state = applied.json()
    assert state["version"] == before["version"] + 1
    assert all(state["params"][k] == v for k, v in proposal["changes"].items())
    server.client.post("/api/source/control", json={"action": "resume"}).raise_for_status()
    right = on_the_cable(frames_after(server, state["version"], 30, timeout_s=20))
    assert right >= 27, f"{right}/30 frames reliable and on the cable"


@pytest.mark.parametrize("body, status, words", [
    ({"x": 5000, "y": 10}, 422, "outside"),
    ({"x": 20, "y": -3}, 422, "outside"),
    ({"x": "left", "y": 10}, 422, "x"),
    ({"x": 20}, 422, "y"),
    ({"x": 20, "y": 10, "z": 1}, 422, "z"),
])
def test_bad_clicks_get_4xx_with_a_message(server, body, status, words):
    response = server.client.post("/api/calibrate", json=body)
    assert response.status_code == status, response.text
    assert words in response.text


def test_a_click_on_plain_seabed_says_there_is_no_target(server):
    steering, truth = paused_frame(server, server.client.get("/api/params").json()["version"])
    rows, cols = steering["frame_shape"]
    x = (truth["steering_x_px"] + cols / 2) % cols  # half a frame away from the cable
    response = server.client.post("/api/calibrate", json={"x": x, "y": rows / 2})
    assert response.status_code == 422, response.text
    assert "no target under the click" in response.json()["detail"]
    server.client.post("/api/source/control", json={"action": "resume"}).raise_for_status()


def test_no_frame_yet_is_a_conflict_and_confirm_needs_the_token(start_server):
    server = start_server("--source", "/nonexistent/clip.mp4", env={"CABLETRACK_TOKEN": "sesame"})
    response = server.client.post("/api/calibrate", json={"x": 10, "y": 10})  # reads only: no token needed
    assert response.status_code == 409, response.text
    assert "no frame yet" in response.json()["detail"]
    assert server.client.patch("/api/params", json={"polarity": "dark"}).status_code == 401
