"""Security (issue 5): network-supplied paths and URLs, decompression bombs and frame sizes,
params whose Hough accumulator is too large, bearer tokens on every state-changing route,
loopback binds, and path-like names. Real servers on loopback, as in conftest.py."""

from __future__ import annotations

import json
import shutil
import struct
import zlib
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np
import psutil
import pytest
from starlette.routing import Route

from cabletrack.app.cli import build_parser
from cabletrack.app.limits import image_size
from cabletrack.app.params_store import PresetStore
from cabletrack.app.settings import Settings
from conftest import ROOT, SAMPLE_CLIP, ServerProcess, free_port
from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector.detect import accumulator_cells
from cabletrack.detector.hough import MAX_ACCUMULATOR_CELLS

TOKEN = "security-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# Legal field by field, but 3561 slopes x 55523 bins at 640x480: far over the cell limit.
# The finest legal search at native resolution: 1801 slopes x 1-px bins per pass. It fits a
# 640x480 frame (3.2 M cells), 1920x1080 (8.9 M) and 2560x1440 (11.8 M), not 3840x2160 (17.7 M):
# at the default processing width of 640 px no legal params can exceed the limit.
HUGE = {"processing_width_px": None, "angle_max_deg": 90.0, "angle_step_deg": 0.05,
        "intercept_bin_px": 1}
UHD = (2160, 3840)
ACCUMULATOR_FIELDS = {"angle_step_deg", "angle_max_deg", "intercept_bin_px", "processing_width_px"}


# --- helpers ---------------------------------------------------------------------------------------

def png_bomb(width: int, height: int) -> bytes:
    """An all-zero 1-bit gray PNG made with zlib row block by row block: it decodes to
    ``width * height`` bytes in OpenCV, but is never held decoded here."""
    row = b"\x00" * (1 + (width + 7) // 8)  # filter type 0, then the packed bits
    rows_per_block = max(1, 2**22 // len(row))
    compressor = zlib.compressobj(9)
    parts = []
    for first in range(0, height, rows_per_block):
        parts.append(compressor.compress(row * min(rows_per_block, height - first)))
    parts.append(compressor.flush())

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    header = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)  # bit depth 1, gray, no interlace
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b"")


