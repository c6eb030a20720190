"""``detector/sonar.py``: a sonar fan as stand-out from its surroundings, and
``DetectorParams.sonar_normalise`` running the detector on it."""

from __future__ import annotations

import numpy as np

from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector.sonar import GRAY_PER_SIGMA, NEUTRAL_GRAY, fan_area, range_normalised
from cabletrack.detector.sonar_eval import score_sonar_frame, target_near
from cabletrack.detector.sonar_scene import render_sonar, sonar_specs


def test_outside_is_neutral_the_seabed_centred_and_a_target_stands_out():
    spec = next(s for s in sonar_specs(108, "tuning") if s.kind == "cable" and not s.debris)
    gray, truth = render_sonar(spec)
    out = range_normalised(gray)
    fan = fan_area(gray).astype(bool)
    assert out.shape == gray.shape and out.dtype == np.uint8
    assert (out[~truth.fan_mask] == NEUTRAL_GRAY).all()          # the black outside is flat: no edge
    seabed = fan & ~truth.target_mask
    assert abs(float(np.median(out[seabed])) - NEUTRAL_GRAY) < 0.5 * GRAY_PER_SIGMA
    assert float(np.median(out[truth.target_mask & fan])) > NEUTRAL_GRAY + 2 * GRAY_PER_SIGMA
    # range fall-off is gone: the seabed near the apex and far from it sit alike
    rows = np.nonzero(seabed.any(axis=1))[0]
    near, far = seabed.copy(), seabed.copy()
    near[: rows[len(rows) // 2]] = False
    far[rows[len(rows) // 2]:] = False
    assert abs(float(np.median(out[near])) - float(np.median(out[far]))) < 0.5 * GRAY_PER_SIGMA


def test_frames_without_a_fan_or_without_contrast_are_safe():
    black = np.zeros((40, 60), np.uint8)
    assert range_normalised(black) is black                     # nothing to normalise
    flat = np.full((120, 90), 80, np.uint8)
    assert (range_normalised(flat) == NEUTRAL_GRAY).all()
    tiny = np.full((3, 5), 200, np.uint8)
    assert range_normalised(tiny) is tiny


def test_the_option_lets_the_detector_find_targets_it_misses_on_gray_levels():
    # The first 18 tuning frames: 12 with a target. Scored by the same rule as evaluate --sonar.
    candidate = Detector(DetectorParams.default(sonar_normalise=True, contrast_min_gray=64.0,
                                                min_vote_fraction=0.1, min_line_score=0.1))
    default = Detector(DetectorParams.default())
    hits = {"candidate": 0, "default": 0}
    for spec in sonar_specs(18, "tuning"):
        gray, truth = render_sonar(spec)
        groups = {"kind": truth.kind, "background": truth.background, "resolution": truth.resolution}
        for name, method in (("candidate", candidate), ("default", default)):
            hits[name] += score_sonar_frame(method, gray, target_near(gray, truth.target_mask), groups).hit
    assert hits["candidate"] >= 6 and hits["default"] <= 2, hits
    assert not DetectorParams.default().sonar_normalise and not DetectorParams.paper().sonar_normalise
