"""Tests of the synthetic scene and video generator (detector/synthetic.py)."""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from pathlib import Path

import cv2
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


# --- any orientation, pipes, taper, textured floors (issue 12) ----------------------------

def profile_across(gray: np.ndarray, truth, s: float, half_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Gray levels sampled along the truth line's normal n = (cos a, -sin a), at position
    ``s`` along the line from its point nearest the centre; returns (offsets, levels)."""
    rows, cols = gray.shape
    a = math.radians(truth.angle_deg)
    offsets = np.arange(-half_px, half_px + 1, dtype=np.float64)
    d = truth.cross_track_px + offsets
    c = cols / 2 + d * math.cos(a) + s * math.sin(a)
    r = rows / 2 - d * math.sin(a) + s * math.cos(a)
    levels = cv2.remap(gray.astype(np.float32), c.astype(np.float32)[None, :], r.astype(np.float32)[None, :],
                       cv2.INTER_LINEAR)[0]
    return offsets, levels


def dark_centre(offsets: np.ndarray, levels: np.ndarray) -> float:
    """Middle of the outer edges of the dark body: offsets whose level lies 12 gray
    levels below the profile's two ends."""
    background = (np.median(levels[:8]) + np.median(levels[-8:])) / 2
    inside = offsets[levels < background - 12]
    return (inside.min() + inside.max()) / 2


@pytest.mark.parametrize("angle, cross", [(0.0, 40.0), (35.0, -60.0), (-70.0, 25.0), (90.0, 50.0), (-89.5, -30.0)])
@pytest.mark.parametrize("target", ["cable", "pipe"])
def test_target_centre_line_is_where_the_truth_says_at_any_angle(target, angle, cross):
    width = 48.0 if target == "pipe" else 8.0
    spec = SceneSpec(target=target, angle_deg=angle, cross_track_px=cross, width_px=width, contrast=50.0,
                     pipe_shading=0.3, pipe_specular=25.0, noise_sigma=1.0, seed=4)
    gray, truth = render_scene(spec)
    assert truth.angle_deg == angle and truth.cross_track_px == cross
    for s in (-120.0, 0.0, 120.0):
        offsets, levels = profile_across(gray, truth, s, int(width) + 20)
        assert abs(dark_centre(offsets, levels)) <= 1.5, (s, levels)


def test_pipe_is_half_lit_half_shadowed_with_a_specular_stripe():
    spec = SceneSpec(target="pipe", angle_deg=20.0, cross_track_px=0.0, width_px=60.0, contrast=50.0,
                     pipe_shading=0.5, pipe_lit_side=1, pipe_specular=30.0, noise_sigma=0.5, seed=1)
    gray, truth = render_scene(spec)
    offsets, levels = profile_across(gray, truth, 0.0, 50)
    background = np.median(levels[:10])
    depth = background - levels
    lit, shadow = depth[(offsets > 5) & (offsets < 28)], depth[(offsets < -5) & (offsets > -28)]
    assert shadow.mean() > 35 and lit.mean() < 0.5 * shadow.mean()
    lit_side = (offsets > 0) & (offsets < 30)
    stripe = offsets[lit_side][np.argmax(levels[lit_side])]
    assert 8 <= stripe <= 22 and levels.max() > background     # the glint, on the lit half
    flipped, t2 = render_scene(dataclasses.replace(spec, pipe_lit_side=-1))
    _, levels2 = profile_across(flipped, t2, 0.0, 50)

    def relief(values):   # less the background's own slope across the profile
        return values - np.interp(offsets, [offsets[0], offsets[-1]], [values[:10].mean(), values[-10:].mean()])
    assert np.abs(relief(levels2)[::-1] - relief(levels)).mean() < 1.5   # the other side lit: a mirror image


def test_pipe_growth_roughens_it_and_covers_about_its_share():
    plain = SceneSpec(target="pipe", width_px=60.0, contrast=50.0, pipe_shading=0.0, noise_sigma=0.5, seed=2)
    grown = dataclasses.replace(plain, pipe_growth=0.3)
    a, _ = render_scene(plain)
    b, _ = render_scene(grown)
    body = np.abs(np.arange(COLS) - 320) < 24
    changed = np.abs(a[:, body].astype(float) - b[:, body]) > 10
    assert 0.12 < changed.mean() < 0.5


def test_taper_narrows_a_receding_target_towards_the_top():
    spec = SceneSpec(target="cable", width_px=30.0, taper=0.6, contrast=60.0, noise_sigma=0.5, seed=3)
    gray, truth = render_scene(spec)
    level = np.median(gray[:, :100]) - 25
    top = np.mean([sum(dark_runs(gray[r].astype(float), level)) for r in range(20, 40)])
    bottom = np.mean([sum(dark_runs(gray[r].astype(float), level)) for r in range(440, 460)])
    expect = lambda r: 30.0 * (1 + 0.6 * (r - ROWS / 2) / ROWS)       # noqa: E731
    assert top == pytest.approx(expect(30), abs=2.5) and bottom == pytest.approx(expect(450), abs=2.5)
    assert truth.width_px == 30.0 and "taper" in truth.conditions


def test_truth_geometry_follows_the_contract():
    # near vertical, right of centre: positive cross track; steering where it meets the middle row
    _, t = render_scene(SceneSpec(angle_deg=10.0, cross_track_px=50.0))
    assert t.steering_x_px == pytest.approx(COLS / 2 + 50 / math.cos(math.radians(10)))
    assert t.slope == pytest.approx(math.tan(math.radians(10)))
    assert t.slope * ROWS / 2 + t.intercept_px == pytest.approx(t.steering_x_px)
    # the steering form gives the same line
    _, same = render_scene(SceneSpec(angle_deg=10.0, steering_x_px=t.steering_x_px))
    assert same.cross_track_px == pytest.approx(50.0)
    assert np.allclose(same.ends_px, t.ends_px)
    # horizontal: no slope, no steering; the segment spans the width at row rows/2 - d
    _, flat = render_scene(SceneSpec(angle_deg=90.0, cross_track_px=80.0))
    assert flat.slope is None and flat.intercept_px is None and flat.steering_x_px is None
    (r0, c0), (r1, c1) = flat.ends_px
    assert r0 == pytest.approx(ROWS / 2 - 80) and r1 == pytest.approx(ROWS / 2 - 80)
    assert (c0, c1) == pytest.approx((0.0, COLS - 1), abs=0.6)
    # steep, crossing the middle row outside the frame: steering None, still present
    _, off = render_scene(SceneSpec(angle_deg=70.0, cross_track_px=150.0))
    assert off.has_target and off.steering_x_px is None
    for (r, c) in off.ends_px:
        assert -0.01 <= r <= ROWS - 1 + 0.01 and -0.01 <= c <= COLS - 1 + 0.01
        a = math.radians(70.0)
        assert (c - COLS / 2) * math.cos(a) - (r - ROWS / 2) * math.sin(a) == pytest.approx(150.0)
    # the visible segment stops at the extent and the gaps' outer edges along the line
    _, cut = render_scene(SceneSpec(angle_deg=90.0, cross_track_px=0.0, extent=(0.25, 0.75)))
    assert cut.ends_px[0][1] == pytest.approx(0.25 * COLS, abs=1.5)
    assert cut.ends_px[1][1] == pytest.approx(0.75 * COLS, abs=1.5)
    with pytest.raises(ValueError, match="cross_track_px"):
        SceneSpec(angle_deg=90.0)
    with pytest.raises(ValueError, match="angle_deg"):
        SceneSpec(angle_deg=-90.0, cross_track_px=0.0)


@pytest.mark.parametrize("angle, period", [(30.0, 32.0), (-75.0, 18.0), (90.0, 50.0)])
def test_ripples_repeat_at_their_period_across_their_crests(angle, period):
    gray, truth = render_scene(SceneSpec(target="none", ripples=15.0, ripple_period_px=period,
                                         ripple_angle_deg=angle, noise_sigma=0.5, seed=6))
    spectrum = np.abs(np.fft.fft2(gray.astype(float) - gray.mean()))
    fy, fx = np.meshgrid(np.fft.fftfreq(ROWS), np.fft.fftfreq(COLS), indexing="ij")
    spectrum[np.hypot(fx, fy) < 1 / 120] = 0                   # not the slow background
    k = np.unravel_index(np.argmax(spectrum), spectrum.shape)
    assert 1 / math.hypot(fx[k], fy[k]) == pytest.approx(period, rel=0.12)
    # the wave vector points along the crests' normal n = (cos a, -sin a) in (col, row)
    wave_deg = math.degrees(math.atan2(-fy[k], fx[k]))
    assert abs((wave_deg - angle + 90) % 180 - 90) <= 6
    assert "ripples" in truth.conditions and not truth.has_target


def test_patchy_floor_is_low_frequency_and_strong():
    gray, truth = render_scene(SceneSpec(target="none", patches=20.0, patch_size_px=150.0, seed=8))
    smooth = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 12)
    assert smooth.std() > 10                          # big patches survive a 12 px blur
    assert not truth.has_target and {"patchy", "negative"} <= set(truth.conditions)


