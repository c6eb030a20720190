"""Tracker: state machine hysteresis, gating, smoothing, re-acquisition, the detector's
prior hook and ``evaluate --tracking``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from detector import evaluate
from detector.detect import Detection, Detector
from detector.params import DetectorParams
from detector.synthetic import SceneSpec, render_scene
from detector.track import STATES, Tracker, TrackerParams, TrackPrior

ROWS, COLS = 480, 640
DT_S = 1 / 30


def fake(x_px: float | None, angle_deg: float = 0.0, reliable: bool = True,
         polarity: str = "dark", votes: int = 300) -> Detection:
    """A Detection with only what the tracker reads filled in."""
    found = x_px is not None
    slope = math.tan(math.radians(angle_deg)) if found else None
    return Detection(
        found=found, reliable=reliable and found, steering_x_px=x_px,
        steering_offset=None if not found else (x_px - COLS / 2) / (COLS / 2),
        angle_deg=angle_deg if found else None, slope=slope,
        intercept_px=None if not found else x_px - slope * ROWS / 2, ends_px=None,
        votes=votes if found else 0, total_points=votes, threshold=100.0, contrast_offset=6.0,
        polarity_used=polarity, rows_used=ROWS, rows_bypassed=0, vote_fraction=0.6,
        peak_margin=0.8, features=np.zeros((0, 2), np.float32), voter_mask=np.zeros(0, bool),
        accumulator=None, slopes_deg=np.zeros(1), intercepts_px=np.zeros(1),
        histogram=np.zeros(256, np.int64), frame_shape=(ROWS, COLS), timings_ms={})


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
    tracker = Tracker(TrackerParams(coast_frames=10))
    for k in range(20):  # moving right at 60 px/s
        s = tracker.update(fake(300.0 + 2.0 * k), DT_S)
    assert s.state == "tracking" and s.steering_rate_px_s == pytest.approx(60.0, rel=0.05)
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
    assert tracker.prior().steering_x_px == pytest.approx(500.0, abs=1.0)


def test_prior_only_while_tracking_with_polarity_and_band():
    tracker = Tracker()
    assert tracker.prior() is None
    states(tracker, [fake(300.0, angle_deg=5.0, polarity="bright")] * 4)
    prior = tracker.prior()
    assert isinstance(prior, TrackPrior) and prior.polarity == "bright"
    assert prior.steering_x_px == pytest.approx(300.0, abs=0.5)
    assert prior.slope * ROWS / 2 + prior.intercept_px == pytest.approx(prior.steering_x_px)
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


def two_cables() -> np.ndarray:
    gray, _ = render_scene(SceneSpec(steering_x_px=200.0, contrast=60.0, noise_sigma=1.0))
    other, _ = render_scene(SceneSpec(steering_x_px=450.0, contrast=30.0, noise_sigma=1.0))
    return np.minimum(gray, other)


def test_detect_prior_restricts_the_votes_to_the_band():
    det = Detector(DetectorParams.default())
    gray = two_cables()
    free = det.detect(gray)
    assert free.steering_x_px == pytest.approx(200.0, abs=3.0)
    band = TrackPrior(slope=0.0, intercept_px=450.0, half_width_px=30.0, polarity="dark",
                      steering_x_px=450.0, angle_deg=0.0)
    near = det.detect(gray, prior=band)
    assert near.found and near.steering_x_px == pytest.approx(450.0, abs=3.0)
    assert near.total_points < free.total_points
    assert np.all(np.abs(near.features[:, 1] - 450.0) <= 30.0)


def test_detect_without_a_prior_is_unchanged():
    det = Detector(DetectorParams.default())
    gray = two_cables()
    a = det.detect(gray).to_dict(arrays=True)
    b = det.detect(gray, prior=None).to_dict(arrays=True)
    c = det.detect(gray, prior=TrackPrior(0.0, 0.0, None, None, 0.0, 0.0)).to_dict(arrays=True)
    for d in (b, c):
        assert {k: v for k, v in d.items() if k != "timings_ms"} \
            == {k: v for k, v in a.items() if k != "timings_ms"}


def test_summarise_tracking_counts_jitter_false_reliable_and_reacquisition():
    stream = [(True, True, 1.0), (True, True, 1.5), (True, False, None), (False, True, None),
              (False, False, None), (True, False, None), (True, False, None), (True, True, 0.5)]
    s = evaluate.summarise_tracking([stream])
    assert (s.n_frames, s.n_positives, s.n_negatives, s.n_false_reliable) == (8, 6, 2, 1)
    assert s.median_jitter_px == pytest.approx(0.5) and s.n_jitter_pairs == 1
    assert s.reacquire_frames == [0, 2]
    assert s.median_steering_error_px == pytest.approx(1.0)


def test_evaluate_tracking_main_runs_on_a_tiny_subset(capsys):
    assert evaluate.main(["--tracking", "--json", "--no-clips", "--streams", "lost_found",
                          "--frames", "12"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in report["streams"]] == ["gen:lost_found"]
    assert report["streams"][0]["frames"] == 12
    assert set(report["methods"]) >= {"detect", "track", "track+roi"}
    assert report["overall"]["detect"]["n_frames"] == 12
    assert set(report["targets"]) >= {"jitter_halved", "false_reliable_halved",
                                      "median_error_not_worse"}
    assert evaluate.main(["--tracking", "--no-clips", "--streams", "occlusion",
                          "--frames", "6"]) == 0
    table = capsys.readouterr().out
    assert "occlusion" in table and "targets, track+roi vs detect" in table
    with pytest.raises(SystemExit):
        evaluate.main(["--tracking", "--streams", "nope"])
