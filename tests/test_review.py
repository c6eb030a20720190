"""``cabletrack review`` on the bundled clips (issue 15): tables, recordings, chunks, Ray, the report, bad inputs."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import ROOT
from cabletrack.detector import DetectorParams, as_gray
from cabletrack.detector.sequence import SequenceAnalyser
from cabletrack.review.chunks import SPLICE_TOLERANCE, Chunk, plan_chunks, splice_ok
from cabletrack.review.rows import DISCRETE_FIELDS, FIELDS, SCHEMA, frame_row, params_version
from cabletrack.review.run import main
from cabletrack.review.survey import summarise_survey

CLIPS = ROOT / "sample_videos"
TWO_CLIPS = [str(CLIPS / "sway_drift.mp4"), str(CLIPS / "lost_found.mp4")]


def decoded_frames(path: str) -> int:
    cap = cv2.VideoCapture(path)
    n = 0
    while cap.read()[0]:
        n += 1
    return n


def review(tmp_path: Path, *args: str, name: str = "out") -> tuple[int, Path]:
    out = tmp_path / name
    return main([*args, "--out", str(out)]), out


def table_rows(path: Path) -> list[dict]:
    return pq.read_table(path).to_pylist()


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    """The two clips reviewed in this process, one worker, no chunks."""
    status, out = review(tmp_path_factory.mktemp("seq"), *TWO_CLIPS, "--workers", "1", "--chunk-s", "0")
    assert status == 0
    return out


def test_each_video_gets_a_table_of_every_frame_with_the_schema(sequential):
    for clip in TWO_CLIPS:
        name = Path(clip).stem
        table = pq.read_table(sequential / f"{name}.parquet")
        assert table.schema.equals(SCHEMA)
        assert table.num_rows == decoded_frames(clip) == 180
        rows = table.to_pylist()
        assert [r["frame"] for r in rows] == list(range(180))
        assert rows[30]["time_s"] == pytest.approx(1.0)
        assert {r["params_version"] for r in rows} == {params_version(DetectorParams.default())}
        summary = json.loads((sequential / f"{name}.json").read_text())
        assert summary["complete"] and summary["frames"] == 180 and summary["duration_s"] == pytest.approx(6.0)
        tracked = sum(r["state"] == "tracking" for r in rows) / len(rows)
        assert summary["tracked_fraction"] == pytest.approx(tracked)


def test_the_rows_are_the_live_services_analysis_of_each_frame(sequential):
    # The same analyser the live worker runs (app/pipeline.py), frame by frame at media time.
    cap = cv2.VideoCapture(TWO_CLIPS[1])
    analyser, version = SequenceAnalyser(DetectorParams.default()), params_version(DetectorParams.default())
    expected, position = [], 0
    while True:
        ok, image = cap.read()
        if not ok:
            break
        expected.append(frame_row(position, position / 30.0, analyser.analyse(as_gray(image), position / 30.0), version))
        position += 1
    assert table_rows(sequential / "lost_found.parquet") == expected


def test_the_lost_found_clip_reports_its_loss_and_the_reacquisition(sequential):
    truth = json.loads((CLIPS / "lost_found.json").read_text())
    frames = truth["frames"] if isinstance(truth, dict) else truth
    absent = [i for i, f in enumerate(frames) if not f.get("has_target", True)]
    assert absent, "the clip has frames without the cable"
    summary = json.loads((sequential / "lost_found.json").read_text())
    (loss,) = summary["losses"]
    # The loss covers the frames the cable is out of view, and tracking comes back after it.
    assert loss["start_s"] <= absent[0] / 30 + 0.2 and loss["end_s"] >= absent[-1] / 30
    assert loss["reacquired"] and loss["duration_s"] == pytest.approx(loss["end_s"] - loss["start_s"])


def test_losses_of_a_state_series():
    times = np.arange(10) / 2.0  # 2 fps
    states = np.array(["tracking"] * 3 + ["coasting", "lost"] + ["tracking"] * 2 + ["lost"] * 3)
    s = summarise_survey(times, states, 2.0)
    assert s.frames == 10 and s.duration_s == 5.0 and s.tracked_fraction == pytest.approx(0.5)
    first, last = s.losses
    assert (first.start_s, first.end_s, first.reacquired) == (1.5, 2.5, True)
    assert (last.start_s, last.end_s, last.reacquired) == (3.5, 5.0, False)   # to the end of the last frame
    assert summarise_survey(times[:1], states[3:4], 2.0).losses == []        # 0.5 s is not a loss


def test_chunk_plans_cover_every_frame_once():
    chunks = plan_chunks(1000, 30.0, 10.0, 2.0)
    assert [c.start for c in chunks] == [0, 300, 600, 900] and chunks[-1].end is None
    assert [c.warmup_start for c in chunks] == [0, 240, 540, 840]
    assert plan_chunks(None, 30.0, 10.0, 2.0) == [Chunk(0, 0, None, 0)]
    assert plan_chunks(1000, 30.0, None, 2.0) == [Chunk(0, 0, None, 0)]
    assert Chunk(2, 600, 900, 540).widened().warmup_start == 480
    assert Chunk(2, 600, 900, 100).widened().warmup_start == 0


def test_a_splice_needs_the_warmup_to_agree_with_the_chunk_before():
    row = {name: 0 for name in FIELDS} | {"state": "tracking", "polarity_used": "dark", "params_version": "v",
                                           "unreliable_reason": None}
    previous = {f: row | {"frame": f, "angle_deg": 1.0} for f in range(10, 20)}
    warmup = [row | {"frame": f, "angle_deg": 1.0 + SPLICE_TOLERANCE / 2} for f in range(10, 20)]
    chunk = Chunk(1, 20, None, 10)
    assert splice_ok(previous, warmup, chunk)
    assert not splice_ok(previous, warmup[:-1] + [warmup[-1] | {"angle_deg": 1.1}], chunk)
    assert not splice_ok(previous, warmup[:-1] + [warmup[-1] | {"state": "coasting"}], chunk)
    assert not splice_ok(previous, [], chunk)
    assert splice_ok({}, [], Chunk(1, 20, None, 0))  # decoded from frame 0: the sequential run itself


def test_a_chunked_run_on_two_workers_equals_the_sequential_one(tmp_path, sequential):
    # 1 s chunks with a 1 s warm-up: 6 chunks a clip; a warm-up too short to catch up is widened.
    status, out = review(tmp_path, *TWO_CLIPS, "--workers", "2", "--chunk-s", "1", "--warmup-s", "1")
    assert status == 0
    for clip in TWO_CLIPS:
        name = Path(clip).stem
        chunked, whole = table_rows(out / f"{name}.parquet"), table_rows(sequential / f"{name}.parquet")
        assert len(chunked) == len(whole) == 180
        for a, b in zip(chunked, whole):
            assert {k: a[k] for k in DISCRETE_FIELDS} == {k: b[k] for k in DISCRETE_FIELDS}
            for k in set(FIELDS) - set(DISCRETE_FIELDS):
                assert (a[k] is None) == (b[k] is None)
                if a[k] is not None:
                    assert a[k] == pytest.approx(b[k], abs=SPLICE_TOLERANCE), (name, a["frame"], k)
        summary = json.loads((out / f"{name}.json").read_text())
        assert summary["chunks"] == 6
        assert summary["losses"] == json.loads((sequential / f"{name}.json").read_text())["losses"]


def test_the_recording_holds_every_frame_once_with_the_live_entities(tmp_path):
    from test_app_rerun import read_rrd
    status, out = review(tmp_path, TWO_CLIPS[0], "--workers", "2", "--chunk-s", "2", "--warmup-s", "1")
    assert status == 0
    data = read_rrd(out / "sway_drift.rrd")
    for entity in ("/camera/image", "/camera/features", "/hough/accumulator", "/histogram/counts"):
        assert sorted(data[entity]) == list(range(180)), entity   # the warm-ups logged nothing twice
    rows = table_rows(out / "sway_drift.parquet")
    column = next(k for k in data["/stats/angle_deg"][0] if k.endswith("scalars"))
    logged = {frame: row[column][0] for frame, row in data["/stats/angle_deg"].items()}
    assert all(logged[r["frame"]] == pytest.approx(r["angle_deg"]) for r in rows if r["angle_deg"] is not None)
    assert not list(out.glob(".*part*"))                                       # the parts were merged away
    status, out = review(tmp_path, TWO_CLIPS[0], "--workers", "1", "--rrd-every", "4", name="every4")
    assert sorted(read_rrd(out / "sway_drift.rrd")["/camera/image"]) == list(range(0, 180, 4))
    status, out = review(tmp_path, TWO_CLIPS[0], "--workers", "1", "--rrd-every", "0", name="none")
    assert status == 0 and not (out / "sway_drift.rrd").exists()


def test_bad_inputs_are_reported_per_video_and_the_others_finish(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "notes.mp4").write_text("not a video")
    (bad / "empty.mp4").write_bytes(b"")
    clip = (CLIPS / "turbid.mp4").read_bytes()
    (bad / "cut.mp4").write_bytes(clip[: len(clip) // 2])           # its index is at the end: unreadable
    source = cv2.VideoCapture(str(CLIPS / "turbid.mp4"))
    writer = cv2.VideoWriter(str(bad / "half.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    while (frame := source.read())[0]:
        writer.write(frame[1])
    writer.release()
    whole = (bad / "half.avi").read_bytes()
    (bad / "half.avi").write_bytes(whole[: len(whole) // 2])          # decodes the first half
    nothing = cv2.VideoWriter(str(bad / "zero.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    nothing.release()
    inputs = [str(bad / n) for n in ("notes.mp4", "empty.mp4", "cut.mp4", "half.avi", "zero.avi")]
    status, out = review(tmp_path, *inputs, str(tmp_path / "nowhere.mp4"), TWO_CLIPS[0], "--workers", "2")
    assert status == 1
    err = capsys.readouterr().err
    for name, words in [("notes", "not a video OpenCV can read"), ("empty", "not a video"),
                        ("cut", "not a video OpenCV can read"), ("zero", "holds no frame"),
                        ("nowhere", "no such file")]:
        assert f"FAILED {name}: " in err and words in err.split(f"FAILED {name}: ")[1].splitlines()[0], name
        assert json.loads((out / f"{name}.json").read_text())["complete"] is False
    half = json.loads((out / "half.json").read_text())
    decoded = decoded_frames(str(bad / "half.avi"))
    assert 0 < decoded < 180 and half["frames"] == decoded == pq.read_table(out / "half.parquet").num_rows
    assert "TRUNCATED half" in err and f"decoded {decoded} of the 180 frames" in half["warnings"][0]
    assert json.loads((out / "sway_drift.json").read_text())["frames"] == 180   # the good one finished
    assert (out / "report.html").is_file()


def test_absurd_arguments_are_refused(tmp_path, capsys):
    for args, words in [(["--workers", "0"], "--workers"), (["--param", "width_max_px=-3"], "width_max_px"),
                        (["--chunk-s", "-1"], "negative")]:
        with pytest.raises(SystemExit) as exit_info:
            review(tmp_path, TWO_CLIPS[0], *args)
        assert exit_info.value.code == 2 and words in capsys.readouterr().err


def test_a_killed_review_resumes_and_skips_the_finished_videos(tmp_path):
    out = tmp_path / "out"
    clips = sorted(str(p) for p in CLIPS.glob("*.mp4"))
    command = [sys.executable, "-m", "cabletrack", "review", *clips, "--out", str(out), "--workers", "1"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list(out.glob("*.json"))) < 2 and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished = {p.stem: p.stat().st_mtime_ns for p in out.glob("*.json")}
    assert 2 <= len(finished) < len(clips), "the kill came before the last video"
    status = main([*clips, "--out", str(out), "--workers", "1", "--resume"])
    assert status == 0
    for clip in clips:
        name = Path(clip).stem
        assert json.loads((out / f"{name}.json").read_text())["complete"]
        assert pq.read_table(out / f"{name}.parquet").num_rows == 180
        if name in finished:
            assert (out / f"{name}.json").stat().st_mtime_ns == finished[name], f"{name} was done again"
    # Other params are another review: nothing is skipped.
    status = main([clips[0], "--out", str(out), "--workers", "1", "--resume", "--param", "row_step=2"])
    assert status == 0
    assert (out / f"{Path(clips[0]).stem}.json").stat().st_mtime_ns != finished.get(Path(clips[0]).stem)


@pytest.mark.slow
def test_ray_gives_the_tables_of_the_local_run(tmp_path, sequential):
    pytest.importorskip("ray", reason="the 'cluster' extra")
    status, out = review(tmp_path, *TWO_CLIPS, "--ray", "auto", "--workers", "2", "--chunk-s", "0")
    assert status == 0
    for clip in TWO_CLIPS:
        name = Path(clip).stem
        assert table_rows(out / f"{name}.parquet") == table_rows(sequential / f"{name}.parquet")
        ray_summary, local_summary = (json.loads((d / f"{name}.json").read_text()) for d in (out, sequential))
        assert ray_summary["losses"] == local_summary["losses"]
        assert ray_summary["tracked_fraction"] == local_summary["tracked_fraction"]


@pytest.mark.browser
def test_the_report_draws_its_plots_in_chromium(sequential):
    from test_web_page import CHROMIUM, CHROMIUM_ARGS, sync_api
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((sequential / "report.html").as_uri())
        assert page.locator("#videos tbody tr").count() == 2
        for name in ("sway_drift", "lost_found"):
            section = page.locator(f"section#{name}")
            for kind in ("steering", "angle", "state"):
                plot = section.locator(f"svg[data-kind={kind}]")
                box = plot.bounding_box()
                assert box["width"] > 500 and box["height"] > 20
            line_box = section.locator("svg[data-kind=steering] polyline").first.bounding_box()
            assert line_box is not None and line_box["width"] > 400          # a line drawn across the dive
            assert section.locator("rect.state[data-state=tracking]").count() >= 1
        lost = page.locator("section#lost_found svg[data-kind=steering] rect.loss")
        assert lost.count() == 1 and lost.first.bounding_box()["width"] > 100    # 1.5 s of the 6 s clip
        assert page.locator("section#sway_drift rect.loss").count() == 0
        href = page.locator("section#lost_found a[href$='.rrd']").first.get_attribute("href")
        assert (sequential / href).is_file()
        browser.close()
    assert errors == []


def test_the_live_app_lists_the_reviews_in_its_data_dir_and_serves_them(tmp_path, start_server):
    data = tmp_path / "data"
    status, out = review(data / "reviews", TWO_CLIPS[0], "--workers", "1", name="survey-1")
    assert status == 0
    server = start_server("--source", "sway_drift", data_dir=data)
    listing = server.client.get("/api/reviews").json()
    (run,) = listing["reviews"]
    assert (run["id"], run["videos"], run["failed"]) == ("survey-1", 1, 0)
    report = server.client.get(run["report_url"])
    assert report.status_code == 200 and report.headers["content-type"].startswith("text/html")
    assert 'href="sway_drift.rrd"' in report.text     # relative: it resolves beside the report
    rrd = server.client.get(run["report_url"].replace("report.html", "sway_drift.rrd"))
    assert rrd.status_code == 200 and rrd.content == (out / "sway_drift.rrd").read_bytes()
    recordings = server.client.get("/api/recordings").json()["recordings"]
    entry = next(r for r in recordings if r["review"] == "survey-1")
    assert entry["id"] == "review-survey-1-sway_drift" and entry["frames"] == 180
    download = server.client.get(f"/api/recordings/{entry['id']}")
    assert download.status_code == 200 and download.content == rrd.content
    assert server.client.get("/api/reviews/survey-1/files/..%2F..%2Fserver.log").status_code == 404
    for path in ("/api/reviews/survey-1/files/notes.txt", "/api/reviews/survey-1/files/..server.log",
                 "/api/reviews/nothing/files/report.html"):
        response = server.client.get(path)
        assert response.status_code == 404 and "no file" in response.json()["detail"], path


def test_inputs_and_outputs_can_be_fsspec_urls(tmp_path, sequential):
    fsspec = pytest.importorskip("fsspec", reason="the 'cluster' extra")
    memory = fsspec.filesystem("memory")
    memory.pipe("/survey/in/lost_found.mp4", Path(TWO_CLIPS[1]).read_bytes())
    status = main(["memory://survey/in/lost_found.mp4", "--out", "memory://survey/out", "--workers", "1",
                   "--chunk-s", "2"])
    assert status == 0
    local = tmp_path / "lost_found.parquet"
    local.write_bytes(memory.cat_file("/survey/out/lost_found.parquet"))
    assert table_rows(local) == table_rows(sequential / "lost_found.parquet")
    assert memory.exists("/survey/out/lost_found.rrd") and memory.exists("/survey/out/report.html")
    assert not [p for p in memory.ls("/survey/out", detail=False) if ".part-" in p]
    summary = json.loads(memory.cat_file("/survey/out/lost_found.json"))
    assert summary["video"] == "memory://survey/in/lost_found.mp4" and summary["complete"]


def test_a_task_that_raises_fails_its_video_only(tmp_path, monkeypatch, capsys):
    import cabletrack.review.run as review_run
    real = review_run.review_chunk

    def flaky(task):
        if "lost_found" in task.video and task.chunk.index == 1:
            raise MemoryError("worker ran out of memory")
        return real(task)
    monkeypatch.setattr(review_run, "review_chunk", flaky)  # one worker: tasks run in this process
    status, out = review(tmp_path, *TWO_CLIPS, "--workers", "1", "--chunk-s", "2")
    assert status == 1
    assert "FAILED lost_found: " in capsys.readouterr().err
    assert "MemoryError: worker ran out of memory" in json.loads((out / "lost_found.json").read_text())["error"]
    assert json.loads((out / "sway_drift.json").read_text())["complete"]
    assert not list(out.glob(".*part*"))


def test_bench_review_prints_each_run_and_the_ratios(capsys):
    from cabletrack.devtools.bench_review import main as bench_main
    assert bench_main(["--copies", "1", "--rrd-every", "0", "--workers", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    baseline, parallel = result["runs"].values()
    assert baseline["video_s"] == parallel["video_s"] == pytest.approx(30.0)   # the 5 bundled 6 s clips
    assert baseline["frames"] == parallel["frames"] == 900
    assert result["speedup_workers_over_1"] == pytest.approx(baseline["wall_s"] / parallel["wall_s"])
