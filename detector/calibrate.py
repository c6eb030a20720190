"""Click to calibrate: detector params proposed from the target under one image position.

The operator clicks the target in a frame. :func:`propose` measures what lies there and
proposes the params that find it: the polarity (dark, bright, or auto for a target that is
half lit and half shadowed, like a pipe), the width limits, the least contrast and the
angle band.

How. Around the click, the frame is resampled in strips rotated to every candidate
direction (``cv2.remap``) and averaged along the strip, which gives the gray profile across
that direction. Along the target's own direction the average keeps the target's edges
sharp; at any other direction it smears them, so the direction whose profile has the most
edge energy near the click is the target's. Its profile gives the background level (the
median across the strip, which the target covers less than half of), the target's side and
contrast, and its width across its axis at two levels: above the noise (outer) and above
half the target's contrast (inner). The strip is measured in three parts along its length
too, so a target that narrows with range (perspective) widens the limits.

Widths become run lengths along the detector's scan lines (rows for lines within 45 deg of
vertical, columns beyond), then px of the processing frame (``processing_width_px``), the
units every px-valued param is in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .linespace import angle_difference_deg
from .params import DetectorParams

#: The measurement runs on the frame scaled to at most this width (or the processing
#: frame, when that is finer): enough for a target of 0.8 % of the width, and fast.
MEASURE_WIDTH_PX = 640
#: Smallest frame side that can be calibrated on, px.
MIN_FRAME_PX = 16
#: Strip half width across the target, as a share of the measured frame's width: a pipe
#: of 12 % of the width leaves background on both sides.
HALF_ACROSS_SHARE = 0.25
#: Strip half length along the target, as a share of the frame's shorter side.
HALF_ALONG_SHARE = 0.2
#: Coarse direction step, then the fine search around the best coarse direction, deg.
COARSE_STEP_DEG = 3.0
FINE_STEP_DEG = 0.5
#: A strip column needs this share of its samples inside the frame to count.
MIN_VALID_SHARE = 0.3
#: The target may be this far from the click (share of the measured width, at least 3 px).
SNAP_SHARE = 0.03
#: Least contrast of a target, gray levels, and in multiples of the background's ripple.
MIN_CONTRAST_GRAY = 4.0
MIN_CONTRAST_SIGMAS = 4.0
#: The opposite-side half of a mixed target needs this share of the first half's contrast
#: and this share of its width.
MIXED_CONTRAST_SHARE = 0.35
MIXED_WIDTH_SHARE = 0.25
#: Margins: the longest run kept over the widest outer run seen, the shortest over the
#: narrowest inner one, and the share of the contrast a target pixel must exceed.
WIDTH_MAX_MARGIN = 1.4
WIDTH_MIN_MARGIN = 0.5
CONTRAST_SHARE = 0.45
#: The angle band: the measured angle plus this margin (the target sways and turns);
#: a band reaching past ``ANY_ORIENTATION_FROM_DEG`` becomes any orientation.
ANGLE_MARGIN_DEG = 15.0
ANY_ORIENTATION_FROM_DEG = 70.0
#: The running background spans this many times the longest run.
BACKGROUND_WINDOW_FACTOR = 3


@dataclass(frozen=True)
class Calibration:
    """What :func:`propose` measured under the click, and the params it proposes.

    Attributes
    ----------
    changes : dict
        ``DetectorParams`` fields to change, with their proposed values (only fields that
        differ from the base params); ``base.replace(**changes)`` is the proposal.
    params : DetectorParams
        The base params with ``changes`` applied.
    polarity : {"dark", "bright", "auto"}
        The target's side of the background; auto for a target darker on one side of its
        axis and brighter on the other.
    angle_deg : float
        Local direction of the target through the click, degrees from vertical in
        (-90, 90], positive when the lower end lies further right.
    centre_px : (float, float)
        ``(row, col)``, input px: the target's centre across its axis nearest the click.
    width_input_px, width_processing_px : (float, float)
        Narrowest inner and widest outer width across the target's axis, in input px and
        in processing px.
    run_processing_px : (float, float)
        The same as run lengths along the scan lines the detector uses, processing px.
    contrast_gray : float
        Typical difference between the target and the background, gray levels (the
        weaker half of a mixed target).
    background_gray : float
        Background level beside the target, gray levels.
    noise_gray : float
        Pixel noise sigma near the click, gray levels.
    processing_scale : float
        Processing px per input px.
    explanation : str
        A few sentences on what was measured and why each change is proposed.
    """

    changes: dict[str, Any]
    params: DetectorParams
    polarity: str
    angle_deg: float
    centre_px: tuple[float, float]
    width_input_px: tuple[float, float]
    width_processing_px: tuple[float, float]
    run_processing_px: tuple[float, float]
    contrast_gray: float
    background_gray: float
    noise_gray: float
    processing_scale: float
    explanation: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: every attribute, the params as their dict."""
        return {"changes": dict(self.changes), "params": self.params.to_dict(), "polarity": self.polarity,
                "angle_deg": self.angle_deg, "centre_px": list(self.centre_px),
                "width_input_px": list(self.width_input_px),
                "width_processing_px": list(self.width_processing_px),
                "run_processing_px": list(self.run_processing_px), "contrast_gray": self.contrast_gray,
                "background_gray": self.background_gray, "noise_gray": self.noise_gray,
                "processing_scale": self.processing_scale, "explanation": self.explanation}


