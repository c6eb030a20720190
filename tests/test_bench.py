"""Benchmark: the quick run reports every row and shape with sane numbers (not timings)."""

from __future__ import annotations

import json

import pytest

from cabletrack.detector import bench


@pytest.fixture(scope="module")
def quick_report():
    return bench.run_bench(quick=True)


def test_quick_run_reports_every_method_at_every_shape(quick_report):
    keys = {s.key for s in bench.method_specs()}
    assert keys == {"opencv", "opencv_median", "paper/full", "paper/step1", "paper/step5", "paper/step10",
                    "default/step1", "default/step5", "default/step10", "default/across"}
    assert quick_report.shapes == list(bench.SHAPES)
    for shape in bench.SHAPES:
        for key in keys:
            row = quick_report.row(shape, key)
            assert row.total_ms > 0 and row.speedup_vs_opencv > 0
            assert row.speedup_vs_opencv_median > 0
            assert row.samples == quick_report.repeats * quick_report.frames_per_shape
            assert row.stages_ms and all(ms >= 0 for ms in row.stages_ms.values())
    detector_row = quick_report.row(bench.SHAPES[0], "default/step1")
    assert set(detector_row.stages_ms) == {"threshold", "features", "hough"}
    assert quick_report.row(bench.SHAPES[0], "opencv").speedup_vs_opencv == pytest.approx(1.0)
    median_row = quick_report.row(bench.SHAPES[0], "opencv_median")
    assert median_row.speedup_vs_opencv_median == pytest.approx(1.0)
    assert set(median_row.stages_ms) == {"blur", "canny", "hough"}


def test_the_baseline_is_the_noise_rule():
    specs = {s.key: s for s in bench.method_specs()}
    assert bench.BASELINE == "opencv"
    assert specs["opencv"].canny_rule == "noise" and specs["opencv"].build().canny_rule == "noise"
    assert specs["opencv_median"].canny_rule == "median"


def test_row_steps_and_noisy_rows_are_what_the_keys_say():
    specs = {s.key: s for s in bench.method_specs()}
    assert specs["paper/step10"].row_step == 10 and specs["paper/step10"].noisy_row_max_points
    assert specs["paper/full"].row_step == 1 and specs["paper/full"].noisy_row_max_points is None
    assert specs["default/step5"].build().params.row_step == 5


def test_across_runs_the_column_pass_on_the_scene_turned_a_right_angle():
    across = {s.key: s for s in bench.method_specs()}["default/across"].build()
    gray, polarity = bench.bench_frames(bench.SHAPES[0], 1)[0]
    d = across.detect(gray, polarity=polarity)
    upright = bench.Detector().detect(gray, polarity=polarity)
    assert d.frame_shape == gray.shape and upright.reliable and abs(upright.angle_deg) < 40
    # Turned, the target lies within 45 deg of horizontal: only the column pass reaches it.
    assert d.reliable and abs(d.angle_deg) > 45
    assert d.rows_used + d.rows_bypassed > gray.shape[0]  # rows and columns were scanned


def test_paper_table_and_targets(quick_report):
    table = quick_report.paper_table(bench.SHAPES[0])
    assert [label for label, _, _ in table] == ["full", "noisy rows bypassed", "one row in 5",
                                                "one row in 10"]
    assert table[0][2] == pytest.approx(1.0) and all(s > 0 for _, _, s in table)
    targets = quick_report.targets()
    assert [t.target for t in targets] == [4.0, 2.0, 6.0, None, None, 8.0, None]
    assert "threshold" in targets[3].note
    assert targets[5].name.startswith("1920x1080: default vs opencv")
    assert [t.name for t in targets][:2] == ["paper vs opencv, every row",
                                             "default vs opencv, every row"]
    text = bench.format_bench(quick_report)
    for word in ("640x480", "1280x720", "1920x1080", "vs opencv ", "vs opencv_median",
                 "paper/full", "targets", "raw sensor noise", "JPEG frames"):
        assert word in text
    for condition in quick_report.frame_conditions:
        assert condition in text


def test_main_json_parses(capsys):
    assert bench.main(["--json", "--quick"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["rows"]) == len(bench.SHAPES) * len(bench.method_specs())
    assert set(data["paper_table"]) == {"640x480", "1280x720", "1920x1080"}
    assert all(r["total_ms"] > 0 for r in data["rows"])
    assert all({"speedup_vs_opencv", "speedup_vs_opencv_median"} <= set(r) for r in data["rows"])
    assert data["baseline"] == "opencv"
    assert len(data["frame_noise_sigmas"]) == len(data["frame_conditions"])
    assert len(data["frame_conditions"]) == data["frames_per_shape"]
