"""Random scenes: plausible :class:`~.scene.SceneSpec` draws per condition, and the fixed
sets drawn from them for the evaluation: the paper-range set (condition-balanced 640x480
scenes near vertical, extra negatives) and the field set of issue 12 (native sizes up to
1920x1080 and 4K, tilt bands out to any orientation, cables, ropes, chains and pipes over
open water, seafloor, sand ripples and patchy floors, with tuning and report seed splits).

Every draw takes its randomness from the ``numpy`` generator it is given, so a spec depends
only on that generator's seed; rendering is ``scene.render_scene``'s.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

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


def _water_effects(rng: np.random.Generator, k: float, p: dict) -> None:
    """Vignetting, backscatter, marine snow (``k`` = cols / 640 scales its count with the
    area), JPEG and fish, each drawn independently into ``p``, in this order: both scene
    sets draw them alike, so their seeded streams stay as they were."""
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


def _sea_state(rng: np.random.Generator, shape: tuple[int, int]) -> dict:
    """Mild effects that most frames at sea show a few of, each drawn independently."""
    cols = shape[1]
    k = cols / 640
    p: dict = dict(noise_sigma=rng.uniform(1.5, 4.0), blur_px=rng.uniform(0.3, 1.6))
    if rng.random() < 0.6:
        p.update(gradient=rng.uniform(12.0, 32.0), gradient_angle_deg=rng.uniform(-180.0, 180.0))
    _water_effects(rng, k, p)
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


# --- the field set (issue 12): native HD sizes, any tilt, pipes and textured seabeds -------

#: Frame sizes of the field set, by name: (rows, cols).
FIELD_SHAPES: dict[str, tuple[int, int]] = {
    "640x480": (480, 640), "1280x720": (720, 1280), "1920x1080": (1080, 1920),
    "3840x2160": (2160, 3840)}
#: The sizes a field run uses unless told otherwise (4K is optional: slow to render).
DEFAULT_FIELD_RESOLUTIONS: tuple[str, ...] = ("640x480", "1280x720", "1920x1080")
#: Tilt bands, by name: targets are drawn uniformly within +-this many degrees of vertical.
TILT_BANDS: dict[str, float] = {"+-25": 25.0, "+-60": 60.0, "any": 90.0}
FIELD_TARGETS: tuple[str, ...] = ("cable", "rope", "chain", "pipe")
#: water: open water (gradient, texture); seafloor: the oblique or top-down floor with
#: its own ripples; ripples: a field of sand ripples of any direction and period;
#: patchy: a patchy, low-frequency seafloor.
BACKGROUNDS: tuple[str, ...] = ("water", "seafloor", "ripples", "patchy")
#: Target widths, as fractions of the frame width: (least, most), drawn log-uniformly.
WIDTH_FRACTIONS: dict[str, tuple[float, float]] = {
    "cable": (0.006, 0.025), "rope": (0.01, 0.03), "chain": (0.015, 0.04), "pipe": (0.04, 0.12)}
#: Seed splits: tune on one, report on the other; a case's generator is
#: ``default_rng([FIELD_STREAM, SEED_SPLITS[split], i])`` (negatives add NEGATIVES_STREAM).
SEED_SPLITS: dict[str, int] = {"tuning": 1, "report": 2}
FIELD_STREAM = 0x6669656C64  # "field"


@dataclass(frozen=True)
class FieldCase:
    """One scene of the field set and the design cell it was drawn for.

    Attributes
    ----------
    spec : SceneSpec
    resolution : a ``FIELD_SHAPES`` name.
    tilt_band : a ``TILT_BANDS`` name; None for a negative.
    target : a ``FIELD_TARGETS`` entry, or "none" for a negative.
    background : a ``BACKGROUNDS`` entry.
    """

    spec: SceneSpec
    resolution: str
    tilt_band: str | None
    target: str
    background: str

    def groups(self) -> dict[str, str]:
        """The case's value on each reporting dimension (a negative has no tilt band)."""
        groups = {"resolution": self.resolution, "target": self.target, "background": self.background}
        if self.tilt_band is not None:
            groups["tilt_band"] = self.tilt_band
        return groups