def png(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def write_video(path: Path, width: int, height: int, n_frames: int = 8) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (width, height), isColor=False)
    for k in range(n_frames):
        frame = np.full((height, width), 150, np.uint8)
        frame[:, width // 3 + k: width // 3 + k + max(2, width // 40)] = 40
        writer.write(frame)
    writer.release()
    return path


def detail_text(response) -> str:
    """The 4xx's message(s) as one string; fails when there is none."""
    detail = response.json()["detail"]
    text = detail if isinstance(detail, str) else " | ".join(e["msg"] for e in detail)
    assert len(text) > 20, response.text
    return text


def field_errors(response, where: str) -> dict[str, str]:
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert all(e["loc"][0] == where for e in detail), detail
    return {e["loc"][-1]: e["msg"] for e in detail}


def source_state(server: ServerProcess) -> dict:
    return server.client.get("/api/source").json()


def wait_playing(server: ServerProcess, spec: str) -> None:
    server.wait_for(lambda: (s := source_state(server))["spec"] == spec and s["state"] == "playing",
                    timeout_s=15.0, what=f"{spec} playing")


def assert_streaming(server: ServerProcess) -> None:
    assert server.client.get("/api/health").json()["status"] == "ok"
    first = server.steering()["frame_index"] or 0
    server.wait_for(lambda: (server.steering()["frame_index"] or 0) > first + 2, timeout_s=15.0,
                    what="frame_index to advance")


def listening(server: ServerProcess) -> dict[int, str]:
    """{port: address} of the server process's listening TCP sockets."""
    return {c.laddr.port: c.laddr.ip for c in psutil.Process(server.process.pid).net_connections("tcp")
            if c.status == psutil.CONN_LISTEN}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """Default limits, loopback, no token, playing the sample clip."""
    server = ServerProcess(tmp_path_factory.mktemp("security"), "--source", SAMPLE_CLIP)
    yield server
    server.kill()


# --- 1. network-supplied paths and URLs --------------------------------------------------------------

def test_put_source_plays_files_and_folders_inside_the_data_dir_and_sample_videos(server):
    clips = server.data_dir / "clips"
    clips.mkdir(exist_ok=True)
    clip = shutil.copy(ROOT / "sample_videos" / "turbid.mp4", clips / "mine.mp4")
    frames = server.data_dir / "frames"
    frames.mkdir(exist_ok=True)
    (frames / "a.png").write_bytes(png(np.full((48, 64), 120, np.uint8)))
    for spec in (str(clip), str(frames), "sample_videos/turbid.mp4",  # relative to the server's cwd
                 f"{server.data_dir}/frames/../clips/mine.mp4", "turbid", "sample:lost_found",
                 "synthetic:sway_drift"):
        response = server.client.put("/api/source", json={"source": spec})
        assert response.status_code == 200, (spec, response.text)
        assert response.json()["state"] in ("opening", "playing"), (spec, response.json())
    server.client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()


def test_put_source_refuses_host_paths_outside_the_allowed_folders(server, tmp_path):
    outside = write_video(tmp_path / "outside.avi", 64, 48)
    (server.data_dir / "escape").unlink(missing_ok=True)
    (server.data_dir / "escape").symlink_to(tmp_path)  # inside by name, outside once resolved
    (server.data_dir / "link.avi").unlink(missing_ok=True)
    (server.data_dir / "link.avi").symlink_to(outside)
    before = source_state(server)["spec"]
    for spec in (str(outside), str(tmp_path), "/etc/hostname", "/etc", "/no/such/file.mp4", "~",
                 "README.md", "tests/../README.md", f"{server.data_dir}/../{tmp_path.name}/outside.avi",
                 f"{server.data_dir}/escape/outside.avi", f"{server.data_dir}/link.avi",
                 "pipe:0", "subfile,,start,0,end,100,,:/etc/hostname", "concat:/etc/hostname|/etc/hostname"):
        response = server.client.put("/api/source", json={"source": spec})
        # a missing path is refused like an existing one: the answer tells nothing about the host
        assert response.status_code == 403, (spec, response.status_code, response.text)
        message = detail_text(response)
        assert str(server.data_dir.resolve()) in message and "POST /api/source/upload" in message, message
        assert "--source" in message
    assert source_state(server)["spec"] == before
    assert server.client.put("/api/source", json={"source": "no\x00such"}).status_code == 404


def test_put_source_refuses_urls_that_read_server_files_and_keeps_network_streams(server):
    for url in ("file:///etc/hostname", "FILE:///etc/hostname", "cache:///etc/hostname", "unix:///tmp/x.sock",
                "fd://0", "gopher://127.0.0.1/x", "data://text/plain,abc"):
        response = server.client.put("/api/source", json={"source": url})
        assert response.status_code == 403, (url, response.text)
        assert "rtsp" in detail_text(response) and "--source" in detail_text(response)
    for url in ("tcp://0.0.0.0:5000?listen", "tcp://127.0.0.1:5000?timeout=5&listen=1"):
        response = server.client.put("/api/source", json={"source": url})
        assert response.status_code == 403 and "listen" in detail_text(response), (url, response.text)
    # a network stream is accepted; nothing answers on this port, so the worker retries
    url = f"http://127.0.0.1:{free_port()}/stream.mjpg"
    response = server.client.put("/api/source", json={"source": url})
    assert response.status_code == 200 and response.json()["kind"] == "stream", response.text
    server.wait_for(lambda: source_state(server)["state"] == "reconnecting", what="the stream to be retried")
    server.client.put("/api/source", json={"source": "0"}).raise_for_status()  # a camera index is still fine
    server.client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()
    wait_playing(server, SAMPLE_CLIP)


# --- 2. decompression bombs and frame sizes ----------------------------------------------------------

@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tiff"])
@pytest.mark.parametrize("shape", [(48, 64), (480, 640, 3), (7, 1001), (2, 2)])
def test_image_size_reads_the_header_of_every_prefix_or_says_it_cannot(ext, shape):
    data = cv2.imencode(ext, np.random.default_rng(1).integers(0, 256, shape, dtype=np.uint8))[1].tobytes()
    assert image_size(data) == (shape[1], shape[0])
    # every cut through the headers, then a hundred further on (a TIFF's directory is at the end)
    for cut in [*range(min(len(data), 2048)), *range(2048, len(data), len(data) // 100 + 1)]:
        assert image_size(data[:cut]) in (None, (shape[1], shape[0])), cut
    assert image_size(memoryview(data)) == (shape[1], shape[0])


def test_image_size_of_forged_and_unusual_headers():
    assert image_size(png_bomb(30000, 30000)) == (30000, 30000)
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 2) + struct.pack(
        "<HHII", 256, 4, 1, 100000) + struct.pack("<HHII", 257, 3, 1, 50000) + b"\x00" * 4
    assert image_size(tiff) == (100000, 50000)
    big_endian = b"MM\x00*" + struct.pack(">I", 8) + struct.pack(">H", 2) + struct.pack(
        ">HHHH", 256, 3, 0, 1) + struct.pack(">HH", 7, 0) + struct.pack(">HHII", 257, 4, 1, 9)
    assert image_size(big_endian) == (7, 9)
    os2_bmp = b"BM" + b"\x00" * 12 + struct.pack("<IHH", 12, 300, 200)
    assert image_size(os2_bmp) == (300, 200)
    top_down = b"BM" + b"\x00" * 12 + struct.pack("<Iii", 40, 640, -480)
    assert image_size(top_down) == (640, 480)
    jpeg = bytearray(cv2.imencode(".jpg", np.zeros((16, 16), np.uint8))[1].tobytes())
    jpeg[2:2] = b"\xff\xff\xff"  # fill bytes before a marker are legal
    assert image_size(bytes(jpeg)) == (16, 16)
    for junk in (b"", b"\x89PNG\r\n\x1a\n" + b"\x00" * 8 + b"IHDX" + b"\x00" * 8, b"\xff\xd8\xff\xda\x00\x02",
                 b"\xff\xd8\xff\xe0\x00\x00", b"GIF89a" + b"\x00" * 20, b"II*\x00\xff\xff\xff\xff"):
        assert image_size(junk) is None, junk


def test_the_png_bomb_is_a_real_png():
    data = png_bomb(300, 200)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.shape == (200, 300) and not image.any()


def _forged(ext: str, width: int, height: int) -> bytes:
    """A small real image whose header claims ``width`` x ``height``: a decoder would try to
    allocate that much (and then fail), so only a check before decoding answers 413."""
    data = bytearray(cv2.imencode(ext, np.full((32, 32), 99, np.uint8))[1].tobytes())
    if ext == ".jpg":
        sof = data.index(b"\xff\xc0")
        data[sof + 5: sof + 9] = struct.pack(">HH", height, width)
    elif ext == ".bmp":
        data[18:26] = struct.pack("<ii", width, height)
    return bytes(data)


def test_decompression_bombs_are_refused_before_decoding_and_the_server_stays_healthy(server):
    bomb = png_bomb(30000, 30000)  # 900 MP: 900 MB once decoded, about 110 kB here
    assert len(bomb) < 1 << 20
    process = psutil.Process(server.process.pid)
    rss_before = process.memory_info().rss
    uploads = server.data_dir / "uploads"
    before = sorted(uploads.rglob("*")) if uploads.exists() else []
    for path in ("/api/detect", "/api/source/upload"):
        for body in (bomb, _forged(".jpg", 60000, 60000), _forged(".bmp", 50000, 50000)):
            response = server.client.post(path, content=body)
            assert response.status_code == 413, (path, response.status_code, response.text[:300])
            message = detail_text(response)
            assert "MP limit" in message and "--max-image-pixels" in message, message
        assert "30000x30000 px" in detail_text(server.client.post(path, content=bomb))
    multipart = server.client.post("/api/detect", files={"file": ("bomb.png", bomb, "image/png")})
    assert multipart.status_code == 413
    assert (sorted(uploads.rglob("*")) if uploads.exists() else []) == before  # nothing written
    assert source_state(server)["spec"] == SAMPLE_CLIP
    assert_streaming(server)
    # the same bomb as a file the worker opens: an error state, not 900 MB
    (server.data_dir / "bomb.png").write_bytes(bomb)
    (server.data_dir / "bombs").mkdir(exist_ok=True)
    (server.data_dir / "bombs" / "frame.png").write_bytes(bomb)
    for spec in (server.data_dir / "bomb.png", server.data_dir / "bombs"):
        response = server.client.put("/api/source", json={"source": str(spec)})
        assert response.status_code == 200, response.text
        status = server.wait_for(lambda: (s := source_state(server))["state"] == "error" and s, what="error state")
        assert "30000x30000 px" in status["message"] and "--max-image-pixels" in status["message"], status
    assert process.memory_info().rss - rss_before < 300 * 2**20  # one decoded bomb would be 900 MB
    server.client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()
    wait_playing(server, SAMPLE_CLIP)
    assert_streaming(server)


@pytest.fixture(scope="module")
def small_limit_server(tmp_path_factory):
    """--max-image-pixels 100000 (the sample clips' 640x480 is over it), started on a clip
    outside its data dir: the command line's --source may name any path."""
    outside = write_video(tmp_path_factory.mktemp("outside") / "small.avi", 160, 120)
    server = ServerProcess(tmp_path_factory.mktemp("small"), "--source", str(outside),
                           "--max-image-pixels", "100000")
    yield server
    server.kill()


def test_the_command_line_source_may_be_anywhere(small_limit_server):
    status = small_limit_server.wait_for(lambda: (s := source_state(small_limit_server))["state"] == "playing" and s,
                                         what="the command line's source playing")
    assert status["kind"] == "file" and "outside" in status["spec"], status
    assert small_limit_server.client.put("/api/source", json={"source": status["spec"]}).status_code == 403


def test_frame_size_limit_on_video_uploads_and_worker_sources(small_limit_server, tmp_path):
    server = small_limit_server
    big = write_video(tmp_path / "big.avi", 640, 480).read_bytes()
    response = server.client.post("/api/source/upload", content=big)
    assert response.status_code == 413, response.text
    assert "640x480 px" in detail_text(response) and "0.1 MP limit" in detail_text(response)
    assert not list((server.data_dir / "uploads").glob("video-*"))
    small = write_video(tmp_path / "small.avi", 320, 240).read_bytes()  # 76800 px
    assert server.client.post("/api/source/upload", content=small).status_code == 200
    response = server.client.post("/api/detect", content=png(np.full((480, 640), 99, np.uint8)))
    assert response.status_code == 413 and "640x480 px" in detail_text(response)
    # the worker: a file and a folder over the limit are error states; a good source recovers
    folder = server.data_dir / "big-frames"
    folder.mkdir()
    (folder / "a.png").write_bytes(png(np.full((48, 64), 99, np.uint8)))
    (folder / "b.png").write_bytes(png(np.full((480, 640), 99, np.uint8)))
    for spec in ("sample_videos/sway_drift.mp4", str(folder)):
        assert server.client.put("/api/source", json={"source": spec}).status_code == 200
        status = server.wait_for(lambda: (s := source_state(server))["state"] == "error" and s, what="error state")
        assert "640x480 px" in status["message"] and "0.1 MP limit" in status["message"], status
    server.client.put("/api/source", json={"source": "synthetic:sway_drift"}).raise_for_status()
    wait_playing(server, "synthetic:sway_drift")
    assert_streaming(server)


# --- 3. params whose accumulator is too large ----------------------------------------------------------

@pytest.mark.parametrize("shape", [(480, 640), (1080, 1920), (2, 2), (37, 5)])
@pytest.mark.parametrize("changes", [{"angle_max_deg": 45.0}, {"angle_max_deg": 25.0}, HUGE,
                                     {"angle_max_deg": 0.5, "angle_step_deg": 0.5},
                                     {"intercept_bin_px": 64, "angle_max_deg": 30.0}])
def test_accumulator_cells_is_what_the_detector_allocates(shape, changes):
    params = DetectorParams.default(**changes)
    cells = accumulator_cells(params, *shape)
    detector = Detector(params)
    if cells > MAX_ACCUMULATOR_CELLS:
        with pytest.raises(ValueError, match="cell limit"):
            detector.detect(np.full(shape, 120, np.uint8))
    else:
        detector.detect(np.full(shape, 120, np.uint8))
        allocated = [ws.tables.shape for _, ws in detector._geometry.workspaces]
        assert max(rows * cols for rows, cols in allocated) == cells


def test_the_detector_checks_each_pass_against_the_limit():
    params = DetectorParams.default(**HUGE)
    assert accumulator_cells(params, 1080, 1920) <= MAX_ACCUMULATOR_CELLS
    assert accumulator_cells(params, *UHD) > MAX_ACCUMULATOR_CELLS
    with pytest.raises(ValueError, match="cell limit"):
        Detector(params).detect(np.full(UHD, 120, np.uint8))
    # Any legal params fit once the frame is averaged down to the default processing width.
    assert accumulator_cells(params.replace(processing_width_px=640), *UHD) <= MAX_ACCUMULATOR_CELLS


def test_patch_preset_and_detect_refuse_a_too_large_accumulator_up_front(server):
    client = server.client
    uhd = png(np.full(UHD, 120, np.uint8))
    assert client.post("/api/source/upload", content=uhd).status_code == 200
    server.wait_for(lambda: server.steering()["frame_shape"] == list(UHD), what="the uploaded 4K frame")
    live = client.get("/api/params").json()
    cells = accumulator_cells(DetectorParams.default(**HUGE), *UHD)
    errors = field_errors(client.patch("/api/params", json=HUGE), "body")
    assert set(errors) == ACCUMULATOR_FIELDS
    for name, message in errors.items():
        assert f"{MAX_ACCUMULATOR_CELLS:,} allowed" in message and "3840x2160 px" in message, message
        assert f"{cells:,} cells" in message and "current source" in message, message
        assert name in message.rsplit(":", 1)[1], message  # ends with what to do with this field
    assert client.get("/api/params").json() == live  # the last good params stay
    # a preset cannot be saved that way, nor applied from a file put there by hand
    assert set(field_errors(client.put("/api/presets/huge", json={"params": HUGE}), "params")) == ACCUMULATOR_FIELDS
    assert not (server.data_dir / "presets" / "huge.json").exists()
    (server.data_dir / "presets").mkdir(exist_ok=True)
    (server.data_dir / "presets" / "huge.json").write_text(
        json.dumps(DetectorParams.default(**HUGE).to_dict()))
    assert set(field_errors(client.post("/api/presets/huge/apply"), "preset")) == ACCUMULATOR_FIELDS
    assert client.get("/api/params").json() == live
    # /api/detect: checked against the uploaded image's own shape
    errors = field_errors(client.post("/api/detect", params=HUGE, content=uhd), "query")
    assert set(errors) == ACCUMULATOR_FIELDS and "uploaded 3840x2160 px frame" in errors["angle_step_deg"]
    small = png(np.full((240, 320), 120, np.uint8))
    assert client.post("/api/detect", params=HUGE, content=small).status_code == 200
    # a change that leaves the accumulator alone, e.g. the vehicle's lighting call, is not checked
    assert client.put("/api/lighting", json={"mode": "artificial"}).status_code == 200
    client.post("/api/presets/default/apply").raise_for_status()
    client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()
    wait_playing(server, SAMPLE_CLIP)
    assert_streaming(server)


def test_params_that_fit_the_current_source_but_not_a_bigger_one_are_reported_by_the_worker(server):
    client = server.client
    assert client.patch("/api/params", json=HUGE).status_code == 200  # fine at 640x480
    big = png(np.full(UHD, 120, np.uint8))
    assert client.post("/api/source/upload", content=big).status_code == 200
    status = server.wait_for(lambda: "accumulator" in ((s := source_state(server))["message"] or "") and s,
                             what="the worker to report the accumulator")
    assert status["state"] == "playing" and "cell limit" in status["message"], status
    client.post("/api/presets/default/apply").raise_for_status()
    client.put("/api/source", json={"source": SAMPLE_CLIP}).raise_for_status()
    wait_playing(server, SAMPLE_CLIP)
    assert_streaming(server)


# --- 4. tokens and binds -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def token_server(tmp_path_factory):
    """Loopback with a token, starting on a missing clip so no frame has been seen yet."""
    server = ServerProcess(tmp_path_factory.mktemp("token"), "--source", "/no/such/clip.mp4",
                           env={"CABLETRACK_TOKEN": TOKEN})
    yield server
    server.kill()


def test_before_any_frame_params_are_checked_against_1080p(token_server):
    assert token_server.steering()["frame_index"] is None  # precondition: nothing played yet
    client = token_server.client
    # Native 1080p fits the finest search; the fallback shape is what was checked.
    assert accumulator_cells(DetectorParams.default(**HUGE), 1080, 1920) <= MAX_ACCUMULATOR_CELLS
    assert client.patch("/api/params", json=HUGE, headers=AUTH).status_code == 200
    client.post("/api/presets/default/apply", headers=AUTH).raise_for_status()


# Routes that take POST but change nothing: they stay open like every read.
READ_ONLY = {("POST", "/api/detect"): "runs the detector on the upload with the live params, stores nothing",
             ("POST", "/api/calibrate"): "proposes params from the newest frame and applies nothing: "
                                         "confirming is PATCH /api/params, which needs the token"}
# A request each read-only POST answers (its status is checked: open, and no server error).
READ_ONLY_EXAMPLES = {("POST", "/api/detect"): {"content": png(np.full((48, 64), 99, np.uint8))},
                      ("POST", "/api/calibrate"): {"json": {"x": 320, "y": 240}}}
# Catch-alls that answer 404 for every method and path the API does not have.
NOT_ROUTES = {"/api", "/api/{path:path}"}
# One real request per state-changing route, in an order in which each can succeed.
EXAMPLES = [
    ("PATCH", "/api/params", {"json": {"row_step": 2}}),
    ("PUT", "/api/lighting", {"json": {"mode": "artificial"}}),
    ("PUT", "/api/presets/{name}", {"path": {"name": "sec"}}),
    ("POST", "/api/presets/{name}/apply", {"path": {"name": "sec"}}),
    ("DELETE", "/api/presets/{name}", {"path": {"name": "sec"}}),
    ("PUT", "/api/source", {"json": {"source": SAMPLE_CLIP}}),
    ("POST", "/api/source/control", {"json": {"action": "pause"}}),
    ("POST", "/api/source/upload", {"content": png(np.full((48, 64), 99, np.uint8))}),
    ("POST", "/api/recordings", {"json": {"action": "start", "name": "sec"}}),
]


def state_changing_routes() -> set[tuple[str, str]]:
    """Every (method, path) that may change state: the documented operations (FastAPI 0.168
    includes routers lazily, so ``app.routes`` does not list theirs) and the app's own routes,
    documented or not."""
    from cabletrack.app.main import create_app
    app = create_app(Settings(_env_file=None))
    routes = {(method.upper(), path) for path, operations in app.openapi()["paths"].items()
              for method in operations}
    routes |= {(method, route.path) for route in app.routes if isinstance(route, Route)
               for method in route.methods}
    return {(m, p) for m, p in routes if m in ("POST", "PUT", "PATCH", "DELETE") and p not in NOT_ROUTES
            and (m, p) not in READ_ONLY}


def test_every_state_changing_route_needs_the_token(token_server):
    routes = state_changing_routes()
    assert {(m, p) for m, p, _ in EXAMPLES} == routes, "add a request for each new route to EXAMPLES"
    client = token_server.client
    client.put("/api/source", json={"source": SAMPLE_CLIP}, headers=AUTH).raise_for_status()
    wait_playing(token_server, SAMPLE_CLIP)
    version = client.get("/api/params").json()["version"]

    def send(method, path, request, headers):
        url = path.format(**request.get("path", {}))
        return client.request(method, url, json=request.get("json"), content=request.get("content"),
                              headers=headers)

    for method, path, request in EXAMPLES:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN},
                        {"Authorization": f"Basic {TOKEN}"}):
            response = send(method, path, request, headers)
            assert response.status_code == 401, (method, path, headers, response.status_code)
            assert "Bearer" in detail_text(response) and response.headers["www-authenticate"] == "Bearer"
    assert client.get("/api/params").json()["version"] == version  # nothing changed
    assert source_state(token_server)["spec"] == SAMPLE_CLIP and source_state(token_server)["state"] == "playing"
    assert not (token_server.data_dir / "presets").exists() and not (token_server.data_dir / "uploads").exists()
    for method, path, request in EXAMPLES:
        response = send(method, path, request, AUTH)
        assert response.status_code < 400, (method, path, response.status_code, response.text)
    client.post("/api/recordings", json={"action": "stop"}, headers=AUTH).raise_for_status()
    assert client.get("/api/params").json()["version"] > version
    # reads stay open
    for path in ("/api/steering", "/api/params", "/api/source", "/api/presets", "/api/recordings",
                 "/api/health", "/api/metrics", "/api/ui", "/api/params/fields", "/api/source/samples"):
        assert client.get(path).status_code == 200, path
    for (method, path), why in READ_ONLY.items():
        response = client.request(method, path, **READ_ONLY_EXAMPLES[method, path])
        assert response.status_code in (200, 422), (why, response.status_code, response.text)


