"""A half-shaded pipe's line on its centre, not on its shadowed half (detector/axis.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector import axis
from cabletrack.detector.axis import median_run_width_px
from cabletrack.detector.sampling import field_cases
from cabletrack.detector.scene import SceneSpec, render_scene
from cabletrack.detector.scoring import controller_polarity

from test_detector import line_frame

CENTRED = Detector(DetectorParams.default())
RUN_CENTRES = Detector(DetectorParams.default(wide_targets=False))


def line_error_px(detection, truth) -> float:
    """Farther of the true visible segment's two ends from the detected line, px."""
    rows, cols = detection.frame_shape
    a = math.radians(detection.angle_deg)
    return max(abs((c - cols / 2) * math.cos(a) - (r - rows / 2) * math.sin(a) - detection.cross_track_px)
               for r, c in truth.ends_px)


def pipe(**changes) -> SceneSpec:
    base = SceneSpec(target="pipe", angle_deg=12.0, cross_track_px=-30.0, width_px=64.0, contrast=45.0,
                     pipe_shading=0.5, pipe_lit_side=1, pipe_specular=25.0, noise_sigma=2.5, seed=3)
    return dataclasses.replace(base, **changes)


@pytest.mark.parametrize("changes", [
    {}, {"pipe_lit_side": -1}, {"pipe_shading": 0.4, "pipe_specular": 0.0},
    {"angle_deg": -35.0, "pipe_growth": 0.2}, {"angle_deg": 80.0, "cross_track_px": 40.0},
    {"taper": 0.5}, {"shape": (1080, 1920), "width_px": 190.0, "cross_track_px": -90.0},
])
def test_half_shaded_pipe_is_found_on_its_axis_where_run_centres_are_not(changes):
    spec = pipe(**changes)
    gray, truth = render_scene(spec)
    tolerance = 0.02 * spec.shape[1]       # the field set's hit tolerance
    plain = RUN_CENTRES.detect(gray, polarity="dark")
    centred = CENTRED.detect(gray, polarity="dark")
    assert centred.reliable, centred.unreliable_reason
    assert line_error_px(centred, truth) <= tolerance
    # The shadowed half alone puts the line about a quarter of the width off the axis.
    assert line_error_px(plain, truth) > tolerance
    assert abs(centred.angle_deg - plain.angle_deg) <= 4.0 and centred.votes == plain.votes


@pytest.mark.parametrize("frame", [
    line_frame(8.0, 300.0, width_px=6.0),       # a cable
    line_frame(-15.0, 260.0, width_px=30.0),    # a uniform wide bar: both run ends sharp
], ids=["cable", "uniform bar"])
def test_targets_with_two_sharp_run_ends_keep_their_run_centre_line(frame):
    assert CENTRED.detect(frame).to_dict() | {"timings_ms": None} == \
        RUN_CENTRES.detect(frame).to_dict() | {"timings_ms": None}


def test_a_background_that_slopes_away_beside_a_bar_is_not_its_fading_half():
    rows, cols = 480, 640
    frame = line_frame(0.0, 320.0, width_px=24.0, contrast=60.0, noise_sigma=1.0).astype(np.float64)
    # A smooth rise of the floor towards the right, starting at the bar's right edge.
    ramp = np.clip((np.arange(cols) - 332.0) / 40.0, 0.0, 1.0) * -25.0
    frame = np.clip(frame + ramp[None, :], 0, 255).astype(np.uint8)
    assert CENTRED.detect(frame).cross_track_px == RUN_CENTRES.detect(frame).cross_track_px


def test_a_lit_half_brighter_than_the_background_ends_where_it_climbs_back_to_it():
    # A mean cross-section, target high (a dark pipe as -gray, background at 0): the
    # shadowed half's sharp outline right of the line, then outwards to the left a slow
    # ramp, a steep fall through the background level onto the lit half (brighter than
    # the background, so below 0 here) and, at the far outline, the climb back to 0. The
    # fall is steeper than the climb: it is inside the pipe, not its outline.
    reach = 100
    x = np.arange(-reach, reach + 1, dtype=np.float64)   # px from the line
    profile = np.interp(x, [-66, -63, -48, -40, -5, 10, 11], [0, -12, -12, 15, 40, 40, 0])
    profile += 0.2 * np.sin(7.3 * x)                         # a little texture: a noise level
    centre_px, width_px, fading_side = axis.chunk_centre(profile, 20.0)
    near_outline, far_outline = 10.5, -64.5
    assert fading_side == -1
    assert width_px == pytest.approx(near_outline - far_outline, abs=2.0)
    assert centre_px == pytest.approx(0.5 * (near_outline + far_outline), abs=1.0)


def test_paper_preset_reports_run_centres():
    assert DetectorParams.paper().wide_targets is False


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rows=st.integers(4, 200), cols=st.integers(4, 260), seed=st.integers(0, 2**16),
       slope=st.floats(-1.2, 1.2), intercept=st.floats(-300, 600), rows_span=st.tuples(
           st.floats(-50, 250), st.floats(-50, 250)), row_step=st.integers(1, 9),
       dark=st.booleans(), shift=st.integers(0, 40), per_line=st.booleans())