def _field_sea_state(rng: np.random.Generator, shape: tuple[int, int]) -> dict:
    """Mild optics and water, with every size scaled to the frame (a wider frame of the
    same view: blur, grain, specks and drift in proportion to cols / 640)."""
    k = shape[1] / 640
    p: dict = dict(noise_sigma=rng.uniform(1.5, 4.0), noise_grain_px=k * rng.uniform(0.0, 0.6),
                   blur_px=k * rng.uniform(0.3, 1.4), brightness=rng.uniform(95.0, 165.0),
                   gradient=rng.uniform(0.0, 12.0), gradient_angle_deg=rng.uniform(-180.0, 180.0))
    if rng.random() < 0.6:
        p.update(gradient=rng.uniform(12.0, 35.0))
    _water_effects(rng, k, p)
    return p


def _background_params(rng: np.random.Generator, shape: tuple[int, int], background: str) -> dict:
    """The background's own knobs (sizes scaled to the frame)."""
    k = shape[1] / 640
    if background == "water":
        return {}
    if background == "seafloor":
        return dict(seafloor=True, seafloor_top=rng.uniform(0.0, 0.6) if rng.random() < 0.6 else 0.0)
    if background == "ripples":
        return dict(ripples=rng.uniform(5.0, 16.0), ripple_period_px=k * rng.uniform(12.0, 60.0),
                    ripple_angle_deg=rng.uniform(-90.0, 90.0))
    if background == "patchy":
        return dict(patches=rng.uniform(8.0, 25.0), patch_size_px=k * rng.uniform(60.0, 250.0))
    raise ValueError(f"background must be one of {BACKGROUNDS}, not {background!r}")


def _band_angle(rng: np.random.Generator, band: str) -> float:
    """An angle from vertical drawn uniformly in the band, in (-90, 90] degrees."""
    half = TILT_BANDS[band]
    angle = rng.uniform(-half, half)
    return 90.0 if angle <= -90.0 else float(angle)


def field_spec(rng: np.random.Generator, shape: tuple[int, int], tilt_band: str | None,
               target: str, background: str) -> SceneSpec:
    """Draw one scene of the field set.

    Parameters
    ----------
    rng : the generator drawn from (the spec's own seeds come from it as well).
    shape : (rows, cols) of the frame; every size scales with cols / 640.
    tilt_band : a ``TILT_BANDS`` name (ignored for ``target="none"``).
    target : a ``FIELD_TARGETS`` entry, or "none" for a negative.
    background : a ``BACKGROUNDS`` entry.

    Returns
    -------
    A :class:`SceneSpec` placed by ``cross_track_px`` (any angle), whose target (if any)
    a human can clearly see: it stands out by at least ``max(15, 4 noise sigmas)`` and
    by 1.5 times the ripples' height.
    """
    rows, cols = shape
    k = cols / 640
    p = dict(shape=shape, target=target, seed=int(rng.integers(2 ** 31)),
             lighting="spotlight" if rng.random() < 0.2 else "natural")
    p.update(_field_sea_state(rng, shape))
    p.update(_background_params(rng, shape, background))
    if target == "none":
        if background in ("water", "seafloor"):     # ripples and patchy floors come alone
            p.update(dark_patches=int(rng.integers(1, 4)) if rng.random() < 0.6 else 0,
                     fish=int(rng.integers(1, 5)) if rng.random() < 0.4 else p.get("fish", 0))
        if p["lighting"] == "spotlight":
            p.update(brightness=rng.uniform(80.0, 125.0),
                     spot_center=(rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.7)),
                     spot_size=rng.uniform(0.28, 0.48))
        return SceneSpec(**p)
    if target not in FIELD_TARGETS:
        raise ValueError(f"target must be one of {FIELD_TARGETS} or 'none', not {target!r}")
    angle = _band_angle(rng, tilt_band)
    a = math.radians(angle)
    half_across = (cols * abs(math.cos(a)) + rows * abs(math.sin(a))) / 2   # frame's half extent along n
    low, high = WIDTH_FRACTIONS[target]
    p.update(angle_deg=angle, cross_track_px=rng.uniform(-0.55, 0.55) * half_across,
             width_px=cols * math.exp(rng.uniform(math.log(low), math.log(high))),
             contrast=max(rng.uniform(25.0, 65.0), 1.5 * p.get("ripples", 0.0)))
    if rng.random() < 0.4:
        p["taper"] = rng.uniform(0.2, 0.7)
    if rng.random() < 0.25:
        p["sag_px"] = k * rng.uniform(-3.0, 3.0)
    if rng.random() < 0.1:
        p["gaps"] = _gaps(rng)
    if target == "pipe":
        p.update(pipe_shading=rng.uniform(0.25, 0.6), pipe_lit_side=int(rng.choice([-1, 1])),
                 pipe_growth=rng.uniform(0.05, 0.35) if rng.random() < 0.7 else 0.0,
                 pipe_specular=rng.uniform(15.0, 45.0) if rng.random() < 0.7 else 0.0)
    if p["lighting"] == "spotlight":
        centre_r, centre_c = rows / 2 - p["cross_track_px"] * math.sin(a), cols / 2 + p["cross_track_px"] * math.cos(a)
        p.update(brightness=rng.uniform(80.0, 125.0), spot_size=rng.uniform(0.28, 0.48),
                 spot_center=(float(np.clip(centre_r / rows + rng.uniform(-0.1, 0.1), 0.2, 0.8)),
                              float(np.clip(centre_c / cols + rng.uniform(-0.12, 0.12), 0.2, 0.8))))
    return _make_visible(SceneSpec(**p))