def test_default_host_is_loopback(monkeypatch):
    monkeypatch.delenv("CABLETRACK_HOST", raising=False)
    assert build_parser().parse_args([]).host is None  # so the setting's default applies
    assert Settings(_env_file=None).host == "127.0.0.1" and Settings(_env_file=None).host_is_loopback


def test_http_viser_and_rerun_listen_on_loopback_only(server):
    ports = listening(server)
    for port in (server.port, server.viser_port, server.grpc_port):
        assert ports.get(port) == "127.0.0.1", (port, ports)
    assert all(ip in ("127.0.0.1", "::1") for ip in ports.values()), ports
    assert server.client.get("/api/ui").json()["viser_url"] == f"http://127.0.0.1:{server.viser_port}/"


def test_off_loopback_the_panel_refuses_and_changes_need_the_generated_token(start_server):
    # 0.0.0.0 is off loopback yet reachable through 127.0.0.1, so the test can talk to it
    server = start_server("--host", "0.0.0.0", "--source", SAMPLE_CLIP)
    assert server.client.get("/api/ui").json()["viser_url"] is None
    # Rerun's gRPC server binds in its own native thread, which can come after the API answers.
    ports = server.wait_for(lambda: (p := listening(server)).get(server.grpc_port) and p,
                            what="Rerun's gRPC port listening")
    assert server.viser_port not in ports, ports  # viser has no authentication: not started
    assert ports.get(server.port) == "0.0.0.0" and ports.get(server.grpc_port) == "0.0.0.0", ports
    log = server.log()
    assert "viser panel not started" in log and "no authentication" in log
    token = log.split("generated token ", 1)[1].split()[0]
    assert server.client.patch("/api/params", json={"row_step": 2}).status_code == 401
    assert server.client.get("/api/steering").status_code == 200
    ok = server.client.patch("/api/params", json={"row_step": 2}, headers={"Authorization": f"Bearer {token}"})
    assert ok.status_code == 200 and ok.json()["params"]["row_step"] == 2


