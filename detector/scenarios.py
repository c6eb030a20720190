"""Scripted videos: smooth, named scenarios rendered frame by frame with per-frame truth.

Each scenario maps scene time to a :class:`~.scene.SceneSpec`; :func:`video_frames` renders
it with a fixed layout seed, so the water, fish and snow persist from frame to frame while
the sensor noise changes. ``SAMPLE_SCENARIOS`` are the ones the bundled clips are made from.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from .scene import SceneSpec, SceneTruth, lattice_seed, render_scene


def _smoothstep(x: float) -> float:
    """0 below 0, 1 above 1, a smooth S between."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)


def _wave(t: float, period_s: float, phase: float = 0.0) -> float:
    """sin(2 pi t / period + phase)."""
    return math.sin(2 * math.pi * t / period_s + phase)


def _sway_drift(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A cable swaying in the current while the vehicle drifts sideways and descends."""
    rows, cols = shape
    drift = 12.0 * cols / 640 * t                     # vehicle moves right: the world moves left
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.56 + 0.16 * _wave(t, 5.5) + 0.04 * _wave(t, 2.3, 1.0)) - drift,
        angle_deg=9.0 * _wave(t, 4.5, 0.6) + 3.0 * _wave(t, 1.9),
        sag_px=3.0 * cols / 640 * _wave(t, 3.1), width_px=9.0 * cols / 640, contrast=40.0,
        brightness=135.0, gradient=35.0, gradient_angle_deg=-70.0 + 10 * _wave(t, 7.0),
        vignette=0.25, backscatter=0.2, blur_px=1.0, marine_snow=int(120 * cols * rows / 307200),
        noise_sigma=2.5, scroll_px=(20.0 * t, drift),
    )


def _lighting_switch(t: float, shape: tuple[int, int]) -> SceneSpec:
    """Natural light, then at 4 s the spotlight comes on: dark water, bright cable."""
    rows, cols = shape
    spot = t >= 4.0
    return SceneSpec(
        shape=shape, target="cable", lighting="spotlight" if spot else "natural",
        steering_x_px=cols * (0.5 + 0.1 * _wave(t, 6.0)), angle_deg=5.0 * _wave(t, 5.0, 0.3),
        width_px=10.0 * cols / 640, contrast=55.0 if spot else 40.0,
        brightness=100.0 if spot else 125.0, gradient=0.0 if spot else 25.0, gradient_angle_deg=-90.0,
        spot_center=(0.45, 0.52), spot_size=0.33, backscatter=0.25, blur_px=1.0,
        marine_snow=int(80 * cols * rows / 307200), noise_sigma=2.5, vignette=0.2, scroll_px=(15.0 * t, 0.0),
    )


def _lost_found(t: float, shape: tuple[int, int]) -> SceneSpec:
    """The cable slides out of the right edge, is gone for about 1.5 s, and comes back."""
    rows, cols = shape
    away = _smoothstep((t - 2.0) / 1.8) * (1 - _smoothstep((t - 3.9) / 1.8))
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.45 + 0.06 * _wave(t, 4.0) + 0.85 * away), angle_deg=4.0 * _wave(t, 3.3),
        width_px=10.0 * cols / 640, contrast=42.0, brightness=130.0, gradient=30.0, gradient_angle_deg=-100.0,
        backscatter=0.2, blur_px=1.0, marine_snow=int(60 * cols * rows / 307200), noise_sigma=2.5,
        vignette=0.2, fish=1, scroll_px=(0.0, -0.85 * cols * away),
    )


def _turbid(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A chain in turbid water: heavy veil and blur, low contrast, dense marine snow."""
    rows, cols = shape
    return SceneSpec(
        shape=shape, target="chain", lighting="natural",
        steering_x_px=cols * (0.5 + 0.08 * _wave(t, 6.5) + 0.03 * _wave(t, 2.7)), angle_deg=6.0 * _wave(t, 5.0),
        width_px=15.0 * cols / 640, contrast=24.0, brightness=120.0, gradient=20.0, gradient_angle_deg=-90.0,
        backscatter=0.7, blur_px=2.5, marine_snow=int(350 * cols * rows / 307200), noise_sigma=3.0,
        vignette=0.3, scroll_px=(15.0 * t, 0.0),
    )


def _chain_seafloor(t: float, shape: tuple[int, int]) -> SceneSpec:
    """Looking down on a chain lying on a rippled seafloor, fish swimming through."""
    rows, cols = shape
    return SceneSpec(
        shape=shape, target="chain", lighting="natural",
        steering_x_px=cols * (0.5 + 0.12 * _wave(t, 7.0)), angle_deg=8.0 * _wave(t, 6.0, 0.5),
        sag_px=4.0 * cols / 640, width_px=12.0 * cols / 640, contrast=45.0, brightness=115.0,
        gradient=30.0, gradient_angle_deg=-60.0, seafloor=True, seafloor_top=0.0, fish=3,
        vignette=0.35, backscatter=0.15, blur_px=0.8, marine_snow=int(40 * cols * rows / 307200),
        noise_sigma=2.0, scroll_px=(25.0 * t, 0.0),
    )


def _bump(t: float, start_s: float, rise_s: float, hold_s: float) -> float:
    """0 before ``start_s``, a smooth rise over ``rise_s`` to 1, held ``hold_s``, a smooth fall."""
    return _smoothstep((t - start_s) / rise_s) * (1 - _smoothstep((t - start_s - rise_s - hold_s) / rise_s))


def _sweeping_gap(t: float, speed: float, height: float) -> tuple[tuple[float, float], ...]:
    """A band of hidden rows (a passing silt cloud or fish) sweeping down the frame,
    ``height`` row fractions tall, at ``speed`` frames-heights per second."""
    band = (t * speed) % (1.0 + 2 * height) - height
    low, high = max(0.0, band), min(1.0, band + height)
    return ((low, high),) if high - low > 0.01 else ()


def _occlusion(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A faint swaying cable over a cluttered seafloor; a band of rows hidden by a
    passing cloud sweeps down the frame, and from 3.0 s to 4.2 s the whole cable
    is hidden (target-free frames with clutter)."""
    rows, cols = shape
    gaps = ((0.0, 1.0),) if 3.0 <= t < 4.2 else _sweeping_gap(t, 0.35, 0.3)
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.5 + 0.14 * _wave(t, 5.0) + 0.03 * _wave(t, 1.7, 0.4)),
        angle_deg=7.0 * _wave(t, 4.0, 0.2), width_px=8.0 * cols / 640, contrast=16.0,
        brightness=125.0, gradient=30.0, gradient_angle_deg=-80.0, gaps=gaps, seafloor=True,
        seafloor_top=0.0, dark_patches=3, fish=6, marine_snow=int(300 * cols * rows / 307200),
        noise_sigma=4.0, backscatter=0.3, blur_px=1.2, vignette=0.3, scroll_px=(18.0 * t, 0.0))


def _murky(t: float, shape: tuple[int, int]) -> SceneSpec:
    """The sway_drift motion at the edge of visibility: low contrast, heavy noise,
    JPEG, marine snow, fish and dark patches."""
    rows, cols = shape
    drift = 12.0 * cols / 640 * t
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.56 + 0.16 * _wave(t, 5.5) + 0.04 * _wave(t, 2.3, 1.0)) - drift,
        angle_deg=9.0 * _wave(t, 4.5, 0.6) + 3.0 * _wave(t, 1.9), width_px=9.0 * cols / 640,
        contrast=13.0, brightness=135.0, gradient=35.0, gradient_angle_deg=-70.0, vignette=0.3,
        backscatter=0.35, blur_px=1.5, marine_snow=int(300 * cols * rows / 307200),
        noise_sigma=5.0, jpeg_quality=40, dark_patches=2, fish=2, scroll_px=(20.0 * t, drift))


def _crossing_rope(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A faint cable, partly hidden by a sweeping silt band, while a darker, thicker
    rope swings across the frame twice (outvoting the cable where it is hidden);
    from 6.5 s to 7.7 s the cable is out of sight and only the rope shows."""
    rows, cols = shape
    k = cols / 640
    gaps = ((0.0, 1.0),) if 6.5 <= t < 7.7 else _sweeping_gap(t, 0.3, 0.3)
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.42 + 0.08 * _wave(t, 6.0) + 0.02 * _wave(t, 1.9, 0.7)),
        angle_deg=5.0 * _wave(t, 5.0, 0.4), width_px=8.0 * k, contrast=22.0, gaps=gaps,
        brightness=125.0, gradient=25.0, gradient_angle_deg=-80.0, backscatter=0.25, blur_px=1.2,
        marine_snow=int(150 * cols * rows / 307200), noise_sigma=4.0, vignette=0.25,
        line_distractor_x_px=cols * (0.5 - 0.55 * math.cos(2 * math.pi * t / 10.0)),
        line_distractor_angle_deg=-6.0 + 3.0 * _wave(t, 3.7), line_distractor_width_px=16.0 * k,
        line_distractor_contrast=-35.0, scroll_px=(15.0 * t, 0.0))


