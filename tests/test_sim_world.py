"""The simulator's pure parts: the world, the vehicle, the camera's view and frames, the metrics.

Frames are rendered for real and checked against geometry computed independently from
the world (the cable's polyline projected into the image), not against the renderer's
own bookkeeping.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from cabletrack import Detector, DetectorParams
from cabletrack.sim.camera import Camera, cable_view, render, world_to_image
from cabletrack.sim.metrics import FrameRecord, RunSummary, summarise
from cabletrack.sim.vehicle import Pose, VehicleCommand, VehicleLimits, VehicleState, step
from cabletrack.sim.world import (
    REPORT_SEEDS, SCENARIOS, TUNING_SEEDS, Arc, Straight, build_path, scenario,
)

CAMERA = Camera()
ROWS, COLS = CAMERA.shape


def pose_on(sc, s_m: float, right_m: float = 0.0, turn_deg: float = 0.0) -> Pose:
    """A pose ``right_m`` to the right of the cable at ``s_m`` (negative: to its left, which
    puts the cable to starboard), heading along the cable turned ``turn_deg`` clockwise."""
    q = sc.path.point_at(s_m)
    h = sc.path.heading_at(s_m)
    return Pose(q[0] + right_m * math.cos(h), q[1] - right_m * math.sin(h), h + math.radians(turn_deg))


def projected_cols(sc, pose: Pose, rows: np.ndarray) -> np.ndarray:
    """Column where the cable's polyline, projected into the frame, crosses each row
    (the crossing nearest the frame centre); NaN where it does not."""
    img = world_to_image(pose, CAMERA, sc.path.points_m)
    out = np.full(rows.shape, np.nan)
    for k, r in enumerate(rows):
        a, b = img[:-1], img[1:]
        hit = (a[:, 1] - r) * (b[:, 1] - r) <= 0
        hit &= a[:, 1] != b[:, 1]
        if hit.any():
            t = (r - a[hit, 1]) / (b[hit, 1] - a[hit, 1])
            cols = a[hit, 0] + t * (b[hit, 0] - a[hit, 0])
            out[k] = cols[np.argmin(np.abs(cols - COLS / 2))]
    return out


def darkest_cols(gray: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Column of the least (smoothed) intensity on each row."""
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 2.0)
    return np.argmin(smooth[rows], axis=1).astype(np.float64)


def tightest_bend_s(sc) -> float:
    """Arc length at the middle of the path's tightest bend."""
    curvature = np.abs(np.diff(sc.path.headings_rad) / np.diff(sc.path.s_m))
    tight = curvature > 0.95 * curvature.max()
    return float(np.median(sc.path.s_m[:-1][tight]))


