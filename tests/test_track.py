"""Tracker: state machine hysteresis, gating, smoothing, re-acquisition, the detector's
prior hook and ``evaluate --tracking``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cabletrack.detector import evaluate
from cabletrack.detector.detect import PRIOR_CONTRAST_SHARE, Detection, Detector
from cabletrack.detector.params import DetectorParams
from cabletrack.detector.synthetic import SceneSpec, render_scene
from cabletrack.detector.track import STATES, Tracker, TrackerParams, TrackPrior, line_look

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


def test_tracking_targets_pass_and_miss():
    def scores(rms, false, median, reacq):
        return evaluate.TrackingScores(10, 8, 2, 1.0, median, median, rms, rms, 5, false, reacq)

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
    dark = TrackPrior(slope=0.0, intercept_px=250.0, half_width_px=None, polarity="dark",
                      steering_x_px=250.0, angle_deg=0.0)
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
    prior = TrackPrior(slope=0.0, intercept_px=300.0, half_width_px=None, polarity=None,
                       steering_x_px=300.0, angle_deg=0.0, contrast_gray=40.0)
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
