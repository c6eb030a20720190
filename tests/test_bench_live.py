"""``cabletrack bench-live`` on a real server, short: on a clip it renders at a size of its own
(a real MPEG-4 file, decoded by the server) and with the web page open in Chromium, it must
report every figure, the decode among them, with sane values. Correctness, not timings."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from cabletrack.devtools import bench_live
from cabletrack.devtools.loadgen import CHROMIUM

COLS, ROWS = 480, 272


@pytest.fixture(scope="module")
def figures(tmp_path_factory) -> dict:
    if not CHROMIUM.is_file():
        pytest.skip("no /usr/bin/chromium: install Debian's chromium package (apt-get install chromium)")
    pytest.importorskip("playwright.async_api", reason="playwright is in the test extras")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert bench_live.main(["--resolution", f"{COLS}x{ROWS}", "--clip-seconds", "1",
                                "--clip-dir", str(tmp_path_factory.mktemp("clips")),
                                "--duration-s", "6", "--warmup-s", "2", "--json"]) == 0
    return json.loads(out.getvalue())


def test_every_key_is_there(figures):
    assert {"sustained_fps", "source_fps", "capture_to_steering_ms", "steering_client_ms", "rss_mb",
            "detect_ms", "decode_ms", "frame_shape", "page", "cpu_percent", "cpu_ms_per_frame", "targets"} <= set(figures)


def test_the_rendered_clip_is_what_the_server_decoded(figures):
    assert figures["frame_shape"] == [ROWS, COLS]
    assert figures["source_fps"] == 30
    assert 0 < figures["sustained_fps"] <= 31


def test_decode_is_timed_and_counted_in_capture_to_steering(figures):
    decode, latency = figures["decode_ms"], figures["capture_to_steering_ms"]
    assert 0 < decode["p50"] <= decode["p95"] <= decode["p99"] <= decode["max"] < 1000
    for q in ("p50", "p95", "p99"):
        assert decode[q] <= latency[q]
    assert 0 < figures["detect_ms"]["p50"] < latency["p50"]


def test_every_client_was_served(figures):
    assert figures["steering_requests"] > 100 and 0 < figures["steering_client_ms"]["p50"]
    assert all(n > 0 for n in figures["ws_messages"].values()) and figures["mjpeg_frames"] > 0
    assert figures["page"]["fps"] > 0 and figures["page"]["errors"] == []
    cpu = figures["cpu_percent"]
    assert cpu["server"] > 0 and cpu["page"] > 0 and cpu["machine"] >= 0.8 * cpu["server"]  # the server is part of the machine
    assert figures["cpu_ms_per_frame"]["server"] > 0 and figures["cpu_ms_per_frame"]["page"] > 0