def test_any_line_on_any_frame_gives_a_centre_or_none_and_never_fails(
        rows, cols, seed, slope, intercept, rows_span, row_step, dark, shift, per_line):
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 256, (rows, cols), dtype=np.uint8)
    # Wide dark and bright blocks so that some lines do cross runs wider than the minimum.
    frame[:, cols // 4: cols // 2] //= 4
    levels = rng.integers(0, 256, (-(-rows // row_step), cols), dtype=np.uint8)
    width = median_run_width_px(frame, levels, row_step, per_line, slope, intercept, *rows_span,
                                1 if dark else -1, shift)
    assert width == 0 or 1 <= width <= cols
    result = centre_wide_target(frame, row_step, slope, intercept, *rows_span, dark,
                                max(width, float(axis.MIN_WIDE_RUN_PX)))
    if result is not None:
        assert math.isfinite(result.slope) and math.isfinite(result.intercept_px)
        assert result.width_px > 0 and result.chunks >= 2


def centre_wide_target(frame, row_step, slope, intercept, first_row, last_row, dark,
                       run_width_px):
    """The centre line as the detector makes it: ``axis.chunk_centres`` (in its kernel),
    then ``axis.fit_centres`` (``_Workspace.centred``); None where no chunks were centred."""
    chunks = np.empty((3, axis.CHUNKS))
    n = axis.chunk_centres(frame, row_step, slope, intercept, first_row, last_row, dark,
                           run_width_px, chunks)
    return axis.fit_centres(slope, intercept, chunks[:, :n]) if n else None


def reference_chunk_centres(frame, row_step, slope, intercept, first_row, last_row, dark,
                            run_width_px):
    """``axis.chunk_centres`` as Python over its compiled parts: (rows, centres, widths)
    of the chunks with a fading side, or None unless two or more agree on it."""
    if run_width_px < axis.MIN_WIDE_RUN_PX:
        return None
    reach = int(min(axis.REACH_PER_RUN * run_width_px + 4, frame.shape[1]))
    profiles, chunk_rows = axis.chunk_profiles(frame, row_step, slope, intercept, first_row,
                                               last_row, reach, -1.0 if dark else 1.0)
    found = [(row, *axis.chunk_centre(profile, run_width_px))
             for profile, row in zip(profiles, chunk_rows) if not math.isnan(row)]
    found = [(row, centre, width, side) for row, centre, width, side in found if side]
    if len(found) < 2 or abs(sum(side for *_, side in found)) != len(found):
        return None
    return [[row for row, *_ in found], [c for _, c, _, _ in found], [w for _, _, w, _ in found]]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**16), angle=st.floats(-30, 30), offset=st.floats(-150, 150),
       row_step=st.integers(1, 10), dark=st.booleans(), width=st.floats(12, 40))
def test_compiled_chunk_centres_equal_their_parts_run_from_python(seed, angle, offset, row_step,
                                                                   dark, width):
    gray, _ = render_scene(pipe(angle_deg=angle, cross_track_px=offset, seed=seed,
                                pipe_lit_side=1 if dark else -1))
    slope = math.tan(math.radians(angle))
    intercept = 320.0 + offset / math.cos(math.radians(angle)) - slope * 240.0
    out = np.full((3, axis.CHUNKS), np.nan)
    n = axis.chunk_centres(gray, row_step, slope, intercept, 0.0, 479.0, dark, width, out)
    expected = reference_chunk_centres(gray, row_step, slope, intercept, 0.0, 479.0, dark, width)
    assert (n == 0) == (expected is None)
    if expected is not None:
        assert out[:, :n].tolist() == expected


def test_a_centred_pipes_own_scattered_runs_are_no_rival_line():
    # A field-set pipe (report seeds, 1920x1080, sand ripples, 76 px wide at 640): its runs
    # off the run-centre line vote for lines inside the pipe, which alone would leave it
    # unreliable (margin 0.04). (The tuning seeds' pipe of this test, case 47, is one run
    # a row since pieces split by a stripe are joined.)
    # Without the contrast retry, which can clear such rivals too.
    case = field_cases(684, "report")[683]
    assert case.target == "pipe"
    gray, truth = render_scene(case.spec)
    plain = Detector(DetectorParams.default(wide_targets=False, contrast_retry=False)).detect(
        gray, polarity=controller_polarity(truth))
    assert not next(c for c in plain.reliability_checks if c["name"] == "peak_margin")["passed"]
    centred = Detector(DetectorParams.default(contrast_retry=False)).detect(
        gray, polarity=controller_polarity(truth))
    assert centred.reliable, centred.unreliable_reason
    assert line_error_px(centred, truth) <= 0.02 * gray.shape[1]
