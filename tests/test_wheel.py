"""The built wheel, installed into a fresh venv and run from a folder outside the checkout, as a
new user would: one top-level package, the real web page, a sample clip it renders for itself,
and nothing written into site-packages."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import ROOT, ServerProcess

pytestmark = pytest.mark.slow


def run(*command: str | Path, cwd: Path, timeout_s: float = 900.0) -> str:
    done = subprocess.run([str(part) for part in command], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout_s, env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"})
    assert done.returncode == 0, f"{command} failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


#: What a build must not see: it would copy them in, or they are this run's own output.
NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", "build", "dist", "data", "*.egg-info", "__pycache__",
                                     ".pytest_cache", ".hypothesis", "*.rrd")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``pip wheel .`` of the working tree, in its own build environment, as a user would build
    it; from a copy, since setuptools writes build/ and *.egg-info/ into the folder it builds."""
    source = tmp_path_factory.mktemp("source") / "cabletrack"
    shutil.copytree(ROOT, source, ignore=NOT_SOURCES)
    out = tmp_path_factory.mktemp("dist")
    run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", out, source, cwd=out)
    (built,) = out.glob("cabletrack-*.whl")
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel and its dependencies; returns the venv's folder."""
    venv = tmp_path_factory.mktemp("venv")
    run(sys.executable, "-m", "venv", venv, cwd=venv)
    run(venv / "bin" / "python", "-m", "pip", "install", "--quiet", wheel, cwd=venv)
    return venv


def site_packages(venv: Path) -> Path:
    (folder,) = (venv / "lib").glob("python3*/site-packages")
    return folder


def tree(folder: Path) -> dict[str, int]:
    """Every file below ``folder`` with its size (``__pycache__`` left out: Python writes those)."""
    return {str(p.relative_to(folder)): p.stat().st_size for p in folder.rglob("*")
            if p.is_file() and "__pycache__" not in p.parts}


def test_wheel_holds_one_top_level_package_with_the_page_and_no_clips(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top_level = {name.split("/")[0] for name in names if not name.split("/")[0].endswith(".dist-info")}
    assert top_level == {"cabletrack"}
    for page_file in ("index.html", "app.js", "params.js", "plots.js", "api.js", "style.css"):
        assert f"cabletrack/web/{page_file}" in names
    for module in ("cabletrack/detector/detect.py", "cabletrack/app/main.py", "cabletrack/cli.py",
                   "cabletrack/devtools/stress.py"):
        assert module in names
    assert not [name for name in names if name.endswith((".mp4", ".rrd"))]


def test_installed_wheel_serves_the_page_and_renders_a_sample_it_plays(installed, tmp_path):
    packages = site_packages(installed)
    before = tree(packages)
    elsewhere = tmp_path / "anywhere"  # no checkout here: nothing may come from ROOT
    elsewhere.mkdir()
    server = ServerProcess(elsewhere / "data", program=(str(installed / "bin" / "cabletrack"),),
                           cwd=elsewhere, ready_timeout_s=240.0)
    try:
        page = server.client.get("/")
        assert page.status_code == 200 and page.text == (ROOT / "web" / "index.html").read_text()
        for script in ("app.js", "params.js", "style.css"):
            assert server.client.get(f"/{script}").text == (ROOT / "web" / script).read_text()
        source = server.wait_for(lambda: (s := server.client.get("/api/source").json())["state"] == "playing"
                                 and s, timeout_s=30.0, what="the sample clip playing")
        assert source["kind"] == "sample" and source["spec"] == "sample:sway_drift"
        rendered = elsewhere / "data" / "sample_videos"
        assert (rendered / "sway_drift.mp4").stat().st_size > 100_000
        assert (rendered / "sway_drift.json").is_file()
        first = server.steering()["frame_index"]
        later = server.wait_for(lambda: (s := server.steering())["frame_index"] >= first + 30 and s,
                                timeout_s=20.0, what="30 more frames")
        assert later["found"] and later["frame_shape"] == [480, 640]
        samples = [s["source"] for s in server.client.get("/api/source/samples").json()["samples"]]
        assert "sway_drift" in samples
    finally:
        server.stop()
    assert tree(packages) == before, "the server wrote into site-packages"
    assert not (installed / "bin" / "sample_videos").exists()


def test_installed_cli_commands_run_outside_the_checkout(installed, tmp_path):
    cli = installed / "bin" / "cabletrack"
    packages = site_packages(installed)
    before = tree(packages)
    assert "make-videos" in run(cli, "--help", cwd=tmp_path)
    out = run(cli, "make-videos", "--seconds", "0.2", "sway_drift", cwd=tmp_path)
    assert (tmp_path / "sample_videos" / "sway_drift.mp4").is_file(), out
    frame = tmp_path / "frame.png"
    run(installed / "bin" / "python", "-c",
        "import cv2, sys; cap = cv2.VideoCapture('sample_videos/sway_drift.mp4'); ok, f = cap.read(); "
        "assert ok; cv2.imwrite('frame.png', f)", cwd=tmp_path)
    line = run(cli, "detect", frame, "--param", "row_step=2", "--json", cwd=tmp_path)
    assert '"found": true' in line
    assert tree(packages) == before
