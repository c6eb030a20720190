"""Real camera frames from ../shared/real_frames, checked against their hand labels.

The default preset runs on each frame at its native resolution (the detector averages it
down to ``processing_width_px`` itself), with no width or window overrides, and is scored
on the any-orientation labels (``labels_line.csv``): the labelled point must lie near the
reliable line and the angles agree. Frames the default preset still gets wrong are marked
strict xfail with what it does there, so that a fix shows as an unexpected pass.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from cabletrack.detector import Detector, DetectorParams

REAL_FRAMES = Path(__file__).resolve().parents[2] / "shared" / "real_frames"
pytestmark = pytest.mark.skipif(
    not (REAL_FRAMES / "labels_line.csv").exists(),
    reason=f"real frames not found at {REAL_FRAMES} (../shared/real_frames beside the project)")

#: Labels are +-3-5 deg; a perspective stripe's two edges converge, adding a little more.
ANGLE_TOLERANCE_DEG = 8.0

#: The default preset's known misses (measured on this code), by label row.
KNOWN_MISSES = {
    "TonehavenE_frame180.jpg": "the stripe is found at -27 deg (label -20), its far end faint: "
                               "line score 0.19 < 0.20",
    "TonehavenE_frame300.jpg": "tile grout splits the wide stripe: line score 0.19 < 0.20",
    "TonehavenE_frame360.jpg": "a near-horizontal wall line outscores the inclined stripe, and is "
                               "itself unreliable: line score 0.17",
    "TonehavenE_frame1380.jpg": "a wall line is found instead of the widening stripe, with a "
                                "rival (margin 0.28)",
}


def _line_labels() -> list[dict[str, str]]:
    if not (REAL_FRAMES / "labels_line.csv").exists():
        return []
    with open(REAL_FRAMES / "labels_line.csv", newline="") as f:
        return list(csv.DictReader(f))


def _gray(label_file: str) -> np.ndarray:
    """The labelled frame as gray: a file, or frame N of a clip for ``clip.mp4#N``."""
    name, _, index = label_file.partition("#")
    if not index:
        gray = cv2.imread(str(REAL_FRAMES / name), cv2.IMREAD_GRAYSCALE)
        assert gray is not None, f"cannot read {name}"
        return gray
    capture = cv2.VideoCapture(str(REAL_FRAMES / name))
    capture.set(cv2.CAP_PROP_POS_FRAMES, int(index))
    ok, frame = capture.read()
    capture.release()
    assert ok, f"cannot read frame {index} of {name}"
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def _found_right(d, row: dict[str, str], gray: np.ndarray) -> bool:
    """The detected line matches the label: angle and the labelled point's distance."""
    # The labels: +-5-10 px on thin targets, +-20-40 px on wide ones (at 1920 px across).
    tolerance_px = max(20.0, 0.025 * gray.shape[1])
    return (_angle_error_deg(d.angle_deg, float(row["angle_from_vertical_deg"]))
            <= ANGLE_TOLERANCE_DEG
            and _distance_from_line_px(d, float(row["point_row"]), float(row["point_col"]))
            <= tolerance_px)


def _distance_from_line_px(d, row: float, col: float) -> float:
    """Perpendicular distance of ``(row, col)`` from the detected line, px."""
    rows, cols = d.frame_shape
    a = math.radians(d.angle_deg)
    offset = (col - cols / 2) * math.cos(a) - (row - rows / 2) * math.sin(a)
    return abs(offset - d.cross_track_px)


def _angle_error_deg(a: float, b: float) -> float:
    difference = abs(a - b) % 180.0
    return min(difference, 180.0 - difference)


CASES = [pytest.param(row, id=row["file"], marks=pytest.mark.xfail(
             strict=True, reason=KNOWN_MISSES[row["file"]]))
         if row["file"] in KNOWN_MISSES else pytest.param(row, id=row["file"])
         for row in _line_labels()]


@pytest.mark.parametrize("row", CASES)
def test_default_preset_finds_the_labelled_line_at_native_resolution(row):
    gray = _gray(row["file"])
    d = Detector(DetectorParams.default()).detect(gray, polarity=row["polarity"])
    assert d.frame_shape == gray.shape and d.processing_shape[1] == min(gray.shape[1], 640)
    assert d.reliable, d.unreliable_reason
    assert _found_right(d, row, gray), (d.angle_deg, d.cross_track_px)


@pytest.mark.parametrize("row", _line_labels(), ids=lambda row: row["file"])
def test_no_labelled_frame_is_reliable_on_another_line(row):
    # A miss must be an unreliable frame, which the controller ignores, never a reliable
    # line elsewhere (a wall line beside the stripe), which it would steer on. Without
    # the contrast retry's vote-fraction floor, TonehavenE_frame1380.jpg was.
    gray = _gray(row["file"])
    d = Detector(DetectorParams.default()).detect(gray, polarity=row["polarity"])
    assert not d.reliable or _found_right(d, row, gray), (d.angle_deg, d.cross_track_px)


def test_the_negative_frame_is_not_reliable():
    d = Detector(DetectorParams.default()).detect(_gray("TonehavenE_frame1860.jpg"),
                                                  polarity="dark")
    assert not d.reliable


def test_real_pipe_clip_is_followed_at_any_orientation_and_never_in_the_papers_band():
    capture = cv2.VideoCapture(str(REAL_FRAMES / "pipe_clip.mp4"))
    default = Detector(DetectorParams.default())
    papers_band = Detector(DetectorParams.default(angle_max_deg=25.0))
    frames = found = band_reliable = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        frames += 1
        d = default.detect(gray, polarity="bright")
        # The pale pipe lies at -75..-78 deg in every labelled frame.
        found += d.reliable and _angle_error_deg(d.angle_deg, -76.5) <= ANGLE_TOLERANCE_DEG
        band_reliable += papers_band.detect(gray, polarity="bright").reliable
    capture.release()
    assert frames == 62
    assert found >= 0.9 * frames
    assert band_reliable == 0  # at +-25 deg the near-horizontal pipe is out of reach
