"""The closed loop through the real service: the simulator is its source, its MAVLink drives it
(issue 14, items 1 and 4). Runs use tuning seeds (0-9); the README reports seeds 100-109."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("pymavlink", reason="the simulator's autopilot needs the 'vehicle' extra")

from conftest import free_port  # noqa: E402
from cabletrack.app.sim_source import parse_options  # noqa: E402
from cabletrack.app.sources import SourceNotFound, resolve  # noqa: E402
from cabletrack.sim.run import RunRequest, run  # noqa: E402

TUNING_SEED = 3


def test_sim_specs_name_a_scenario_and_their_options():
    spec = resolve("sim:curves?seed=4&port=15000&length=2.5")
    assert (spec.kind, spec.target) == ("sim", "curves?seed=4&port=15000&length=2.5")
    options = parse_options(spec.target)
    assert (options.scenario, options.seed, options.port, options.length_m) == ("curves", 4, 15000, 2.5)


@pytest.mark.parametrize("spec, words", [
    ("sim:nowhere", "unknown simulator scenario"), ("sim:straight?speed=3", "unknown simulator option"),
    ("sim:straight?seed=x", "not a number"), ("sim:straight?port=70000", "port"),
    ("sim:straight?size=100x100", "size"), ("sim:straight?length=-1", "length"),
])
def test_bad_sim_specs_are_refused_saying_what_is_accepted(spec, words):
    with pytest.raises(SourceNotFound, match=words):
        resolve(spec)


def test_the_service_steers_the_simulated_vehicle_along_a_bend(tmp_path):
    # 3 m of the curves scenario: its first bend, from a start 0.3 m off the cable and 10 deg off its heading.
    result = run(RunRequest("curves", TUNING_SEED, "default", length_m=3.0), tmp_path)
    assert result["path_length_m"] >= 2.9
    assert result["commands_received"] > 0 and result["guidance_errors"] == 0
    assert result["followed_fraction"] >= 0.95
    assert result["cross_track_max_m"] <= 0.35      # the start's own offset, then closer
    assert result["losses"]["count"] == 0
    assert result["frames_polled"] >= 0.9 * result["frames"]  # the runner saw the service's verdicts
    assert result["loop_fps"] >= 20                 # frames at about the camera's 30 fps


def test_when_the_camera_hangs_the_commands_go_neutral_within_the_stale_limit(tmp_path):
    # camera_freeze's first freeze: 2 s without frames about 2.5 m in, then frames again.
    from cabletrack.app.settings import Settings
    settings = Settings()
    result = run(RunRequest("camera_freeze", TUNING_SEED, "default", length_m=4.0), tmp_path)
    (freeze,) = result["freezes"]
    assert freeze["duration_s"] == pytest.approx(2.0)
    # Guidance goes neutral at the last tick before the answer turns stale (stale_after_ms after
    # the last frame), so the vehicle has it by then; 30 ms for loopback UDP and scheduling.
    stale_s, period_s = settings.stale_after_ms / 1e3, 1.0 / settings.guidance_rate_hz
    assert stale_s - period_s - 0.03 <= freeze["neutral_after_s"] <= stale_s + 0.03
    assert freeze["travelled_m"] < 0.3                  # it slowed to a stop, not ran on for 2 s
    assert result["path_length_m"] >= 3.9               # and went on once frames came back
    assert result["losses"]["count"] == result["reacquired"] >= 1


def test_without_mavlink_commands_the_simulated_vehicle_does_not_move(start_server):
    # The control: the same source without --mavlink. The vehicle only moves on commands.
    server = start_server("--source", f"sim:straight?seed={TUNING_SEED}&port={free_port()}")
    sim = server.wait_for(lambda: (lambda s: s if s["frames"] > 60 else None)(server.client.get("/api/sim").json()),
                          timeout_s=30, what="60 simulated frames")
    assert sim["commands_received"] == 0 and sim["last_command"] is None
    assert abs(sim["travelled_m"]) < 0.01
    assert server.steering()["state"] == "tracking"  # the camera sees the cable; nothing acts on it


def test_sim_status_is_404_for_another_source(start_server):
    server = start_server("--source", "sway_drift")
    response = server.client.get("/api/sim")
    assert response.status_code == 404 and "sim:<scenario>" in response.json()["detail"]


def test_the_recording_has_the_map_of_the_run(start_server, tmp_path):
    from test_app_rerun import read_rrd
    path, port = tmp_path / "sim.rrd", free_port()
    server = start_server("--source", f"sim:straight?seed={TUNING_SEED}&port={port}",
                          "--mavlink", f"udpout:127.0.0.1:{port}", "--record", str(path))
    server.wait_for(lambda: server.client.get("/api/sim").json()["travelled_m"] > 0.5, timeout_s=30,
                    what="half a metre travelled")
    server.client.post("/api/recordings", json={"action": "stop"}).raise_for_status()
    records = server.client.get("/api/sim/records").json()
    server.stop()
    data = read_rrd(path)
    assert "/map/cable" in data
    vehicle = data["/map/vehicle"]
    assert len(vehicle) > 60
    column = next(k for k in next(iter(vehicle.values())) if k.endswith("positions"))
    # Each frame's point is the simulator's pose that frame (north logged as -y); the
    # recording's frame index counts the service's frames, which here are the simulator's.
    for frame, row in list(vehicle.items())[::20]:
        (x, y), = row[column]
        assert (x, -y) == pytest.approx((records[frame]["x_m"], records[frame]["y_m"]), abs=1e-4)
    track = [row[column][0] for _, row in sorted(vehicle.items())]
    assert math.dist(track[0], track[-1]) > 0.4  # it moved along the cable


def test_a_run_whose_vehicle_gets_no_further_ends_after_a_minute():
    from cabletrack.app.sim_source import NO_PROGRESS_END_S, SimSource
    source = SimSource(resolve(f"sim:straight?seed={TUNING_SEED}&fps=2&port={free_port()}"))  # no commands come
    try:
        frames = 0
        while source.read() is not None and frames < 1000:
            frames += 1
        assert frames == pytest.approx(NO_PROGRESS_END_S * 2, abs=2)
        assert source.end_reason == f"no progress along the cable for {NO_PROGRESS_END_S:.0f} s"
        assert source.status()["ended"] and source.read() is None
    finally:
        source.close()
