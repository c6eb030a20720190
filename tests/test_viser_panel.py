"""The viser panel, headless, through viser's real websocket protocol against a real server.

A browser's viser client speaks msgpack over a websocket with the subprotocol
``viser-v<version>``; the server counts it as connected only after its first
``ViewerCameraMessage``. Server-to-client frames are a 16-byte header (msgpack size,
compressed size, both little-endian u64), a zstd-compressed msgpack ``{"messages": [...]}``
and raw binary buffers; client-to-server frames are one plain msgpack message each.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from urllib.parse import urlparse

import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.sync.client import ClientConnection, connect

from cabletrack.app.settings import Settings
from cabletrack.app.sinks.viser_panel import FRAME_NODE, frame_click_px, frame_point_world, frame_rotation, refusal
from cabletrack.detector.params import FIELD_NAMES, field_specs
from conftest import SAMPLE_CLIP, ServerProcess, free_port, frames_after, on_the_cable, sample_truth

HEADER_BYTES = 16
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, -8.0, 5.0], "fov": 1.0,
          "near": 0.01, "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 0.0, 1.0]}


class ViserClient:
    """What the browser client does, minus the drawing."""

    def __init__(self, url: str):
        ws_url = url.replace("http://", "ws://", 1)
        self.ws: ClientConnection = connect(ws_url, subprotocols=[f"viser-v{viser.__version__}"])
        self._unzip = zstandard.ZstdDecompressor()
        self.send(CAMERA)  # registers us as a client: GUI callbacks ignore unregistered ones

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def messages(self, timeout_s: float) -> Iterator[dict]:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                raw = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            inner_bytes = int.from_bytes(raw[:8], "little")
            compressed_bytes = int.from_bytes(raw[8:HEADER_BYTES], "little")
            payload = self._unzip.decompress(raw[HEADER_BYTES:HEADER_BYTES + compressed_bytes],
                                             max_output_size=inner_bytes)
            yield from msgspec.msgpack.decode(payload)["messages"]

    def wait_for(self, predicate: Callable[[dict], bool], what: str, timeout_s: float = 10.0) -> dict:
        for message in self.messages(timeout_s):
            if predicate(message):
                return message
        raise AssertionError(f"no {what} from the viser server within {timeout_s} s")

    def controls(self, timeout_s: float = 10.0) -> dict[str, dict]:
        """Every GUI input's creation message by label, from the replay a new client gets."""
        found: dict[str, dict] = {}
        for message in self.messages(timeout_s):
            if message["type"] == "ReplayDoneMessage":
                return found
            label = message.get("props", {}).get("label") if isinstance(message.get("props"), dict) else None
            if message["type"].startswith("Gui") and label:
                found[label] = message
        raise AssertionError(f"the viser replay did not finish within {timeout_s} s")

    def set_value(self, control: dict, value) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": control["uuid"], "updates": {"value": value}})

    def close(self) -> None:
        self.ws.close()


def pushed_value(uuid: str, value) -> Callable[[dict], bool]:
    return lambda m: m["type"] == "GuiUpdateMessage" and m["uuid"] == uuid and m["updates"].get("value") == value


