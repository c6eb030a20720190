"""The detector core: exact recovery, the paper's behaviour, properties and bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector.detect import MIN_LINE_POINTS, Detection
from cabletrack.detector.linespace import gather_max
from cabletrack.detector.sampling import field_cases
from cabletrack.detector.scene import render_scene
from cabletrack.detector.scoring import controller_polarity, score_field_frame

ROWS, COLS = 480, 640


def line_frame(angle_deg: float, steering_x_px: float, *, width_px: float = 6.0,
               contrast: float = 70.0, background: float = 150.0, noise_sigma: float = 2.0,
               shape: tuple[int, int] = (ROWS, COLS), seed: int = 0) -> np.ndarray:
    """A straight dark (contrast > 0) or bright (contrast < 0) bar with soft edges."""
    rows, cols = shape
    slope = math.tan(math.radians(angle_deg))
    intercept = steering_x_px - slope * rows / 2
    r, c = np.mgrid[0:rows, 0:cols].astype(np.float64)
    # Horizontal distance to the centreline: runs are measured along rows.
    distance = np.abs(c - (slope * r + intercept))
    profile = np.clip(width_px / 2 + 0.5 - distance, 0.0, 1.0)
    image = background - contrast * profile
    image += np.random.default_rng(seed).normal(0.0, noise_sigma, shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


ANGLES = [-25.0, -18.0, -11.0, -4.0, 0.0, 3.0, 9.0, 17.0, 24.0, 25.0]


@pytest.mark.parametrize("angle_deg", ANGLES)
def test_paper_recovers_line_within_one_slope_step_and_one_bin(angle_deg):
    params = DetectorParams.paper()
    d = Detector(params).detect(line_frame(angle_deg, 301.0, noise_sigma=0.0))
    assert d.found and d.reliable
    assert abs(d.angle_deg - angle_deg) <= params.angle_step_deg + 1e-9
    # The intercept of the true line lies in (or on the edge of) the peak's bin.
    true_intercept = 301.0 - math.tan(math.radians(angle_deg)) * ROWS / 2
    assert abs(d.intercept_px - true_intercept) <= params.intercept_bin_px


@pytest.mark.parametrize("angle_deg", ANGLES)
def test_default_refines_to_within_one_pixel(angle_deg):
    d = Detector(DetectorParams.default()).detect(line_frame(angle_deg, 287.3))
    assert d.found and d.reliable
    assert abs(d.steering_x_px - 287.3) <= 1.0
    assert abs(d.angle_deg - angle_deg) <= 0.5


def test_bright_target_under_spotlight_polarity():
    frame = line_frame(8.0, 400.0, contrast=-80.0, background=40.0)
    dark = Detector(DetectorParams.default()).detect(frame, polarity="dark")
    bright = Detector(DetectorParams.default()).detect(frame, polarity="bright")
    auto = Detector(DetectorParams.default(polarity="auto")).detect(frame)
    assert bright.reliable and abs(bright.steering_x_px - 400.0) <= 1.0
    assert not dark.reliable
    assert auto.polarity_used == "bright" and abs(auto.steering_x_px - 400.0) <= 1.0


def test_ends_are_first_and_last_voter_and_steering_at_middle_row():
    frame = line_frame(10.0, 320.0, noise_sigma=0.0)
    frame[:100] = 150   # the cable is only visible from row 100 to row 399
    frame[400:] = 150
    d = Detector(DetectorParams.paper()).detect(frame)
    (r0, c0), (r1, c1) = d.ends_px
    voters = d.features[d.voter_mask]
    assert (r0, c0) == tuple(voters[0]) and (r1, c1) == tuple(voters[-1])
    assert r0 == 100 and r1 == 399
    assert d.steering_x_px == pytest.approx(d.slope * ROWS / 2 + d.intercept_px)


def test_paper_threshold_is_histogram_mean_of_whole_frame():
    frame = line_frame(0.0, 320.0)
    d = Detector(DetectorParams.paper(row_step=10)).detect(frame)
    assert d.threshold == pytest.approx(frame.mean())
    assert d.histogram.sum() == frame.size
    assert np.array_equal(d.histogram, np.bincount(frame.ravel(), minlength=256))


def test_default_threshold_uses_processed_rows_only():
    frame = line_frame(0.0, 320.0)
    d = Detector(DetectorParams.default(row_step=10)).detect(frame)
    assert d.histogram.sum() == frame[::10].size
    assert np.array_equal(d.histogram, np.bincount(frame[::10].ravel(), minlength=256))


def test_runs_outside_width_limits_are_not_feature_points():
    frame = np.full((ROWS, COLS), 150, np.uint8)
    frame[:, 100:101] = 20   # 1 px: single-pixel noise
    frame[:, 200:210] = 20   # 10 px: kept
    frame[:, 400:500] = 20   # 100 px: wider than any cable
    d = Detector(DetectorParams.paper(width_min_px=2, width_max_px=30)).detect(frame)
    assert set(np.unique(d.features[:, 1])) == {204.5}
    assert d.total_points == ROWS


def test_noisy_rows_are_bypassed_and_contribute_no_points():
    frame = line_frame(0.0, 320.0, noise_sigma=0.0)
    noisy_rows = np.arange(50, 450, 7)
    for r in noisy_rows:
        frame[r, 10:630:6] = 30      # ~100 dark specks 2 px wide
        frame[r, 11:630:6] = 30
    params = DetectorParams.paper(noisy_row_max_points=6)
    d = Detector(params).detect(frame)
    assert d.rows_bypassed == len(noisy_rows)
    assert d.rows_used == ROWS - len(noisy_rows)
    assert not np.isin(d.features[:, 0], noisy_rows).any()
    kept = Detector(params.replace(noisy_row_max_points=None)).detect(frame)
    assert kept.rows_bypassed == 0 and kept.total_points > d.total_points + 50 * len(noisy_rows)


@pytest.mark.parametrize("row_step", [1, 5, 10])
def test_row_step_processes_one_row_in_n(row_step):
    d = Detector(DetectorParams.paper(row_step=row_step)).detect(
        line_frame(5.0, 320.0, noise_sigma=0.0))
    assert d.rows_used + d.rows_bypassed == math.ceil(ROWS / row_step)
    assert np.all(d.features[:, 0] % row_step == 0)
    assert abs(d.steering_x_px - 320.0) <= 8


def test_gap_tolerance_joins_split_runs():
    frame = line_frame(0.0, 320.0, width_px=10, noise_sigma=0.0)
    frame[:, 320] = 150  # a 1-px bright split down the middle of the cable
    plain = Detector(DetectorParams.default(gap_max_px=0, bars_only=False)).detect(frame)
    bridged = Detector(DetectorParams.default(gap_max_px=2)).detect(frame)
    assert plain.total_points == 2 * ROWS
    assert bridged.total_points == ROWS
    assert abs(bridged.steering_x_px - 320.0) <= 0.5
    # Unbridged, neither half is a bar (beyond its inner end lies the other half), but
    # with bars_only the two join into one bar with an outline at both ends.
    joined = Detector(DetectorParams.default(gap_max_px=0)).detect(frame)
    assert joined.total_points == ROWS and abs(joined.steering_x_px - 320.0) <= 0.5


def test_the_dark_side_of_a_step_edge_is_no_line_but_a_bar_on_it_is():
    step = np.full((ROWS, COLS), 150.0)
    step[:, 330:] = 125.0  # a horizon-like step: its dark side is a run next to the edge
    frame = np.clip(step + np.random.default_rng(5).normal(0, 2, step.shape), 0, 255)
    frame = frame.astype(np.uint8)
    assert Detector(DetectorParams.default(bars_only=False)).detect(frame).reliable
    assert not Detector(DetectorParams.default()).detect(frame).reliable
    with_cable = frame.copy()
    with_cable[:, 200:206] = 60
    d = Detector(DetectorParams.default()).detect(with_cable)
    assert d.reliable and abs(d.steering_x_px - 202.5) <= 1.0


def test_a_wide_run_is_kept_only_with_an_outline_at_both_ends():
    cols = np.arange(COLS, dtype=np.float64)
    sharp = np.where(np.abs(cols - 320) <= 30, 90.0, 150.0)  # a 61 px stripe
    # A band as deep and as wide at its half-depth, whose sides ramp over 40 px.
    soft = 150.0 - 60.0 * np.clip((50 - np.abs(cols - 320)) / 40.0, 0.0, 1.0)
    rng = np.random.default_rng(8)
    for profile, kept in ((sharp, True), (soft, False)):
        frame = np.clip(profile + rng.normal(0, 1.5, (ROWS, COLS)), 0, 255).astype(np.uint8)
        d = Detector(DetectorParams.default()).detect(frame)
        assert DetectorParams.default().width_max_px >= 61
        near = np.abs(d.features[:, 1] - 320) < 10 if d.total_points else np.zeros(0, bool)
        assert bool(near.sum() > ROWS / 2) is kept, (kept, d.total_points)
        assert d.reliable is kept


def test_a_pipe_split_by_a_bright_stripe_is_one_run_on_its_centre_but_two_cables_stay_two():
    cols = np.arange(COLS, dtype=np.float64)
    # A 71 px dark pipe (centre 320) with an 8 px specular stripe left of its middle: the
    # pieces are 15 and 48 px, the gap 8 px (11 % of the whole). Alone, the 48 px piece
    # has two sharp ends (one on the stripe) and would be a point at column 331.5.
    pipe = np.where(np.abs(cols - 320) <= 35, 90.0, 150.0)
    pipe[300:308] = 140.0
    # Two 5 px cables whose gap (8 px) is 44 % of what they would span joined.
    cables = np.full(COLS, 150.0)
    cables[[*range(300, 305), *range(313, 318)]] = 90.0
    rng = np.random.default_rng(9)
    for profile, centres in ((pipe, [320.0]), (cables, [302.0, 315.0])):
        frame = np.clip(profile + rng.normal(0, 1.5, (ROWS, COLS)), 0, 255).astype(np.uint8)
        d = Detector(DetectorParams.default()).detect(frame)
        for centre in centres:
            near = np.abs(d.features[:, 1] - centre) <= 1.0
            assert near.sum() > 0.9 * ROWS, (centres, centre, d.total_points)
        assert d.total_points <= len(centres) * ROWS + 10
    # The stripe is wider than the bridged gaps: without the join the pipe is two runs.
    assert DetectorParams.default().gap_max_px < 8


def test_an_outline_is_a_step_of_at_least_the_contrast_offset():
    from cabletrack.detector.features import _has_outline
    # Runs [20, 59] whose ends are clean steps of 4 and of 12 gray levels.
    for step, passes in ((4, False), (12, True)):
        pixels = np.full(80, 150, np.uint8)
        pixels[20:60] = 150 - step
        # The scan's offset here: contrast_min_gray 6, whole levels (features.contrast_shift).
        assert _has_outline(pixels, 20, 59, 6) is passes
        assert _has_outline(pixels, 20, 59, 0)  # a step, however small, without the floor


def test_a_contrast_retry_clears_faint_ripples_off_a_cable():
    # A field-set cable over sand ripples (report seeds, 640x480): the ripples' runs make
    # lines nearly as strong as the cable's (margin 0.05) until the frame is scanned again
    # at half the depth of its deepest runs.
    case = field_cases(25, "report")[24]
    assert (case.background, case.target) == ("ripples", "cable")
    gray, truth = render_scene(case.spec)
    polarity = controller_polarity(truth)
    first = Detector(DetectorParams.default(contrast_retry=False)).detect(gray, polarity=polarity)
    assert not first.reliable
    d = Detector(DetectorParams.default()).detect(gray, polarity=polarity)
    assert d.reliable and d.contrast_offset > first.contrast_offset
    assert d.total_points < first.total_points
    assert score_field_frame(Detector(DetectorParams.default()), gray, truth, "t", {}).segment_hit
    assert DetectorParams.paper().contrast_retry is False


def test_retry_offset_needs_a_line_that_stands_out_in_depth():
    from cabletrack.detector.features import RETRY_DEPTH_SHARE, retry_offset
    gray = np.full((40, 64), 150, np.uint8)
    levels = np.full((40, 64), 150, np.uint8)
    points = np.zeros((200, 2), np.float32)
    voters = np.zeros(200, np.bool_)
    for k in range(40):  # a line 40 deep at column 10, and faint texture 8 deep
        gray[k, 9:12] = 110
        gray[k, 40:43] = 142
        points[2 * k] = (k, 10.0)
        points[2 * k + 1] = (k, 41.0)
        voters[2 * k] = True
    assert retry_offset(gray, levels, 1, points, voters, 80, False) == RETRY_DEPTH_SHARE * 40
    # The texture's line: its voters are no deeper than the frame's points. No retry.
    assert retry_offset(gray, levels, 1, points, ~voters, 80, False) == 0.0
    # Bright targets count depth upwards.
    assert retry_offset(255 - gray, 255 - levels, 1, points, voters, 80, True) == RETRY_DEPTH_SHARE * 40


def test_background_threshold_survives_strong_gradient_where_paper_fails():
    r, c = np.mgrid[0:ROWS, 0:COLS]
    # The cable lies where the background is darker than the frame's mean.
    frame = line_frame(6.0, 180.0, background=100.0, contrast=45.0).astype(np.float64)
    frame += 160.0 * c / COLS + 30 * np.sin(r / 60.0)
    frame = np.clip(frame, 0, 255).astype(np.uint8)
    paper = Detector(DetectorParams.paper()).detect(frame)
    default = Detector(DetectorParams.default()).detect(frame)
    assert default.reliable and abs(default.steering_x_px - 180.0) <= 2.0
    assert not (paper.reliable and abs(paper.steering_x_px - 180.0) <= 2.0)


def test_empty_and_noise_frames_are_not_reliable():
    rng = np.random.default_rng(3)
    det = Detector(DetectorParams.default())
    flat = det.detect(np.full((ROWS, COLS), 128, np.uint8))
    assert not flat.found and not flat.reliable and flat.steering_x_px is None
    for seed in range(5):
        noise = rng.normal(128, 10, (ROWS, COLS)).clip(0, 255).astype(np.uint8)
        assert not det.detect(noise).reliable


def test_accumulator_axes_and_votes_are_consistent():
    # Noise-free: the paper's mean threshold bypasses every row of a noisy flat background.
    d = Detector(DetectorParams.paper()).detect(line_frame(-7.0, 250.0, noise_sigma=0.0))
    assert d.found and d.votes > 400
    assert d.accumulator.dtype == np.int32
    assert d.accumulator.shape == (len(d.angles_deg), len(d.offsets_px))
    assert d.angles_deg[0] == -25.0 and d.angles_deg[-1] == 25.0 and len(d.angles_deg) == 51
    assert np.allclose(np.diff(d.offsets_px), 8.0) and d.offsets_px[len(d.offsets_px) // 2] == 0
    # The paper's single-cell peak, unrefined: the heatmap's peak is its cell, at the line.
    assert d.accumulator.max() == d.votes == d.voter_mask.sum()
    angle, offset = np.unravel_index(np.argmax(d.accumulator), d.accumulator.shape)
    assert d.angles_deg[angle] == pytest.approx(d.angle_deg)
    assert abs(d.offsets_px[offset] - d.cross_track_px) <= 8.0


def test_any_orientation_heatmap_spans_the_whole_line_space():
    d = Detector().detect(line_frame(3.0, 320.0))
    assert d.angles_deg[0] == -89.0 and d.angles_deg[-1] == 90.0
    assert np.all(np.diff(d.angles_deg) == 1.0)
    half_diagonal = math.hypot(ROWS, COLS) / 2
    assert d.offsets_px[0] <= -half_diagonal and d.offsets_px[-1] >= half_diagonal


@pytest.mark.parametrize("votes_dtype", [np.int16, np.int32])
def test_heatmap_gather_keeps_the_most_votes_of_each_cells_accumulator_cells(votes_dtype):
    rng = np.random.default_rng(5)
    votes = rng.integers(0, 300, (7, 11)).astype(votes_dtype)
    votes[rng.random(votes.shape) < 0.7] = 0  # mostly empty, as at a large row_step
    cells = rng.integers(-1, 20, (7, 11)).astype(np.int32)  # -1: beyond the heatmap
    heatmap = rng.integers(0, 100, (4, 5)).astype(np.int32)  # an earlier pass's votes
    expected = heatmap.reshape(-1).copy()
    np.maximum.at(expected, cells[cells >= 0], votes[cells >= 0])
    gather_max(heatmap, votes, cells)
    assert heatmap.reshape(-1).tolist() == expected.tolist()


@pytest.mark.parametrize("rows, cell_votes", [(480, 1440), (11000, 33000)])
def test_accumulator_counts_do_not_overflow_on_tall_frames(rows, cell_votes):
    # Runs of 2 px with 1-px gaps put 3 points of every row in one 8-px intercept bin:
    # past 10,922 rows a vertical line's cell exceeds int16, so its counts must be wider.
    pattern = np.full(24, 255, np.uint8)
    for start in range(0, 24, 3):
        pattern[start:start + 2] = 0
    frame = np.tile(pattern, (rows, 1))
    d = Detector(DetectorParams.paper(noisy_row_max_points=None)).detect(frame, polarity="dark")
    assert d.accumulator.dtype == np.int32
    assert d.total_points == 8 * rows
    assert d.accumulator.max() == cell_votes == d.votes


@pytest.mark.parametrize("preset", ["paper", "default"])
def test_reused_detector_gives_what_a_fresh_one_gives(preset):
    # The workspace (accumulators, scratch, buffers) is reused from frame to frame:
    # nothing of one frame may leak into the next.
    rng = np.random.default_rng(3)
    frames = [line_frame(angle, col) for angle, col in ((-12.0, 200.0), (7.0, 420.0), (0.0, 320.0))]
    frames += [rng.integers(0, 256, (ROWS, COLS)).astype(np.uint8) for _ in range(2)]
    reused = Detector(DetectorParams.preset(preset))
    for frame in frames + frames[::-1]:
        for polarity in ("dark", "bright", "auto"):
            a = reused.detect(frame, polarity=polarity).to_dict(arrays=True)
            b = Detector(DetectorParams.preset(preset)).detect(frame, polarity=polarity)
            b = b.to_dict(arrays=True)
            a.pop("timings_ms"), b.pop("timings_ms")
            assert a == b


def test_new_params_on_a_reused_detector_take_effect():
    # Params that keep the tables and buffers (same shape, angles, bins, row step, width_min)
    # still change the thresholds the compiled kernel reads.
    frame = line_frame(5.0, 300.0)
    det = Detector(DetectorParams.default())
    det.detect(frame)
    for changes in ({"min_votes": 10_000}, {"threshold_mode": "mean"}, {"width_max_px": 3},
                    {"polarity": "bright"}, {"refine": False}, {"noisy_row_max_points": 1}):
        params = DetectorParams.default(**changes)
        det.params = params
        a = det.detect(frame).to_dict(arrays=True)
        b = Detector(params).detect(frame).to_dict(arrays=True)
        a.pop("timings_ms"), b.pop("timings_ms")
        assert a == b, changes
    assert not Detector(DetectorParams.default(min_votes=10_000)).detect(frame).reliable


def test_no_line_says_what_the_scan_saw_and_which_settings_cause_it():
    # A flat frame: no run at all, and the message names the side that was scanned.
    empty = Detector().detect(np.full((ROWS, COLS), 90, np.uint8), polarity="dark")
    assert not empty.found and empty.total_points == 0
    assert empty.unreliable_reason.startswith("no feature points: no run on the dark side")
    assert "other polarity" in empty.unreliable_reason and "width_max_px" in empty.unreliable_reason
    # A dark cable scanned for bright runs: a few specks that make no line.
    wrong = Detector().detect(line_frame(3.0, 320.0, noise_sigma=0.0), polarity="bright")
    assert not wrong.found and 0 < wrong.total_points < 5
    assert wrong.unreliable_reason.startswith(f"no line: the {wrong.total_points} feature points")
    assert "width_max_px (80 processing px)" in wrong.unreliable_reason


def test_detection_json_has_design_keys_and_nulls_when_not_found():
    det = Detector()
    found = det.detect(line_frame(3.0, 320.0)).to_dict()
    missing = det.detect(np.full((ROWS, COLS), 90, np.uint8)).to_dict()
    keys = {"found", "reliable", "steering_x_px", "steering_offset", "angle_deg", "slope",
            "intercept_px", "cross_track_px", "ends_px", "votes", "total_points", "threshold",
            "polarity_used", "rows_used", "rows_bypassed", "reliability_checks",
            "unreliable_reason", "timings_ms"}
    assert keys <= set(found) and "accumulator" not in found
    json.dumps(found), json.dumps(missing)
    assert missing["found"] is False and missing["reliable"] is False
    for key in ("steering_x_px", "steering_offset", "angle_deg", "slope", "intercept_px",
                "cross_track_px", "ends_px"):
        assert missing[key] is None
    assert found["unreliable_reason"] is None and all(c["passed"]
                                                      for c in found["reliability_checks"])
    assert missing["unreliable_reason"] and missing["reliability_checks"] == []
    assert set(found["timings_ms"]) == {"threshold", "features", "hough", "total"}
    with_arrays = det.detect(line_frame(3.0, 320.0)).to_dict(arrays=True)
    assert len(with_arrays["accumulator"]) == len(with_arrays["angles_deg"]) == 180
    # detect() builds its Detection without __init__: every field, and only those, is set.
    for d in (det.detect(line_frame(3.0, 320.0)), det.detect(np.full((ROWS, COLS), 90, np.uint8))):
        assert vars(d).keys() == Detection.__dataclass_fields__.keys()


def test_steering_offset_sign_convention():
    det = Detector()
    left = det.detect(line_frame(0.0, 100.0))
    right = det.detect(line_frame(0.0, 540.0))
    assert left.steering_offset == pytest.approx((100 - 320) / 320, abs=0.01)
    assert right.steering_offset == pytest.approx((540 - 320) / 320, abs=0.01)
    tilted = det.detect(line_frame(12.0, 320.0))
    (r0, c0), (r1, c1) = tilted.ends_px
    assert tilted.angle_deg > 0 and c1 > c0  # lower end further right


def test_colour_and_safe_dtypes_are_converted():
    gray = line_frame(4.0, 300.0)
    det = Detector()
    reference = det.detect(gray)
    bgr = np.repeat(gray[:, :, None], 3, axis=2)
    assert det.detect(bgr).steering_x_px == pytest.approx(reference.steering_x_px)
    assert det.detect(gray.astype(np.uint16)).steering_x_px == pytest.approx(
        reference.steering_x_px)
    assert det.detect(gray.astype(np.float32)).steering_x_px == pytest.approx(
        reference.steering_x_px)


@pytest.mark.parametrize("bad, words", [
    (np.zeros((0, 10), np.uint8), "non-empty"),
    (np.zeros((10,), np.uint8), "2-D"),
    (np.zeros((4, 4, 4, 4), np.uint8), "2-D"),
    (np.full((10, 10), np.nan, np.float32), "NaN"),
    (np.full((10, 10), 300, np.int32), "0..255"),
    (np.full((10, 10), -1.0), "0..255"),
    (np.zeros((10, 10), np.complex64), "dtype"),
    (np.zeros((10, 10), bool), "dtype"),
    ([[1, 2], [3, 4]], "numpy array"),
])
def test_bad_arrays_raise_value_error_saying_what_was_expected(bad, words):
    with pytest.raises(ValueError, match=words):
        Detector().detect(bad)


def test_unknown_polarity_is_rejected():
    with pytest.raises(ValueError, match="polarity"):
        Detector().detect(line_frame(0, 320), polarity="sideways")


@pytest.mark.parametrize("changes, names", [
    ({"width_min_px": 30, "width_max_px": 10}, ["width_min_px"]),
    ({"row_step": 0}, ["row_step"]),
    ({"angle_max_deg": 90.5}, ["angle_max_deg"]),
    ({"width_min_px": 1}, ["width_min_px"]),
    ({"polarity": "up", "intercept_bin_px": 0, "min_vote_fraction": 2.0},
     ["polarity", "intercept_bin_px", "min_vote_fraction"]),
    ({"row_step": 2.5}, ["row_step"]),
    ({"refine": "yes"}, ["refine"]),
    ({"contrast_min_gray": float("nan")}, ["contrast_min_gray"]),
    ({"background_window_px": 30, "width_max_px": 40}, ["background_window_px"]),
    ({"bogus": 1}, ["bogus"]),
])
def test_bad_params_are_rejected_naming_each_field(changes, names):
    with pytest.raises(ValueError) as error:
        DetectorParams.default().replace(**changes)
    for name in names:
        assert f"  {name}:" in str(error.value)


def test_params_round_trip_through_json():
    for params in (DetectorParams.paper(), DetectorParams.default(row_step=7)):
        assert DetectorParams.from_dict(json.loads(json.dumps(params.to_dict()))) == params


# --- properties ------------------------------------------------------------------------

@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(angle=st.floats(-25, 25), steering=st.floats(80, 560), width=st.floats(3, 30),
       contrast=st.floats(35, 90), seed=st.integers(0, 2**16))
def test_property_random_lines_are_recovered(angle, steering, width, contrast, seed):
    frame = line_frame(angle, steering, width_px=width, contrast=contrast, noise_sigma=4.0,
                       seed=seed)
    d = Detector(DetectorParams.default()).detect(frame)
    assert d.reliable
    assert abs(d.steering_x_px - steering) <= 2.0
    assert abs(d.angle_deg - angle) <= 1.0


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(2, 90), cols=st.integers(2, 120), seed=st.integers(0, 2**16),
       preset=st.sampled_from(["paper", "default"]), row_step=st.integers(1, 12),
       polarity=st.sampled_from(["dark", "bright", "auto"]))
def test_property_random_noise_gives_consistent_detections(rows, cols, seed, preset,
                                                           row_step, polarity):
    frame = np.random.default_rng(seed).integers(0, 256, (rows, cols), dtype=np.uint8)
    d = Detector(DetectorParams.preset(preset, row_step=row_step)).detect(frame,
                                                                            polarity=polarity)
    assert 0 <= d.votes <= d.total_points == len(d.features) == len(d.voter_mask)
    assert int(d.voter_mask.sum()) == d.votes
    columns = math.ceil(cols / row_step) if DetectorParams.preset(preset).angle_max_deg > 45 else 0
    assert d.rows_used + d.rows_bypassed == math.ceil(rows / row_step) + columns
    if d.total_points:
        assert d.features[:, 0].min() >= 0 and d.features[:, 0].max() < rows
        assert d.features[:, 1].min() >= 0 and d.features[:, 1].max() <= cols - 1
    assert d.found == (d.votes >= MIN_LINE_POINTS)
    if d.found:
        assert (d.steering_x_px is None) == (d.steering_offset is None)
        if d.steering_x_px is not None:
            assert -1.0 <= d.steering_offset <= 1.0 and -0.5 <= d.steering_x_px <= cols - 0.5
        assert -90.0 < d.angle_deg <= 90.0 and math.isfinite(d.cross_track_px)
    else:
        assert d.steering_x_px is None and not d.reliable
    json.dumps(d.to_dict())


def test_vignette_ramp_at_the_frame_edges_makes_no_phantom_lines():
    r, c = np.mgrid[0:ROWS, 0:COLS]
    ramp = 0.0025 * ((c - COLS / 2) ** 2 + (r - ROWS / 2) ** 2) ** 1.0
    frame = line_frame(3.0, 300.0, background=170.0, contrast=40.0, noise_sigma=2.0)
    frame = np.clip(frame - ramp * 0.35, 0, 255).astype(np.uint8)
    d = Detector(DetectorParams.default()).detect(frame)
    assert d.reliable and abs(d.steering_x_px - 300.0) <= 1.0
    near_edges = (d.features[:, 1] < 60) | (d.features[:, 1] > COLS - 60)
    assert near_edges.sum() <= 0.05 * ROWS
    assert d.peak_margin > 0.8


def test_warmup_compiles_both_accumulator_widths():
    # In a fresh process, so that no other test has compiled a width already.
    script = ("import inspect; from cabletrack.detector.detect import Detector, _detect_frame; "
              "Detector().warmup(); "
              "k = list(inspect.signature(_detect_frame.py_func).parameters).index('accumulators'); "
              "print(sorted({str(s[k].dtype) for s in _detect_frame.signatures}))")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, timeout=600).stdout
    assert out.strip() == "['int16', 'int32']"


def test_read_only_frame_is_detected_without_a_new_kernel_compile():
    from cabletrack.detector.detect import _detect_frame
    frame = line_frame(4.0, 300.0)
    expected = Detector().detect(frame)
    frame.flags.writeable = False
    got = Detector().detect(frame)
    assert got.steering_x_px == expected.steering_x_px and got.votes == expected.votes
    assert all(signature[0].mutable for signature in _detect_frame.signatures)


@pytest.mark.parametrize("polarity", ["dark", "auto"])
def test_stage_times_are_measured_and_fit_inside_the_total(polarity):
    # The stages are timed inside the compiled kernel, the total around it in Python.
    frame = line_frame(4.0, 300.0)
    det = Detector()
    det.detect(frame)
    t = det.detect(frame, polarity=polarity).timings_ms
    assert all(t[stage] > 0 for stage in ("threshold", "features", "hough"))
    assert t["threshold"] + t["features"] + t["hough"] <= t["total"]
    assert t["total"] < 1000