def _fish_school(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A cable among many fish; from 3 s the dark edge of a fish school moves in from
    the right, and from 4.5 s the cable slides out of the left edge for about 2.5 s
    while the school stays."""
    rows, cols = shape
    away = _bump(t, 4.5, 1.5, 1.2)
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.4 + 0.05 * _wave(t, 4.0) - 0.75 * away), angle_deg=4.0 * _wave(t, 3.5),
        width_px=10.0 * cols / 640, contrast=30.0, brightness=130.0, gradient=20.0,
        gradient_angle_deg=-90.0, backscatter=0.2, blur_px=1.0, noise_sigma=3.0, vignette=0.2,
        marine_snow=int(80 * cols * rows / 307200), fish=20,
        line_distractor_x_px=cols * (1.25 - 0.55 * _smoothstep((t - 3.0) / 2.0) + 0.05 * _wave(t, 7.0)),
        line_distractor_angle_deg=8.0 + 4.0 * _wave(t, 5.0), line_distractor_width_px=30.0 * cols / 640,
        line_distractor_contrast=-30.0, line_distractor_extent=(0.3, 0.75),
        scroll_px=(10.0 * t, -0.75 * cols * away))


def _snow_bursts(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A swaying cable under heavy sensor noise, with bursts of dense marine snow every
    2.5 s; from 6.0 s the cable slides out of the right edge for about 1.5 s."""
    rows, cols = shape
    area = cols * rows / 307200
    burst = max(0.0, _wave(t, 2.5, -1.0)) ** 4
    away = _bump(t, 5.8, 1.0, 0.8)
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.5 + 0.12 * _wave(t, 5.5) + 0.03 * _wave(t, 2.1, 1.0) + 0.7 * away),
        angle_deg=7.0 * _wave(t, 4.5, 0.6), width_px=9.0 * cols / 640, contrast=24.0,
        brightness=130.0, gradient=30.0, gradient_angle_deg=-70.0, backscatter=0.25, blur_px=1.0,
        marine_snow=int((150 + 1500 * burst) * area), noise_sigma=6.5, vignette=0.25, fish=2,
        scroll_px=(20.0 * t, 0.7 * cols * away))


