"""The one command line: every command's ``--help``, ``cabletrack detect`` (one JSON object per
image, bad files reported, others kept; params from a preset, a saved preset file and
``--param``), and what ``serve`` loads."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cabletrack import DetectorParams
from cabletrack.cli import COMMANDS
from conftest import ServerProcess
from test_detector import line_frame

PROJECT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cabletrack", *args], cwd=PROJECT,
                          capture_output=True, text=True, timeout=120)


def test_detect_prints_one_json_object_per_image_and_reports_bad_files(tmp_path):
    good = tmp_path / "cable.png"
    cv2.imwrite(str(good), line_frame(5.0, 250.0))
    bright = tmp_path / "spot.jpg"
    cv2.imwrite(str(bright), line_frame(-8.0, 400.0, contrast=-80.0, background=40.0))
    not_image = tmp_path / "notes.png"
    not_image.write_text("this is not a picture")
    missing = tmp_path / "missing.png"
    result = run_cli("detect", str(good), str(not_image), str(missing), str(bright),
                     "--polarity", "auto", "--json")
    assert result.returncode == 1
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert [line["file"] for line in lines] == [str(good), str(not_image), str(missing),
                                                str(bright)]
    assert abs(lines[0]["steering_x_px"] - 250.0) <= 1.0 and lines[0]["reliable"]
    assert lines[3]["polarity_used"] == "bright" and abs(lines[3]["steering_x_px"] - 400) <= 1.5
    for bad in (lines[1], lines[2]):
        assert "cannot read" in bad["error"] and "steering_x_px" not in bad
    assert result.stderr.count("error:") == 2


def test_detect_text_output_and_success_exit(tmp_path):
    image = tmp_path / "cable.bmp"
    cv2.imwrite(str(image), line_frame(0.0, 320.0, noise_sigma=0.0))
    blank = tmp_path / "blank.tif"
    cv2.imwrite(str(blank), np.full((120, 160), 128, np.uint8))
    result = run_cli("detect", str(image), str(blank), "--preset", "paper")
    assert result.returncode == 0, result.stderr
    first, second = result.stdout.splitlines()
    steering = float(first.split("steering_x_px=")[1].split()[0])
    assert abs(steering - 320.0) <= 8.0 and "reliable=True" in first  # one 8-px bin
    assert "no line found" in second


def undocumented_options(help_text: str) -> list[str]:
    """Arguments listed in an argparse ``--help`` with no explanation beside or below them."""
    lines = help_text.splitlines()
    missing = []
    for index, line in enumerate(lines):
        entry = re.match(r"^  (\S.*?)(?:\s{2,}(\S.*))?$", line)
        if entry is None or line.startswith("   "):
            continue
        has_text = entry.group(2) is not None
        follows = lines[index + 1] if index + 1 < len(lines) else ""
        if not has_text and not re.match(r"^ {4,}\S", follows):
            missing.append(entry.group(1))
    return missing


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_explains_every_option(command):
    result = run_cli(command, "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: cabletrack {command}")
    sections = result.stdout.split("\n\n")
    listed = [s for s in sections if s.startswith(("options:", "positional arguments:"))]
    assert listed, result.stdout
    for section in listed:
        assert undocumented_options(section) == [], f"cabletrack {command} --help:\n{section}"


def test_undocumented_option_check_finds_a_bare_option():
    section = "options:\n  -h, --help  show this help\n  --warmup-s WARMUP_S\n  --json      machine-readable"
    assert undocumented_options(section) == ["--warmup-s WARMUP_S"]


def test_overview_lists_every_command_and_rejects_an_unknown_one():
    overview = run_cli("--help")
    assert overview.returncode == 0
    for command in COMMANDS:
        assert command in overview.stdout
    unknown = run_cli("nonsense")
    assert unknown.returncode == 2 and "invalid choice: 'nonsense'" in unknown.stderr


#: A dark target this wide is past the default preset's width_max_px; the tuned widths take it.
WIDE_TARGET_PX = DetectorParams.default().width_max_px + 30
TUNED_WIDTHS = {"width_max_px": 2 * WIDE_TARGET_PX + 10, "background_window_px": 4 * WIDE_TARGET_PX + 1}


def wide_pipe_frame(tmp_path) -> Path:
    path = tmp_path / "pipe.png"
    cv2.imwrite(str(path), line_frame(4.0, 300.0, width_px=float(WIDE_TARGET_PX)))
    return path


def test_detect_takes_single_params_and_a_saved_preset_file(tmp_path):
    image = wide_pipe_frame(tmp_path)
    plain = json.loads(run_cli("detect", str(image), "--json").stdout)
    assert not plain["reliable"]
    tuned = run_cli("detect", str(image), *[arg for name, value in TUNED_WIDTHS.items()
                                            for arg in ("--param", f"{name}={value}")], "--json")
    assert tuned.returncode == 0, tuned.stderr
    tuned = json.loads(tuned.stdout)
    assert tuned["reliable"] and abs(tuned["steering_x_px"] - 300.0) <= 2.0
    # The file the server writes for a saved preset: every field of DetectorParams.to_dict().
    saved = DetectorParams.default(**TUNED_WIDTHS)
    preset_file = tmp_path / "pool.json"
    preset_file.write_text(json.dumps(saved.to_dict(), indent=2))
    from_file = json.loads(run_cli("detect", str(image), "--preset-file", str(preset_file), "--json").stdout)
    assert from_file == {**tuned, "timings_ms": from_file["timings_ms"]}
    # --param goes on top of the file.
    narrowed = json.loads(run_cli("detect", str(image), "--preset-file", str(preset_file),
                                  "--param", "width_max_px=40", "--json").stdout)
    assert not narrowed["reliable"]


@pytest.mark.parametrize("args, message", [
    (["--param", "width_max_px"], "expected NAME=VALUE"),
    (["--param", "width_max=3"], "unknown parameter 'width_max'"),
    (["--param", "width_max_px=wide"], "width_max_px: expected an integer"),
    (["--param", "refine=maybe"], "refine: expected true or false"),
    (["--param", "width_max_px=2000"], "width_max_px: must be <= 1024"),
    (["--param", "noisy_row_max_points=none", "--param", "polarity=sideways"], "polarity: must be one of"),
    (["--preset-file", "missing.json"], "cannot read preset file"),
])
def test_detect_bad_params_exit_2_with_what_to_fix(tmp_path, args, message):
    image = wide_pipe_frame(tmp_path)
    result = subprocess.run([sys.executable, "-m", "cabletrack", "detect", str(image), *args], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert result.stdout == ""


def test_serve_loads_no_dev_tool(tmp_path):
    """``-X importtime`` logs every module the server imports; the benchmarks and load tools
    are not among them, even after frames have gone through every sink."""
    server = ServerProcess(tmp_path / "data", program=(sys.executable, "-X", "importtime", "-m", "cabletrack"))
    try:
        first = server.steering()["frame_index"]
        server.wait_for(lambda: server.steering()["frame_index"] > first + 10, what="frames")
    finally:
        server.stop()
    imported = set(re.findall(r"\|\s+(cabletrack[\w.]*)\s*$", server.log(), re.MULTILINE))
    assert "cabletrack.app.main" in imported and "cabletrack.detector.detect" in imported
    assert not {m for m in imported if m.startswith(("cabletrack.devtools", "cabletrack.detector.bench",
                                                     "cabletrack.detector.evaluate"))}