MIDDLE_ROWS = np.arange(ROWS // 2 - 40, ROWS // 2 + 41, 4)


# --- world ------------------------------------------------------------------------------

def test_straight_path_arc_length_and_closest_point():
    path = build_path((Straight(10.0),), start_m=(1.0, 2.0), start_heading_rad=0.0)   # due north
    assert path.length_m == pytest.approx(10.0)
    np.testing.assert_allclose(path.point_at(4.0), [1.0, 6.0])
    np.testing.assert_allclose(path.point_at(np.array([0.0, 25.0])), [[1.0, 2.0], [1.0, 12.0]])  # clipped
    assert path.heading_at(3.0) == pytest.approx(0.0)
    s, lateral = path.closest((1.5, 5.0))          # east of a northbound path: its right
    assert (s, lateral) == (pytest.approx(3.0), pytest.approx(0.5))
    s, lateral = path.closest((0.2, 9.0))
    assert (s, lateral) == (pytest.approx(7.0), pytest.approx(-0.8))


def test_arc_path_geometry_and_closest_point():
    # north, then a quarter turn clockwise of radius 4 m: centre (4, 0), ends at (4, 4) heading east
    path = build_path((Arc(4.0, 90.0),))
    assert path.length_m == pytest.approx(2 * math.pi)
    np.testing.assert_allclose(path.point_at(path.length_m), [4.0, 4.0], atol=1e-9)
    assert path.heading_at(path.length_m) == pytest.approx(math.pi / 2)
    radius = np.hypot(path.points_m[:, 0] - 4.0, path.points_m[:, 1])
    np.testing.assert_allclose(radius, 4.0, atol=1e-9)
    c45 = math.cos(math.pi / 4)
    # 1 m off a polyline of 5 cm chords on a 4 m radius, the foot strays ~6 mm along it
    s, lateral = path.closest((4 - 3 * c45, 3 * c45))     # inside the bend: right of a clockwise turn
    assert (s, lateral) == (pytest.approx(math.pi, abs=0.01), pytest.approx(1.0, abs=1e-4))
    s, lateral = path.closest((4 - 5 * c45, 5 * c45))
    assert (s, lateral) == (pytest.approx(math.pi, abs=0.01), pytest.approx(-1.0, abs=1e-4))


def test_pieces_join_smoothly():
    path = build_path((Straight(5.0), Arc(4.0, -90.0), Straight(3.0)))
    assert path.length_m == pytest.approx(8.0 + 2 * math.pi)
    steps = np.hypot(*np.diff(path.points_m, axis=0).T)
    np.testing.assert_allclose(steps, np.diff(path.s_m), rtol=1e-5)    # s is the arc length (chord: -7e-6)
    assert steps.max() <= 0.05 + 1e-9
    np.testing.assert_allclose(path.point_at(path.length_m), [-4.0 - 3.0, 9.0], atol=1e-9)
    assert path.heading_at(path.length_m) == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenarios_are_40_to_80_m_and_vary_with_the_seed(name):
    a, again, b = scenario(name, 0), scenario(name, 0), scenario(name, 100)
    assert 40.0 <= a.path.length_m <= 80.0
    assert a.name == name and a.description
    np.testing.assert_array_equal(a.path.points_m, again.path.points_m)
    assert a.layout_seed == again.layout_seed != b.layout_seed
    assert a.path.length_m != b.path.length_m
    assert 0 < a.cruise_length_m < a.path.length_m - a.start_s_m
    view = cable_view(a, a.start, CAMERA)       # the start is 0.3 m off and turned 10 deg
    assert abs(view.lateral_offset_m) == pytest.approx(0.3, abs=1e-6)
    assert abs(view.heading_error_deg) == pytest.approx(10.0, abs=1e-6)
    assert view.visible


def test_scenario_contents():
    assert set(SCENARIOS) >= {"straight", "curves", "gaps", "lighting", "lost_and_found", "turbid",
                              "chain_rope"}
    assert list(TUNING_SEEDS) == list(range(10)) and list(REPORT_SEEDS) == list(range(100, 110))
    with pytest.raises(KeyError, match="known"):
        scenario("nowhere")
    for seed in (0, 100):
        curves = scenario("curves", seed)
        tightest = 1 / np.abs(np.diff(curves.path.headings_rad) / np.diff(curves.path.s_m)).max()
        assert 4.0 - 1e-6 <= tightest <= 5.0
        gaps = scenario("gaps", seed).buried
        assert len(gaps) >= 4 and all(0.3 <= g.end_m - g.start_m <= 1.0 for g in gaps)
        lost = scenario("lost_and_found", seed)
        assert 3.0 <= lost.lost.end_m - lost.lost.start_m <= 4.0
        turn = lost.path.heading_at(lost.lost.end_m) - lost.path.heading_at(lost.lost.start_m)
        assert 5.0 <= abs(math.degrees(turn)) <= 15.0        # a slight bend inside the buried stretch
        assert lost.buried_at((lost.lost.start_m + lost.lost.end_m) / 2)
        lighting = scenario("lighting", seed)
        kinds = {lighting.lighting_at(s) for s in np.arange(0, lighting.path.length_m, 0.5)}
        assert kinds == {"natural", "spotlight"}
        chain_rope = scenario("chain_rope", seed)
        assert {chain_rope.kind_at(s) for s in np.arange(0, chain_rope.path.length_m, 0.5)} == \
            {"cable", "chain", "rope"}
        turbid = scenario("turbid", seed)
        assert max(turbid.turbidity_at(s) for s in np.arange(0, turbid.path.length_m, 0.5)) >= 0.9
        freeze = scenario("camera_freeze", seed)
        early, long = freeze.camera_freezes
        assert early.duration_s == 2.0 and early.at_m - freeze.start_s_m <= 3.0   # a 4 m test run reaches it
        assert 4.0 <= long.duration_s <= 6.0
        bend_ahead = freeze.path.heading_at(long.at_m + 3.0) - freeze.path.heading_at(long.at_m)
        assert abs(math.degrees(bend_ahead)) >= 5.0          # running on blind would leave the cable
        mooring = scenario("mooring_line", seed)
        along = np.arange(0, mooring.path.length_m, 0.5)
        assert {mooring.kind_at(s) for s in along} == {"chain"} and mooring.seabed.ripples == 0.0
        assert {mooring.lighting_at(s) for s in along} == {"natural", "spotlight"}


# --- vehicle ----------------------------------------------------------------------------

def run(command: VehicleCommand, seconds: float, heading_rad: float = 0.0, dt_s: float = 0.02) -> VehicleState:
    state = VehicleState(Pose(0.0, 0.0, heading_rad))
    for _ in range(round(seconds / dt_s)):
        state = step(state, command, dt_s)
    return state


def test_command_signs():
    ahead = run(VehicleCommand(surge=1.0), 2.0).pose                  # heading north
    assert ahead.y_m > 0.5 and abs(ahead.x_m) < 1e-9
    right = run(VehicleCommand(sway=1.0), 2.0).pose
    assert right.x_m > 0.3 and abs(right.y_m) < 1e-9                  # starboard of north is east
    turned = run(VehicleCommand(yaw_rate=1.0), 1.0).pose
    assert turned.heading_rad > 0.2                                   # clockwise seen from above
    east = run(VehicleCommand(surge=1.0, sway=1.0), 2.0, heading_rad=math.pi / 2).pose
    assert east.x_m > 0.5 and east.y_m < -0.3                          # facing east, starboard is south


def test_limits_and_clipping():
    state = run(VehicleCommand(surge=1.0, sway=-1.0, yaw_rate=1.0), 5.0)
    limits = VehicleLimits()
    assert state.surge_mps == pytest.approx(limits.surge_max_mps, rel=1e-4)
    assert state.sway_mps == pytest.approx(-limits.sway_max_mps, rel=1e-4)
    assert math.degrees(state.yaw_rate_rad_s) == pytest.approx(limits.yaw_rate_max_dps, rel=1e-4)
    command = VehicleCommand(surge=7.0, sway=-3.0, yaw_rate=float("nan"))
    assert (command.surge, command.sway, command.yaw_rate) == (1.0, -1.0, 0.0)
    assert run(command, 5.0).surge_mps == pytest.approx(limits.surge_max_mps, rel=1e-4)


def test_first_order_response():
    tau = VehicleLimits().time_constant_s
    assert 0.3 <= tau <= 0.5
    for dt in (tau, 0.01):                         # exact whatever the step
        state = run(VehicleCommand(surge=1.0), tau, dt_s=dt)
        assert state.surge_mps == pytest.approx(0.5 * (1 - math.exp(-1)), rel=1e-9)
        assert state.pose.y_m == pytest.approx(0.5 * (tau - tau * (1 - math.exp(-1))), rel=1e-9)
    coasting = step(state, VehicleCommand(), tau)  # and it slows down as it sped up
    assert coasting.surge_mps == pytest.approx(state.surge_mps * math.exp(-1), rel=1e-9)


# --- camera: the view and the frames ------------------------------------------------------

POSES = {                       # (right_m, turn_deg)
    "on the cable": (0.0, 0.0),
    "cable to starboard": (-0.4, 0.0),
    "cable to port": (0.4, 0.0),
    "turned clockwise": (0.0, 20.0),
    "turned anticlockwise": (0.0, -20.0),
    "off and turned": (-0.3, 12.0),
}


@pytest.fixture(scope="module")
def straight():
    return scenario("straight", 3)


@pytest.mark.parametrize("case", list(POSES))
def test_rendered_cable_lies_on_the_view_line(straight, case):
    right_m, turn_deg = POSES[case]
    pose = pose_on(straight, 20.0, right_m, turn_deg)
    gray, view = render(straight, pose, CAMERA, frame_index=5, time_s=0.2)
    assert gray.shape == CAMERA.shape and gray.dtype == np.uint8
    assert view.visible and view.kind == "cable" and view.width_px == pytest.approx(8.0)
    assert view.lateral_offset_m == pytest.approx(-right_m, abs=1e-9)
    assert view.heading_error_deg == pytest.approx(turn_deg, abs=1e-9)
    # the line of the view against the cable projected from the world
    expected = projected_cols(straight, pose, MIDDLE_ROWS)
    slope = math.tan(math.radians(view.angle_deg))
    np.testing.assert_allclose(view.steering_x_px + slope * (MIDDLE_ROWS - ROWS / 2), expected, atol=0.05)
    assert abs(view.sag_px) < 0.05
    # and the pixels: the darkest column of the middle rows follows it
    assert np.median(np.abs(darkest_cols(gray, MIDDLE_ROWS) - expected)) <= 2.0
    # a straight cable's cross-track distance is the vehicle's distance from it
    assert view.cross_track_px == pytest.approx(view.lateral_offset_m * CAMERA.px_per_m, abs=1e-6)


def test_sign_conventions(straight):
    to_starboard = cable_view(straight, pose_on(straight, 20.0, right_m=-0.4), CAMERA)
    assert to_starboard.lateral_offset_m > 0
    assert to_starboard.cross_track_px > 0 and to_starboard.steering_x_px > COLS / 2
    to_port = cable_view(straight, pose_on(straight, 20.0, right_m=0.4), CAMERA)
    assert to_port.cross_track_px < 0 and to_port.steering_x_px < COLS / 2
    # Vehicle turned 20 deg anticlockwise from the cable = the cable turned 20 deg clockwise
    # from the vehicle: ahead (image up) the cable bears right, so its upper end lies right
    # of its lower end; the lower end lies further LEFT, hence angle_deg = -20.
    cable_clockwise = cable_view(straight, pose_on(straight, 20.0, turn_deg=-20.0), CAMERA)
    assert cable_clockwise.angle_deg == pytest.approx(-20.0, abs=1e-6)
    assert cable_clockwise.heading_error_deg == pytest.approx(-20.0, abs=1e-6)
    gray, _ = render(straight, pose_on(straight, 20.0, turn_deg=-20.0), CAMERA, 0, 0.0)
    top, bottom = darkest_cols(gray, np.array([60, ROWS - 60]))
    assert top - bottom == pytest.approx((ROWS - 120) * math.tan(math.radians(20.0)), abs=4.0)


def test_curve_bow_and_chord(straight):
    curves = scenario("curves", 3)
    s = tightest_bend_s(curves)
    for right_m in (0.0, -0.3):
        pose = pose_on(curves, s, right_m)
        gray, view = render(curves, pose, CAMERA, 2, 0.1)
        assert view.visible and abs(view.sag_px) > 30           # a 4-5 m radius across a 4 m footprint
        expected = projected_cols(curves, pose, MIDDLE_ROWS)
        assert np.median(np.abs(darkest_cols(gray, MIDDLE_ROWS) - expected)) <= 2.0
        # the chord plus the parabolic bow reproduce the cable over its extent
        rows = np.arange(30, ROWS - 30, 10)
        a = math.radians(view.angle_deg)
        u, n = np.array([math.sin(a), math.cos(a)]), np.array([math.cos(a), -math.sin(a)])
        centre = np.array([COLS / 2, ROWS / 2])
        extent_px = ROWS * abs(math.cos(a)) + COLS * abs(math.sin(a))
        truth = np.stack([projected_cols(curves, pose, rows), rows], axis=1)
        truth = truth[~np.isnan(truth[:, 0])]
        fraction = (truth - centre) @ u / extent_px + 0.5
        along = (fraction - view.extent[0]) / (view.extent[1] - view.extent[0])
        across = (truth - centre) @ n - view.cross_track_px
        np.testing.assert_allclose(across, view.sag_px * 4 * along * (1 - along), atol=4.0)
        # the chord's ends lie on the cable at the frame border
        ends = centre + (np.array(view.extent)[:, None] - 0.5) * extent_px * u + view.cross_track_px * n
        assert np.all((ends.min(axis=1) <= 1e-6) | (ends[:, 0] >= COLS - 1 - 1e-6) | (ends[:, 1] >= ROWS - 1 - 1e-6))


@pytest.mark.parametrize("case", ["on the cable", "cable to starboard", "turned clockwise"])
def test_detector_finds_the_rendered_cable(straight, case):
    right_m, turn_deg = POSES[case]
    gray, view = render(straight, pose_on(straight, 30.0, right_m, turn_deg), CAMERA, 9, 0.3)
    d = Detector(DetectorParams.default()).detect(gray, polarity="dark")
    assert d.found
    assert d.steering_x_px == pytest.approx(view.steering_x_px, abs=10.0)


def test_spotlight_cable_is_bright_and_found():
    lit = scenario("lighting", 0)
    s = (lit.lighting[0].start_m + lit.lighting[0].end_m) / 2
    gray, view = render(lit, pose_on(lit, s, -0.2), CAMERA, 1, 0.0)
    assert view.lighting == "spotlight"
    profile = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 2.0)[ROWS // 2]
    on = int(round(view.steering_x_px))
    assert profile[on] > np.median(profile[on - 60:on + 60]) + 15
    d = Detector(DetectorParams.default()).detect(gray, polarity="bright")
    assert d.found and d.steering_x_px == pytest.approx(view.steering_x_px, abs=10.0)


def test_buried_stretches_are_invisible():
    sc = scenario("gaps", 1)
    gap = max(sc.buried, key=lambda g: g.end_m - g.start_m)
    pose = pose_on(sc, (gap.start_m + gap.end_m) / 2)
    gray, view = render(sc, pose, CAMERA, 4, 0.0)
    assert view.visible and view.buried
    assert any(a < 0.5 < b for a, b in view.gaps)           # the frame centre is in a gap
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 2.0)
    col = int(round(view.steering_x_px))
    buried_rows = np.arange(ROWS // 2 - 10, ROWS // 2 + 11)
    seen_rows = np.arange(10, 40)                          # 1.3-1.4 m ahead: well beyond the gap
    centre_s = (gap.start_m + gap.end_m) / 2
    assert not np.any(sc.buried_at(centre_s + np.linspace(1.2, 1.5, 7)))
    background = np.median(smooth[:, col - 60:col + 60], axis=1)
    assert np.mean(background[seen_rows] - smooth[seen_rows, col]) > 20      # cable there
    assert np.mean(background[buried_rows] - smooth[buried_rows, col]) < 6   # none in the gap


def test_lost_stretch_shows_no_cable():
    sc = scenario("lost_and_found", 0)
    pose = pose_on(sc, (sc.lost.start_m + sc.lost.end_m) / 2)
    gray, view = render(sc, pose, CAMERA, 0, 0.0)
    assert view.crosses and not view.visible and view.buried
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 2.0)
    expected = projected_cols(sc, pose, MIDDLE_ROWS)
    on = smooth[MIDDLE_ROWS, np.round(expected).astype(int)]
    assert abs(float(np.mean(on - np.median(smooth[MIDDLE_ROWS], axis=1)))) < 6
    assert json.loads(json.dumps(view.to_dict()))["visible"] is False