def _turbidity_pulses(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A cable through two sediment clouds (2.5 s and 6.5 s): the veil and blur thicken
    and the cable fades almost to the noise, and in the second cloud it is gone
    for about 0.8 s; a silt band sweeps across between."""
    rows, cols = shape
    cloud = max(_bump(t, 2.0, 0.8, 0.6), _bump(t, 6.0, 0.8, 1.2))
    gone = 7.0 <= t < 7.8
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.5 + 0.1 * _wave(t, 6.0) + 0.03 * _wave(t, 2.3)), angle_deg=6.0 * _wave(t, 5.0),
        width_px=10.0 * cols / 640, contrast=32.0 * (1 - 0.8 * cloud), brightness=125.0,
        gradient=20.0, gradient_angle_deg=-90.0, backscatter=0.2 + 0.6 * cloud, blur_px=1.0 + 2.5 * cloud,
        marine_snow=int((80 + 300 * cloud) * cols * rows / 307200), noise_sigma=3.5, vignette=0.3,
        gaps=((0.0, 1.0),) if gone else _sweeping_gap(t, 0.25, 0.25), scroll_px=(15.0 * t, 0.0))


def _light_flicker(t: float, shape: tuple[int, int]) -> SceneSpec:
    """A failing lamp switches on and off (2.0-3.5 s, 4.2-4.6 s, 6.0-8.5 s); from 1 s a
    pale rope, brighter than the water, swings in beside the cable; a silt band
    sweeps over the cable; from 8.6 s to 9.3 s the cable is out of sight."""
    rows, cols = shape
    spot = 2.0 <= t < 3.5 or 4.2 <= t < 4.6 or 6.0 <= t < 8.5
    gaps = ((0.0, 1.0),) if 8.6 <= t < 9.3 else _sweeping_gap(t, 0.3, 0.35)
    return SceneSpec(
        shape=shape, target="cable", lighting="spotlight" if spot else "natural",
        steering_x_px=cols * (0.38 + 0.08 * _wave(t, 6.0)), angle_deg=5.0 * _wave(t, 5.0, 0.3),
        width_px=9.0 * cols / 640, contrast=45.0 if spot else 28.0, gaps=gaps,
        brightness=100.0 if spot else 125.0, gradient=0.0 if spot else 25.0, gradient_angle_deg=-90.0,
        spot_center=(0.45, 0.45), spot_size=0.4, backscatter=0.25, blur_px=1.0,
        marine_snow=int(80 * cols * rows / 307200), noise_sigma=3.0, vignette=0.2, fish=3,
        line_distractor_x_px=cols * (1.25 - 0.53 * _smoothstep((t - 1.0) / 1.2) + 0.06 * _wave(t, 7.0, 1.0)),
        line_distractor_angle_deg=-4.0 + 3.0 * _wave(t, 6.0), line_distractor_width_px=14.0 * cols / 640,
        line_distractor_contrast=35.0, scroll_px=(15.0 * t, 0.0))


def _search_empty(t: float, shape: tuple[int, int]) -> SceneSpec:
    """The vehicle turns away from the cable at 2 s and searches over a cluttered
    seafloor (dark patches, fish, a piece of rope from 5 s to 7 s) for about 5 s
    before the cable comes back from the left at 8 s."""
    rows, cols = shape
    away = _bump(t, 2.0, 1.5, 4.5)
    rope = _bump(t, 4.5, 0.5, 1.5)
    return SceneSpec(
        shape=shape, target="cable", lighting="natural",
        steering_x_px=cols * (0.5 + 0.06 * _wave(t, 5.0) - 0.9 * away), angle_deg=5.0 * _wave(t, 4.0),
        width_px=9.0 * cols / 640, contrast=35.0, brightness=120.0, gradient=30.0,
        gradient_angle_deg=-60.0, seafloor=True, seafloor_top=0.0, dark_patches=3, fish=5,
        backscatter=0.15, blur_px=0.9, marine_snow=int(60 * cols * rows / 307200), noise_sigma=3.0,
        vignette=0.3, line_distractor_x_px=cols * (1.3 - 0.7 * rope), line_distractor_angle_deg=15.0,
        line_distractor_width_px=7.0 * cols / 640, line_distractor_contrast=-35.0,
        line_distractor_extent=(0.2, 0.9), scroll_px=(25.0 * t, -0.9 * cols * away))


@dataclass(frozen=True)
class _Scenario:
    description: str
    duration_s: float
    spec_at: Callable[[float, tuple[int, int]], SceneSpec]


_SCENARIOS: dict[str, _Scenario] = {
    "sway_drift": _Scenario("cable swaying (position and angle) while the vehicle drifts; natural light, "
                            "gradient, marine snow", 8.0, _sway_drift),
    "lighting_switch": _Scenario("natural light, then the spotlight is switched on at 4 s: the target "
                                 "turns from dark to bright", 8.0, _lighting_switch),
    "lost_found": _Scenario("the cable slides out of the frame, is gone for about 1.5 s, then comes back",
                            9.0, _lost_found),
    "turbid": _Scenario("a chain in turbid water: heavy backscatter, blur, low contrast, dense marine snow",
                        8.0, _turbid),
    "chain_seafloor": _Scenario("a chain lying on a rippled seafloor seen from above, fish swimming through",
                                8.0, _chain_seafloor),
    # Harder streams for the tracking evaluation (no bundled clip).
    "occlusion": _Scenario("a faint cable over a cluttered seafloor, a sweeping occluding band, fully "
                           "hidden 3.0-4.2 s", 8.0, _occlusion),
    "murky": _Scenario("sway_drift motion at the edge of visibility (contrast 13, noise 5, JPEG 40)",
                       8.0, _murky),
    "crossing_rope": _Scenario("a faint, partly hidden cable while a darker, thicker rope swings across "
                               "twice; only the rope shows 6.5-7.7 s", 10.0, _crossing_rope),
    "fish_school": _Scenario("a cable among many fish, the dark edge of a fish school moves in, the "
                             "cable leaves the frame for about 2.5 s", 10.0, _fish_school),
    "snow_bursts": _Scenario("heavy sensor noise (sigma 6.5) and bursts of dense marine snow; the cable "
                             "leaves the frame for about 1.5 s", 10.0, _snow_bursts),
    "turbidity_pulses": _Scenario("two sediment clouds: thick veil and blur, the cable fades almost to "
                                  "the noise and is gone for 0.8 s", 10.0, _turbidity_pulses),
    "light_flicker": _Scenario("a failing lamp switches on and off three times, a pale rope swings in "
                               "beside the cable; the cable is out of sight 8.6-9.3 s", 10.0, _light_flicker),
    "search_empty": _Scenario("the vehicle turns away and searches a cluttered seafloor (with a piece "
                              "of rope) for about 5 s before the cable comes back", 12.0, _search_empty),
}

VIDEO_SCENARIOS: dict[str, str] = {name: s.description for name, s in _SCENARIOS.items()}
"""Video scenario name -> one-line description (see :func:`video_frames`)."""

SAMPLE_SCENARIOS: tuple[str, ...] = ("sway_drift", "lighting_switch", "lost_found", "turbid",
                                     "chain_seafloor")
"""The scenarios the bundled clips in ``sample_videos/`` are made from; the others are
harder streams for ``evaluate --tracking``, generated in memory."""


def video_frames(name: str, n_frames: int | None = None, shape: tuple[int, int] = (480, 640),
                 fps: float = 30.0, seed: int = 0) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """Frames of a scripted clip with smooth motion and per-frame truth.

    Parameters
    ----------
    name : a key of ``VIDEO_SCENARIOS``.
    n_frames : frames to yield; None for the scenario's own length (8-12 s). More frames
        continue the motion.
    shape : (rows, cols) of the frames.
    fps : frame rate, frames per second (sets the scene time of frame i to i / fps).
    seed : the layout seed; each frame's noise is seeded from it and the frame index.

    Yields
    ------
    (gray, truth) : uint8 (rows, cols) frame and its :class:`SceneTruth`.
    """
    if name not in _SCENARIOS:
        raise ValueError(f"unknown video scenario {name!r}; choose one of {tuple(_SCENARIOS)}")
    scenario = _SCENARIOS[name]
    shape = (int(shape[0]), int(shape[1]))
    count = round(scenario.duration_s * fps) if n_frames is None else n_frames
    for i in range(count):
        t = i / fps
        spec = dataclasses.replace(scenario.spec_at(t, shape), time_s=t, layout_seed=seed,
                                   seed=lattice_seed(seed, i, 11))
        yield render_scene(spec)
