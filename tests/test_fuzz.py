"""Fuzzing (issue 5): schemathesis on the app's own OpenAPI, hypothesis on the detector and
its params, and random bytes as uploads, against a real token-less loopback server."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error

from cabletrack.app.sources import SourceNotFound, resolve
from conftest import SAMPLE_CLIP, ServerProcess
from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector import letterbox
from cabletrack.detector.detect import MIN_LINE_POINTS, as_gray
from cabletrack.detector.linespace import PASS_HALF_RANGE_DEG
from cabletrack.detector.params import FIELD_NAMES, field_specs

FUZZ_SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                         suppress_health_check=list(HealthCheck))
CASES_TRIED: dict[str, int] = {}
_URL = re.compile(r"^[a-z][a-z0-9+.-]*://", re.IGNORECASE)


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    """No --token and bound to loopback: every state-changing call is open, so it is fuzzed."""
    server = ServerProcess(tmp_path_factory.mktemp("fuzz"), "--source", SAMPLE_CLIP,
                           "--max-upload-mb", "1", "--max-video-upload-mb", "2")
    yield server
    server.kill()


@pytest.fixture(scope="module")
def api_schema(fuzz_server):
    return schemathesis.openapi.from_url(f"{fuzz_server.url}/openapi.json")


def restore(server: ServerProcess) -> None:
    """Back to the sample clip, playing, with default params and no recording."""
    client = server.client
    client.post("/api/recordings", json={"action": "stop"})
    client.post("/api/presets/default/apply")
    client.put("/api/source", json={"source": SAMPLE_CLIP})
    client.post("/api/source/control", json={"action": "resume"})


def assert_streaming(server: ServerProcess) -> None:
    """The server answers and its worker keeps processing frames."""
    first = server.steering()["frame_index"] or 0
    server.wait_for(lambda: (server.steering()["frame_index"] or 0) > first + 3, timeout_s=15.0,
                    what="frame_index to advance")


# --- 1. schemathesis: the OpenAPI ----------------------------------------------------------------

def _unsafe_source(value: object) -> bool:
    """PUT /api/source values that would open a camera, a network stream or a host path:
    a camera index or URL can block the worker for seconds, so they are not fuzzed."""
    if not isinstance(value, str):
        return False
    text = value.strip()
    if not text:
        return False
    try:
        exists = Path(text).expanduser().exists()
    except (OSError, ValueError, RuntimeError):  # RuntimeError: "~user" with no such user
        exists = False
    return text.isdigit() or bool(_URL.match(text)) or exists


@schemathesis.check
def error_has_detail(ctx, response, case):
    """Every 4xx says what was wrong: a JSON body with a non-empty ``detail``."""
    if 400 <= response.status_code < 500:
        try:
            body = json.loads(response.text)
        except ValueError:
            raise AssertionError(f"{response.status_code} without a JSON body: {response.text[:200]!r}")
        detail = body.get("detail") if isinstance(body, dict) else None
        if not detail:
            raise AssertionError(f"{response.status_code} without a detail: {response.text[:200]!r}")
        if isinstance(detail, list):
            for entry in detail:
                assert isinstance(entry, dict) and entry.get("msg"), f"entry without a msg: {entry!r}"
    return None


def _operations() -> list[tuple[str, str]]:
    """Every documented operation but the endless streams (``/api/ws`` is not in OpenAPI)."""
    from cabletrack.app.main import create_app
    from cabletrack.app.settings import Settings
    paths = create_app(Settings()).openapi()["paths"]
    return [(method.upper(), path) for path, ops in paths.items() for method in ops
            if path not in ("/api/stream.mjpg", "/api/ws")]


OPERATIONS = _operations()


# schemathesis.pytest.from_fixture(...).parametrize() is not used: schemathesis 4.32's lazy
# loader writes ``request.node._nodeid``, which pytest 9.2 no longer has. The schema is still
# the one the live server serves; each operation is one test, with both generation modes.
@pytest.mark.parametrize("method, path", OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_openapi_no_server_errors_and_every_4xx_says_why(api_schema, fuzz_server, method, path):
    operation = api_schema[path][method]
    strategy = st.one_of(operation.as_strategy(GenerationMode.POSITIVE),
                         operation.as_strategy(GenerationMode.NEGATIVE))
    seen = []

    @FUZZ_SETTINGS
    @given(case=strategy)
    def run(case):
        if method == "PUT" and path == "/api/source" and isinstance(case.body, dict) \
                and _unsafe_source(case.body.get("source")):
            case.body = {**case.body, "source": "sample:no-such-clip"}
        response = case.call_and_validate(checks=[not_a_server_error, error_has_detail], timeout=20)
        seen.append(response.status_code)

    run()
    CASES_TRIED[f"{method} {path}"] = len(seen)
    assert seen


def test_server_keeps_streaming_after_the_openapi_fuzz(fuzz_server):
    restore(fuzz_server)
    assert_streaming(fuzz_server)


# --- 2. hypothesis: Detector.detect and DetectorParams -------------------------------------------

DTYPES = [np.uint8, np.uint16, np.int8, np.int16, np.int32, np.int64, np.float16, np.float32,
          np.float64, np.bool_, np.complex64, np.complex128]


def float_edges(dtype: np.dtype) -> list:
    """Edge values of a float (or complex) dtype's parts, each exactly representable in it:
    NaN, +-inf, the smallest subnormal, the smallest normal, the largest finite value, -0.0 and
    gray levels at the rounding edges. Hypothesis refuses an element the array cannot hold
    exactly (6e-8 becomes 5.96e-8 in float16), so the values are made in the dtype itself."""
    info = np.finfo(dtype)
    return [info.dtype.type(value) for value in (np.nan, np.inf, -np.inf, info.smallest_subnormal,
                                                 info.tiny, info.max, -0.0, 255.49, 255.5, -1e-9)]


@st.composite
def images(draw):
    """Arrays of any rank and dtype, including colour channels, NaN, inf, subnormal and huge
    values, and non-contiguous views."""
    dtype = np.dtype(draw(st.sampled_from(DTYPES)))
    rows, cols = draw(st.integers(0, 48)), draw(st.integers(0, 64))
    shape = draw(st.sampled_from([(rows, cols), (rows, cols, 3), (rows, cols, 4), (rows, cols, 1),
                                  (rows, cols, 2), (rows,), (), (rows, cols, 3, 2)]))
    if dtype.kind in "fc":
        part_bits = np.finfo(dtype).bits
        elements = st.one_of(st.floats(0, 255, width=part_bits), st.sampled_from(float_edges(dtype)))
        if dtype.kind == "c":
            elements = st.builds(complex, elements, st.sampled_from([0.0, 1.0]))
    else:
        elements = None  # any value of the dtype, from its min to its max
    base = draw(st.sampled_from(["flat", "filled"]))
    if base == "flat":
        image = np.full(shape, draw(elements) if elements is not None else
                        draw(hnp.from_dtype(dtype)), dtype=dtype)
    else:
        image = draw(hnp.arrays(dtype, shape, elements=elements))
    view = draw(st.sampled_from(["as is", "transposed", "strided", "fortran", "read-only"]))
    if image.ndim >= 2 and view == "transposed":
        image = np.swapaxes(image, 0, 1)
    elif image.ndim >= 2 and view == "strided":
        image = image[::2, ::-1]
    elif view == "fortran":
        image = np.asfortranarray(image)
    elif view == "read-only":
        image.flags.writeable = False
    return image


def _value_strategy(spec: dict) -> st.SearchStrategy:
    """Mostly legal values of a field, sometimes wrong types or out-of-range ones."""
    weird = st.sampled_from([None, "", "1", True, [], {}, float("nan"), float("inf"), -1, 10**30,
                             10**400, 1e308, -0.0, 2.5])
    if spec["type"] == "choice":
        legal = st.sampled_from(spec["choices"])
    elif spec["type"] == "bool":
        legal = st.booleans()
    elif spec["type"] == "int":
        legal = st.integers(int(spec.get("min", 0)), int(min(spec.get("max", 10**6), 512)))
    else:
        legal = st.floats(spec.get("min", -1e6), spec.get("max", 1e6))
    return st.one_of(legal, legal, legal, weird)


PARAM_DICTS = st.fixed_dictionaries({}, optional={s["name"]: _value_strategy(s) for s in field_specs()})
UNKNOWN_KEYS = st.dictionaries(st.from_regex(r"[a-z_]{1,10}", fullmatch=True).filter(lambda k: k not in FIELD_NAMES),
                               st.integers(), max_size=2)


def assert_consistent(d, image: np.ndarray, params: DetectorParams) -> None:
    rows, cols = image.shape[:2]
    assert d.frame_shape == (rows, cols)
    # Detected at the picture inside any black bars (a random frame may have some), averaged
    # down to processing_width_px.
    picture = letterbox.picture_box(as_gray(image))
    width = params.processing_width_px
    processing_rows, processing_cols = d.processing_shape
    assert processing_cols == (picture.shape[1] if width is None or picture.shape[1] <= width else width)
    assert processing_rows <= picture.shape[0] <= rows and picture.shape[1] <= cols
    assert 0 <= d.votes <= d.total_points == len(d.features) == len(d.voter_mask)
    assert int(d.voter_mask.sum()) == d.votes
    row_lines = math.ceil(processing_rows / params.row_step)
    scan_lines = d.rows_used + d.rows_bypassed
    if params.angle_max_deg > PASS_HALF_RANGE_DEG:  # the column pass, unless the row pass's reliable line ended the search
        assert scan_lines == row_lines + math.ceil(processing_cols / params.row_step) \
            or (scan_lines == row_lines and d.reliable), (scan_lines, row_lines)
    else:
        assert scan_lines == row_lines
    assert d.found == (d.votes >= MIN_LINE_POINTS)
    assert d.polarity_used in ("dark", "bright")
    assert not d.reliable or d.found
    assert math.isfinite(d.threshold) and math.isfinite(d.contrast_offset)
    assert 0.0 <= d.vote_fraction and 0.0 <= d.peak_margin <= 1.0
    assert d.histogram.shape == (256,) and int(d.histogram.sum()) > 0
    if d.total_points:
        assert d.features[:, 0].min() >= 0 and d.features[:, 0].max() < rows
        assert d.features[:, 1].min() >= 0 and d.features[:, 1].max() <= cols - 1
    if d.found:
        assert (d.steering_x_px is None) == (d.steering_offset is None)
        if d.steering_x_px is not None:
            assert -0.5 <= d.steering_x_px <= cols - 0.5 and -1.0 <= d.steering_offset <= 1.0
        assert -90.0 < d.angle_deg <= 90.0 and math.isfinite(d.cross_track_px)
        assert (d.slope is None) == (d.angle_deg == 90.0) == (d.intercept_px is None)
        if d.slope is not None:
            assert math.isfinite(d.slope) and math.isfinite(d.intercept_px)
        (r0, c0), (r1, c1) = d.ends_px
        assert 0 <= min(r0, r1) and max(r0, r1) <= rows and 0 <= min(c0, c1) and max(c0, c1) <= cols
    else:
        assert d.steering_x_px is None and d.ends_px is None
    # what the API sends: starlette refuses NaN, so must we
    json.dumps(d.to_dict(), allow_nan=False)
    json.dumps(d.to_dict(arrays=True), allow_nan=False)


def _barred_frame() -> np.ndarray:
    """A 20 x 38 frame with black bars left and right and a dark line between them."""
    frame = np.full((20, 38), 200, np.uint8)
    frame[:, :11] = frame[:, 27:] = 0
    frame[:, 18:20] = 40
    return frame


def _detect_or_value_error(detector: Detector, image, **kwargs):
    try:
        return detector.detect(image, **kwargs)
    except ValueError as exc:
        assert str(exc).strip(), "a ValueError without a message"
        return None


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(image=images(), preset=st.sampled_from(["paper", "default"]),
       polarity=st.sampled_from([None, "dark", "bright", "auto"]))
@example(image=_barred_frame(), preset="default", polarity="dark")  # black bars, a reliable line: found in CI
def test_detect_on_any_array_raises_value_error_or_is_consistent(image, preset, polarity):
    detector = Detector(DetectorParams.preset(preset))
    d = _detect_or_value_error(detector, image, polarity=polarity)
    if d is None:
        return
    assert image.dtype != np.bool_ and image.dtype.kind != "c", "bool/complex must be refused"
    assert_consistent(d, image, detector.params)
    # Same frame, same params, same answer (the detector keeps buffers between calls).
    again = detector.detect(image, polarity=polarity)
    assert again.to_dict().keys() == d.to_dict().keys()
    assert (again.votes, again.steering_x_px, again.total_points) == (d.votes, d.steering_x_px, d.total_points)


@settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
@given(values=PARAM_DICTS, unknown=UNKNOWN_KEYS, seed=st.integers(0, 2**16),
       shape=st.tuples(st.integers(2, 60), st.integers(2, 80)))
def test_params_raise_value_error_naming_fields_or_detect_consistently(values, unknown, seed, shape):
    changes = {**values, **unknown}
    try:
        params = DetectorParams.default().replace(**changes)
    except ValueError as exc:
        message = str(exc)
        assert message.startswith("invalid DetectorParams:")
        named = {line.split(":")[0].strip() for line in message.splitlines()[1:]}
        # a cross-field rule may name the partner field (background_window_px vs width_max_px)
        assert named and named <= set(FIELD_NAMES) | set(unknown), message
        for name in unknown:
            assert name in named
        return
    assert not unknown
    assert DetectorParams.from_dict(json.loads(json.dumps(params.to_dict(), allow_nan=False))) == params
    frame = np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)
    frame[:, shape[1] // 3: shape[1] // 3 + 3] //= 4  # a dark line, so something is found
    d = _detect_or_value_error(Detector(params), frame)
    if d is not None:
        assert_consistent(d, frame, params)


def test_non_arrays_and_unknown_polarities_are_value_errors():
    for bad in (None, 3, "frame", b"\x00" * 16, [[1, 2], [3, 4]], np.array([["a", "b"], ["c", "d"]]),
                np.zeros((4, 4), dtype=object), np.zeros((4, 4), dtype="datetime64[s]")):
        with pytest.raises(ValueError, match="."):
            Detector().detect(bad)
    for polarity in ("", "DARK", "sideways", 3):
        with pytest.raises(ValueError, match="polarity"):
            Detector().detect(np.zeros((8, 8), np.uint8), polarity=polarity)


# --- 3. random bytes as uploads ------------------------------------------------------------------

def _png(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def _small_video(tmp_dir: Path) -> bytes:
    path = tmp_dir / "small.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(6):
        frame = np.full((48, 64, 3), 150, np.uint8)
        frame[:, 20 + k:26 + k] = 40
        writer.write(frame)
    writer.release()
    return path.read_bytes()


_LINE = np.full((48, 64), 150, np.uint8)
_LINE[:, 30:34] = 40
SEEDS = {"png": _png(_LINE), "jpeg": cv2.imencode(".jpg", _LINE)[1].tobytes(),
         "bmp": cv2.imencode(".bmp", _LINE)[1].tobytes(), "tiff": cv2.imencode(".tiff", _LINE)[1].tobytes()}
MAGICS = [b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"BM", b"II*\x00", b"MM\x00*", b"RIFF", b"\x1aE\xdf\xa3",
          b"\x00\x00\x00\x18ftypmp42", b"GIF89a", b""]


@st.composite
def upload_bodies(draw, seeds: dict[str, bytes]):
    """Pure noise, noise behind a real magic number, truncated and bit-flipped real files."""
    kind = draw(st.sampled_from(["noise", "magic", "truncated", "flipped"]))
    if kind == "noise":
        return draw(st.binary(max_size=4096))
    if kind == "magic":
        return draw(st.sampled_from(MAGICS)) + draw(st.binary(max_size=2048))
    data = seeds[draw(st.sampled_from(sorted(seeds)))]
    if kind == "truncated":
        return data[:draw(st.integers(0, len(data)))]
    flipped = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        flipped[draw(st.integers(0, len(flipped) - 1))] ^= 1 << draw(st.integers(0, 7))
    return bytes(flipped)


def _send(server: ServerProcess, path: str, body: bytes, as_multipart: bool):
    if as_multipart:
        return server.client.post(path, files={"file": ("upload.bin", body, "application/octet-stream")})
    return server.client.post(path, content=body, headers={"content-type": "application/octet-stream"})


def _assert_clear_error(response) -> None:
    assert response.status_code in (413, 415, 422), (response.status_code, response.text[:300])
    detail = response.json()["detail"]
    assert isinstance(detail, str) and len(detail) > 10, detail


def test_random_bytes_to_detect_are_clear_errors_or_detections(fuzz_server):
    tried = []

    @settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(body=upload_bodies(SEEDS), as_multipart=st.booleans())
    def run(body, as_multipart):
        response = _send(fuzz_server, "/api/detect", body, as_multipart)
        tried.append(response.status_code)
        if response.status_code == 200:
            result = response.json()
            assert len(result["image_shape"]) == 2 and result["total_points"] >= result["votes"] >= 0
        else:
            _assert_clear_error(response)

    run()
    CASES_TRIED["uploads to POST /api/detect"] = len(tried)
    assert_streaming(fuzz_server)


def test_random_bytes_to_source_upload_are_clear_errors_and_streaming_goes_on(fuzz_server, tmp_path):
    seeds = {**SEEDS, "video": _small_video(tmp_path)}
    tried = []

    @settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(body=upload_bodies(seeds), as_multipart=st.booleans())
    def run(body, as_multipart):
        response = _send(fuzz_server, "/api/source/upload", body, as_multipart)
        tried.append(response.status_code)
        if response.status_code == 200:
            # accepted means playable: the detector must not fail on its frames
            status = fuzz_server.client.get("/api/source").json()
            assert status["state"] in ("opening", "playing", "ended"), status
            assert not (status["message"] or "").startswith("detector failed"), status
        else:
            _assert_clear_error(response)

    run()
    CASES_TRIED["uploads to POST /api/source/upload"] = len(tried)
    restore(fuzz_server)
    assert_streaming(fuzz_server)
    assert fuzz_server.process.poll() is None


# --- regressions found by the fuzzing above ------------------------------------------------------

def test_a_rejected_upload_does_not_delete_the_one_playing(fuzz_server):
    # Both used to be named uploads/image-<second>/frame.png: the rejected one deleted the first.
    good = fuzz_server.client.post("/api/source/upload", content=_png(_LINE))
    bad = fuzz_server.client.post("/api/source/upload", content=b"\x89PNG\r\n\x1a\nnot really")
    assert good.status_code == 200 and bad.status_code == 415
    assert_streaming(fuzz_server)
    assert fuzz_server.client.get("/api/source").json()["state"] == "playing"
    restore(fuzz_server)


def test_an_upload_the_detector_cannot_use_is_refused(fuzz_server):
    # A 1 px wide image used to be accepted (200), then every frame failed in the detector.
    response = fuzz_server.client.post("/api/source/upload", content=_png(np.full((2, 1), 99, np.uint8)))
    assert response.status_code == 422 and "at least 2x2" in response.json()["detail"]
    assert not [p for p in (fuzz_server.data_dir / "uploads").glob("image-*") if not any(p.iterdir())]


def test_an_int_too_large_for_a_float_is_a_field_error_not_a_crash(fuzz_server):
    with pytest.raises(ValueError, match="contrast_min_gray: must be a finite number"):
        DetectorParams.default(contrast_min_gray=10**400)
    # JSON integers are unbounded: this used to answer 500 (OverflowError)
    response = fuzz_server.client.patch("/api/params", content=b'{"contrast_min_gray": 1' + b"0" * 400 + b"}",
                                        headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text
    assert [e["loc"][-1] for e in response.json()["detail"]] == ["contrast_min_gray"]


def test_params_that_need_a_huge_accumulator_are_refused_not_allocated(fuzz_server):
    huge = {"processing_width_px": None, "angle_max_deg": 90.0, "angle_step_deg": 0.05,
            "intercept_bin_px": 1}
    # legal one by one, but 1801 slopes x 9841 bins for a native 4K frame's column pass would
    # be 3 buffers of 71 MB
    with pytest.raises(ValueError, match="accumulator.*cell limit"):
        Detector(DetectorParams.default(**huge)).detect(np.zeros((2160, 3840), np.uint8))
    image = _png(np.full((2160, 3840), 120, np.uint8))
    response = fuzz_server.client.post("/api/detect", params=huge, content=image)
    assert response.status_code == 422 and "intercept_bin_px" in {e["loc"][-1] for e in response.json()["detail"]}
    # the server keeps serving (the live refusal is in test_security.py)
    assert_streaming(fuzz_server)


def test_a_home_of_no_such_user_is_a_clear_error_not_a_crash(fuzz_server):
    # Path("~nobody-here").expanduser() raises RuntimeError: PUT /api/source used to answer 500
    with pytest.raises(SourceNotFound, match="no such file"):
        resolve("~no-such-user-here/clip.mp4")
    # from the network it is a path outside the data directory (test_security.py)
    response = fuzz_server.client.put("/api/source", json={"source": "~no-such-user-here/clip.mp4"})
    assert response.status_code == 403 and "outside" in response.json()["detail"]
    assert_streaming(fuzz_server)


def test_report_inputs_tried():
    """Prints the counts (run with -s); the README's fuzzing figures come from here."""
    print("\nfuzz inputs tried:", json.dumps(CASES_TRIED, indent=1))


