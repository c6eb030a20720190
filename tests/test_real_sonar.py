"""Real ARIS sonar frames from ../shared/real_sonar, scored against the dataset's masks.

The frames are read where they lie (their licence is unknown: never copy them into the
project) and the tests skip with a message when the folder is absent. A hit is a reliable
line most of whose length lies on the chain's mask (``sonar_eval.mask_coverage``), the rule
``cabletrack evaluate --sonar`` scores generated frames with.

There is no sonar preset yet: the detector here is the default preset at bright polarity,
and issue 16's hit target is a strict xfail, so that a preset that meets it shows as an
unexpected pass. The plain negatives' limit already holds and is tested as it stands.
"""

from __future__ import annotations

import csv
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector.sonar_eval import SONAR_HIT_COVERAGE, SONAR_TOLERANCE_FRACTION, SONAR_POLARITY, mask_coverage

REAL_SONAR = Path(__file__).resolve().parents[2] / "shared" / "real_sonar"
pytestmark = pytest.mark.skipif(not (REAL_SONAR / "labels.csv").exists(),
                                reason=f"real sonar frames not found at {REAL_SONAR} (../shared/real_sonar beside the project)")
CHAIN_VALUE, WALL_VALUE = 3, 11  # the masks' pixel values (the folder's README)
TARGET_CHAIN_HITS, CHAIN_FRAMES = 11, 13
MAX_PLAIN_NEGATIVES_RELIABLE = 1


@lru_cache(maxsize=1)
def outcomes() -> tuple[dict, ...]:
    """Every labelled frame: its label, whether the line is reliable, and its coverage of the chain."""
    detector = Detector(DetectorParams.default())
    with open(REAL_SONAR / "labels.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for row in rows:
        gray = cv2.imread(str(REAL_SONAR / row["file"]), cv2.IMREAD_GRAYSCALE)
        assert gray is not None, f"cannot read {row['file']}"
        mask = cv2.imread(str(REAL_SONAR / row["mask"]), cv2.IMREAD_GRAYSCALE) if row["mask"] else None
        chain = mask == CHAIN_VALUE if mask is not None else np.zeros(gray.shape, bool)
        d = detector.detect(gray, polarity=SONAR_POLARITY)
        coverage = mask_coverage(d.ends_px if d.found else None, chain, SONAR_TOLERANCE_FRACTION * gray.shape[1])
        out.append({"file": row["file"], "label": row["label"], "scene": row["scene"], "reliable": d.reliable,
                    "coverage": coverage, "hit": d.reliable and coverage > SONAR_HIT_COVERAGE,
                    "reason": d.unreliable_reason})
    return tuple(out)


def test_the_set_is_the_one_the_targets_count():
    labels = [o["label"] for o in outcomes()]
    assert labels.count("positive") == CHAIN_FRAMES and labels.count("negative") == 5
    assert labels.count("hard_negative") == 4


def test_the_coverage_rule_scores_the_chain_mask_itself():
    # The scorer is right before the detector is judged with it: a segment along the chain's
    # own main axis covers it, one across the fan's far edge does not.
    row = next(r for r in csv.DictReader(open(REAL_SONAR / "labels.csv", newline="")) if r["label"] == "positive")
    chain = cv2.imread(str(REAL_SONAR / row["mask"]), cv2.IMREAD_GRAYSCALE) == CHAIN_VALUE
    rows, cols = np.nonzero(chain)
    points = np.stack([rows, cols], axis=1).astype(float)
    centre = points.mean(axis=0)
    axis = np.linalg.svd(points - centre, full_matrices=False)[2][0]
    along = (points - centre) @ axis
    ends = (tuple(centre + along.min() * 0.8 * axis), tuple(centre + along.max() * 0.8 * axis))
    assert mask_coverage(ends, chain, 5.0) > 0.7
    assert mask_coverage(((2.0, 2.0), (2.0, chain.shape[1] - 3.0)), chain, 5.0) == 0.0


@pytest.mark.xfail(strict=True, reason="no sonar preset yet: the default preset at bright polarity is reliable on "
                                       "none of the 13 chain frames (speckle gives rival lines: peak margin < 0.30)")
def test_most_chain_frames_hit():
    hits = sum(o["hit"] for o in outcomes() if o["label"] == "positive")
    assert hits >= TARGET_CHAIN_HITS, [(o["file"], o["reason"]) for o in outcomes() if o["label"] == "positive"]


def test_plain_negatives_are_almost_never_reliable():
    reliable = [o["file"] for o in outcomes() if o["label"] == "negative" and o["reliable"]]
    assert len(reliable) <= MAX_PLAIN_NEGATIVES_RELIABLE, reliable


def test_wall_frames_are_reported(capsys):
    walls = [o for o in outcomes() if o["label"] == "hard_negative"]
    with capsys.disabled():
        print(f"\nreal sonar wall frames reliable: {sum(o['reliable'] for o in walls)}/{len(walls)} "
              f"({', '.join(Path(o['file']).name for o in walls if o['reliable']) or 'none'})")
    assert len(walls) == 4
