"""REST behaviour and every bad-input case of the issue, against a real server."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from cabletrack.app.main import ensure_token
from cabletrack.app.settings import Settings
from conftest import ROOT, sample_truth

TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from conftest import ServerProcess
    server = ServerProcess(tmp_path_factory.mktemp("api"), "--source", "sway_drift", "--max-upload-mb", "1",
                           "--max-video-upload-mb", "2")
    yield server
    server.kill()


def sample_frame(index: int = 30) -> np.ndarray:
    capture = cv2.VideoCapture(str(ROOT / "sample_videos" / "sway_drift.mp4"))
    capture.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = capture.read()
    assert ok
    return frame


def encoded(ext: str, index: int = 30) -> bytes:
    ok, data = cv2.imencode(ext, sample_frame(index))
    assert ok
    return data.tobytes()


def errors_by_field(response) -> dict[str, str]:
    assert response.status_code == 422, response.text
    return {e["loc"][-1]: e["msg"] for e in response.json()["detail"]}


# --- POST /api/detect ----------------------------------------------------------------------------

@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tiff"])
def test_detect_raw_upload_finds_the_line(server, ext):
    response = server.client.post("/api/detect", content=encoded(ext), headers={"content-type": "application/octet-stream"})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["found"] and body["image_shape"] == [480, 640] and body["overrides"] == {}
    assert abs(body["steering_x_px"] - sample_truth()[30]["steering_x_px"]) < 10
    assert body["params_version"] == server.client.get("/api/params").json()["version"]


def test_detect_multipart_with_query_overrides(server):
    files = {"file": ("frame.png", encoded(".png"), "image/png")}
    response = server.client.post("/api/detect", params={"row_step": "4", "polarity": "dark", "refine": "false"},
                                  files=files)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["rows_used"] + body["rows_bypassed"] == 120 and body["params_version"] is None
    assert body["overrides"] == {"row_step": 4, "polarity": "dark", "refine": False}
    # the live params are untouched by an override
    assert server.client.get("/api/params").json()["params"]["row_step"] == 1


def test_detect_annotated_returns_the_image_with_the_live_overlays(server):
    plain = server.client.post("/api/detect", content=encoded(".png"),
                               headers={"content-type": "application/octet-stream"}).json()
    assert plain["annotated_jpeg_base64"] is None
    response = server.client.post("/api/detect", params={"annotated": "true"}, content=encoded(".png"),
                                  headers={"content-type": "application/octet-stream"})
    assert response.status_code == 200, response.text
    body = response.json()
    image = cv2.imdecode(np.frombuffer(base64.b64decode(body["annotated_jpeg_base64"]), np.uint8),
                         cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)
    # The fitted line is drawn red on the gray frame, along the cable, through the steering column.
    b, g, r = (image[..., k].astype(int) for k in range(3))
    red = (r - np.maximum(b, g)) > 60
    assert body["found"] and np.unique(np.nonzero(red)[0]).size > 300, "a line along the frame"
    middle = np.nonzero(red[238:243].any(axis=0))[0]
    assert middle.size and abs(np.median(middle) - body["steering_x_px"]) < 4
    bad = server.client.post("/api/detect", params={"annotated": "maybe"}, content=encoded(".png"),
                             headers={"content-type": "application/octet-stream"})
    assert errors_by_field(bad) == {"annotated": "must be true or false"}


def test_detect_rejects_what_is_not_an_image(server):
    for body in (b"hello, this is text", b"", b"GIF89a\x01\x00\x01\x00"):
        response = server.client.post("/api/detect", content=body)
        assert response.status_code == 415 and "PNG, JPEG, BMP or TIFF" in response.json()["detail"]
    truncated = encoded(".png")[:2000]
    response = server.client.post("/api/detect", content=truncated)
    assert response.status_code == 422 and "truncated or corrupt" in response.json()["detail"]
    response = server.client.post("/api/detect", files={"other": (None, "just a field")})
    assert response.status_code == 422 and "no file field" in response.json()["detail"]


def test_detect_rejects_oversized_uploads(server):
    big = np.random.default_rng(0).integers(0, 255, (1200, 1200), np.uint8)  # noise: PNG stays > 1 MiB
    data = cv2.imencode(".png", big)[1].tobytes()
    assert len(data) > 2**20
    response = server.client.post("/api/detect", content=data)
    assert response.status_code == 413 and "1 MiB" in response.json()["detail"]
    response = server.client.post("/api/detect", files={"file": ("big.png", data, "image/png")})
    assert response.status_code == 413


def test_detect_rejects_bad_overrides_per_field(server):
    response = server.client.post("/api/detect", params={"row_step": "x", "bogus": "1", "refine": "maybe"},
                                  content=encoded(".png"))
    errors = errors_by_field(response)
    assert set(errors) == {"row_step", "bogus", "refine"}
    assert "integer" in errors["row_step"] and "unknown parameter" in errors["bogus"]
    errors = errors_by_field(server.client.post("/api/detect", params={"row_step": "0", "width_max_px": "1"},
                                                content=encoded(".png")))
    assert set(errors) == {"row_step", "width_max_px"} and ">= 1" in errors["row_step"]


# --- params -------------------------------------------------------------------------------------------

def test_invalid_params_list_every_field_and_change_nothing(server):
    before = server.client.get("/api/params").json()
    errors = errors_by_field(server.client.patch("/api/params", json={
        "row_step": 0, "width_max_px": -3, "polarity": "sideways"}))
    assert set(errors) == {"row_step", "width_max_px", "polarity"}
    errors = errors_by_field(server.client.patch("/api/params", json={"row_step": "many", "no_such": 1}))
    assert {"row_step", "no_such"} <= set(errors)
    errors = errors_by_field(server.client.patch("/api/params", json={
        "width_min_px": before["params"]["width_max_px"] + 1}))
    assert "width_max_px" in errors["width_min_px"]
    assert server.client.get("/api/params").json() == before


def test_params_patch_coerces_and_records_its_source(server):
    response = server.client.patch("/api/params", params={"source": "ui"}, json={"angle_max_deg": 20})
    assert response.status_code == 200
    body = response.json()
    assert body["params"]["angle_max_deg"] == 20.0 and body["source"] == "ui"
    assert body["changed"] == {"angle_max_deg": 20.0}
    server.client.post("/api/presets/default/apply").raise_for_status()
    fields = server.client.get("/api/params/fields").json()
    assert {f["name"] for f in fields} == set(body["params"])


# --- presets -----------------------------------------------------------------------------------------

def test_preset_save_load_delete_and_reset(server):
    client = server.client
    client.patch("/api/params", json={"row_step": 3, "width_max_px": 30}).raise_for_status()
    saved = client.put("/api/presets/coarse")
    assert saved.status_code == 200 and saved.json()["params"]["row_step"] == 3
    assert (server.data_dir / "presets" / "coarse.json").is_file()
    assert {"name": "coarse", "builtin": False} in client.get("/api/presets").json()["presets"]

    reset = client.post("/api/presets/paper/apply").json()
    assert reset["source"] == "preset" and reset["params"]["threshold_mode"] == "mean"
    loaded = client.post("/api/presets/coarse/apply").json()
    assert loaded["params"]["row_step"] == 3 and loaded["params"]["width_max_px"] == 30

    explicit = client.put("/api/presets/fine", json={"params": {"row_step": 1, "gap_max_px": 0}})
    assert explicit.json()["params"]["gap_max_px"] == 0
    errors = errors_by_field(client.put("/api/presets/broken", json={"params": {"row_step": -1}}))
    assert "row_step" in errors and not (server.data_dir / "presets" / "broken.json").exists()

    assert client.delete("/api/presets/coarse").status_code == 204
    assert client.get("/api/presets/coarse").status_code == 404
    assert client.delete("/api/presets/coarse").status_code == 404
    assert client.delete("/api/presets/paper").status_code == 409
    assert client.put("/api/presets/default").status_code == 409
    client.post("/api/presets/default/apply").raise_for_status()


def test_params_name_the_preset_they_came_from_and_whether_edited(server):
    client = server.client
    state = client.post("/api/presets/default/apply").json()
    assert (state["preset"], state["preset_modified"]) == ("default", False)
    edited = client.patch("/api/params", json={"row_step": 4}).json()
    assert (edited["preset"], edited["preset_modified"]) == ("default", True)
    lighting = client.put("/api/lighting", json={"mode": "artificial"})
    assert lighting.status_code == 200
    back = client.patch("/api/params", json={"row_step": 1, "polarity": "dark"}).json()
    assert (back["preset"], back["preset_modified"]) == ("default", False), "edited back: the preset again"
    assert client.get("/api/params").json()["preset"] == "default"
    paper = client.post("/api/presets/paper/apply").json()
    assert (paper["preset"], paper["preset_modified"]) == ("paper", False)
    client.post("/api/presets/default/apply").raise_for_status()


def test_path_like_names_are_rejected(server):
    client = server.client
    for name in ("..", "a.b", "x" * 65, "..%2F..%2Fetc", "%2e%2e"):
        for response in (client.get(f"/api/presets/{name}"), client.put(f"/api/presets/{name}"),
                         client.get(f"/api/recordings/{name}")):
            assert response.status_code in (404, 422), (name, response.status_code)
    assert client.put("/api/presets/a.b").status_code == 422
    response = client.post("/api/recordings", json={"action": "start", "name": "../x"})
    assert response.status_code == 422
    assert not list(server.data_dir.parent.glob("x*")) and not (server.data_dir / "x.rrd").exists()


def test_unknown_source_and_preset_are_404(server):
    assert server.client.put("/api/source", json={"source": "sample:nope"}).status_code == 404
    assert server.client.put("/api/source", json={"source": "synthetic:nope"}).status_code == 404
    assert server.client.get("/api/presets/nope").status_code == 404
    assert server.client.post("/api/presets/nope/apply").status_code == 404


def test_docs_and_openapi(server):
    schema = server.client.get("/openapi.json").json()
    for path in ("/api/steering", "/api/detect", "/api/params", "/api/presets/{name}", "/api/lighting",
                 "/api/source", "/api/source/control", "/api/recordings", "/api/recordings/{recording_id}",
                 "/api/health", "/api/metrics", "/api/ui", "/api/rerun", "/api/stream.mjpg"):
        assert path in schema["paths"], path
    assert "SteeringResponse" in schema["components"]["schemas"]
    assert server.client.get("/docs").status_code == 200


# --- security ------------------------------------------------------------------------------------------

def test_token_guards_every_state_changing_call(start_server):
    server = start_server("--source", "sway_drift", env={"CABLETRACK_TOKEN": TOKEN})
    client = server.client
    calls = [("PATCH", "/api/params", {"row_step": 2}), ("PUT", "/api/lighting", {"mode": "artificial"}),
             ("PUT", "/api/presets/mine", None), ("DELETE", "/api/presets/mine", None),
             ("POST", "/api/presets/paper/apply", None), ("PUT", "/api/source", {"source": "sway_drift"}),
             ("POST", "/api/source/control", {"action": "pause"}), ("POST", "/api/recordings", {"action": "stop"})]
    for method, path, body in calls:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
            response = client.request(method, path, json=body, headers=headers)
            assert response.status_code == 401, (method, path, headers, response.status_code)
            assert "Bearer" in response.json()["detail"]
    assert client.get("/api/params").json()["version"] == 1  # nothing changed
    assert client.get("/api/steering").status_code == 200  # reading needs no token
    ok = client.patch("/api/params", json={"row_step": 2}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 200 and ok.json()["params"]["row_step"] == 2


def test_non_loopback_host_without_token_gets_a_generated_one():
    settings = Settings(host="0.0.0.0", _env_file=None)
    token = ensure_token(settings)
    assert token and settings.token.get_secret_value() == token and len(token) >= 24
    loopback = Settings(host="127.0.0.1")
    assert ensure_token(loopback) is None and loopback.token is None
    configured = Settings(host="192.168.1.5", token="given")
    assert ensure_token(configured) is None and configured.token.get_secret_value() == "given"


def test_missing_startup_source_is_an_error_state_not_a_crash(start_server):
    server = start_server("--source", "/no/such/clip.mp4")
    status = server.client.get("/api/source").json()
    assert status["state"] == "error" and "no such file" in status["message"]
    assert server.client.get("/api/health").json()["status"] == "ok"
    assert server.steering()["stale"] is True
    assert server.client.put("/api/source", json={"source": "sway_drift"}).status_code == 200
    # The worker opens the new source between frames: "opening" first on a busy machine.
    server.wait_for(lambda: server.client.get("/api/source").json()["state"] == "playing",
                    what="the sample clip playing")


def test_bad_startup_settings_exit_with_a_message(tmp_path):
    import subprocess
    import sys
    for args, needle in ((["--preset", "nope"], "unknown preset 'nope'"), (["--preset", "../x"], "bad name"),
                         (["--port", "99999"], "port")):
        run = subprocess.run([sys.executable, "-m", "cabletrack", "serve", "--data-dir", str(tmp_path), *args],
                             cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert run.returncode == 2 and needle in run.stderr, (args, run.stderr[-500:])


def test_sample_list_names_every_bundled_clip_and_scenario(server):
    samples = server.client.get("/api/source/samples").json()["samples"]
    names = {s["source"] for s in samples}
    assert {p.stem for p in (ROOT / "sample_videos").glob("*.mp4")} <= names
    assert "synthetic:sway_drift" in names
    clip = next(s for s in samples if s["source"] == "sway_drift")
    assert clip["frames"] == len(sample_truth("sway_drift")) and clip["fps"] == 30.0
    for sample in samples:  # every listed source can be played as named
        assert server.client.put("/api/source", json={"source": sample["source"]}).status_code == 200
    server.client.put("/api/source", json={"source": "sway_drift"}).raise_for_status()


def test_uploaded_video_and_image_play_and_bad_uploads_are_refused(server, tmp_path):
    client = server.client
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120), isColor=False)
    for k in range(10):
        frame = np.full((120, 160), 150, np.uint8)
        frame[:, 60 + k:66 + k] = 40
        writer.write(frame)
    writer.release()
    status = client.post("/api/source/upload", content=video.read_bytes())
    assert status.status_code == 200, status.text
    assert status.json()["kind"] == "file" and status.json()["spec"].startswith("upload:")
    assert list((server.data_dir / "uploads").glob("video-*"))

    ok, png = cv2.imencode(".png", np.full((60, 80), 90, np.uint8))
    image = client.post("/api/source/upload", files={"file": ("still.png", png.tobytes(), "image/png")})
    assert image.status_code == 200 and image.json()["kind"] == "folder"

    text = client.post("/api/source/upload", content=b"definitely not a video" * 10)
    assert text.status_code == 415 and "OpenCV can read" in text.json()["detail"]
    assert client.get("/api/source").json()["kind"] == "folder"  # still the last good source
    big = client.post("/api/source/upload", content=b"\0" * (3 * 2**20))
    assert big.status_code == 413 and "--max-video-upload-mb" in big.json()["detail"]
    client.put("/api/source", json={"source": "sway_drift"}).raise_for_status()
