"""Random scenes: plausible :class:`~.scene.SceneSpec` draws per condition, and the fixed
sets drawn from them for the evaluation (condition-balanced scenes, extra negatives).

Every draw takes its randomness from the ``numpy`` generator it is given, so a spec depends
only on that generator's seed; rendering is ``scene.render_scene``'s.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .scene import CONDITIONS, SceneSpec, peak_contrast

#: Salt of the extra negatives' seed stream: spec ``i`` is drawn from
#: ``default_rng([seed, NEGATIVES_STREAM, i])``, never from the scene set's
#: ``default_rng([seed, i])``, so adding negatives leaves the scene set unchanged.
NEGATIVES_STREAM = 0x6E6567  # "neg"


def _base_params(rng: np.random.Generator, shape: tuple[int, int]) -> dict:
    """A plain scene: cable / chain / rope near vertical, mostly natural light, mild optics."""
    cols = shape[1]
    k = cols / 640
    target = str(rng.choice(["cable", "chain", "rope"], p=[0.6, 0.2, 0.2]))
    width = k * math.exp(rng.uniform(math.log(3.5), math.log(28.0)))
    lighting = "spotlight" if rng.random() < 0.2 else "natural"
    return dict(
        shape=shape, target=target, lighting=lighting,
        angle_deg=float(np.clip(rng.normal(0.0, 4.5), -9.5, 9.5)),
        steering_x_px=rng.uniform(0.15, 0.85) * cols,
        width_px=max(width, {"cable": 3.0, "chain": 8.0, "rope": 6.0}[target] * k),
        contrast=rng.uniform(25.0, 65.0),
        brightness=rng.uniform(95.0, 165.0) if lighting == "natural" else rng.uniform(80.0, 125.0),
        gradient=rng.uniform(0.0, 12.0), gradient_angle_deg=-90.0 + rng.normal(0.0, 35.0),
        noise_sigma=rng.uniform(1.5, 3.0), blur_px=rng.uniform(0.2, 1.0),
        seed=int(rng.integers(2 ** 31)),
    )


def _sea_state(rng: np.random.Generator, shape: tuple[int, int]) -> dict:
    """Mild effects that most frames at sea show a few of, each drawn independently."""
    cols = shape[1]
    k = cols / 640
    p: dict = dict(noise_sigma=rng.uniform(1.5, 4.0), blur_px=rng.uniform(0.3, 1.6))
    if rng.random() < 0.6:
        p.update(gradient=rng.uniform(12.0, 32.0), gradient_angle_deg=rng.uniform(-180.0, 180.0))
    if rng.random() < 0.5:
        p["vignette"] = rng.uniform(0.1, 0.3)
    if rng.random() < 0.6:
        p["backscatter"] = rng.uniform(0.05, 0.3)
    if rng.random() < 0.6:
        p["marine_snow"] = int(rng.integers(5, 80) * k * k)
    if rng.random() < 0.15:
        p["jpeg_quality"] = int(rng.integers(55, 91))
    if rng.random() < 0.15:
        p["fish"] = int(rng.integers(1, 3))
    if rng.random() < 0.12:
        p["dark_patches"] = 1
    if rng.random() < 0.25:
        p["sag_px"] = rng.uniform(-2.5, 2.5) * k
    if rng.random() < 0.12:
        p.update(seafloor=True, seafloor_top=rng.uniform(0.55, 0.8))
    if rng.random() < 0.08:
        p["extent"] = (rng.uniform(0.1, 0.3), 1.0) if rng.random() < 0.5 else (0.0, rng.uniform(0.7, 0.9))
    return p


def _gaps(rng: np.random.Generator) -> tuple[tuple[float, float], ...]:
    """One to three occlusions, together at most 0.45 of the rows, in separate slots."""
    n = int(rng.integers(1, 4))
    slot = 0.9 / n
    gaps = []
    for i in range(n):
        length = rng.uniform(0.05, min(0.15, 0.8 * slot))
        start = 0.05 + i * slot + rng.uniform(0.0, slot - length)
        gaps.append((start, start + length))
    return tuple(gaps)


def _condition_params(rng: np.random.Generator, shape: tuple[int, int], condition: str, p: dict) -> dict:
    """The effect a condition is about, strongly (overrides of the base and sea state ``p``)."""
    cols = shape[1]
    k = cols / 640
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if condition == "gradient":
        return dict(gradient=min(rng.uniform(45.0, 110.0), 2 * (p["brightness"] - 60.0)),
                    gradient_angle_deg=rng.uniform(-180.0, 180.0))
    if condition == "vignette":
        return dict(vignette=rng.uniform(0.4, 0.75))
    if condition == "spotlight":
        return dict(lighting="spotlight", brightness=rng.uniform(80.0, 125.0))
    if condition == "turbid":
        blur = rng.uniform(2.0, 4.5)
        return dict(backscatter=rng.uniform(0.45, 0.85), blur_px=blur, contrast=rng.uniform(15.0, 32.0),
                    marine_snow=int(rng.integers(60, 250) * k * k), noise_sigma=rng.uniform(2.0, 4.0),
                    width_px=max(p["width_px"], 1.5 * blur))
    if condition == "snow":
        return dict(marine_snow=int(rng.integers(150, 600) * k * k))
    if condition == "distractors":
        return dict(dark_patches=int(rng.integers(1, 5)), fish=int(rng.integers(2, 8)))
    if condition == "seafloor":
        return dict(seafloor=True, seafloor_top=rng.uniform(0.3, 0.75),
                    fish=int(rng.integers(1, 3)) if rng.random() < 0.3 else p.get("fish", 0))
    if condition == "gaps":
        extent = (rng.uniform(0.15, 0.35), 1.0) if rng.random() < 0.5 else (0.0, 1.0)
        return dict(gaps=_gaps(rng), extent=extent)
    if condition == "sag":
        return dict(sag_px=sign * rng.uniform(3.0, 10.0) * k)
    if condition in ("chain", "rope"):
        return dict(target=condition, width_px=max(p["width_px"], (8.0 if condition == "chain" else 6.0) * k))
    if condition == "jpeg":
        return dict(jpeg_quality=int(rng.integers(12, 41)))
    if condition == "tilt_in":
        return dict(angle_deg=sign * rng.uniform(12.0, 25.0), steering_x_px=rng.uniform(0.25, 0.75) * cols)
    if condition == "tilt_out":
        return dict(angle_deg=sign * rng.uniform(30.0, 60.0), steering_x_px=rng.uniform(0.35, 0.65) * cols)
    if condition == "negative":
        return dict(target="none",
                    gradient=rng.uniform(25.0, 90.0) if rng.random() < 0.8 else p["gradient"],
                    gradient_angle_deg=rng.uniform(-180.0, 180.0),
                    dark_patches=int(rng.integers(1, 4)) if rng.random() < 0.7 else 0,
                    fish=int(rng.integers(1, 5)) if rng.random() < 0.5 else 0,
                    seafloor=rng.random() < 0.4, seafloor_top=rng.uniform(0.4, 0.75),
                    marine_snow=int(rng.integers(50, 250) * k * k) if rng.random() < 0.5 else 0)
    return {}


def _spot_params(rng: np.random.Generator, p: dict) -> dict:
    """Place the spotlight cone so that it lights the target's middle part (or the
    middle of the frame without a target)."""
    rows, cols = p["shape"]
    r = rng.uniform(0.35, 0.6)
    if p["target"] == "none":
        c = rng.uniform(0.3, 0.7)
    else:
        slope = math.tan(math.radians(p["angle_deg"]))
        c = (p["steering_x_px"] + slope * (r - 0.5) * rows) / cols + rng.uniform(-0.12, 0.12)
    return dict(spot_center=(r, float(np.clip(c, 0.2, 0.8))), spot_size=rng.uniform(0.28, 0.48))

def _make_visible(spec: SceneSpec) -> SceneSpec:
    """Hard but fair: raise contrast (up to 70), then lower blur and noise, until the
    target stands out by at least max(15, 4 noise sigmas) gray levels."""
    for _ in range(40 if spec.target != "none" else 0):
        need = max(15.0, 4.0 * spec.noise_sigma)
        peak = peak_contrast(spec)
        if peak >= need:
            break
        if spec.contrast < 70.0:
            spec = dataclasses.replace(spec, contrast=min(70.0, spec.contrast * need / peak * 1.02))
        else:
            spec = dataclasses.replace(spec, blur_px=0.8 * spec.blur_px, noise_sigma=0.9 * spec.noise_sigma)
    return spec


def random_spec(rng: np.random.Generator, shape: tuple[int, int] = (480, 640),
                condition: str | None = None) -> SceneSpec:
    """Draw a plausible random scene.

    Parameters
    ----------
    rng : the generator drawn from (the spec's own seeds come from it as well).
    shape : (rows, cols) of the frame; sizes scale with cols / 640.
    condition : a ``CONDITIONS`` entry the scene is about, or None for a random one.
        Every condition but "clean" adds a random mix of mild sea-state effects.

    Returns
    -------
    A :class:`SceneSpec` whose target (if any) a human can clearly see.
    """
    if condition is None:
        condition = str(rng.choice(CONDITIONS))
    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {CONDITIONS}, not {condition!r}")
    shape = (int(shape[0]), int(shape[1]))
    p = _base_params(rng, shape)
    if condition != "clean":
        p.update(_sea_state(rng, shape))
    p.update(_condition_params(rng, shape, condition, p))
    if p["lighting"] == "spotlight":
        p.update(_spot_params(rng, p))
    return _make_visible(SceneSpec(condition=condition, **p))


def scene_set(n: int, seed: int = 0, shape: tuple[int, int] = (480, 640)) -> list[SceneSpec]:
    """The fixed evaluation set: ``n`` specs cycling through ``CONDITIONS``.

    Spec ``i`` depends only on ``(seed, i, shape)``, so a longer set extends a shorter one.

    Parameters
    ----------
    n : int
        Number of specs.
    seed : int
        Seed of the set; spec ``i`` is drawn from ``default_rng([seed, i])``.
    shape : (rows, cols) of the frames, px.

    Returns
    -------
    list of SceneSpec
    """
    return [random_spec(np.random.default_rng([seed, i]), shape, CONDITIONS[i % len(CONDITIONS)])
            for i in range(n)]


def extra_negative_specs(n: int, seed: int = 0,
                         shape: tuple[int, int] = (480, 640)) -> list[SceneSpec]:
    """The fixed set of extra negative scenes: ``n`` specs with no target.

    Spec ``i`` is ``random_spec(default_rng([seed, NEGATIVES_STREAM, i]), shape,
    condition="negative")``: it depends only on ``(seed, i, shape)``, so a longer
    set extends a shorter one, and its stream is not the scene set's.

    Parameters
    ----------
    n : int
        Number of specs.
    seed : int
        The same seed as the scene set's they are scored with.
    shape : (rows, cols) of the frames, px.

    Returns
    -------
    list of SceneSpec
    """
    return [random_spec(np.random.default_rng([seed, NEGATIVES_STREAM, i]), shape,
                        condition="negative") for i in range(n)]
