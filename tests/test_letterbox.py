"""Black bars around the picture: found, cut off, and every position back in input px."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletrack.detector import Detector, DetectorParams, letterbox, linespace

from test_detector import line_frame


def _padded(picture: np.ndarray, top: int, bottom: int, left: int, right: int) -> np.ndarray:
    return np.pad(picture, ((top, bottom), (left, right)), constant_values=2)


def test_bars_are_found_on_each_side_and_a_frame_without_bars_is_whole():
    picture = np.full((100, 120), 90, np.uint8)
    assert letterbox.picture_box(picture) == (0, 100, 0, 120)
    box = letterbox.picture_box(_padded(picture, 10, 6, 8, 5))
    assert box == (10, 110, 8, 128) and box.shape == picture.shape


def test_a_lone_black_border_line_or_a_black_frame_is_not_cut():
    picture = np.full((100, 120), 90, np.uint8)
    picture[:, 0] = 0  # one black column: a capture artifact, not padding
    assert letterbox.picture_box(picture) == (0, 100, 0, 120)
    assert letterbox.picture_box(np.zeros((100, 120), np.uint8)) == (0, 100, 0, 120)


def test_a_dark_picture_with_faint_light_is_not_taken_for_bars():
    rng = np.random.default_rng(3)
    dark = np.clip(rng.normal(8, 4, (100, 120)), 0, 255).astype(np.uint8)
    assert letterbox.picture_box(dark) == (0, 100, 0, 120)


@pytest.mark.parametrize("axis", [linespace.ROWS, linespace.COLUMNS])
def test_pass_lines_and_points_map_to_the_same_input_line_with_an_origin(axis):
    scale = linespace.frame_scale((1080, 1920), (327, 640), (50, 1030, 0, 1920))
    slope, intercept = 0.3, 40.0
    line = linespace.input_line(axis, slope, intercept, scale)
    for r in (0.0, 100.0, 300.0):
        row, col = linespace.input_point(axis, r, slope * r + intercept, scale)
        assert abs(col - (line.slope * row + line.intercept_px)) < 1e-6
    points = np.array([[r, slope * r + intercept] for r in (0.0, 100.0)], np.float32)
    mapped = linespace.input_points(axis, points, scale)
    expected = [linespace.input_point(axis, *p, scale) for p in points.tolist()]
    assert np.allclose(mapped, expected, atol=1e-3)


@pytest.mark.parametrize("bars", [(60, 60, 0, 0), (0, 0, 80, 80), (30, 70, 12, 40)])
def test_a_letterboxed_frame_gives_the_lines_of_its_picture_in_input_px(bars):
    top, bottom, left, right = bars
    picture = line_frame(8.0, 300.0, width_px=8.0)
    plain = Detector(DetectorParams.default()).detect(picture)
    boxed = Detector(DetectorParams.default()).detect(_padded(picture, *bars))
    assert plain.reliable and boxed.reliable
    assert boxed.frame_shape == (480 + top + bottom, 640 + left + right)
    assert abs(boxed.angle_deg - plain.angle_deg) < 0.2
    for (r0, c0), (r1, c1) in zip(plain.ends_px, boxed.ends_px):
        assert abs(r1 - (r0 + top)) < 1.0 and abs(c1 - (c0 + left)) < 1.0
    # Steering is at the padded frame's own middle row.
    middle = boxed.frame_shape[0] / 2 - top
    expected = left + 300.0 + (middle - 240.0) * math.tan(math.radians(8.0))
    assert abs(boxed.steering_x_px - expected) < 1.0


def test_a_haze_band_along_a_bar_is_no_line():
    # Brighter water along the top of the picture, fading down: against the black bar it
    # has one sharp end, which cut off it has not.
    rows = np.arange(400, dtype=np.float64)[:, None]
    picture = np.clip(100 + 40 * np.exp(-rows / 60.0) + np.zeros((1, 640))
                      + np.random.default_rng(4).normal(0, 1.5, (400, 640)), 0, 255)
    frame = _padded(picture.astype(np.uint8), 40, 40, 0, 0)
    assert not Detector(DetectorParams.default(polarity="bright")).detect(frame).reliable
