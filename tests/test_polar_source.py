"""Polar sonar recordings (.npz) as a source: drawn as their fan, checked, and played live."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletrack.app.limits import open_bounded
from cabletrack.app.sources import PolarSonarSource, SourceError, open_source, resolve
from cabletrack.detector.fan import fan_mask, fan_shape

N_RANGE, N_BEAMS, FOV_DEG = 200, 64, 60.0
BRIGHT_BEAM = 48  # right of the middle


def polar_recording(path, dtype=np.uint16, **extra):
    """Three frames of speckle-free seabed; frame 1 has one bright beam."""
    scale = 1 if dtype == np.uint8 else 10  # wider types are scaled to uint8 by the source
    rng = np.random.default_rng(0)
    polar = (rng.integers(20, 40, (3, N_RANGE, N_BEAMS)) * scale).astype(dtype)
    polar[1, :, BRIGHT_BEAM] = 250 * scale
    np.savez(path, polar=polar, fov_deg=np.float64(FOV_DEG), **extra)
    return path


def test_a_polar_recording_plays_as_its_fan(tmp_path):
    path = polar_recording(tmp_path / "dive.npz", fps=np.float64(12.0))
    spec = resolve(str(path))
    assert spec.kind == "polar"
    source = open_source(spec, loop=True)
    assert isinstance(source, PolarSonarSource) and source.frame_count == 3 and source.fps == 12.0
    shape = fan_shape(N_RANGE, FOV_DEG)
    assert shape[0] == N_RANGE and shape[1] >= 2 * (N_RANGE - 1) * math.sin(math.radians(FOV_DEG / 2))
    frames = [source.read() for _ in range(4)]
    assert [f.position for f in frames] == [0, 1, 2, 0]  # it loops
    inside = fan_mask(shape, FOV_DEG, 0.0)
    for frame in frames:
        assert frame.image.shape == shape and frame.image.dtype == np.uint8
        assert not frame.image[~inside].any() and frame.image[inside].mean() > 0
    # the bright beam is a straight ray from the apex at its bearing, and only there
    half = math.radians(FOV_DEG / 2)
    bearing = -half + BRIGHT_BEAM / (N_BEAMS - 1) * 2 * half
    apex_row, apex_col = shape[0] - 1, (shape[1] - 1) / 2

    def near(b: float, r: float) -> int:
        """The brightest pixel within 1 px of range ``r`` along bearing ``b`` (bilinear spreads a beam)."""
        row, col = round(apex_row - r * math.cos(b)), round(apex_col + r * math.sin(b))
        return int(frames[1].image[row - 1:row + 2, col - 1:col + 2].max())

    assert all(near(bearing, r) >= 240 for r in (40, 100, 180))  # scaled: the 99.9th percentile is 255
    assert all(near(-bearing, r) < 60 for r in (40, 100, 180))   # the mirror bearing is seabed
    assert frames[0].image[inside].max() < 60
    source.seek(1)
    assert source.read().position == 1
    with pytest.raises(ValueError, match="frame must be in 0..2"):
        source.seek(3)


@pytest.mark.parametrize("content, message", [
    (b"not an npz", "a polar sonar recording is an .npz holding 'polar'"),
    ({"polar": np.zeros((3, 20, 10))}, "it holds polar"),
    ({"polar": np.zeros(20), "fov_deg": 60.0}, "its 'polar' is float64 of shape (20,)"),
    ({"polar": np.zeros((2, 20, 10)), "fov_deg": 200.0}, "fov_deg must lie in (0, 180)"),
    ({"polar": np.full((2, 20, 10), np.nan), "fov_deg": 60.0}, "NaN or infinite"),
    ({"polar": np.array(["a", "b"]), "fov_deg": 60.0}, "its 'polar' is <U1"),
])
def test_a_bad_polar_file_says_what_a_polar_recording_holds(tmp_path, content, message):
    path = tmp_path / "bad.npz"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        np.savez(path, **content)
    with pytest.raises(SourceError) as error:
        open_source(resolve(str(path)))
    assert message in str(error.value)


def test_a_fan_over_the_pixel_limit_is_refused(tmp_path):
    spec = resolve(str(polar_recording(tmp_path / "big.npz")))
    rows, cols = fan_shape(N_RANGE, FOV_DEG)
    with pytest.raises(SourceError, match="over the .* MP limit"):
        open_bounded(spec, max_pixels=rows * cols - 1)
    assert open_bounded(spec, max_pixels=rows * cols).frame_count == 3


def test_the_live_service_plays_a_polar_recording(start_server, tmp_path):
    path = polar_recording(tmp_path / "dive.npz", dtype=np.uint8)
    server = start_server("--source", str(path))
    status = server.wait_for(lambda: (s := server.client.get("/api/source").json())["state"] == "playing"
                             and (s["position"] or 0) >= 2 and s, timeout_s=30, what="the polar source playing")
    assert status["kind"] == "polar" and status["frame_count"] == 3 and status["seekable"]
    steering = server.steering()
    assert steering["frame_shape"] == list(fan_shape(N_RANGE, FOV_DEG)), steering
