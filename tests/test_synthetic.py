"""Tests of the synthetic scene and video generator (detector/synthetic.py)."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from cabletrack.detector.synthetic import (
    CONDITIONS,
    SAMPLE_SCENARIOS,
    VIDEO_SCENARIOS,
    SceneSpec,
    random_spec,
    render_scene,
    scene_set,
    video_frames,
)

ROWS, COLS = 480, 640


def run_centre(row: np.ndarray, polarity: str) -> float:
    """Centre column of the darkest (or brightest) run of a row: the contiguous pixels
    around the extreme that lie beyond half-way from the row's median to the extreme."""
    row = row.astype(np.float64)
    if polarity == "bright":
        row = -row
    k = int(np.argmin(row))
    level = (np.median(row) + row[k]) / 2
    lo = k
    while lo > 0 and row[lo - 1] < level:
        lo -= 1
    hi = k
    while hi < row.size - 1 and row[hi + 1] < level:
        hi += 1
    return (lo + hi) / 2


def dark_runs(row: np.ndarray, level: float) -> list[int]:
    """Lengths of the runs of pixels below ``level`` in a row."""
    below = np.concatenate([[False], row < level, [False]])
    edges = np.flatnonzero(np.diff(below.astype(np.int8)))
    return list(edges[1::2] - edges[0::2])


# --- single frames ------------------------------------------------------------------------

def test_same_spec_gives_same_pixels_and_seed_changes_them():
    spec = random_spec(np.random.default_rng(7), condition="distractors")
    a, ta = render_scene(spec)
    b, tb = render_scene(spec)
    assert np.array_equal(a, b)
    assert ta == tb
    c, _ = render_scene(dataclasses.replace(spec, seed=spec.seed + 1))
    assert not np.array_equal(a, c)


def test_layout_seed_keeps_the_scene_while_noise_changes():
    spec = SceneSpec(fish=4, dark_patches=2, marine_snow=200, layout_seed=3, noise_sigma=2.0)
    a, _ = render_scene(dataclasses.replace(spec, seed=1))
    b, _ = render_scene(dataclasses.replace(spec, seed=2))
    diff = a.astype(float) - b.astype(float)
    assert 2.0 < diff.std() < 4.0                       # two independent noise draws: sqrt(2) * sigma
    other, _ = render_scene(dataclasses.replace(spec, seed=1, layout_seed=4))
    assert (a.astype(float) - other).std() > diff.std() + 1.0


@pytest.mark.parametrize("shape", [(480, 640), (240, 320), (301, 417)])
def test_every_condition_renders_uint8_frames_of_the_shape(shape):
    for spec in scene_set(len(CONDITIONS), seed=1, shape=shape):
        gray, truth = render_scene(spec)
        assert gray.dtype == np.uint8
        assert gray.shape == shape
        assert 20 < gray.std() + gray.mean() and gray.max() > gray.min()
        assert truth.lighting in truth.conditions and spec.condition in truth.conditions


