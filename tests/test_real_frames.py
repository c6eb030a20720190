"""Real camera frames from ../shared/real_frames, checked against their hand labels.

The pool frames show a lane stripe on the floor, wider than a cable: 13-110 px at
640 px across, with tile grout splitting the runs. Width limits are a property of
the target and the optics (the paper's constraint 2a), so these tests use the
default preset with the stripe's widths, at 640 px across.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from cabletrack.detector import Detector, DetectorParams

REAL_FRAMES = Path(__file__).resolve().parents[2] / "shared" / "real_frames"
pytestmark = pytest.mark.skipif(
    not (REAL_FRAMES / "labels.csv").exists(),
    reason=f"real frames not found at {REAL_FRAMES} (../shared/real_frames beside the project)")

WIDTH_PX = 640
POOL_STRIPE = DetectorParams.default(width_max_px=110, background_window_px=301, gap_max_px=4)


def _labels() -> list[dict[str, str]]:
    if not (REAL_FRAMES / "labels.csv").exists():
        return []
    with open(REAL_FRAMES / "labels.csv", newline="") as f:
        return [row for row in csv.DictReader(f) if row["file"].endswith(".jpg")]


def _in_range(row: dict[str, str]) -> bool:
    return row["has_target"] == "yes" and abs(float(row["angle_from_vertical_deg"])) <= 25


def _detect(row: dict[str, str]):
    """Detect at 640 px across; returns the detection and the scale back to the file's px."""
    gray = cv2.imread(str(REAL_FRAMES / row["file"]), cv2.IMREAD_GRAYSCALE)
    assert gray is not None, f"cannot read {row['file']}"
    scale = WIDTH_PX / gray.shape[1]
    small = cv2.resize(gray, (WIDTH_PX, round(gray.shape[0] * scale)),
                       interpolation=cv2.INTER_AREA)
    polarity = row["polarity"] if row["polarity"] in ("dark", "bright") else "dark"
    return Detector(POOL_STRIPE).detect(small, polarity=polarity), scale


def _steering_tolerance_px(row: dict[str, str]) -> float:
    """The README's labelling accuracy: +-5-10 px on thin sharp targets, +-20-40 px on
    wide ones; 40 px where the labeller marked the value unsure or extrapolated."""
    notes = row["notes"].lower()
    if row["target_width_px"] == "na" or "unsure" in notes or "extrapolated" in notes:
        return 40.0
    return float(np.clip(float(row["target_width_px"]) / 2, 10.0, 40.0))


POSITIVES = [row for row in _labels() if _in_range(row)]

#: Frames where a reliable line is right, though it is not the labelled target.
REAL_OTHER_LINES = {
    "TonehavenE_frame2160.jpg": "the labelled tether is near-horizontal, out of range; a light "
                                "tile column at x ~ 1840 is a real bright near-vertical line",
}
OTHERS = [pytest.param(row, id=row["file"], marks=pytest.mark.xfail(
              strict=True, reason=REAL_OTHER_LINES[row["file"]]))
          if row["file"] in REAL_OTHER_LINES else pytest.param(row, id=row["file"])
          for row in _labels() if not _in_range(row)]


@pytest.mark.parametrize("row", POSITIVES, ids=lambda row: row["file"])
def test_in_range_stripe_is_found_reliably_within_label_tolerance(row):
    d, scale = _detect(row)
    assert d.found and d.reliable, f"votes {d.votes}/{d.total_points}, margin {d.peak_margin:.2f}"
    error_px = abs(d.steering_x_px / scale - float(row["center_x_at_mid_row"]))
    assert error_px <= _steering_tolerance_px(row)
    # Labels are +-3-5 degrees; the stripe's two edges converge, adding a little more.
    assert abs(d.angle_deg - float(row["angle_from_vertical_deg"])) <= 6.0


@pytest.mark.parametrize("row", OTHERS)
def test_negative_or_out_of_range_frame_is_not_reliable(row):
    d, _ = _detect(row)
    assert not d.reliable


def test_real_pipe_clip_outside_the_angle_range_is_never_reliable():
    capture = cv2.VideoCapture(str(REAL_FRAMES / "pipe_clip.mp4"))
    detector = Detector(POOL_STRIPE)
    frames = reliable = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        gray = cv2.resize(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), (WIDTH_PX, 360),
                          interpolation=cv2.INTER_AREA)
        frames += 1
        reliable += detector.detect(gray, polarity="bright").reliable
    capture.release()
    assert frames == 62
    assert reliable == 0
