"""Evaluation: the OpenCV baseline's geometry, the scoring rules and the report's shape.

These check correctness, not accuracy targets or timings.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from cabletrack.detector import evaluate
from cabletrack.detector.detect import Detector
from cabletrack.detector.evaluate import (GENERATED_ORIGIN, HIT_TOLERANCE_FRACTION, NEGATIVE, POSITIVE,
                               TILT_OUT, FrameOutcome, OpenCVBaseline, binomial_cdf, clip_frames,
                               clip_sources, clopper_pearson_upper, controller_polarity,
                               extra_negative_specs, frame_kind, read_sample_clip,
                               rho_theta_to_line, score_frame, summarise, truth_from_dict)
from cabletrack.detector.params import DetectorParams
from cabletrack.detector.synthetic import SAMPLE_SCENARIOS, SceneSpec, render_scene, scene_set


@pytest.mark.parametrize("theta_deg", [0.0, 7.0, 25.0, 155.0, 172.0, 179.0])
def test_rho_theta_to_line_puts_the_line_on_opencvs_line(theta_deg):
    theta = math.radians(theta_deg)
    rho = 123.0 if theta_deg < 90 else -123.0
    slope, intercept = rho_theta_to_line(rho, theta)
    for r in (0.0, 100.0, 479.0):
        c = slope * r + intercept
        # OpenCV: x (column) cos(theta) + y (row) sin(theta) = rho.
        assert c * math.cos(theta) + r * math.sin(theta) == pytest.approx(rho, abs=1e-9)


# The median rule's high threshold follows the background (1.33 x 130), so it needs
# a much stronger target than the noise rule to produce edges at all.
@pytest.mark.parametrize("rule, contrast", [("median", 110.0), ("noise", 40.0)])
@pytest.mark.parametrize("angle_deg", [-22.0, -12.0, -4.0, 0.0, 4.0, 12.0, 22.0])
def test_baseline_recovers_a_clean_line_within_the_hit_tolerance(angle_deg, rule, contrast):
    steering = 280.0 + 4 * angle_deg  # off centre, so a sign error would show
    gray, truth = render_scene(SceneSpec(angle_deg=angle_deg, steering_x_px=steering,
                                         width_px=6.0, contrast=contrast, seed=3))
    result = OpenCVBaseline(rule).detect(gray)
    assert result.found and result.reliable
    assert abs(result.steering_x_px - truth.steering_x_px) <= HIT_TOLERANCE_FRACTION * 640
    assert abs(result.angle_deg - angle_deg) <= 1.5


def test_baseline_misses_a_faint_line_with_the_median_rule_only():
    gray, _ = render_scene(SceneSpec(steering_x_px=300.0, width_px=6.0, contrast=40.0, seed=3))
    assert not OpenCVBaseline("median").detect(gray).found
    assert OpenCVBaseline("noise").detect(gray).found


def test_the_named_baseline_uses_the_noise_rule():
    assert OpenCVBaseline().canny_rule == "noise"
    methods = evaluate.evaluation_methods()
    assert methods["opencv"].canny_rule == "noise"
    assert methods["opencv_median"].canny_rule == "median"


@pytest.mark.parametrize("rule", ["median", "noise"])
def test_baseline_finds_nothing_on_a_noisy_blank_frame(rule):
    gray, _ = render_scene(SceneSpec(target="none", noise_sigma=3.0, seed=5))
    result = OpenCVBaseline(rule).detect(gray)
    assert not result.found and not result.reliable
    assert result.steering_x_px is None and result.timings_ms["total"] > 0


def test_baseline_ignores_lines_beyond_its_angle_range():
    gray, _ = render_scene(SceneSpec(angle_deg=45.0, steering_x_px=320.0, contrast=60.0))
    result = OpenCVBaseline("noise").detect(gray)
    assert not result.found or abs(result.angle_deg) <= 25.0 + 1e-6


def test_baseline_rejects_an_unknown_rule():
    with pytest.raises(ValueError, match="canny_rule"):
        OpenCVBaseline("otsu")


@pytest.mark.parametrize("lighting, polarity", [("natural", "dark"), ("spotlight", "bright")])
def test_controller_polarity_follows_the_lights_even_without_a_target(lighting, polarity):
    for target in ("cable", "none"):
        _, truth = render_scene(SceneSpec(target=target, lighting=lighting, shape=(96, 128)))
        assert controller_polarity(truth) == polarity


def _outcome(kind, found=True, reliable=True, error=1.0, conditions=("natural",)):
    measured = kind != NEGATIVE and found
    return FrameOutcome("scenes", conditions, kind, found, reliable,
                        error if measured else None, 0.5 if measured else None,
                        tolerance_px=12.8, ms=2.0)


def test_summarise_scores_positives_negatives_and_tilt_out_apart():
    outcomes = [
        _outcome(POSITIVE, error=2.0),                   # hit
        _outcome(POSITIVE, error=20.0),                  # found, reliable, too far: miss
        _outcome(POSITIVE, reliable=False, error=1.0),   # unreliable: miss, error still counted
        _outcome(POSITIVE, found=False, reliable=False),  # not found: miss, no error
        _outcome(NEGATIVE, reliable=True),
        _outcome(NEGATIVE, reliable=False),
        _outcome(NEGATIVE, found=False, reliable=False),
        _outcome(NEGATIVE, found=False, reliable=False),
        _outcome(TILT_OUT, reliable=True, error=1.0),    # tilt_out: its own rates only
        _outcome(TILT_OUT, reliable=True, error=50.0),
    ]
    s = summarise(outcomes)
    assert s.n_positives == 4 and s.hit_rate == pytest.approx(0.25)
    assert s.median_steering_error_px == pytest.approx(2.0)
    assert s.p90_steering_error_px == pytest.approx(np.percentile([2.0, 20.0, 1.0], 90))
    assert s.n_negatives == 4 and s.false_reliable_rate == pytest.approx(0.25)
    assert s.n_tilt_out == 2 and s.tilt_out_reliable_rate == 1.0
    assert s.tilt_out_hit_rate == pytest.approx(0.5)
    assert s.mean_ms == pytest.approx(2.0)


def test_summarise_of_nothing_is_all_none():
    s = summarise([])
    assert s.n_positives == s.n_negatives == s.n_tilt_out == s.n_false_reliable == 0
    assert s.hit_rate is s.false_reliable_rate is s.median_steering_error_px is s.mean_ms is None
    assert s.false_reliable_upper95 is None


def test_summarise_counts_false_reliables_with_an_upper_bound():
    outcomes = [_outcome(NEGATIVE, reliable=k < 2) for k in range(50)]
    s = summarise(outcomes)
    assert (s.n_false_reliable, s.n_negatives) == (2, 50)
    assert s.false_reliable_rate == pytest.approx(0.04)
    assert s.false_reliable_upper95 == pytest.approx(clopper_pearson_upper(2, 50))


def test_clopper_pearson_upper_bound():
    # k = 0: the exact bound, which the rule of three approximates.
    assert clopper_pearson_upper(0, 400) == pytest.approx(1 - 0.05 ** (1 / 400))
    assert clopper_pearson_upper(0, 400) == pytest.approx(3 / 400, rel=0.01)
    # A tabulated one-sided 95 % bound.
    assert clopper_pearson_upper(1, 10) == pytest.approx(0.3942, abs=1e-4)
    assert clopper_pearson_upper(10, 10) == 1.0
    for k, n in [(1, 10), (5, 100), (3, 480), (240, 480), (479, 480)]:
        upper = clopper_pearson_upper(k, n)
        assert k / n < upper < 1.0
        # Defining property, checked with an independent direct sum.
        tail = sum(math.comb(n, i) * upper ** i * (1 - upper) ** (n - i) for i in range(k + 1))
        assert tail == pytest.approx(0.05, abs=1e-9)
    with pytest.raises(ValueError):
        clopper_pearson_upper(3, 2)


def test_binomial_cdf_matches_a_direct_sum():
    n, p = 12, 0.3
    for k in range(n + 1):
        direct = sum(math.comb(n, i) * p ** i * (1 - p) ** (n - i) for i in range(k + 1))
        assert binomial_cdf(k, n, p) == pytest.approx(direct, rel=1e-12)


def test_extra_negatives_are_seeded_negatives_apart_from_the_scene_set():
    specs = extra_negative_specs(6, seed=0)
    assert specs == extra_negative_specs(6, seed=0)
    assert extra_negative_specs(3, seed=0) == specs[:3]
    assert all(s.target == "none" and s.condition == "negative" for s in specs)
    scene_seeds = {s.seed for s in scene_set(160, seed=0)}
    assert not scene_seeds & {s.seed for s in specs}
    assert extra_negative_specs(3, seed=1) != specs[:3]


def test_frame_kind_and_truth_round_trip():
    kinds = set()
    for spec in scene_set(48, seed=0):
        if spec.condition in ("clean", "tilt_out", "negative"):
            _, truth = render_scene(spec)
            assert truth_from_dict(json.loads(json.dumps(truth.to_dict()))) == truth
            kinds.add(frame_kind(truth))
    assert kinds == {POSITIVE, NEGATIVE, TILT_OUT}


def test_default_preset_hits_clean_scenes():
    clean = [s for s in scene_set(240, seed=0) if s.condition == "clean"]
    assert len(clean) >= 10
    detector = Detector(DetectorParams.default())
    outcomes = []
    for spec in clean:
        gray, truth = render_scene(spec)
        outcomes.append(score_frame(detector, gray, truth, "scenes"))
    assert summarise(outcomes).hit_rate >= 0.9


METHOD_NAMES = ["paper", "default", "opencv", "opencv_median"]


@pytest.fixture(scope="module")
def small_report():
    return evaluate.run_evaluation(n=32, seed=0, include_clips=False, n_negatives=8)


def test_run_evaluation_scores_every_method_on_the_same_frames(small_report):
    report = small_report
    assert [m.name for m in report.methods] == METHOD_NAMES
    assert report.frames_by_source == {"scenes": 32, "negatives": 8}
    assert report.n_extra_negatives == 8
    counts = {(m.overall.n_positives, m.overall.n_negatives, m.overall.n_tilt_out)
              for m in report.methods}
    assert len(counts) == 1 and sum(next(iter(counts))) == 40
    for m in report.methods:
        # The headline false-reliable rate covers the scene set's and the extra negatives.
        assert m.overall.n_negatives == (m.by_source["scenes"].n_negatives
                                         + m.by_source["negatives"].n_negatives)
        assert m.by_source["negatives"].n_negatives == 8
        assert m.overall.n_false_reliable == (m.by_source["scenes"].n_false_reliable
                                              + m.by_source["negatives"].n_false_reliable)
    for m in report.methods:
        s = m.overall
        assert 0.0 <= s.hit_rate <= 1.0 and 0.0 <= s.false_reliable_rate <= 1.0
        assert s.mean_ms > 0
        assert set(m.by_condition) == set(report.conditions)
        assert "clean" in report.conditions and "negative" in report.conditions


def test_report_serialises_and_formats(small_report):
    data = json.loads(json.dumps(small_report.to_dict()))
    assert [m["name"] for m in data["methods"]] == METHOD_NAMES
    assert data["n_extra_negatives"] == 8
    assert "clean" in data["methods"][1]["by_condition"]
    for m in data["methods"]:
        assert {"n_false_reliable", "false_reliable_rate", "false_reliable_upper95"} <= set(m)
    text = evaluate.format_table(small_report)
    for word in ("paper", "default", "opencv_median", "clean", "negative", "32 generated scenes",
                 "8 extra negative scenes", "k/N", "95% ub", "Clopper-Pearson", "targets"):
        assert word in text
    default = small_report.methods[1].overall
    assert f"{default.n_false_reliable}/{default.n_negatives}" in text
    headline = [line for line in text.splitlines() if line.startswith("opencv_median ")]
    assert headline, "opencv_median has its own row in the headline"


def test_main_json_parses(capsys):
    assert evaluate.main(["--n", "16", "--negatives", "4", "--no-clips", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_scenes"] == 16 and data["n_extra_negatives"] == 4
    assert data["frames_by_source"] == {"scenes": 16, "negatives": 4}
    assert [m["name"] for m in data["methods"]] == METHOD_NAMES


def test_main_defaults_the_extra_negatives_to_n(monkeypatch, capsys):
    seen = {}
    real_run = evaluate.run_evaluation

    def fake_run(**kwargs):
        seen.update(kwargs)
        return real_run(n=2, include_clips=False, n_negatives=1)

    monkeypatch.setattr(evaluate, "run_evaluation", fake_run)
    assert evaluate.main([]) == 0
    assert seen == {"n": 400, "seed": 0, "include_clips": True, "n_negatives": None,
                    "methods": None}
    assert evaluate.main(["--json"]) == 0
    assert evaluate.main(["--n", "40"]) == 0
    assert seen["n"] == 40 and seen["n_negatives"] is None
    assert evaluate.main(["--negatives", "0"]) == 0 and seen["n_negatives"] == 0
    assert evaluate.main(["--ablation"]) == 0
    assert list(seen["methods"]) == ["default"] + ["default" + k for k in evaluate.ABLATIONS]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        evaluate.main(["--negatives", "-1"])


def _write_clip(directory, name, n_frames=7):
    """A tiny clip and sidecar as ``make-videos`` writes them; returns the frames."""
    truths, frames = [], []
    for k in range(n_frames):
        gray, truth = render_scene(SceneSpec(shape=(96, 128), steering_x_px=20.0 + 12 * k,
                                             contrast=80.0, seed=k))
        frames.append(gray)
        truths.append(truth.to_dict())
    writer = cv2.VideoWriter(str(directory / f"{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                             30.0, (128, 96), isColor=False)
    assert writer.isOpened()
    for gray in frames:
        writer.write(gray)
    writer.release()
    (directory / f"{name}.json").write_text(json.dumps({"fps": 30.0, "frames": truths}))
    return frames


def test_read_sample_clip_pairs_every_nth_frame_with_its_truth(tmp_path):
    frames = _write_clip(tmp_path, "clip")
    read = list(read_sample_clip("clip", 3, tmp_path))
    assert [t.steering_x_px for _, t in read] == [20.0, 56.0, 92.0]
    for (gray, _), index in zip(read, (0, 3, 6)):
        assert gray.shape == (96, 128) and gray.dtype == np.uint8
        # The codec is lossy; the frame must still be the right one, not a neighbour.
        errors = [np.abs(gray.astype(int) - f.astype(int)).mean() for f in frames]
        assert int(np.argmin(errors)) == index


def test_clips_come_from_files_when_bundled_and_are_regenerated_otherwise(tmp_path):
    bundled, missing = list(SAMPLE_SCENARIOS)[:2]
    _write_clip(tmp_path, bundled)
    sources = {c.name: c for c in clip_sources(3, tmp_path)}
    assert set(sources) == set(SAMPLE_SCENARIOS)
    assert sources[bundled].origin == f"{tmp_path.name}/{bundled}.mp4"
    assert sources[missing].origin == GENERATED_ORIGIN
    assert len(list(clip_frames(sources[bundled], tmp_path))) == 3
    first_gray, first_truth = next(iter(clip_frames(sources[missing], tmp_path)))
    assert first_gray.shape == (480, 640) and first_truth.has_target


# --- the field set: segment scoring at any orientation, grouping, seed splits --------------

from types import SimpleNamespace  # noqa: E402

from cabletrack.detector.baseline import rho_theta_to_contract  # noqa: E402
from cabletrack.detector.report import field_targets, format_field_table  # noqa: E402
from cabletrack.detector.scoring import (MIN_SEGMENT_OVERLAP, FieldReport, LineGeometry,  # noqa: E402
                                         angle_difference_deg, field_method_report, score_field_frame,
                                         segment_errors, truth_line)


def test_angle_difference_wraps_at_90():
    assert angle_difference_deg(89.0, -89.0) == pytest.approx(-2.0)
    assert angle_difference_deg(-89.0, 89.0) == pytest.approx(2.0)
    assert angle_difference_deg(90.0, 0.0) == pytest.approx(-90.0)
    assert angle_difference_deg(10.0, -20.0) == pytest.approx(30.0)


def _answer(angle_deg, cross_track_px, ends_px=None, reliable=True):
    """A detection with just the fields scoring reads."""
    return SimpleNamespace(found=True, reliable=reliable, angle_deg=angle_deg, cross_track_px=cross_track_px,
                           steering_x_px=None, ends_px=ends_px)


class _Fixed:
    def __init__(self, answer):
        self.answer = answer

    def detect(self, gray, polarity=None):
        return self.answer


def test_segment_scoring_follows_the_line_through_the_wrap_at_90():
    shape = (480, 640)
    gray, truth = render_scene(SceneSpec(angle_deg=89.0, cross_track_px=40.0, seed=1))
    true = truth_line(truth, shape)
    # the same line reported at -89.5 deg: its normal has flipped, so its cross track is about -40
    same = segment_errors(LineGeometry(-89.5, -40.0, None), true, shape)
    assert same.angle_error_deg == pytest.approx(1.5)
    assert same.cross_track_error_px == pytest.approx(0.0, abs=1e-9)
    assert same.line_error_px < 0.02 * 640 and same.overlap == 1.0
    # +40 at -89.5 deg is the mirror image across the centre: 80 px away
    mirror = segment_errors(LineGeometry(-89.5, 40.0, None), true, shape)
    assert mirror.cross_track_error_px == pytest.approx(80.0) and mirror.line_error_px > 70
    hit = score_field_frame(_Fixed(_answer(-89.5, -40.0)), gray, truth, "field", {"tilt_band": "any"})
    assert hit.kind == POSITIVE and hit.hit and hit.segment_hit
    miss = score_field_frame(_Fixed(_answer(-89.5, 40.0)), gray, truth, "field", {"tilt_band": "any"})
    assert not miss.hit and miss.groups == {"tilt_band": "any"}


def test_segment_hit_needs_reliable_close_and_overlapping():
    gray, truth = render_scene(SceneSpec(angle_deg=30.0, cross_track_px=-20.0, seed=2))
    (r0, c0), (r1, c1) = truth.ends_px
    middle = ((r0 + r1) / 2, (c0 + c1) / 2)
    tolerance = HIT_TOLERANCE_FRACTION * 640

    def outcome(angle, cross, ends=truth.ends_px, reliable=True):
        return score_field_frame(_Fixed(_answer(angle, cross, ends, reliable)), gray, truth, "field", {})
    assert outcome(30.0, -20.0).hit
    assert outcome(30.0, -20.0 + 0.8 * tolerance).hit
    assert not outcome(30.0, -20.0 + 1.2 * tolerance).hit          # offset beyond the tolerance
    assert not outcome(33.0, -20.0).hit                            # ends swing beyond it
    assert not outcome(30.0, -20.0, reliable=False).hit
    short = outcome(30.0, -20.0, ends=(truth.ends_px[0], middle))
    assert short.overlap == pytest.approx(0.5, abs=0.01) and short.hit == (short.overlap >= MIN_SEGMENT_OVERLAP)
    assert not outcome(30.0, -20.0, ends=(truth.ends_px[0], (r0 + 0.3 * (r1 - r0), c0 + 0.3 * (c1 - c0)))).hit
    negative_gray, negative = render_scene(SceneSpec(target="none", seed=3))
    false = score_field_frame(_Fixed(_answer(0.0, 0.0)), negative_gray, negative, "field_negatives", {})
    assert false.kind == NEGATIVE and false.reliable and not false.hit


@pytest.mark.parametrize("theta_deg", [0.0, 20.0, 89.0, 90.0, 91.0, 135.0, 179.0])
def test_rho_theta_to_contract_puts_the_line_on_opencvs_line(theta_deg):
    shape = (480, 640)
    theta = math.radians(theta_deg)
    rho = 150.0
    angle, cross = rho_theta_to_contract(rho, theta, shape)
    assert -90.0 < angle <= 90.0
    a = math.radians(angle)
    for s in (-100.0, 0.0, 100.0):   # points of the contract's line lie on OpenCV's
        c = 320 + cross * math.cos(a) + s * math.sin(a)
        r = 240 - cross * math.sin(a) + s * math.cos(a)
        assert c * math.cos(theta) + r * math.sin(theta) == pytest.approx(rho, abs=1e-9)


@pytest.mark.parametrize("angle, cross", [(90.0, 60.0), (-60.0, -40.0), (45.0, 30.0)])
def test_any_orientation_baseline_finds_a_tilted_or_flat_line(angle, cross):
    gray, truth = render_scene(SceneSpec(angle_deg=angle, cross_track_px=cross, width_px=6.0,
                                         contrast=50.0, seed=3))
    outcome = score_field_frame(OpenCVBaseline("noise", angle_max_deg=90.0), gray, truth, "field", {})
    assert outcome.hit, outcome
    narrow = OpenCVBaseline("noise").detect(gray)
    assert not narrow.found or abs(narrow.angle_deg) <= 25.0 + 1e-6


def _field_outcome(kind, hit, groups):
    return FrameOutcome("field", ("natural",), kind, True, hit or kind == NEGATIVE, None, 1.0, 12.8, 1.0,
                        segment_hit=hit if kind == POSITIVE else None, groups=groups)


def test_field_report_groups_by_each_dimension_and_resolution_band():
    outcomes = [
        _field_outcome(POSITIVE, True, {"resolution": "640x480", "tilt_band": "+-25", "target": "pipe",
                                        "background": "ripples"}),
        _field_outcome(POSITIVE, False, {"resolution": "640x480", "tilt_band": "any", "target": "pipe",
                                         "background": "water"}),
        _field_outcome(POSITIVE, True, {"resolution": "1920x1080", "tilt_band": "any", "target": "cable",
                                        "background": "ripples"}),
        _field_outcome(NEGATIVE, None, {"resolution": "1920x1080", "target": "none", "background": "ripples"}),
    ]
    m = field_method_report("default", outcomes)
    assert m.overall.n_positives == 3 and m.overall.hit_rate == pytest.approx(2 / 3)
    assert m.by_group["target"]["pipe"].hit_rate == pytest.approx(0.5)
    assert m.by_group["background"]["ripples"].n_positives == 2
    assert m.by_group["background"]["ripples"].n_negatives == 1
    assert m.by_group["background"]["ripples"].n_false_reliable == 1
    assert set(m.by_group["tilt_band"]) == {"+-25", "any"}      # negatives have no band
    assert m.by_resolution_band["640x480"]["any"].hit_rate == 0.0
    assert m.by_resolution_band["1920x1080"]["any"].hit_rate == 1.0
    assert m.by_resolution_band["1920x1080"]["+-25"].n_positives == 0
    report = FieldReport("tuning", 3, 1, ["640x480", "1920x1080"], [m])
    verdicts = field_targets(report)
    assert verdicts["640x480 +-25"] is True and verdicts["640x480 any"] is False
    assert verdicts["1280x720 any"] is None and verdicts["false_reliable"] is False
    text = format_field_table(report)
    for phrase in ("tuning seeds", "hit rate by resolution and tilt band", "640x480 any", "hit rate by target",
                   "false reliable by background", "1/1 (1.000)", "MISSED"):
        assert phrase in text


def test_main_field_quick_json_reports_every_group_on_the_chosen_split(capsys):
    assert evaluate.main(["--field", "--split", "tuning", "--n", "9", "--negatives", "4",
                          "--resolutions", "640x480", "1280x720", "1920x1080",
                          "--candidate", "wide:width_max_px=60,background_window_px=241", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["split"] == "tuning" and data["n_cases"] == 9 and data["n_negatives"] == 4
    assert [m["name"] for m in data["methods"]] == ["default", "wide", "opencv"]
    for m in data["methods"]:
        assert m["n_positives"] == 9 and m["n_negatives"] == 4
        bands = m["by_resolution_band"]
        assert set(bands) == {"640x480", "1280x720", "1920x1080"}
        assert all(set(b) == {"+-25", "+-60", "any"} and all(s["n_positives"] == 1 for s in b.values())
                   for b in bands.values())
        assert sum(s["n_negatives"] for s in m["by_group"]["background"].values()) == 4
    with pytest.raises(SystemExit):
        evaluate.main(["--field", "--candidate", "bad:no_such_param=1"])
    with pytest.raises(SystemExit):
        evaluate.main(["--field", "--split", "holdout"])