@pytest.mark.parametrize("lighting, polarity", [("natural", "dark"), ("spotlight", "bright")])
@pytest.mark.parametrize("target", ["cable", "rope", "chain"])
@pytest.mark.parametrize("angle, steering, width", [(0.0, 320.0, 8.0), (-15.0, 200.0, 5.0), (12.0, 451.3, 16.0)])
def test_target_crosses_the_middle_row_at_the_steering_column(lighting, polarity, target, angle, steering, width):
    spec = SceneSpec(target=target, lighting=lighting, angle_deg=angle, steering_x_px=steering,
                     width_px=width, spot_center=(0.5, steering / COLS), seed=5)
    gray, truth = render_scene(spec)
    assert truth.polarity == polarity
    assert truth.steering_x_px == pytest.approx(steering)
    found = run_centre(gray[ROWS // 2], polarity)
    assert abs(found - steering) <= width / 2 + 2


@pytest.mark.parametrize("angle", [-20.0, 7.0, 18.0])
def test_target_follows_the_truth_line_on_every_row(angle):
    gray, truth = render_scene(SceneSpec(angle_deg=angle, steering_x_px=300.0, width_px=6.0, seed=2))
    rows = np.arange(20, ROWS - 20, 23)
    found = np.array([run_centre(gray[r], "dark") for r in rows])
    expected = truth.slope * rows + truth.intercept_px
    assert np.abs(found - expected).max() <= 3.0 + 2.0
    # positive angle: the lower end lies further right
    assert np.sign(found[-1] - found[0]) == np.sign(angle)


def test_line_parameters_are_consistent():
    for spec in scene_set(2 * len(CONDITIONS), seed=3):
        _, truth = render_scene(spec)
        if not truth.has_target:
            continue
        assert truth.slope == pytest.approx(math.tan(math.radians(truth.angle_deg)))
        assert truth.slope * ROWS / 2 + truth.intercept_px == pytest.approx(truth.steering_x_px)
        assert truth.in_range == (abs(truth.angle_deg) <= 25.0)
        (r0, c0), (r1, c1) = truth.ends_px
        assert 0 <= r0 < r1 <= ROWS - 1
        assert c0 == pytest.approx(truth.slope * r0 + truth.intercept_px)
        assert c1 == pytest.approx(truth.slope * r1 + truth.intercept_px)
        assert -1.0 <= c0 <= COLS and -1.0 <= c1 <= COLS


def test_negative_has_no_target():
    gray, truth = render_scene(SceneSpec(target="none", gradient=60.0, dark_patches=3, fish=3))
    assert not truth.has_target and not truth.in_range
    assert truth.polarity is None and truth.angle_deg is None and truth.steering_x_px is None
    assert truth.slope is None and truth.intercept_px is None and truth.ends_px is None
    assert "negative" in truth.conditions and "distractors" in truth.conditions
    negatives = [s for s in scene_set(3 * len(CONDITIONS)) if s.condition == "negative"]
    assert len(negatives) == 3
    assert all(not render_scene(s)[1].has_target for s in negatives)


def test_in_range_flag_and_tilt_tags():
    _, inside = render_scene(SceneSpec(angle_deg=20.0))
    _, outside = render_scene(SceneSpec(angle_deg=-40.0))
    assert inside.has_target and inside.in_range and "tilt_in" in inside.conditions
    assert outside.has_target and not outside.in_range and "tilt_out" in outside.conditions
    assert outside.angle_deg == -40.0


def test_extent_and_gaps_set_the_visible_ends_and_hide_the_target():
    spec = SceneSpec(extent=(0.25, 0.75), gaps=((0.4, 0.5),), contrast=60.0, noise_sigma=1.0)
    gray, truth = render_scene(spec)
    (r0, _), (r1, _) = truth.ends_px
    assert abs(r0 - 120) <= 2 and abs(r1 - 359) <= 2
    background = np.median(gray[:, 100:200])
    target_col = gray[:, 316:325].min(axis=1).astype(float)
    assert target_col[150:180].max() < background - 30        # visible part
    assert target_col[205:230].min() > background - 12        # inside the gap
    assert target_col[20:100].min() > background - 12         # above the extent
    _, gapped = render_scene(SceneSpec(gaps=((0.0, 0.3),)))
    assert gapped.ends_px[0][0] == pytest.approx(0.3 * ROWS, abs=2)


def test_target_outside_the_frame_is_not_present():
    _, truth = render_scene(SceneSpec(steering_x_px=COLS + 100.0))
    assert not truth.has_target and "negative" in truth.conditions


def test_chain_runs_vary_in_width_and_split():
    gray, _ = render_scene(SceneSpec(target="chain", width_px=18.0, contrast=60.0, noise_sigma=1.0))
    level = np.median(gray) - 25
    runs = [dark_runs(gray[r, 280:360].astype(float), level) for r in range(40, 440)]
    assert sum(len(r) == 2 for r in runs) > 40                  # face-on rings: two runs
    widths = [w for r in runs for w in r]
    assert max(widths) >= 2.5 * min(widths)


def test_rope_is_striped_and_cable_is_not():
    def ripple_along(target):
        """Std of the centre's gray level along the target, less its trend over 41 rows."""
        gray, _ = render_scene(SceneSpec(target=target, width_px=16.0, noise_sigma=0.5))
        profile = gray[:, 317:324].astype(float).mean(axis=1)
        trend = np.convolve(profile, np.ones(41) / 41, mode="same")
        return (profile - trend)[40:440].std()
    assert ripple_along("rope") > 3.0 * ripple_along("cable") + 1.0


def test_spotlit_target_fades_outside_the_cone():
    gray, _ = render_scene(SceneSpec(lighting="spotlight", spot_center=(0.25, 0.5), spot_size=0.25,
                                     noise_sigma=1.0))
    lit = gray[110:130, 310:331].max(axis=1).astype(float) - gray[110:130, 200:240].mean()
    dark = gray[440:470, 310:331].max(axis=1).astype(float) - gray[440:470, 200:240].mean()
    assert lit.mean() > 35 and dark.mean() < 0.4 * lit.mean()


def test_json_round_trip():
    spec = random_spec(np.random.default_rng(11), condition="gaps")
    data = json.loads(json.dumps(dataclasses.asdict(spec)))
    assert SceneSpec(**data) == spec
    _, truth = render_scene(spec)
    again = json.loads(json.dumps(truth.to_dict()))
    assert again["has_target"] is True and again["steering_x_px"] == truth.steering_x_px
    assert again["ends_px"] == [list(e) for e in truth.ends_px]


def test_bad_specs_are_rejected():
    for bad in (dict(target="tube"), dict(lighting="moon"), dict(extent=(0.6, 0.2)),
                dict(backscatter=1.5), dict(gaps=((0.5, 0.4),)), dict(shape=(8, 8))):
        with pytest.raises(ValueError):
            SceneSpec(**bad)
    with pytest.raises(ValueError):
        random_spec(np.random.default_rng(0), condition="sunny")


# --- random specs and the evaluation set --------------------------------------------------

def test_random_spec_draws_the_condition():
    rng = np.random.default_rng(0)
    for _ in range(3):
        assert random_spec(rng, condition="turbid").backscatter >= 0.45
        assert abs(random_spec(rng, condition="tilt_out").angle_deg) > 25.0
        assert abs(random_spec(rng, condition="tilt_in").angle_deg) <= 25.0
        assert random_spec(rng, condition="negative").target == "none"
        assert random_spec(rng, condition="spotlight").lighting == "spotlight"
        assert random_spec(rng, condition="chain").target == "chain"
        assert random_spec(rng, condition="gaps").gaps
        assert random_spec(rng, condition="jpeg").jpeg_quality <= 40
    positives = [random_spec(rng) for _ in range(60)]
    for spec in positives:
        if spec.target != "none":
            assert 3.0 <= spec.width_px <= 30.0 and 15.0 <= spec.contrast <= 70.0
            assert 0.1 * COLS <= spec.steering_x_px <= 0.9 * COLS


def test_scene_set_is_balanced_and_reproducible():
    n = 3 * len(CONDITIONS) + 5
    specs = scene_set(n, seed=9)
    assert specs == scene_set(n, seed=9)
    assert specs[:10] == scene_set(10, seed=9)
    assert specs != scene_set(n, seed=10)
    counts = Counter(s.condition for s in specs)
    assert set(counts) == set(CONDITIONS)
    assert max(counts.values()) - min(counts.values()) <= 1
    assert [s.condition for s in specs[:len(CONDITIONS)]] == list(CONDITIONS)


# --- videos -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(VIDEO_SCENARIOS))
def test_video_yields_n_frames_with_smooth_truth(name):
    frames = list(video_frames(name, n_frames=24))
    assert len(frames) == 24
    for gray, truth in frames:
        assert gray.shape == (ROWS, COLS) and gray.dtype == np.uint8
    steer = np.array([t.steering_x_px for _, t in frames if t.has_target], float)
    angle = np.array([t.angle_deg for _, t in frames if t.has_target], float)
    assert steer.size >= 20
    assert np.abs(np.diff(steer)).max() < 0.03 * COLS
    assert np.abs(np.diff(angle)).max() < 1.0
    first, _ = next(video_frames(name, n_frames=1))
    assert np.array_equal(first, frames[0][0])
    assert not np.array_equal(frames[0][0], frames[1][0])


def test_lighting_switch_changes_polarity_once():
    polarity = [t.polarity for _, t in video_frames("lighting_switch", fps=5.0)]
    assert len(polarity) == 40
    assert polarity[0] == "dark" and polarity[-1] == "bright"
    assert sum(a != b for a, b in zip(polarity, polarity[1:])) == 1


def test_lost_found_loses_the_target_for_about_a_second_and_a_half():
    fps = 10.0
    present = np.array([t.has_target for _, t in video_frames("lost_found", fps=fps)])
    assert present[0] and present[-1]
    changes = np.flatnonzero(np.diff(present.astype(int)))
    assert changes.size == 2                                      # lost once, found once
    assert 1.2 <= (changes[1] - changes[0]) / fps <= 2.0


def test_unknown_video_is_rejected():
    with pytest.raises(ValueError):
        next(video_frames("disco"))


def test_line_distractor_draws_a_second_line_that_is_not_in_the_truth():
    plain = SceneSpec(steering_x_px=200.0, noise_sigma=0.0)
    spec = dataclasses.replace(plain, line_distractor_x_px=450.0, line_distractor_width_px=12.0,
                               line_distractor_contrast=-40.0)
    gray, truth = render_scene(spec)
    base, base_truth = render_scene(plain)
    assert truth.steering_x_px == base_truth.steering_x_px == 200.0
    assert "distractors" in truth.conditions and "distractors" not in base_truth.conditions
    row = ROWS // 2
    assert int(base[row, 450]) - int(gray[row, 450]) > 30          # dark line at its column
    assert np.array_equal(gray[:, :380], base[:, :380])             # nothing else changes
    pale, _ = render_scene(dataclasses.replace(spec, line_distractor_contrast=30.0,
                                               line_distractor_extent=(0.5, 1.0)))
    assert int(pale[ROWS - 10, 450]) - int(base[ROWS - 10, 450]) > 20
    assert abs(int(pale[10, 450]) - int(base[10, 450])) <= 1        # outside its extent
    with pytest.raises(ValueError, match="line_distractor"):
        SceneSpec(line_distractor_x_px=1.0, line_distractor_width_px=0.0)


def test_sample_scenarios_are_the_bundled_clips():
    assert set(SAMPLE_SCENARIOS) < set(VIDEO_SCENARIOS)
    bundled = Path(__file__).resolve().parent.parent / "sample_videos"
    assert {p.stem for p in bundled.glob("*.mp4")} == set(SAMPLE_SCENARIOS)