def test_chain_links_stay_on_the_cable():
    sc = scenario("chain_rope", 0)
    chain = next(k for k in sc.kinds if k.value == "chain")
    s = (chain.start_m + chain.end_m) / 2
    profiles = []
    for moved_m in (0.0, 0.03):                         # 0.03 m forward: 4.8 px down the frame
        gray, view = render(sc, pose_on(sc, s + moved_m), CAMERA, 0, 0.0)
        assert view.kind == "chain" and view.width_px == pytest.approx(12.8)
        col = int(round(view.steering_x_px))
        profiles.append(gray[:, col - 3:col + 4].astype(np.float32).mean(axis=1))
    before, after = profiles
    shifts = np.arange(-10, 11)
    scores = [correlation(after[60 + d:ROWS - 60 + d], before[60:-60]) for d in shifts]
    assert shifts[int(np.argmax(scores))] in (4, 5) and max(scores) > 0.8


def highpass(gray: np.ndarray) -> np.ndarray:
    g = gray.astype(np.float32)
    return g - cv2.GaussianBlur(g, (0, 0), 12.0)


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def test_seabed_is_fixed_to_the_world(straight):
    far = Pose(40.0, -30.0, 0.3)                        # well away from the cable: only seabed
    assert not cable_view(straight, far, CAMERA).crosses
    here = highpass(render(straight, far, CAMERA, 0, 0.0)[0])
    # 0.1 m forward: the seabed slides 16 px down the frame (other frame: other noise)
    ahead = highpass(render(straight, Pose(far.x_m + 0.1 * math.sin(0.3), far.y_m + 0.1 * math.cos(0.3), 0.3),
                           CAMERA, 1, 0.0)[0])
    shifts = np.arange(-30, 31)
    scores = [correlation(ahead[40 + d:ROWS - 40 + d, 20:-20], here[40:-40, 20:-20]) for d in shifts]
    assert shifts[int(np.argmax(scores))] == 16 and max(scores) > 0.6
    # a quarter turn clockwise: the seabed turns a quarter anticlockwise in the frame
    turned = highpass(render(straight, Pose(far.x_m, far.y_m, 0.3 + math.pi / 2), CAMERA, 2, 0.0)[0])
    square = slice(COLS // 2 - ROWS // 2, COLS // 2 + ROWS // 2)
    inner = (slice(20, -20), slice(20, -20))
    assert correlation(turned[:, square][inner], np.rot90(here[:, square])[inner]) > 0.6
    assert abs(correlation(turned[:, square][inner], np.rot90(here[:, square], -1)[inner])) < 0.2


# --- metrics ------------------------------------------------------------------------------

def test_metrics_of_a_known_run():
    t = np.arange(101) * 0.1                           # 10 s at 10 Hz, 0.5 m/s along the cable
    s = 2.0 + 0.05 * np.arange(101)
    tracked = np.ones(101, bool)
    tracked[20:30] = False                             # lost 1.0 s (to frame 30), then found
    tracked[50:53] = False                             # a 0.3 s dropout: not a loss
    tracked[90:] = False                               # lost for the last 1.0 s, never found
    in_view = np.ones(101, bool)
    in_view[20:30] = False
    buried = np.zeros(101, bool)
    buried[20:30] = True
    lateral = np.full(101, 0.1)
    lateral[20:30] = 0.9                                # over the buried stretch: not counted
    lateral[60] = -0.3
    records = [FrameRecord(float(t[i]), Pose(0.0, float(s[i]), 0.0), float(s[i]), float(lateral[i]),
                           bool(in_view[i]), bool(tracked[i]), bool(buried[i])) for i in range(101)]
    summary = summarise(records)
    assert isinstance(summary, RunSummary)
    assert summary.frames == 101
    assert summary.duration_s == pytest.approx(10.0)
    assert summary.path_length_m == pytest.approx(5.0)
    # steps from followed frames: 100 steps less 10 (lost) + 3 (dropout) + 10 (end), over the
    # 90 steps from frames over unburied cable
    assert summary.followed_fraction == pytest.approx(77 / 90)
    assert summary.cross_track_rms_m == pytest.approx(math.sqrt((90 * 0.01 + 0.09) / 91))
    assert summary.cross_track_max_m == pytest.approx(0.3)
    assert (summary.losses, summary.reacquired) == (2, 1)
    assert summary.longest_loss_s == pytest.approx(1.0)
    assert json.loads(json.dumps(summary.to_dict())) == summary.to_dict()


def test_metrics_edge_cases():
    still = [FrameRecord(0.1 * i, Pose(0, 0, 0), 3.0, 0.0, False, False, True) for i in range(5)]
    summary = summarise(still)
    assert summary.followed_fraction is None and summary.cross_track_rms_m is None
    assert summary.losses == 0                         # 0.4 s untracked is not a loss
    back_and_forth = [FrameRecord(0.1 * i, Pose(0, 0, 0), s, 0.0, True, i < 2, False)
                      for i, s in enumerate([0.0, 1.0, 0.5, 1.5])]
    summary = summarise(back_and_forth)                # forward 2.0 m, of which 1.0 m followed
    assert summary.path_length_m == pytest.approx(1.5)
    assert summary.followed_fraction == pytest.approx(0.5)
    with pytest.raises(ValueError):
        summarise([])