def _field_cell(i: int, resolutions: Sequence[str]) -> tuple[str, str, str, str]:
    """The (resolution, tilt band, target, background) of case ``i``.

    (resolution, tilt band) cycles with period ``len(resolutions) * 3`` and (target,
    background) with period 16, so that any run of cases is balanced on each pair; with
    3 resolutions the periods are coprime and every 144 cases hold every cell once.
    """
    bands = tuple(TILT_BANDS)
    n_res, n_targets = len(resolutions), len(FIELD_TARGETS)
    return (resolutions[i % n_res], bands[(i // n_res) % len(bands)],
            FIELD_TARGETS[i % n_targets], BACKGROUNDS[(i // n_targets) % len(BACKGROUNDS)])


def field_cases(n: int, split: str, resolutions: Sequence[str] = DEFAULT_FIELD_RESOLUTIONS) -> list[FieldCase]:
    """The field set's positives: ``n`` cases cycling through every design cell.

    Case ``i`` is drawn from ``default_rng([FIELD_STREAM, SEED_SPLITS[split], i])`` for
    the cell :func:`_field_cell` gives it, so a longer set extends a shorter one, every
    run of cases is balanced on each dimension, and the splits share no draw.

    Parameters
    ----------
    n : int
        Number of cases.
    split : "tuning" or "report"
    resolutions : names of ``FIELD_SHAPES``.

    Returns
    -------
    list of FieldCase
    """
    salt = _split_salt(split)
    cases = []
    for i in range(n):
        res, band, target, bg = _field_cell(i, resolutions)
        spec = field_spec(np.random.default_rng([FIELD_STREAM, salt, i]), FIELD_SHAPES[res], band, target, bg)
        cases.append(FieldCase(spec, res, band, target, bg))
    return cases


def field_negative_cases(n: int, split: str,
                         resolutions: Sequence[str] = DEFAULT_FIELD_RESOLUTIONS) -> list[FieldCase]:
    """The field set's negatives: ``n`` target-free cases, resolution and background
    each cycling (every 12 cases hold each pair once with 3 resolutions); ripples and patchy floors alone, open water and seafloor with dark
    patches and fish. Case ``i`` is drawn from
    ``default_rng([FIELD_STREAM, SEED_SPLITS[split], NEGATIVES_STREAM, i])``.

    Parameters and return as :func:`field_cases`.
    """
    salt = _split_salt(split)
    cases = []
    for i in range(n):
        res, bg = resolutions[i % len(resolutions)], BACKGROUNDS[i % len(BACKGROUNDS)]
        rng = np.random.default_rng([FIELD_STREAM, salt, NEGATIVES_STREAM, i])
        cases.append(FieldCase(field_spec(rng, FIELD_SHAPES[res], None, "none", bg), res, None, "none", bg))
    return cases


def _split_salt(split: str) -> int:
    if split not in SEED_SPLITS:
        raise ValueError(f"split must be one of {tuple(SEED_SPLITS)}, not {split!r}")
    return SEED_SPLITS[split]