def test_sizes_scale_with_the_frame_width():
    """The same view at 1920 columns, area-averaged to 640, matches the 640 render."""
    small = SceneSpec(target="rope", angle_deg=25.0, cross_track_px=30.0, width_px=10.0, blur_px=1.0,
                      marine_snow=60, noise_sigma=0.0, seafloor=True, seafloor_top=0.0, layout_seed=5)
    k = 3
    big = dataclasses.replace(small, shape=(ROWS * k, COLS * k), cross_track_px=30.0 * k, width_px=10.0 * k,
                              blur_px=1.0 * k, marine_snow=60)
    a, _ = render_scene(small)
    b, _ = render_scene(big)
    b_small = cv2.resize(b, (COLS, ROWS), interpolation=cv2.INTER_AREA).astype(float)
    # same layout, same sizes: the down-scaled frame correlates with the native one
    assert np.corrcoef(a.ravel().astype(float), b_small.ravel())[0, 1] > 0.9
    # the target's width at the middle row is the same fraction of the frame
    level = np.median(a[ROWS // 2]) - 12
    assert abs(sum(dark_runs(b_small[ROWS // 2], level)) - sum(dark_runs(a[ROWS // 2].astype(float), level))) <= 3


# --- the field set -------------------------------------------------------------------------

def test_field_cases_are_balanced_reproducible_and_split():
    from cabletrack.detector.sampling import (BACKGROUNDS, FIELD_TARGETS, TILT_BANDS, WIDTH_FRACTIONS,
                                              field_cases, field_negative_cases)
    cases = field_cases(144, "tuning")
    assert cases[:20] == field_cases(20, "tuning")
    cells = Counter((c.resolution, c.tilt_band, c.target, c.background) for c in cases)
    assert len(cells) == 3 * len(TILT_BANDS) * len(FIELD_TARGETS) * len(BACKGROUNDS) and set(cells.values()) == {1}
    assert Counter(c.resolution for c in cases[:9]) == {"640x480": 3, "1280x720": 3, "1920x1080": 3}
    report = field_cases(144, "report")
    assert not {c.spec.seed for c in cases} & {c.spec.seed for c in report}
    negatives = field_negative_cases(24, "tuning")
    assert not {c.spec.seed for c in negatives} & {c.spec.seed for c in field_negative_cases(24, "report")}
    assert all(c.spec.target == "none" and c.tilt_band is None and "tilt_band" not in c.groups() for c in negatives)
    assert {c.background for c in negatives} == set(BACKGROUNDS)
    alone = [c.spec for c in negatives if c.background in ("ripples", "patchy")]
    assert alone and all(s.dark_patches == 0 and s.line_distractor_x_px is None for s in alone)
    for c in cases:
        s = c.spec
        rows, cols = s.shape
        assert f"{cols}x{rows}" == c.resolution
        assert -TILT_BANDS[c.tilt_band] <= s.angle_deg <= TILT_BANDS[c.tilt_band] and -90 < s.angle_deg <= 90
        low, high = WIDTH_FRACTIONS[c.target]
        assert low * cols <= s.width_px <= high * cols
        assert s.blur_px <= 1.4 * cols / 640 + 1e-9
        if c.background == "ripples":
            assert s.ripples > 0 and 12 * cols / 640 <= s.ripple_period_px <= 60 * cols / 640
    with pytest.raises(ValueError, match="split"):
        field_cases(3, "holdout")


def test_every_field_case_shows_its_target():
    from cabletrack.detector.sampling import field_cases
    for c in field_cases(48, "report", resolutions=("640x480",)):
        _, truth = render_scene(c.spec)
        assert truth.has_target and truth.target == c.target
        assert truth.cross_track_px == pytest.approx(c.spec.cross_track_px)