def processing_scale(params: DetectorParams, cols: int) -> float:
    """Processing px per input px for a frame ``cols`` wide: frames wider than
    ``params.processing_width_px`` are downscaled to it, narrower ones run at native size."""
    width = params.processing_width_px
    return 1.0 if width is None or cols <= width else width / cols


@dataclass(frozen=True)
class _Run:
    """One side of the target in a profile: strip columns ``[start, stop)``."""

    sign: int          # +1 brighter than the background, -1 darker
    start: int
    stop: int
    contrast: float    # median |deviation| over the run, gray levels
    inner_px: float    # columns at or above half the contrast, measured px


def _strip_maps(centre_cr: tuple[float, float], angle_deg: float, half_across: int,
                half_along: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample positions of a strip through ``centre_cr`` along ``angle_deg``.

    Returns
    -------
    map_c, map_r : np.ndarray
        ``(2 * half_along + 1, 2 * half_across + 1)`` float32, column and row of each
        sample: row ``v`` of the strip steps along the direction, column ``u`` across it
        along n = (cos a, -sin a) in (col, row).
    """
    a = math.radians(angle_deg)
    u = np.arange(-half_across, half_across + 1, dtype=np.float32)
    v = np.arange(-half_along, half_along + 1, dtype=np.float32)[:, None]
    map_c = centre_cr[0] + u * math.cos(a) + v * math.sin(a)
    map_r = centre_cr[1] - u * math.sin(a) + v * math.cos(a)
    return map_c.astype(np.float32), map_r.astype(np.float32)


def _strip(frame: np.ndarray, centre_cr: tuple[float, float], angle_deg: float, half_across: int,
           half_along: int) -> np.ndarray:
    """``frame`` resampled along ``angle_deg`` (see :func:`_strip_maps`); samples outside the
    frame are NaN. Returns ``(2 * half_along + 1, 2 * half_across + 1)`` float32."""
    map_c, map_r = _strip_maps(centre_cr, angle_deg, half_across, half_along)
    return cv2.remap(frame, map_c, map_r, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float("nan"))


def _profile(strip: np.ndarray) -> np.ndarray:
    """Mean across the strip's length per column, NaN where too few samples lie inside.
    ``strip`` ``(n_along, n_across)`` float32 -> ``(n_across,)`` float64."""
    valid = np.isfinite(strip)
    counts = valid.sum(axis=0)
    sums = np.where(valid, strip, 0.0).sum(axis=0, dtype=np.float64)
    profile = np.full(strip.shape[1], np.nan)
    enough = counts >= max(2, MIN_VALID_SHARE * strip.shape[0])
    profile[enough] = sums[enough] / counts[enough]
    return profile


def _edge_energy(profile: np.ndarray, weights: np.ndarray) -> float:
    """Weighted squared gradient of a profile, NaN-free pairs only."""
    gradient = np.diff(profile)
    ok = np.isfinite(gradient)
    return float(np.sum(weights[ok] * gradient[ok] ** 2))


def _direction(frame: np.ndarray, centre_cr: tuple[float, float], half_across: int, half_along: int) -> float:
    """The direction (deg from vertical, in [-90, 90)) whose strip profile has the most
    edge energy near the click."""
    u = np.arange(-half_across, half_across) + 0.5
    weights = np.exp(-0.5 * (u / (0.5 * half_across)) ** 2)  # the target is near the click

    def score(angle: float) -> float:
        return _edge_energy(_profile(_strip(frame, centre_cr, angle, half_across, half_along)), weights)

    coarse = np.arange(-90.0, 90.0, COARSE_STEP_DEG)
    best = float(coarse[int(np.argmax([score(a) for a in coarse]))])
    fine = best + np.arange(-COARSE_STEP_DEG, COARSE_STEP_DEG + 1e-9, FINE_STEP_DEG)
    best = float(fine[int(np.argmax([score(a) for a in fine]))])
    return angle_difference_deg(best, 0.0)


def _run_around(deviation: np.ndarray, seed: int, sign: int, level: float) -> tuple[int, int]:
    """Columns ``[start, stop)`` around ``seed`` where ``sign * deviation`` stays above ``level``."""
    above = np.nan_to_num(sign * deviation, nan=-np.inf) > level
    start, stop = seed, seed + 1
    while start > 0 and above[start - 1]:
        start -= 1
    while stop < len(above) and above[stop]:
        stop += 1
    return start, stop


def _measure_run(deviation: np.ndarray, seed: int, sign: int, noise_level: float) -> _Run:
    start, stop = _run_around(deviation, seed, sign, noise_level)
    contrast = float(np.median(sign * deviation[start:stop]))
    inner = np.nan_to_num(sign * deviation[start:stop], nan=0.0) >= 0.5 * contrast
    return _Run(sign, start, stop, contrast, float(inner.sum()))


def _target_runs(deviation: np.ndarray, seed_window: slice, noise_level: float,
                 min_contrast: float) -> list[_Run] | None:
    """The target's run(s) in a profile's deviation from its background: the strongest
    deviation inside ``seed_window``, grown while it stays above ``noise_level``, and the
    adjacent run of the other side when the target is mixed. None when nothing under the
    seed window differs by ``min_contrast``."""
    window = np.nan_to_num(np.abs(deviation[seed_window]), nan=0.0)
    if not window.size or window.max() < min_contrast:
        return None
    seed = seed_window.start + int(np.argmax(window))
    first = _measure_run(deviation, seed, 1 if deviation[seed] > 0 else -1, noise_level)
    runs = [first]
    for side in (-1, 1):
        # The other half of a mixed target begins where this one's deviation has passed
        # through zero; within one width of it, and with nothing of this side in between.
        index = first.start - 1 if side < 0 else first.stop
        for _ in range(first.stop - first.start):
            if not 0 <= index < len(deviation) or not np.isfinite(deviation[index]):
                break
            if first.sign * deviation[index] > noise_level:
                break
            if -first.sign * deviation[index] > noise_level:
                run = _measure_run(deviation, index, -first.sign, noise_level)
                if (run.contrast >= MIXED_CONTRAST_SHARE * first.contrast
                        and run.stop - run.start >= MIXED_WIDTH_SHARE * (first.stop - first.start)):
                    runs.append(run)
                break
            index += side
        if len(runs) == 2:
            break
    return sorted(runs, key=lambda r: r.start)


def _noise_sigma(patch: np.ndarray) -> float:
    """Robust pixel-noise sigma from horizontal neighbour differences (as the detector
    estimates it), gray levels."""
    differences = np.abs(np.diff(patch.astype(np.float32), axis=1)).ravel()
    return float(np.median(differences) / (0.6745 * math.sqrt(2.0))) if differences.size else 0.0


def _scan_factor(angle_deg: float, column_scan: bool) -> float:
    """Run length along the detector's scan lines per unit of perpendicular width, allowing
    the target to turn by ``ANGLE_MARGIN_DEG``: rows see ``1 / cos a``; with the column scan
    (angle band past 45 deg) the steeper of the two scans serves, at most ``sqrt(2)``."""
    worst = min(abs(angle_deg) + ANGLE_MARGIN_DEG, 90.0)
    if column_scan:
        worst = min(worst, 45.0)
    return 1.0 / max(math.cos(math.radians(worst)), 0.1)


def propose(gray: np.ndarray, x_px: float, y_px: float, base_params: DetectorParams) -> Calibration:
    """Measure the target under ``(x_px, y_px)`` and propose params that detect it.

    Parameters
    ----------
    gray : np.ndarray
        ``(rows, cols)`` uint8 frame, input resolution.
    x_px, y_px : float
        Column and row of the click, input px.
    base_params : DetectorParams
        The params in force; the proposal changes only what the measurement decides.

    Returns
    -------
    Calibration

    Raises
    ------
    ValueError
        The frame is not 2-D or too small, the click lies outside it, or nothing under the
        click stands out from its surroundings; the message says which.
    """
    if gray.ndim != 2:
        raise ValueError(f"calibration needs a 2-D gray frame, got shape {gray.shape}")
    rows, cols = gray.shape
    if min(rows, cols) < MIN_FRAME_PX:
        raise ValueError(f"the frame is {cols}x{rows} px; calibration needs at least "
                         f"{MIN_FRAME_PX} px on each side")
    if not (math.isfinite(x_px) and math.isfinite(y_px) and 0 <= x_px < cols and 0 <= y_px < rows):
        raise ValueError(f"the click ({x_px}, {y_px}) lies outside the {cols}x{rows} frame")

    scale = processing_scale(base_params, cols)
    measure = max(scale, min(1.0, MEASURE_WIDTH_PX / cols))
    frame = gray if measure == 1.0 else cv2.resize(gray, (max(1, round(cols * measure)),
                                                          max(1, round(rows * measure))),
                                                   interpolation=cv2.INTER_AREA)
    frame = frame.astype(np.float32)
    m_rows, m_cols = frame.shape
    centre = ((x_px + 0.5) * m_cols / cols - 0.5, (y_px + 0.5) * m_rows / rows - 0.5)
    half_across = max(8, round(HALF_ACROSS_SHARE * m_cols))
    half_along = max(8, round(HALF_ALONG_SHARE * min(m_rows, m_cols)))

    angle = _direction(frame, centre, half_across, half_along)
    strip = _strip(frame, centre, angle, half_across, half_along)
    profile = _profile(strip)
    if np.isfinite(profile).sum() < 8:
        raise ValueError(f"the click ({x_px:.0f}, {y_px:.0f}) is too close to the frame's corner to measure")
    background = float(np.nanmedian(profile))
    deviation = profile - background
    # The background's own ripple across the strip (texture, gradient), robustly.
    ripple = float(1.4826 * np.nanmedian(np.abs(deviation)))
    patch = gray[max(0, int(y_px) - 32):int(y_px) + 33, max(0, int(x_px) - 32):int(x_px) + 33]
    noise = _noise_sigma(patch)
    min_contrast = max(MIN_CONTRAST_GRAY, MIN_CONTRAST_SIGMAS * ripple)
    noise_level = max(0.5 * MIN_CONTRAST_GRAY, 2.0 * ripple)
    snap = max(3, round(SNAP_SHARE * m_cols))
    runs = _target_runs(deviation, slice(max(0, half_across - snap), half_across + snap + 1),
                        noise_level, min_contrast)
    if runs is None:
        nearest = float(np.nanmax(np.abs(deviation[max(0, half_across - snap):half_across + snap + 1]),
                                  initial=0.0))
        raise ValueError(f"no target under the click ({x_px:.0f}, {y_px:.0f}): nothing there differs from its "
                         f"surroundings by {min_contrast:.1f} gray levels (at most {nearest:.1f}); "
                         "click on the cable, rope or pipe itself")

    start, stop = runs[0].start, runs[-1].stop
    outer = [float(stop - start)]
    inner = [min(r.inner_px for r in runs)]
    # The three parts along the strip: a target that narrows with range widens the limits.
    thirds = np.array_split(np.arange(strip.shape[0]), 3)
    centre_col = (start + stop) // 2
    for part in thirds:
        part_dev = _profile(strip[part]) - background
        part_runs = _target_runs(part_dev, slice(max(0, centre_col - snap), centre_col + snap + 1),
                                 noise_level, max(min_contrast, 0.5 * min(r.contrast for r in runs)))
        if part_runs is not None and [r.sign for r in part_runs] == [r.sign for r in runs]:
            outer.append(float(part_runs[-1].stop - part_runs[0].start))
            inner.append(min(r.inner_px for r in part_runs))

    polarity = "auto" if len(runs) == 2 else ("bright" if runs[0].sign > 0 else "dark")
    contrast = min(r.contrast for r in runs)
    to_input = cols / m_cols
    width_input = (max(1.0, min(inner)) * to_input, max(outer) * to_input)
    width_processing = (width_input[0] * scale, width_input[1] * scale)
    a = math.radians(angle)
    u_centre = (start + stop - 1) / 2 - half_across
    centre_px = ((centre[1] - u_centre * math.sin(a) + 0.5) * rows / m_rows - 0.5,
                 (centre[0] + u_centre * math.cos(a) + 0.5) * cols / m_cols - 0.5)
    angle_deg = 90.0 if angle == -90.0 else round(angle, 1)

    needed_band = abs(angle_deg) + ANGLE_MARGIN_DEG
    angle_max = base_params.angle_max_deg
    if needed_band > angle_max:
        angle_max = 90.0 if needed_band >= ANY_ORIENTATION_FROM_DEG else float(math.ceil(needed_band))
    factor = _scan_factor(angle_deg, column_scan=angle_max > 45.0)
    # No scan line crosses the target in fewer px than its perpendicular width.
    run_processing = (width_processing[0], width_processing[1] * factor)
    width_max = min(1024, max(3, math.ceil(WIDTH_MAX_MARGIN * run_processing[1] + 2)))
    width_min = min(width_max, max(2, math.floor(WIDTH_MIN_MARGIN * run_processing[0])))
    window = max(base_params.background_window_px, BACKGROUND_WINDOW_FACTOR * width_max + 1) | 1
    contrast_min = round(max(1.0, CONTRAST_SHARE * contrast - base_params.contrast_noise_k * noise * scale), 1)
    proposal = {"polarity": polarity, "width_min_px": width_min, "width_max_px": width_max,
                "background_window_px": min(window, 4095), "contrast_min_gray": contrast_min,
                "angle_max_deg": angle_max, "threshold_mode": "background"}
    changes = {k: v for k, v in proposal.items() if getattr(base_params, k) != v}
    params = base_params.replace(**changes)

    sides = {"dark": "darker than", "bright": "brighter than",
             "auto": "darker on one side and brighter on the other than"}[polarity]
    explanation = (
        f"The target at ({centre_px[1]:.0f}, {centre_px[0]:.0f}) runs at {angle_deg:+.1f} deg from vertical and is "
        f"{sides} the background ({background:.0f}) by {contrast:.0f} gray levels (noise {noise:.1f}). "
        f"It is {width_input[0]:.0f} to {width_input[1]:.0f} px wide in the input frame, "
        f"{width_processing[0]:.0f} to {width_processing[1]:.0f} px in the processing frame "
        f"(x{scale:.3g}); runs along the scan lines up to {run_processing[1]:.0f} px. "
        f"Proposed: polarity {polarity}, runs of {width_min} to {width_max} px, background window "
        f"{params.background_window_px} px, contrast at least {contrast_min} gray levels, "
        f"angles within +-{angle_max:g} deg.")
    return Calibration(changes=changes, params=params, polarity=polarity, angle_deg=angle_deg,
                       centre_px=(round(centre_px[0], 1), round(centre_px[1], 1)),
                       width_input_px=(round(width_input[0], 1), round(width_input[1], 1)),
                       width_processing_px=(round(width_processing[0], 1), round(width_processing[1], 1)),
                       run_processing_px=(round(run_processing[0], 1), round(run_processing[1], 1)),
                       contrast_gray=round(contrast, 1), background_gray=round(background, 1),
                       noise_gray=round(noise, 2), processing_scale=scale, explanation=explanation)