# --- 5. names ----------------------------------------------------------------------------------------

BAD_NAMES = ["../x", "..", ".", "/etc/passwd", "a/b", "a\\b", "..\\..\\x", "C:\\x", "C:x", "a\x00b",
             "x" * 65, "", " ", "a.b", "näme"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_preset_store_refuses_path_like_names(tmp_path, name):
    store = PresetStore(tmp_path / "presets")
    for call in (lambda: store.save(name, DetectorParams.default()), lambda: store.load(name),
                 lambda: store.delete(name)):
        with pytest.raises(ValueError, match="bad name"):
            call()
    assert not any(tmp_path.rglob("*.json"))


def test_path_like_preset_and_recording_names_are_refused_over_http(server):
    client = server.client
    outside = server.data_dir.parent
    before = set(outside.rglob("*"))
    for name in BAD_NAMES:
        response = client.post("/api/recordings", json={"action": "start", "name": name})
        assert "name" in field_errors(response, "body"), name
    # "", "." and ".." never reach the server as a name in a URL: the client drops the segment
    for name in (n for n in BAD_NAMES if n not in ("", ".", "..")):
        url_name = quote(name, safe="")
        for response in (client.get(f"/api/presets/{url_name}"), client.put(f"/api/presets/{url_name}"),
                         client.delete(f"/api/presets/{url_name}"), client.post(f"/api/presets/{url_name}/apply"),
                         client.get(f"/api/recordings/{url_name}")):
            # a name with '/' no longer matches the route: the catch-all's 404 says so
            assert response.status_code in (404, 405, 422), (name, response.request.url, response.status_code)
            detail_text(response)
    assert set(outside.rglob("*")) - before == set()  # no preset, recording or folder created anywhere
    assert client.get("/api/recordings").json()["active"] is None
