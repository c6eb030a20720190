"""The guidance controller: signs, limits and what it does without a line (app/guidance.py)."""

from __future__ import annotations

import pytest

from cabletrack.app.guidance import Controller, GuidanceConfig, follow_command
from cabletrack.app.mavlink_out import THROTTLE_NEUTRAL, manual_control_axes, validate_url

SHAPE = [480, 640]


def steering(angle_deg=0.0, cross_track_px=0.0, state="tracking", stale=False, frame_index=7):
    return {"frame_index": frame_index, "stale": stale, "age_ms": 30.0, "state": state, "frame_shape": SHAPE,
            "tracked_angle_deg": angle_deg, "tracked_cross_track_px": cross_track_px}


@pytest.mark.parametrize("cross_track_px, angle_deg, sway_sign, yaw_sign", [
    (80.0, 0.0, +1, 0),     # line right of centre: move to starboard
    (-80.0, 0.0, -1, 0),    # left: to port
    (0.0, 15.0, 0, -1),     # lower end right, so the line runs ahead to port: yaw to port
    (0.0, -15.0, 0, +1),    # lower end left: yaw to starboard
    (60.0, 10.0, +1, -1),
])
def test_the_command_points_towards_the_line_and_along_it(cross_track_px, angle_deg, sway_sign, yaw_sign):
    command = Controller().update(steering(angle_deg, cross_track_px), now_s=0.0)
    assert command.mode == "following" and command.frame_index == 7
    assert (command.sway > 0) - (command.sway < 0) == sway_sign
    assert (command.yaw_rate > 0) - (command.yaw_rate < 0) == yaw_sign
    assert command.surge > 0


def test_a_line_on_the_heading_and_under_the_vehicle_gives_cruise_only():
    c = GuidanceConfig()
    command = Controller(c).update(steering(0.0, 0.0), now_s=0.0)
    assert (command.surge, command.sway, command.yaw_rate) == (c.cruise_surge, 0.0, 0.0)


def test_a_side_on_line_is_turned_to_before_it_is_followed():
    c = GuidanceConfig(turn_in_place_deg=45.0)
    surge, _, yaw = follow_command(60.0, 0.0, 640, c)
    assert surge == 0.0 and yaw < 0
    surge_half, _, _ = follow_command(22.5, 0.0, 640, c)
    assert surge_half == pytest.approx(c.cruise_surge / 2)


def test_a_line_ahead_of_the_vehicle_moves_it_forward_along_the_normal():
    # A horizontal line (angle 90) above the centre: its normal n = (cos a, -sin a) points up
    # the image (rows decrease), which is forward; cross_track along n is positive.
    surge, sway, _ = follow_command(90.0, 100.0, 640, GuidanceConfig(turn_in_place_deg=45.0))
    assert surge > 0 and sway == pytest.approx(0.0, abs=1e-12)


def test_every_command_stays_within_its_limits():
    c = GuidanceConfig(surge_max=0.3, sway_max=0.2, yaw_rate_max=0.1)
    controller = Controller(c)
    for angle in (-89.0, -30.0, 0.0, 30.0, 90.0):
        for cross in (-320.0, -10.0, 0.0, 10.0, 320.0):
            command = controller.update(steering(angle, cross), now_s=0.0)
            assert abs(command.surge) <= 0.3 and abs(command.sway) <= 0.2 and abs(command.yaw_rate) <= 0.1


def test_stale_steering_is_neutral_at_once_even_while_tracking():
    controller = Controller()
    controller.update(steering(0.0, 50.0), now_s=0.0)
    command = controller.update(steering(0.0, 50.0, stale=True), now_s=0.05)
    assert command.neutral and command.mode == "stale"
    before_any_frame = {"frame_index": None, "stale": True, "age_ms": None, "state": "searching"}
    assert controller.update(before_any_frame, now_s=0.1).reason == "no frame yet"


