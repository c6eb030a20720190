"""The sonar scoring rule (``sonar_eval``) against the generator's own truth, and the
``cabletrack evaluate --sonar`` command."""

from __future__ import annotations

import json
from dataclasses import dataclass

import cv2
import numpy as np

from cabletrack.detector.evaluate import main as evaluate_main
from cabletrack.detector.lsd_baseline import LSDBaseline
from cabletrack.detector.sonar_eval import (SONAR_CONDITIONS, mask_coverage, score_sonar_frame, target_near,
                                            sonar_method_report)
from cabletrack.detector.sonar_scene import render_sonar, sonar_specs


@dataclass
class _Said:
    found: bool
    reliable: bool
    ends_px: tuple | None


class _Says:
    """A method that reports one given segment as a reliable line, whatever the frame."""

    def __init__(self, ends_px):
        self.ends_px = ends_px

    def detect(self, gray, polarity=None):
        return _Said(self.ends_px is not None, self.ends_px is not None, self.ends_px)


def test_the_truths_own_segment_is_a_hit_and_a_segment_beside_it_is_not():
    outcomes = []
    for spec in sonar_specs(36, "tuning"):
        gray, truth = render_sonar(spec)
        groups = {"kind": truth.kind, "background": truth.background, "resolution": truth.resolution}
        if truth.has_target:
            on = score_sonar_frame(_Says(truth.segment_px), gray, target_near(gray, truth.target_mask), groups)
            assert on.hit, (truth.kind, on.coverage)
            (r0, c0), (r1, c1) = truth.segment_px
            # the same segment moved a fifth of the frame across the target's direction
            shift = 0.2 * gray.shape[1] * np.array([-(c1 - c0), r1 - r0]) / np.hypot(r1 - r0, c1 - c0)
            beside = ((r0 + shift[0], c0 + shift[1]), (r1 + shift[0], c1 + shift[1]))
            off = score_sonar_frame(_Says(beside), gray, target_near(gray, truth.target_mask), groups)
            assert not off.hit and off.coverage < 0.3, (truth.kind, off.coverage)
            outcomes.append(on)
        else:
            # a line reported on a frame without a target is a false (or wall) reliable, never a hit
            said = score_sonar_frame(_Says(((10.0, 10.0), (gray.shape[0] - 10.0, gray.shape[1] - 10.0))), gray,
                                     target_near(gray, truth.target_mask), groups)
            assert said.reliable and not said.hit
            outcomes.append(said)
    report = sonar_method_report("oracle", outcomes)
    assert report.hit.k == report.hit.n == 24
    assert report.false_reliable.k == report.false_reliable.n == 6 and report.wall_reliable.n == 6
    assert set(report.hit_by) == set(SONAR_CONDITIONS)
    assert sum(r.n for r in report.hit_by["kind"].values()) == 24


def test_coverage_of_no_segment_or_an_empty_mask_is_zero():
    mask = np.zeros((40, 30), bool)
    assert mask_coverage(((1.0, 1.0), (30.0, 20.0)), mask, 2.0) == 0.0
    mask[:, 10] = True
    assert mask_coverage(None, mask, 2.0) == 0.0
    assert mask_coverage(((0.0, 10.0), (39.0, 10.0)), mask, 0.0) == 1.0
    assert mask_coverage(((0.0, 13.0), (39.0, 13.0)), mask, 2.0) == 0.0
    assert mask_coverage(((0.0, 12.0), (39.0, 12.0)), mask, 2.0) == 1.0


def test_evaluate_sonar_reports_by_condition_on_the_asked_split(capsys):
    assert evaluate_main(["--sonar", "--n", "18", "--split", "tuning", "--json",
                          "--candidate", "narrow:width_max_px=30,background_window_px=61"]) == 0
    tuning = json.loads(capsys.readouterr().out)
    assert tuning["split"] == "tuning" and tuning["n"] == 18
    assert [m["name"] for m in tuning["methods"]] == ["default", "narrow", "lsd"]
    assert all(m["ms_median"] > 0 for m in tuning["methods"])
    default = tuning["methods"][0]
    assert default["hit"]["n"] == 12 and default["false_reliable"]["n"] == 3 and default["wall_reliable"]["n"] == 3
    assert set(default["hit_by"]["resolution"]) == {"320x480", "480x720", "640x960"}
    assert evaluate_main(["--sonar", "--n", "18"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("sonar set, report seeds, 18 frames") and "hit by kind" in text
    assert "default is " in text and "x as fast as lsd" in text
    assert evaluate_main(["--sonar", "--n", "6", "--no-baseline", "--json"]) == 0
    assert [m["name"] for m in json.loads(capsys.readouterr().out)["methods"]] == ["default"]


def test_the_lsd_baseline_reports_a_straight_bright_band_with_its_angle_and_ends():
    gray = np.full((480, 320), 30, np.uint8)
    cv2.line(gray, (60, 400), (260, 80), 220, 6)          # lower end to the left: negative angle
    d = LSDBaseline().detect(gray)
    assert d.found and d.reliable
    expected = np.degrees(np.arctan2(60 - 260, 400 - 80))
    assert abs(d.angle_deg - expected) < 2.0
    (r0, c0), (r1, c1) = sorted(d.ends_px)
    assert abs(r0 - 80) < 8 and abs(c0 - 260) < 8 and abs(r1 - 400) < 8 and abs(c1 - 60) < 8
    blank = LSDBaseline().detect(np.full((480, 320), 30, np.uint8))
    assert not blank.found and not blank.reliable and blank.ends_px is None
