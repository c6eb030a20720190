"""Tracker: state machine hysteresis, gating, smoothing, re-acquisition, the detector's
prior hook and ``evaluate --tracking``."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from cabletrack.detector import evaluate
from cabletrack.detector.detect import PRIOR_CONTRAST_SHARE, Detection, Detector
from cabletrack.detector.params import DetectorParams
from cabletrack.detector.synthetic import SceneSpec, render_scene
from cabletrack.detector.track import (STATES, Tracker, TrackerParams, TrackPrior, aligned, line_look,
                                       steering_column, wrap_angle_deg)

ROWS, COLS = 480, 640
DT_S = 1 / 30


def fake(x_px: float | None, angle_deg: float = 0.0, reliable: bool = True,
         polarity: str = "dark", votes: int = 300, cross_track_px: float | None = None,
         shape: tuple[int, int] = (ROWS, COLS)) -> Detection:
    """A Detection with only what the tracker reads filled in (every other field None).

    The line crosses the middle row at ``x_px`` at ``angle_deg``; or, with ``x_px``
    None and ``cross_track_px`` given, lies ``cross_track_px`` from the centre (any
    orientation, the middle row crossed or not); with both None nothing is found.
    """
    rows, cols = shape
    found = x_px is not None or cross_track_px is not None
    if x_px is not None:
        cross_track_px = (x_px - cols / 2) * math.cos(math.radians(angle_deg))
    steering = steering_column(angle_deg, cross_track_px, shape) if found else None
    values = dict(
        found=found, reliable=reliable and found, steering_x_px=steering,
        steering_offset=None if steering is None else (steering - cols / 2) / (cols / 2),
        angle_deg=angle_deg if found else None, cross_track_px=cross_track_px,
        votes=votes if found else 0, total_points=votes, threshold=100.0, contrast_offset=6.0,
        polarity_used=polarity, rows_used=rows, rows_bypassed=0, vote_fraction=0.6,
        peak_margin=0.8, features=np.zeros((0, 2), np.float32), voter_mask=np.zeros(0, bool),
        histogram=np.zeros(256, np.int64), frame_shape=shape, processing_shape=shape,
        timings_ms={})
    return Detection(**{name: values.get(name) for name in Detection.__dataclass_fields__})


def states(tracker: Tracker, detections) -> list[str]:
    return [tracker.update(d, DT_S).state for d in detections]


def tracked(x_px: float = 300.0, **params) -> Tracker:
    tracker = Tracker(TrackerParams(**params))
    states(tracker, [fake(x_px)] * 5)
    assert tracker.state == "tracking"
    return tracker


def test_searching_becomes_tracking_after_n_consistent_reliable_frames():
    for n in (1, 3, 5):
        tracker = Tracker(TrackerParams(confirm_frames=n))
        got = states(tracker, [fake(300.0)] * (n + 1))
        assert got == ["searching"] * (n - 1) + ["tracking"] * 2


def test_an_unreliable_frame_restarts_the_count_and_inconsistent_frames_do_not_confirm():
    tracker = Tracker(TrackerParams(confirm_frames=3))
    assert states(tracker, [fake(300.0), fake(300.0), fake(300.0, reliable=False),
                            fake(300.0), fake(300.0)]) == ["searching"] * 5
    tracker = Tracker(TrackerParams(confirm_frames=3))
    assert states(tracker, [fake(100.0), fake(300.0), fake(500.0), fake(100.0)]) \
        == ["searching"] * 4
    state = tracker.update(fake(100.0), DT_S)
    assert not state.reliable and state.confidence < 0.5


def test_coasting_then_lost_then_searching():
    tracker = tracked(coast_frames=4)
    got = states(tracker, [fake(None)] * 6)
    assert got == ["coasting"] * 4 + ["lost"] * 2
    assert tracker.prior() is None
    last = tracker.update(fake(None), DT_S)
    assert last.confidence == 0.0 and not last.reliable
    assert states(tracker, [fake(200.0)] * 3) == ["searching", "searching", "tracking"]


def test_coasting_predicts_and_confidence_decays():
    tracker = Tracker(TrackerParams(coast_frames=10, coast_half_life_s=0.0))  # undamped
    for k in range(20):  # moving right at 60 px/s
        s = tracker.update(fake(300.0 + 2.0 * k), DT_S)
    assert s.state == "tracking" and s.cross_track_rate_px_s == pytest.approx(60.0, rel=0.05)
    coast = [tracker.update(fake(None), DT_S) for _ in range(5)]
    assert [c.state for c in coast] == ["coasting"] * 5
    assert coast[-1].steering_x_px == pytest.approx(338.0 + 2.0 * 5, abs=1.0)
    confidences = [s.confidence] + [c.confidence for c in coast]
    assert all(a > b for a, b in zip(confidences, confidences[1:]))
    assert coast[-1].frames_since_reliable == 5


def test_gating_rejects_a_jump_and_keeps_the_track():
    tracker = tracked(300.0)
    jump = tracker.update(fake(450.0), DT_S)
    assert jump.state == "coasting" and jump.gated_out
    assert jump.steering_x_px == pytest.approx(300.0, abs=1.0)
    assert jump.raw_steering_x_px == 450.0
    back = tracker.update(fake(300.5), DT_S)
    assert back.state == "tracking" and not back.gated_out
    # An angle jump is gated too.
    assert tracker.update(fake(300.5, angle_deg=20.0), DT_S).gated_out


def test_a_jump_that_persists_replaces_the_track():
    tracker = tracked(300.0, confirm_frames=3)
    got = [tracker.update(fake(450.0), DT_S) for _ in range(3)]
    assert [g.state for g in got] == ["coasting", "coasting", "tracking"]
    assert got[-1].steering_x_px == pytest.approx(450.0, abs=1.0)


def test_smoothing_reduces_jitter_on_a_noisy_track():
    rng = np.random.default_rng(0)
    t = np.arange(300) * DT_S
    truth = 320.0 + 80.0 * np.sin(2 * np.pi * t / 5.0)
    measured = truth + rng.normal(0.0, 2.0, t.size)
    raw_jitter = np.median(np.abs(np.diff(measured - truth)))
    jitters = []
    for params in (TrackerParams(noise_px=2.0), TrackerParams()):
        tracker = Tracker(params)
        out = np.array([tracker.update(fake(float(m)), DT_S).steering_x_px for m in measured])
        error = (out - truth)[10:]
        jitters.append(np.median(np.abs(np.diff(error))))
        assert jitters[-1] < 0.8 * raw_jitter
        assert np.median(np.abs(error)) < np.median(np.abs((measured - truth)[10:]))
    assert jitters[0] < 0.5 * raw_jitter  # matched measurement noise: well under half


def test_reacquisition_after_a_gap():
    tracker = tracked(300.0, coast_frames=5, confirm_frames=3)
    assert states(tracker, [fake(None)] * 20)[-1] == "lost"
    back = states(tracker, [fake(500.0)] * 4)
    assert back.index("tracking") == 2  # confirm_frames frames after the target returns
    assert tracker.prior().cross_track_px == pytest.approx(500.0 - COLS / 2, abs=1.0)


def test_prior_only_while_tracking_with_polarity_and_band():
    tracker = Tracker()
    assert tracker.prior() is None
    states(tracker, [fake(300.0, angle_deg=5.0, polarity="bright")] * 4)
    prior = tracker.prior()
    assert isinstance(prior, TrackPrior) and prior.polarity == "bright"
    assert prior.angle_deg == pytest.approx(5.0, abs=0.1)
    assert steering_column(prior.angle_deg, prior.cross_track_px, (ROWS, COLS)) \
        == pytest.approx(300.0, abs=0.5)
    assert prior.half_width_px >= TrackerParams().roi_min_half_width_px
    plain = Tracker(TrackerParams(roi=False, adaptive_polarity=False))
    states(plain, [fake(300.0)] * 4)
    assert plain.prior().half_width_px is None and plain.prior().polarity is None


def test_tracker_params_are_validated():
    with pytest.raises(ValueError, match="confirm_frames"):
        TrackerParams(confirm_frames=0)
    with pytest.raises(ValueError, match="model"):
        TrackerParams(model="kalman")
    with pytest.raises(ValueError, match="dt_s"):
        Tracker().update(fake(300.0), -1.0)
    assert set(STATES) == {"searching", "tracking", "coasting", "lost"}



# --- any orientation: the angle wraps at +-90, the offset with it ------------------------------

def test_angles_wrap_and_lines_align_across_90_degrees():
    assert wrap_angle_deg(91.0) == pytest.approx(-89.0) and wrap_angle_deg(-90.0) == 90.0
    assert wrap_angle_deg(270.0) == 90.0 and wrap_angle_deg(-181.0) == pytest.approx(-1.0)
    # -89 deg at offset 10 is the line at 91 deg with offset -10: 2 deg from 89.
    assert aligned(-89.0, 10.0, 89.0) == (pytest.approx(91.0), -10.0)
    assert aligned(30.0, 10.0, 20.0) == (30.0, 10.0)
    shape = (ROWS, COLS)
    assert steering_column(0.0, 50.0, shape) == pytest.approx(COLS / 2 + 50.0)
    assert steering_column(60.0, 50.0, shape) == pytest.approx(COLS / 2 + 100.0)
    assert steering_column(90.0, 0.0, shape) is None      # along the middle row
    assert steering_column(89.0, 100.0, shape) is None    # crosses it far outside the frame
    assert steering_column(-60.0, -170.0, shape) is None


def rotating(angles_deg, cross_track_px: float) -> list:
    """Detections of a line ``cross_track_px`` from the centre at each (unwrapped) angle,
    reported as the detector does: angle in (-90, 90], the offset of that representation."""
    out = []
    for a in angles_deg:
        wrapped = wrap_angle_deg(a)
        out.append(fake(None, angle_deg=wrapped,
                        cross_track_px=aligned(a, cross_track_px, wrapped)[1]))
    return out


def test_a_line_turning_through_horizontal_stays_tracked_across_the_wrap():
    truth = np.arange(60.0, 120.0, 1.0)  # 30 deg/s, through 90 (= -90) deg
    tracker = Tracker()
    got = [tracker.update(d, DT_S) for d in rotating(truth, 40.0)]
    after_confirm = got[2:]
    assert all(s.state == "tracking" and not s.gated_out for s in after_confirm)
    assert any(s.angle_deg > 85.0 for s in after_confirm) and any(s.angle_deg < -85.0 for s in after_confirm)
    for a, s in zip(truth[5:], got[5:]):
        angle, offset = aligned(s.angle_deg, s.cross_track_px, a)
        assert angle == pytest.approx(a, abs=0.5) and offset == pytest.approx(40.0, abs=1.0)
        assert -90.0 < s.angle_deg <= 90.0
        assert s.angle_rate_deg_s == pytest.approx(30.0, rel=0.1)
    # The offset flips sign with the angle: the same line, written the other way.
    before, after = next((p, q) for p, q in zip(got, got[1:]) if p.angle_deg > 0 > q.angle_deg)
    assert before.cross_track_px == pytest.approx(40.0, abs=1.0)
    assert after.cross_track_px == pytest.approx(-40.0, abs=1.0)
    # The prior follows the wrap too.
    prior = tracker.prior()
    assert aligned(prior.angle_deg, prior.cross_track_px, 120.0) \
        == (pytest.approx(120.0, abs=1.0), pytest.approx(40.0, abs=1.0))


def test_a_horizontal_line_is_tracked_with_no_steering_column():
    # Row 140 of 480: 100 px above the centre, drifting down at 30 px/s.
    offsets = 100.0 - np.arange(30) * 1.0
    tracker = Tracker()
    got = [tracker.update(fake(None, angle_deg=90.0, cross_track_px=float(d)), DT_S)
           for d in offsets]
    assert [s.state for s in got[2:]] == ["tracking"] * 28
    last = got[-1]
    assert last.steering_x_px is None and last.steering_offset is None
    assert last.raw_steering_x_px is None
    assert last.cross_track_px == pytest.approx(offsets[-1], abs=0.5)
    assert last.cross_track_rate_px_s == pytest.approx(-30.0, rel=0.1)
    prior = tracker.prior()
    assert abs(prior.angle_deg) == pytest.approx(90.0, abs=0.5)
    assert aligned(prior.angle_deg, prior.cross_track_px, 90.0)[1] == pytest.approx(offsets[-1] - 1.0, abs=0.5)
    assert prior.half_width_px >= TrackerParams().roi_min_half_width_px
    # Tilted off horizontal it crosses the middle row inside the frame again.
    tilted = Tracker()
    for _ in range(4):
        s = tilted.update(fake(None, angle_deg=85.0, cross_track_px=10.0), DT_S)
    assert s.steering_x_px == pytest.approx(COLS / 2 + 10.0 / math.cos(math.radians(85.0)), abs=0.5)
    assert -1.0 <= s.steering_offset <= 1.0


def test_coasting_damps_the_prediction_instead_of_extrapolating_it():
    """A target moving at 200 px/s that vanishes where it is (the vehicle stopped with it
    out of sight): the undamped track runs on at full speed until it is lost."""
    def coast(half_life_s: float) -> list:
        tracker = Tracker(TrackerParams(coast_frames=60, coast_half_life_s=half_life_s))
        for k in range(30):
            tracker.update(fake(100.0 + 200.0 * DT_S * k), DT_S)
        last = tracker.update(fake(100.0 + 200.0 * DT_S * 30), DT_S).cross_track_px
        out = []
        for _ in range(58):
            s = tracker.update(fake(None), DT_S)
            assert s.state == "coasting"
            out.append((s.cross_track_px - last, tracker.prior()))
        return out

    half_life_s = TrackerParams().coast_half_life_s
    undamped, damped = coast(0.0), coast(half_life_s)
    assert undamped[-1][0] == pytest.approx(200.0 * DT_S * 58, rel=0.05)
    assert damped[-1][0] < 0.65 * undamped[-1][0]
    assert damped[-1][0] < 200.0 * half_life_s / math.log(2)  # the geometric series' bound
    steps = np.diff([0.0] + [drift for drift, _ in damped])
    assert steps[-1] < 0.35 * steps[0]  # slowing to a halt, not running on
    # The band stays on the damped prediction and still widens while coasting.
    widths = [prior.half_width_px for _, prior in damped]
    assert all(a <= b for a, b in zip(widths, widths[1:])) and widths[-1] > 4 * widths[0]
    for (_, prior), (drift, _) in zip(damped, damped[1:]):  # the prior is the next prediction
        assert prior.cross_track_px - damped[0][1].cross_track_px \
            == pytest.approx(drift - damped[1][0], abs=1e-6)


def test_px_params_scale_with_the_frame_width():
    big = (3 * ROWS, 3 * COLS)
    for shape, jump_px, gated in (((ROWS, COLS), 30.0, True), (big, 30.0, False), (big, 90.0, True)):
        tracker = Tracker()
        for _ in range(5):
            tracker.update(fake(None, cross_track_px=0.0, shape=shape), DT_S)
        s = tracker.update(fake(None, cross_track_px=jump_px, shape=shape), DT_S)
        assert s.gated_out is gated, (shape, jump_px)


def test_line_look_measures_across_the_line_at_any_orientation():
    """A dark 8-px band, 40 gray levels below the water, measured the same upright, lying
    flat and at 45 degrees."""
    rng = np.random.default_rng(0)
    r, c = np.mgrid[0:ROWS, 0:COLS].astype(float)
    for angle in (0.0, 90.0, 45.0, -30.0):
        a = math.radians(angle)
        distance = (c - COLS / 2) * math.cos(a) - (r - ROWS / 2) * math.sin(a) - 30.0
        gray = np.clip(120.0 - 40.0 * (np.abs(distance) < 4.0) + rng.normal(0, 2, r.shape), 0, 255)
        t = np.linspace(-150.0, 150.0, 40)  # voters on the axis, along u = (sin a, cos a)
        points = np.stack([ROWS / 2 - 30.0 * math.sin(a) + t * math.cos(a),
                           COLS / 2 + 30.0 * math.cos(a) + t * math.sin(a)], axis=1)
        d = dataclasses.replace(fake(None, angle_deg=angle, cross_track_px=30.0),
                                features=points.astype(np.float32), voter_mask=np.ones(40, bool))
        look = line_look(gray.astype(np.uint8), d)
        assert look.contrast_gray == pytest.approx(40.0, abs=4.0), angle
        assert look.width_px == pytest.approx(8.0, abs=1.5), angle

def two_cables() -> np.ndarray:
    gray, _ = render_scene(SceneSpec(steering_x_px=200.0, contrast=60.0, noise_sigma=1.0))
    other, _ = render_scene(SceneSpec(steering_x_px=450.0, contrast=30.0, noise_sigma=1.0))
    return np.minimum(gray, other)


def test_detect_prior_restricts_the_votes_to_the_band():
    det = Detector(DetectorParams.default())
    gray = two_cables()
    free = det.detect(gray)
    assert free.steering_x_px == pytest.approx(200.0, abs=3.0)
    band = TrackPrior(angle_deg=0.0, cross_track_px=450.0 - COLS / 2, half_width_px=30.0,
                      polarity="dark")
    near = det.detect(gray, prior=band)
    assert near.found and near.steering_x_px == pytest.approx(450.0, abs=3.0)
    assert near.total_points < free.total_points
    assert np.all(np.abs(near.features[:, 1] - 450.0) <= 30.0)


def test_detect_without_a_prior_is_unchanged():
    det = Detector(DetectorParams.default())
    gray = two_cables()
    a = det.detect(gray).to_dict(arrays=True)
    b = det.detect(gray, prior=None).to_dict(arrays=True)
    c = det.detect(gray, prior=TrackPrior(0.0, 0.0, None, None)).to_dict(arrays=True)
    for d in (b, c):
        assert {k: v for k, v in d.items() if k != "timings_ms"} \
            == {k: v for k, v in a.items() if k != "timings_ms"}


def test_summarise_tracking_counts_jitter_false_reliable_and_reacquisition():
    stream = [(True, True, 1.0), (True, True, 1.5), (True, False, None), (False, True, None),
              (False, False, None), (True, False, None), (True, False, None), (True, True, 0.5),
              (True, True, -0.5)]
    s = evaluate.summarise_tracking([stream])
    assert (s.n_frames, s.n_positives, s.n_negatives, s.n_false_reliable) == (9, 7, 2, 1)
    # Jitter pairs: (1.0, 1.5) and (0.5, -0.5): changes of the error +0.5 and -1.0.
    assert s.n_jitter_pairs == 2
    assert s.rms_jitter_px == pytest.approx(math.sqrt((0.25 + 1.0) / 2))
    assert s.median_jitter_px == pytest.approx(0.75)
    # The stream's start is no loss; the return at index 5 is reported at index 7.
    assert s.reacquire_frames == [2]
    assert s.median_steering_error_px == pytest.approx(0.75)
    # A target that leaves again before it is reported counts the frames it was there.
    gone = evaluate.summarise_tracking([[(True, True, 0.0), (False, False, None),
                                         (True, False, None), (False, False, None)]])
    assert gone.reacquire_frames == [1]
    # A reported line that misses the middle row counts as reported, with no error to score,
    # and breaks the jitter pair; coasting predictions are scored apart.
    flat = evaluate.summarise_tracking([[(True, True, 1.0), (True, True, None), (True, True, 2.0),
                                         (True, False, None, -4.0), (True, False, None, 6.0)]])
    assert flat.reported_rate == pytest.approx(3 / 5) and flat.n_jitter_pairs == 0
    assert flat.median_steering_error_px == pytest.approx(1.5)
    assert flat.n_coasted == 2 and flat.median_coast_error_px == pytest.approx(5.0)


def test_tracking_targets_pass_and_miss():
    def scores(rms, false, median, reacq):
        return evaluate.TrackingScores(10, 8, 2, 1.0, median, median, rms, rms, 5, false, 0, None,
                                       None, reacq)

    base = scores(1.0, 4, 0.10, [0, 1])
    good = evaluate.tracking_targets(scores(0.5, 2, 0.10, [2, 3]), base)
    assert good == {"jitter_halved": True, "false_reliable_halved": True,
                    "median_error_not_worse": True, "reacquire_not_much_slower": True}
    bad = evaluate.tracking_targets(scores(0.51, 3, 0.11, [4, 4]), base)
    assert not any(bad.values())
    none = evaluate.tracking_targets(scores(0.1, 0, 0.1, []), scores(0.2, 0, 0.1, []))
    assert none["false_reliable_halved"] and none["reacquire_not_much_slower"] is None


def test_evaluate_tracking_main_runs_on_a_tiny_subset(capsys):
    assert evaluate.main(["--tracking", "--json", "--no-clips", "--streams", "lost_found",
                          "--frames", "12", "--seed", "3"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in report["streams"]] == ["gen:lost_found"]
    assert report["streams"][0]["frames"] == 12 and report["seed"] == 3
    assert set(report["methods"]) >= {"detect", "track", "track+roi", "track+priors",
                                      "detect(auto)", "track+priors(auto)"}
    assert report["overall"]["detect"]["n_frames"] == 12
    targets = report["targets"]["track+priors vs detect"]
    assert set(targets["overall"]) == {"jitter_halved", "false_reliable_halved",
                                       "median_error_not_worse", "reacquire_not_much_slower"}
    assert set(targets["by_stream"]) == {"gen:lost_found"}
    assert evaluate.main(["--tracking", "--no-clips", "--streams", "occlusion",
                          "--frames", "6"]) == 0
    table = capsys.readouterr().out
    assert "gen:occlusion" in table and "targets overall, track+priors vs detect" in table
    with pytest.raises(SystemExit):
        evaluate.main(["--tracking", "--streams", "nope"])


# --- behaviour on rendered frames -------------------------------------------------------------

def frame(cable_x_px: float | None = 300.0, gaps=(), rope_x_px: float | None = None,
          rope_contrast: float = -45.0, rope_width_px: float = 20.0, seed: int = 0,
          noise_sigma: float = 2.0, contrast: float = 40.0, **spec) -> np.ndarray:
    """A natural-light frame: a cable (8 px, ``contrast``) unless ``cable_x_px`` is None,
    and optionally a second, straight line that is not the target (a rope)."""
    gray, _ = render_scene(SceneSpec(
        target="cable" if cable_x_px is not None else "none",
        steering_x_px=cable_x_px if cable_x_px is not None else 320.0, width_px=8.0,
        contrast=contrast, noise_sigma=noise_sigma, gaps=gaps, line_distractor_x_px=rope_x_px,
        line_distractor_contrast=rope_contrast, line_distractor_width_px=rope_width_px,
        seed=seed, layout_seed=0, **spec))
    return gray


def run(tracker: Tracker, frames, with_look: bool = True, use_prior: bool = False,
        polarity: str = "dark"):
    """``(detection, state)`` per frame, detected without a prior unless ``use_prior``."""
    det = Detector(DetectorParams.default())
    out = []
    for gray in frames:
        d = det.detect(gray, polarity=polarity, prior=tracker.prior() if use_prior else None)
        out.append((d, tracker.update(d, DT_S, gray=gray if with_look else None)))
    return out


def test_line_look_measures_contrast_and_width():
    det = Detector(DetectorParams.default())
    cable = frame(300.0)
    look = line_look(cable, det.detect(cable))
    assert 28.0 <= look.contrast_gray <= 42.0 and 6.0 <= look.width_px <= 10.0
    rope = frame(None, rope_x_px=300.0)
    look = line_look(rope, det.detect(rope))
    assert 17.0 <= look.width_px <= 23.0 and look.contrast_gray > 30.0
    pale = frame(None, rope_x_px=300.0, rope_contrast=35.0)
    d = det.detect(pale, polarity="bright")
    assert d.polarity_used == "bright" and line_look(pale, d).contrast_gray > 20.0
    assert not look.like(line_look(cable, det.detect(cable)), TrackerParams())


def test_a_distractor_that_outvotes_the_cable_for_some_frames_does_not_steal_the_track():
    k = 8  # frames the rope outvotes the mostly hidden cable: more than confirm_frames
    frames = ([frame(300.0, seed=i) for i in range(8)]
              + [frame(300.0, gaps=((0.0, 0.75),), rope_x_px=420.0, seed=10 + i) for i in range(k)]
              + [frame(300.0, seed=20 + i) for i in range(5)])
    params = TrackerParams(roi=False, confirm_frames=3)
    looked = run(Tracker(params), frames)
    outvoted = [d for d, _ in looked[8:8 + k]]
    assert sum(d.reliable and abs(d.steering_x_px - 420.0) < 5 for d in outvoted) >= k - 1
    reported = [s.steering_x_px for _, s in looked if s.reliable]
    assert all(abs(x - 300.0) < 3.0 for x in reported)
    assert [s.state for _, s in looked[8:8 + k]] == ["coasting"] * k
    assert looked[-1][1].state == "tracking"
    # Position alone (no frames, so no look): the persistent rope takes over.
    blind = run(Tracker(params), frames, with_look=False)
    assert any(s.reliable and abs(s.steering_x_px - 420.0) < 5 for _, s in blind)


def test_the_roi_prior_keeps_the_cable_while_a_rope_crosses_the_frame():
    frames = ([frame(300.0, seed=i) for i in range(6)]
              + [frame(300.0, gaps=((0.0, 0.6),), rope_x_px=420.0, seed=10 + i) for i in range(6)])
    with_roi = run(Tracker(), frames, use_prior=True)
    without = run(Tracker(TrackerParams(roi=False)), frames)
    assert all(s.reliable and abs(s.steering_x_px - 300.0) < 3.0 for _, s in with_roi[3:])
    assert not any(s.reliable for _, s in without[6:])


def test_fast_reacquisition_when_the_target_comes_back_like_it_left():
    params = TrackerParams(coast_frames=5, confirm_frames=3, unlike_confirm_frames=6)
    before = [frame(300.0, seed=i) for i in range(6)]
    gone = [frame(300.0, gaps=((0.0, 1.0),), seed=10 + i) for i in range(10)]
    for with_look, x_px, first in ((True, 310.0, 0), (False, 310.0, 2), (True, 560.0, 5)):
        back = [frame(x_px, seed=30 + i) for i in range(7)]
        got = run(Tracker(params), before + gone + back, with_look=with_look)
        assert got[len(before) + len(gone) - 1][1].state == "lost"
        assert [s.state for _, s in got[-7:]].index("tracking") == first, (with_look, x_px)


def test_no_reliable_output_on_target_free_frames_with_a_rope_after_a_loss():
    cable = [frame(300.0, seed=i) for i in range(6)]
    rope_only = [frame(None, rope_x_px=400.0, seed=10 + i) for i in range(20)]
    params = TrackerParams(coast_frames=4)
    got = run(Tracker(params), cable + rope_only)
    assert sum(d.reliable for d, _ in got[6:]) >= 18  # per frame: false reliables
    assert not any(s.reliable for _, s in got[6:])
    assert [s.state for _, s in got[6:11]] == ["coasting"] * 4 + ["lost"]
    # Once the lost cable is forgotten, a persistent line is a target again.
    forgetful = run(Tracker(params.replace(memory_frames=3)), cable + rope_only)
    assert forgetful[-1][1].reliable


def test_polarity_prior_keeps_auto_from_flipping_to_a_bright_distractor():
    det = Detector(DetectorParams.default())
    gray = frame(250.0, gaps=((0.3, 0.6),), rope_x_px=450.0, rope_contrast=30.0, rope_width_px=14.0)
    free = det.detect(gray, polarity="auto")
    assert free.polarity_used == "bright" and free.steering_x_px == pytest.approx(450.0, abs=3.0)
    dark = TrackPrior(angle_deg=0.0, cross_track_px=250.0 - COLS / 2, half_width_px=None,
                      polarity="dark")
    kept = det.detect(gray, polarity="auto", prior=dark)
    assert kept.polarity_used == "dark" and kept.reliable
    assert kept.steering_x_px == pytest.approx(250.0, abs=3.0)
    # Without a reliable line of the preferred polarity, the other one is taken.
    no_cable = frame(None, rope_x_px=450.0, rope_contrast=30.0, rope_width_px=14.0)
    assert det.detect(no_cable, polarity="auto", prior=dark).polarity_used == "bright"
    # The tracker offers the polarity it has been tracking with, and auto then stays on it.
    tracker = Tracker(TrackerParams(roi=False))
    got = run(tracker, [frame(250.0, seed=i) for i in range(4)] + [gray] * 4,
              use_prior=True, polarity="auto")
    assert tracker.prior().polarity == "dark"
    assert all(s.reliable and abs(s.steering_x_px - 250.0) < 3.0 for _, s in got[3:])


def test_threshold_prior_raises_the_contrast_offset_to_a_share_of_the_track_contrast():
    det = Detector(DetectorParams.default())
    gray = frame(300.0, marine_snow=600, noise_sigma=3.0)
    free = det.detect(gray)
    prior = TrackPrior(angle_deg=0.0, cross_track_px=300.0 - COLS / 2, half_width_px=None,
                       polarity=None, contrast_gray=40.0)
    informed = det.detect(gray, prior=prior)
    assert informed.contrast_offset == pytest.approx(max(free.contrast_offset,
                                                         PRIOR_CONTRAST_SHARE * 40.0))
    assert informed.contrast_offset > free.contrast_offset
    assert informed.total_points < free.total_points
    assert informed.reliable and informed.steering_x_px == pytest.approx(300.0, abs=2.0)
    # The tracker offers its measured contrast while tracking, not while coasting.
    tracker = Tracker()
    states_ = [s for _, s in run(tracker, [frame(300.0, seed=i) for i in range(4)])]
    assert tracker.prior().contrast_gray == pytest.approx(states_[-1].contrast_gray)
    assert 28.0 <= tracker.prior().contrast_gray <= 42.0
    tracker.update(fake(None), DT_S)
    assert tracker.state == "coasting" and tracker.prior().contrast_gray is None
    assert tracker.prior().half_width_px is not None  # the band stays, wider
    off = Tracker(TrackerParams(threshold_prior=False))
    run(off, [frame(300.0, seed=i) for i in range(4)])
    assert off.prior().contrast_gray is None


def test_a_coasting_track_takes_in_a_faded_target_at_its_place_but_not_another_line():
    params = TrackerParams(roi=False, coast_frames=30)
    before = [frame(300.0, seed=i) for i in range(6)]
    hidden = [frame(300.0, gaps=((0.0, 1.0),), seed=10 + i) for i in range(12)]
    rope = [frame(None, rope_x_px=400.0, seed=30 + i) for i in range(3)]
    got = run(Tracker(params), before + hidden + rope)
    assert all(d.reliable for d, _ in got[-3:])
    assert [s.state for _, s in got[-3:]] == ["coasting"] * 3
    # Position alone: the widened gate of the coasting track takes the rope in.
    blind = run(Tracker(params), before + hidden + rope, with_look=False)
    assert any(s.state == "tracking" and abs(s.raw_steering_x_px - 400.0) < 5.0
               for _, s in blind[-3:])
    faded = [frame(301.0, seed=40 + i, contrast=14.0) for i in range(3)]
    back = run(Tracker(params), before + hidden + faded)
    assert line_look(faded[0], back[-3][0]).contrast_gray < 0.5 * back[5][1].contrast_gray
    assert back[-3][1].state == "tracking"