def test_after_losing_the_line_it_holds_heading_slowly_then_stops():
    c = GuidanceConfig(hold_s=1.0, hold_surge=0.1)
    controller = Controller(c)
    controller.update(steering(5.0, 40.0), now_s=10.0)
    holding = controller.update(steering(state="coasting"), now_s=10.5)
    assert holding.mode == "holding" and (holding.surge, holding.sway, holding.yaw_rate) == (0.1, 0.0, 0.0)
    stopped = controller.update(steering(state="lost"), now_s=11.2)
    assert stopped.mode == "stopped" and stopped.neutral
    assert controller.update(steering(state="lost"), now_s=100.0).mode == "stopped"  # no search unless asked


def test_search_turns_on_the_spot_only_when_configured_and_after_its_delay():
    c = GuidanceConfig(hold_s=1.0, search=True, search_after_s=4.0, search_yaw_rate=-0.2)
    controller = Controller(c)
    controller.update(steering(), now_s=0.0)
    assert controller.update(steering(state="lost"), now_s=2.0).mode == "stopped"
    searching = controller.update(steering(state="lost"), now_s=4.5)
    assert searching.mode == "searching" and (searching.surge, searching.sway, searching.yaw_rate) == (0, 0, -0.2)
    assert controller.update(steering(3.0, 0.0), now_s=5.0).mode == "following"  # found again


def test_a_tracking_answer_without_a_line_is_not_followed():
    command = Controller().update({**steering(), "tracked_cross_track_px": None}, now_s=0.0)
    assert command.neutral and command.mode == "stopped"


@pytest.mark.parametrize("kwargs, words", [
    (dict(surge_max=1.5), "surge_max"),
    (dict(hold_surge=0.5, cruise_surge=0.4), "hold_surge"),
    (dict(hold_s=6.0, search_after_s=5.0), "hold_s"),
    (dict(turn_in_place_deg=0.0), "turn_in_place_deg"),
])
def test_config_that_does_not_fit_is_refused_with_its_name(kwargs, words):
    with pytest.raises(ValueError, match=words):
        GuidanceConfig(**kwargs)


def test_manual_control_axes_are_ardusubs_ranges():
    command = Controller().update(steering(10.0, 100.0), now_s=0.0)
    x, y, z, r = manual_control_axes(command)
    assert x == round(command.surge * 1000) and y == round(command.sway * 1000) and r == round(command.yaw_rate * 1000)
    assert z == THROTTLE_NEUTRAL == 500
    assert y > 0 and r < 0


@pytest.mark.parametrize("url", ["udpout:127.0.0.1:14550", "udpin:0.0.0.0:14550", "tcp:192.168.2.2:5760",
                                 "udpout:[::1]:14550", "/dev/ttyACM0,115200", "/dev/serial/by-id/usb-ArduSub"])
def test_mavlink_links_pymavlink_opens_are_accepted(url):
    assert validate_url(url) == url


@pytest.mark.parametrize("url", ["", "bogus", "udpout:127.0.0.1", "udpout:127.0.0.1:0", "udpout:host:99999",
                                 "http://192.168.2.2:14550", "file:/etc/passwd"])
def test_other_mavlink_links_are_refused_saying_what_is_accepted(url):
    with pytest.raises(ValueError, match="udpout:HOST:PORT"):
        validate_url(url)


def test_an_answer_that_goes_stale_before_the_next_tick_is_neutral_now():
    from cabletrack.app.guidance_loop import GuidanceLoop
    answer = {"stale": False, "state": "tracking", "frame_index": 7, "tracked_angle_deg": 5.0,
              "tracked_cross_track_px": 40.0, "frame_shape": [480, 640]}
    for age_ms, mode in [(440.0, "following"), (450.0, "following"), (451.0, "stale"), (499.0, "stale")]:
        loop = GuidanceLoop(lambda: {**answer, "age_ms": age_ms}, Controller(), None, rate_hz=20.0,
                            stale_after_ms=500.0)
        loop._tick(0.0, send_heartbeat=False)  # one tick, in this thread: no link, the command is kept
        assert loop.command.mode == mode, age_ms