SUBNORMAL_CHECK = """
import math, numpy as np
tiny = np.finfo(np.float64).tiny
assert tiny / 2 > 0 and np.float64(tiny) / 2 > 0, "flush-to-zero is on"
assert np.float32(np.finfo(np.float32).tiny) / np.float32(2) > 0, "flush-to-zero is on (float32)"
assert math.ulp(0.0) * 3 / 3 > 0, "subnormals are read as zero"
print("subnormals ok")
"""


def run_python(script: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)


def test_no_dependency_turns_on_flush_to_zero():
    """A shared library built with -ffast-math sets the CPU to flush subnormals to zero for the
    whole process when it loads; hypothesis then refuses subnormal test values and float code
    everywhere loses gradual underflow. Load everything the service and the tests load, use
    the native parts once, and check that subnormal arithmetic still works."""
    done = run_python("""
import tempfile
import cv2, numba, numpy as np, rerun as rr, viser, uvicorn, fastapi, httpx, websockets, psutil
import playwright.sync_api, schemathesis, hypothesis
from cabletrack import Detector, DetectorParams, Tracker
from cabletrack.app.main import create_app
from cabletrack.app.settings import Settings
from cabletrack.detector.synthetic import render_scene, random_spec
create_app(Settings(data_dir=tempfile.mkdtemp()))
gray = render_scene(random_spec(np.random.default_rng(3)))[0]
Detector(DetectorParams.default()).detect(gray, polarity="auto")
rec = rr.RecordingStream("ftz-check"); rec.memory_recording(); rec.log("image", rr.Image(gray))
cv2.imencode(".jpg", gray)
""" + SUBNORMAL_CHECK)
    assert done.returncode == 0 and "subnormals ok" in done.stdout, done.stderr[-3000:]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc to build a -ffast-math library")
def test_subnormal_check_catches_a_fast_math_library(tmp_path):
    source = tmp_path / "fast.c"
    source.write_text("int fast(void) { return 1; }\n")
    library = tmp_path / "libfast.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-ffast-math", "-o", str(library), str(source)], check=True)
    done = run_python(f"import ctypes; ctypes.CDLL({str(library)!r})\n" + SUBNORMAL_CHECK)
    assert done.returncode != 0 and "flush-to-zero is on" in done.stderr
