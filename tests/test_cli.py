"""``cabletrack detect``: one JSON object per image, bad files reported, others kept."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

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
