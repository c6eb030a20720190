"""``cabletrack stress`` on a real server, shorter and with fewer clients: it must measure
what it says (every figure present, every client really connected and served, no errors),
and the never-reading clients must not grow the server's memory. Correctness, not timings."""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys

import pytest

from cabletrack.devtools import stress
from conftest import ROOT

WS_CLIENTS, MJPEG_CLIENTS, STEERING_RATE_HZ = 6, 3, 50.0
# Six of each kind. Were the server to buffer a copy of every frame for each (an MJPEG part
# is about 13 KB, a WebSocket message with arrays about 19 KB, 30 of each a second), they
# would add about 30 MB (MJPEG) and 45 MB (WebSocket) in the 13 s from their connecting to
# the end; the bound leaves room for the server's own drift, which the figure includes.
SLOW_CLIENTS = 6
SLOW_GROWTH_BOUND_MB = 8.0


@pytest.fixture(scope="module")
def figures() -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert stress.main(["--duration-s", "10", "--baseline-s", "3", "--ws-clients", str(WS_CLIENTS),
                            "--mjpeg-clients", str(MJPEG_CLIENTS), "--steering-rate-hz", str(STEERING_RATE_HZ),
                            "--slow-clients", str(SLOW_CLIENTS), "--json"]) == 0
    return json.loads(out.getvalue())


def test_no_errors(figures):
    assert figures["errors"] == []
    assert figures["targets"]["no errors"] is True


SNAPSHOT_SLACK_FRAMES = 5


def test_every_reader_kept_receiving_frames(figures):
    assert figures["frames_served"] > 0
    for key, clients in (("ws_messages", WS_CLIENTS), ("mjpeg_frames", MJPEG_CLIENTS)):
        readers = figures[key]
        assert readers["clients"] == clients
        assert readers["min"] > 0, f"a {key} client got nothing"
        # frames_served is a difference of frame indices read by the snapshots, and the readers'
        # counts are reset and copied a few HTTP round trips away from them: at 30 fps a reader
        # can count a few frames more than the indices say.
        assert readers["min"] <= readers["median"] <= figures["frames_served"] + SNAPSHOT_SLACK_FRAMES
        # Generous: a reader stalled for good would wait the whole 23 s of the two phases.
        assert readers["max_gap_s"] < 5.0


def test_the_steering_load_was_applied_and_answered(figures):
    steering = figures["steering"]
    assert steering["rate_hz"] == STEERING_RATE_HZ
    assert steering["scheduled"] >= 0.9 * STEERING_RATE_HZ * figures["loaded_s"]
    assert steering["answered"] == steering["scheduled"]
    latency = steering["latency_ms"]
    assert 0 < latency["p50"] <= latency["p95"] <= latency["p99"] <= latency["max"]


def test_the_never_reading_clients_were_attached_and_grew_no_memory(figures):
    # Connected for the whole loaded phase, or the RSS figure below would prove nothing.
    assert figures["slow_clients_attached_at_end"] == {"ws": SLOW_CLIENTS, "mjpeg": SLOW_CLIENTS,
                                                       "of": SLOW_CLIENTS}
    rss = figures["rss_mb"]
    assert len(rss["loaded_start_quarters_end"]) == 5 and all(mb > 50 for mb in rss["loaded_start_quarters_end"])
    assert rss["slow_clients_growth"] <= SLOW_GROWTH_BOUND_MB, rss


def test_every_figure_is_reported(figures):
    assert figures["fps"]["unloaded"] > 0 and figures["fps"]["loaded"] > 0
    assert figures["fps"]["ratio"] == pytest.approx(figures["fps"]["loaded"] / figures["fps"]["unloaded"])
    for phase in ("unloaded", "loaded"):
        assert figures["detect_ms"][phase]["p50"] > 0
        assert figures["capture_to_steering_ms"][phase]["p99"] > 0
    cpu = figures["cpu_percent_of_one_core"]
    assert cpu["server"] > 0 and cpu["readers"] > 0 and cpu["steering_load"] > 0 and cpu["machine"] > 0
    assert figures["readers_loop_lag_ms"]["p50"] is not None
    assert {"stream", "rerun"} <= set(figures["sink_drops"])
    assert len(figures["targets"]) == 5 and all(isinstance(ok, bool) for ok in figures["targets"].values())
    text = stress.format_figures(figures)
    for label in ("detector fps", "ratio", "GET /api/steering ms", "p99", "req/s", "WebSocket messages",
                  "MJPEG frames", "never-reading clients", "server RSS MB", "growth from never-readers",
                  "CPU, % of one core", "loop lag", "sink drops", "errors"):
        assert label in text
    assert text.count("[PASS]") + text.count("[MISS]") == 5


def test_the_command_runs_as_a_module():
    done = subprocess.run([sys.executable, "-m", "cabletrack", "stress", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    for option in ("--duration-s", "--baseline-s", "--ws-clients", "--mjpeg-clients", "--steering-rate-hz",
                   "--slow-clients", "--json"):
        assert option in done.stdout