@pytest.fixture(scope="module")
def taken_port():
    """A port something else already listens on: viser must move off it and say where."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", free_port()))
        sock.listen()
        yield sock.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory, taken_port):
    server = ServerProcess(tmp_path_factory.mktemp("viser"), "--source", SAMPLE_CLIP,
                           "--viser-port", str(taken_port))
    yield server
    server.kill()


@pytest.fixture
def client(server):
    client = ViserClient(server.client.get("/api/ui").json()["viser_url"])
    yield client
    client.close()


def params(server: ServerProcess) -> dict:
    return server.client.get("/api/params").json()


def test_reports_the_port_viser_really_bound(server, taken_port):
    url = server.client.get("/api/ui").json()["viser_url"]
    assert url is not None, server.log()[-2000:]
    bound = urlparse(url).port
    assert bound != taken_port
    assert f":{bound}" in server.log()  # the printed URLs and the log name the same port
    with socket.create_connection(("127.0.0.1", bound), timeout=2):
        pass


def test_every_parameter_has_a_control(client):
    labels = client.controls()
    missing = [n for n in FIELD_NAMES if n not in labels and f"{n} (0 = off)" not in labels]
    assert missing == []
    # Each number's slider spans the field's whole range, so every value the params accept
    # can be set from the panel (the off position of a nullable field sits below it).
    for spec in field_specs():
        if spec["type"] not in ("int", "float"):
            continue
        props = (labels.get(spec["name"]) or labels[f"{spec['name']} (0 = off)"])["props"]
        assert props["max"] == spec["max"], (spec["name"], props["max"], spec["max"])
        assert props["min"] == (0 if spec["nullable"] else spec["min"]), spec["name"]


def test_a_slider_moved_over_the_protocol_changes_the_params(server, client):
    row_step = client.controls()["row_step"]
    before = params(server)
    target = before["params"]["row_step"] % 4 + 2
    client.set_value(row_step, target)
    after = server.wait_for(lambda: (p := params(server))["params"]["row_step"] == target and p,
                            what=f"row_step {target} in GET /api/params")
    assert after["source"] == "viser"
    assert after["version"] == before["version"] + 1
    time.sleep(0.5)
    assert params(server)["version"] == after["version"], "the panel wrote its own change back (echo loop)"
    assert server.wait_for(lambda: server.steering()["params_version"] == after["version"],
                           what="a frame detected with the new params")


def test_a_drag_ends_on_its_last_value(server, client):
    row_step = client.controls()["row_step"]
    before = params(server)["version"]
    drag = [1, 2, 3, 4, 5, 6, 7, 8, 7, 6, 5, 4, 3]
    for value in drag:
        client.set_value(row_step, value)
    server.wait_for(lambda: params(server)["params"]["row_step"] == drag[-1], what="the drag's last value")
    time.sleep(0.5)  # a late, stale value from the thread pool would land here
    state = params(server)
    assert state["params"]["row_step"] == drag[-1]
    assert state["version"] - before <= len(drag)


def test_a_rest_patch_moves_the_viser_control(server, client):
    row_step = client.controls()["row_step"]
    target = params(server)["params"]["row_step"] % 4 + 6
    response = server.client.patch("/api/params", json={"row_step": target})
    assert response.status_code == 200, response.text
    client.wait_for(pushed_value(row_step["uuid"], target), what=f"row_step control moved to {target}")
    time.sleep(0.5)
    state = params(server)
    assert (state["version"], state["source"]) == (response.json()["version"], "rest"), "echoed back to the store"


def test_the_readout_says_which_test_failed_and_why(server, client):
    server.client.post("/api/presets/default/apply").raise_for_status()
    server.client.patch("/api/params", json={"min_votes": 5000}).raise_for_status()

    def says_why(message: dict) -> bool:
        text = str(message.get("updates", {}).get("_markdown", "")) \
            if message["type"] == "GuiUpdateMessage" else ""
        return "**UNRELIABLE**" in text and "✗ votes" in text and "< 5000" in text \
            and "fewer than min_votes 5000" in text and "✓ vote_fraction" in text
    try:
        client.wait_for(says_why, "a readout naming the failed min_votes test")
    finally:
        server.client.post("/api/presets/default/apply").raise_for_status()


def test_an_invalid_combination_is_refused_and_the_control_springs_back(server, client):
    controls = client.controls()
    before = params(server)
    width_min = controls["width_min_px"]
    too_wide = before["params"]["width_max_px"] + 1
    client.set_value(width_min, too_wide)
    client.wait_for(pushed_value(width_min["uuid"], before["params"]["width_min_px"]),
                    what="width_min_px control back at the value in force")
    assert params(server)["version"] == before["version"]


def test_reset_to_paper_applies_the_preset_and_moves_the_controls(server, client):
    controls = client.controls()
    client.set_value(controls["reset to paper"], True)  # a button press is a value update to True
    client.wait_for(pushed_value(controls["threshold_mode"]["uuid"], "mean"), what="threshold_mode control at mean")
    state = params(server)
    assert (state["params"]["threshold_mode"], state["params"]["refine"], state["source"]) == ("mean", False, "viser")
    client.set_value(controls["reset to default"], True)
    client.wait_for(pushed_value(controls["threshold_mode"]["uuid"], "background"), what="threshold_mode back")


def test_pause_and_resume_buttons_drive_the_source(server, client):
    controls = client.controls()
    client.set_value(controls["pause"], True)
    server.wait_for(lambda: server.client.get("/api/source").json()["state"] == "paused", what="paused source")
    client.set_value(controls["resume"], True)
    server.wait_for(lambda: server.client.get("/api/source").json()["state"] == "playing", what="playing source")


def test_panel_refuses_hosts_it_cannot_protect():
    assert refusal(Settings(host="127.0.0.1")) is None
    assert refusal(Settings(host="localhost")) is None
    assert "no authentication" in refusal(Settings(host="0.0.0.0"))
    assert "no authentication" in refusal(Settings(host="192.168.1.20", token="secret"))


def test_a_click_on_the_frame_proposes_and_confirm_applies(server, client):
    """Params set wrong; a click on the cable in the 3-D view's frame (a SceneNodeClickMessage whose
    ray hits the frame node at the cable) proposes params and shows them; confirm applies them."""
    server.client.post("/api/presets/default/apply").raise_for_status()  # earlier tests moved row_step
    wrong = server.client.patch("/api/params", json={"polarity": "bright", "width_max_px": 3,
                                                     "background_window_px": 9, "contrast_min_gray": 60.0}).json()
    server.wait_for(lambda: server.steering()["params_version"] == wrong["version"], what="a frame with them")
    server.client.post("/api/source/control", json={"action": "pause"}).raise_for_status()
    controls = client.controls()
    steering = server.steering()
    truth = sample_truth()[steering["source_frame"]]
    shape = tuple(steering["frame_shape"])
    time.sleep(0.3)  # the panel's next tick puts the held frame on the frame node
    point = frame_point_world(truth["steering_x_px"], shape[0] / 2, shape)
    toward = frame_rotation() @ np.array([0.0, 0.0, 1.0])  # the node's normal, away from its face
    client.send({"type": "SceneNodeClickMessage", "name": FRAME_NODE, "instance_index": None,
                 "ray_origin": [float(v) for v in point - 10 * toward], "ray_direction": [float(v) for v in toward],
                 "screen_pos": [0.5, 0.5], "modifier": None, "owner": ""})
    confirm_uuid = controls["confirm calibration"]["uuid"]
    text, enabled = None, False
    for message in client.messages(10.0):  # one pass: both updates may come in one batch
        if message["type"] == "GuiUpdateMessage":
            updates = message["updates"]
            text = updates["_markdown"] if "Proposal" in str(updates.get("_markdown", "")) else text
            enabled |= message["uuid"] == confirm_uuid and updates.get("disabled") is False
        if text and enabled:
            break
    assert text and enabled, f"proposal text {text!r}, confirm enabled {enabled}"
    assert "| polarity | bright | **dark** |" in text and "preview **reliable**" in text, text
    assert params(server)["version"] == wrong["version"], "applied before confirm"

    client.set_value(controls["confirm calibration"], True)
    state = server.wait_for(lambda: (p := params(server))["version"] > wrong["version"] and p,
                            what="the confirmed calibration")
    assert (state["source"], state["params"]["polarity"]) == ("viser", "dark")
    assert state["params"]["width_max_px"] > 3 and state["params"]["contrast_min_gray"] < 60
    client.wait_for(pushed_value(controls["polarity"]["uuid"], "dark"), what="the polarity control at dark")
    server.client.post("/api/source/control", json={"action": "resume"}).raise_for_status()
    right = on_the_cable(frames_after(server, state["version"], 20))
    assert right >= 18, f"{right}/20 frames reliable and on the cable"
    server.client.post("/api/presets/default/apply").raise_for_status()


def test_a_frame_click_maps_to_the_frame_px_it_hit():
    shape = (480, 640)
    for x, y in ((0.5, 0.5), (320.0, 240.0), (639.0, 10.0)):
        point = frame_point_world(x, y, shape)
        toward = frame_rotation() @ np.array([0.0, 0.0, 1.0])
        assert frame_click_px(tuple(point - 3 * toward), tuple(toward), shape) == pytest.approx((x, y))
    toward = frame_rotation() @ np.array([0.0, 0.0, 1.0])
    beside = frame_point_world(700.0, 240.0, shape)  # right of the frame
    assert frame_click_px(tuple(beside - 3 * toward), tuple(toward), shape) is None
