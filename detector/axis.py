"""The centre line of a wide, half-shaded target (a pipe) from its cross-section.

A pipe lit from one side is a run only on its shadowed half (or, in spotlight, its lit
half): the other half fades smoothly towards the background and may cross it. The run
centres then follow a line about a quarter of the pipe's width off its axis. Both of the
pipe's outlines are still sharp steps, while the fading half is a slow ramp, so the
cross-section tells which side fades and where the pipe's far outline lies.

The line is corrected in chunks along its visible length: each chunk's rows are
sampled across the line and averaged, which lowers the noise by the square root of
the rows, and the chunk's centre is the midpoint of the two outlines. A line through
the chunk centres follows a tapering pipe too. A target whose two run ends are both
sharp (a cable, a rope, a chain, a uniform pipe) is left as it is.

Coordinates are the scanned frame's: rows down, columns across, the line
``c = slope * r + intercept_px``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

#: Chunks along the line, each centred on its own.
CHUNKS = 4
#: A chunk holds at least this many scanned rows.
MIN_CHUNK_ROWS = 3
#: A run narrower than this (median over rows, px) is a thin target: left as it is. (12
#: until the far outline became the steepest step: then a 12.5 px ripple band above a
#: horizon in the issue-2 set's negatives was centred and judged reliable; 14 keeps the
#: tuning seeds' pipes as they were at 12.)
MIN_WIDE_RUN_PX = 14
#: A run end's ramp is the distance between where the cross-section is 75 % and 25 % of
#: the way from the target's extreme to the background. A fading half's ramp is at least
#: this long, px, ...
SOFT_RAMP_MIN_PX = 6.0
#: ... and at least this many times the sharp side's.
SOFT_RAMP_RATIO = 2.5
#: The far outline lies at most this many run widths (between the run's half-depth
#: crossings) beyond the sharp one: the fading half of a cylinder is never much wider
#: than the half that makes the run.
MAX_WIDTH_PER_RUN = 3.5
#: ... and at least this many: a fading half narrower than that is a soft edge of a bar,
#: and would move the line less than the run's own scatter.
MIN_WIDTH_PER_RUN = 1.3
#: Cross-sections reach this many run widths (and 4 px) to each side of the line. Of 3, 4
#: and 5, 3 was best on the first 72 tuning-seed pipes: a farther background window takes in
#: other structure.
REACH_PER_RUN = 3
#: The far outline: the steepest change over 4 px on the fading side, between
#: ``MIN_WIDTH_PER_RUN`` and ``MAX_WIDTH_PER_RUN`` run widths from the sharp outline, of
#: at least this fraction of the target's depth and ``NOISE_K`` noise sigmas. The lit half
#: of a pipe in natural light often ends on a step of a few gray levels only, which the
#: rule before (the outermost sample off the background by 0.15 of the depth, then a step
#: of 0.6 of that there) missed: tuning-seed pipes 0.817 -> 0.856. A step back towards
#: the target's side (a lit half brighter than the background climbing back to it) wins
#: over any step away from it, which is then the fall inside the pipe onto its lit half:
#: tuning-seed pipes 0.856 -> 0.911.
OUTLINE_STEP_FRACTION = 0.09
NOISE_K = 4.0
#: A correction is at most this many degrees of rotation; more is clutter, not a pipe.
MAX_TURN_DEG = 4.0


class CentredLine(NamedTuple):
    """A wide target's corrected line, in the scanned frame.

    Attributes
    ----------
    slope : float
        Column px per row px.
    intercept_px : float
        Column at row 0, px.
    width_px : float
        The target's median width across the scan rows between its outlines, px.
    chunks : int
        Chunks whose two outlines were found and agree.
    """

    slope: float
    intercept_px: float
    width_px: float
    chunks: int


@njit(cache=True, nogil=True)
def _run_width(pixels, level, column, sign, shift):
    """Width of the on-target run through ``column`` (0 when it is off): the kernel's
    test, ``sign * (level - pixel) > shift``, with ``sign`` +1 for dark targets."""
    cols = pixels.shape[0]
    if not 0 <= column < cols or sign * (np.int32(level[column]) - np.int32(pixels[column])) <= shift:
        return 0
    left = column
    while left > 0 and sign * (np.int32(level[left - 1]) - np.int32(pixels[left - 1])) > shift:
        left -= 1
    right = column
    while right < cols - 1 and sign * (np.int32(level[right + 1]) - np.int32(pixels[right + 1])) > shift:
        right += 1
    return right - left + 1


@njit(cache=True, nogil=True)
def median_run_width_px(frame, levels, row_step, per_line_levels, slope, intercept, first_row,
                        last_row, sign, shift):
    """Median width of the on-target runs the line passes through, px.

    Parameters
    ----------
    frame : (rows, cols) uint8 array
        The scanned frame; only rows ``k * row_step`` are read.
    levels : (n_lines, cols) uint8 array
        Each scanned line's reference level (``per_line_levels``), or the threshold in
        row 0 for every line.
    row_step : int
    per_line_levels : bool
    slope, intercept : float
        The line ``c = slope * r + intercept``.
    first_row, last_row : float
        The line's voters span these rows.
    sign : int
        +1 for a dark target, -1 for a bright one.
    shift : int
        A pixel is on target when ``sign * (level - pixel) > shift``.

    Returns
    -------
    float
        0 when fewer than ``MIN_CHUNK_ROWS`` rows are on target.
    """
    k0 = max(0, int(math.ceil(min(first_row, last_row) / row_step)))
    k1 = min(levels.shape[0] - 1, int(math.floor(max(first_row, last_row) / row_step)))
    widths = np.empty(max(0, k1 - k0 + 1), np.int32)
    n = 0
    for k in range(k0, k1 + 1):
        r = k * row_step
        column = int(round(slope * r + intercept))
        width = _run_width(frame[r], levels[k if per_line_levels else 0], column, sign, shift)
        if width > 0:
            widths[n] = width
            n += 1
    if n < MIN_CHUNK_ROWS:
        return 0.0
    return float(np.median(widths[:n]))


@njit(cache=True, nogil=True)
def chunk_profiles(frame, row_step, slope, intercept, first_row, last_row, reach, high_sign):
    """Mean cross-sections of the target along the line, one per chunk.

    Parameters
    ----------
    frame : (rows, cols) uint8 array
        The scanned frame; only rows ``k * row_step`` are read.
    row_step : int
    slope, intercept : float
    first_row, last_row : float
    reach : int
        Samples run from ``-reach`` to ``reach`` px across the line, along the rows.
    high_sign : float
        +1 for a bright target, -1 for a dark one: profiles are ``high_sign * gray``,
        so the target is high.

    Returns
    -------
    profiles : (CHUNKS, 2 * reach + 1) float64 array
        NaN where fewer than half the chunk's rows have a sample inside the frame.
    chunk_rows : (CHUNKS,) float64 array
        Each chunk's middle row; NaN for a chunk of fewer than ``MIN_CHUNK_ROWS`` rows.
    """
    cols = frame.shape[1]
    k0 = max(0, int(math.ceil(min(first_row, last_row) / row_step)))
    k1 = min((frame.shape[0] - 1) // row_step, int(math.floor(max(first_row, last_row) / row_step)))
    n_rows = max(0, k1 - k0 + 1)
    width = 2 * reach + 1
    profiles = np.full((CHUNKS, width), np.nan)
    chunk_rows = np.full(CHUNKS, np.nan)
    sums = np.zeros(width)
    counts = np.zeros(width, np.int32)
    for chunk in range(CHUNKS):
        a = k0 + (n_rows * chunk) // CHUNKS
        b = k0 + (n_rows * (chunk + 1)) // CHUNKS
        if b - a < MIN_CHUNK_ROWS:
            continue
        sums[:] = 0.0
        counts[:] = 0
        for k in range(a, b):
            r = k * row_step
            centre = int(round(slope * r + intercept))
            pixels = frame[r]
            lo = max(0, centre - reach)
            hi = min(cols - 1, centre + reach)
            for c in range(lo, hi + 1):
                sums[c - centre + reach] += pixels[c]
                counts[c - centre + reach] += 1
        for i in range(width):
            if 2 * counts[i] >= b - a:
                profiles[chunk, i] = high_sign * sums[i] / counts[i]
        chunk_rows[chunk] = 0.5 * ((a + b - 1) * row_step)
    return profiles, chunk_rows


@njit(cache=True, nogil=True)
def _crossing(profile, start, step, level):
    """First index from ``start`` in direction ``step`` where ``profile`` falls below
    ``level``, linearly interpolated; NaN if it never does (or meets a NaN)."""
    i = start
    while 0 <= i + step < profile.shape[0]:
        following = profile[i + step]
        if math.isnan(following):
            return np.nan
        if following < level:
            here = profile[i]
            fraction = (here - level) / max(here - following, 1e-9)
            return i + step * fraction
        i += step
    return np.nan


@njit(cache=True, nogil=True)
def chunk_centre(profile, run_width_px):
    """The target's centre in one chunk's cross-section, where one side fades.

    Parameters
    ----------
    profile : (2 * reach + 1,) float64 array
        Mean cross-section, target high (``chunk_profiles``); index ``reach`` is the
        line. NaNs (beyond the frame) may only lie at its ends.
    run_width_px : float
        Median run width (``median_run_width_px``).

    Returns
    -------
    centre_px : float
        Offset of the centre from the line along the rows, px; NaN when the outlines
        are not both found or both run ends are sharp (nothing to correct).
    width_px : float
        Distance between the outlines, px (NaN as ``centre_px``).
    fading_side : int
        +1 when the fading side lies towards higher columns, -1 lower, 0 with NaNs.
    """
    finite = np.nonzero(~np.isnan(profile))[0]
    edge = max(3, int(run_width_px) // 2)
    if finite.size < 6 * edge:
        return np.nan, np.nan, 0
    line = profile.shape[0] // 2 - finite[0]
    profile = profile[finite[0]:finite[-1] + 1]
    size = profile.shape[0]
    if not 2 * edge <= line < size - 2 * edge or np.isnan(profile).any():
        return np.nan, np.nan, 0
    low_background = np.median(profile[:edge])
    high_background = np.median(profile[size - edge:])
    deviations = np.concatenate((profile[:edge] - low_background, profile[size - edge:] - high_background))
    sigma = max(1.4826 * np.median(np.abs(deviations)), 0.25)
    window = int(run_width_px) // 2 + 2
    peak = max(0, line - window)
    for i in range(peak, min(size, line + window + 1)):
        if profile[i] > profile[peak]:
            peak = i
    top = profile[peak]
    ramps = np.empty(2)
    halves = np.empty(2)
    quarters = np.empty(2)
    for side in range(2):
        step = -1 if side == 0 else 1
        background = low_background if side == 0 else high_background
        depth = top - background
        if depth < NOISE_K * sigma:
            return np.nan, np.nan, 0
        three_quarters = _crossing(profile, peak, step, background + 0.75 * depth)
        halves[side] = _crossing(profile, peak, step, background + 0.5 * depth)
        quarters[side] = _crossing(profile, peak, step, background + 0.25 * depth)
        if math.isnan(three_quarters) or math.isnan(quarters[side]):
            return np.nan, np.nan, 0
        ramps[side] = abs(quarters[side] - three_quarters)
    fading = 0 if ramps[0] > ramps[1] else 1
    sharp = 1 - fading
    if ramps[fading] < SOFT_RAMP_MIN_PX or ramps[fading] < SOFT_RAMP_RATIO * max(ramps[sharp], 1.0):
        return np.nan, np.nan, 0
    step = -1 if fading == 0 else 1
    background = low_background if fading == 0 else high_background
    near = halves[sharp]
    run = abs(halves[fading] - near)
    # The far outline: the steepest step on the fading side within the widths a cylinder's
    # fading half can have (see OUTLINE_STEP_FRACTION).
    quarter = int(quarters[fading])
    lo = near + step * MIN_WIDTH_PER_RUN * run
    hi = near + step * (MAX_WIDTH_PER_RUN * run + 2.0)
    first, last = (int(math.ceil(min(lo, hi))), int(math.floor(max(lo, hi))))
    # 2 px short of the background's own window, and beyond the ramp's quarter crossing.
    first = max(first, edge + 2)
    last = min(last, size - edge - 3)
    if step == 1:
        first = max(first, quarter)
    else:
        last = min(last, quarter)
    least_step = max(NOISE_K * sigma, OUTLINE_STEP_FRACTION * (top - background))
    # Outward, the fading half falls towards the background (a step down, target high);
    # a lit half brighter than the background climbs back to it at the outline (a step
    # up). Where there is a step up, the steepest down is the ramp inside the pipe.
    outline, steepest = np.nan, 0.0
    rise_at, rise = np.nan, 0.0
    for i in range(first, last + 1):
        change = step * (profile[i + 2] - profile[i - 2])
        if -change > steepest:
            steepest = -change
            outline = float(i)
        if change > rise:
            rise = change
            rise_at = float(i)
    if rise >= least_step:
        outline, steepest = rise_at, rise
    if math.isnan(outline) or steepest < least_step:
        return np.nan, np.nan, 0
    width = abs(outline - near)
    return 0.5 * (near + outline) - line, width, 1 if fading == 1 else -1


@njit(cache=True, nogil=True)
def chunk_centres(frame, row_step, slope, intercept_px, first_row, last_row, dark, run_width_px,
                  out):
    """Each chunk's centre of a wide target that is a run on one half only.

    Parameters
    ----------
    frame : (rows, cols) uint8 array
        The scanned frame (a pass's frame: rows ``k * row_step`` were scanned).
    row_step : int
    slope, intercept_px : float
        The line from the run centres, ``c = slope * r + intercept_px``.
    first_row, last_row : float
        Rows of its first and last voters.
    dark : bool
        The target is darker than its background.
    run_width_px : float
        Median width of the runs the line passes through (``median_run_width_px``).
    out : (3, CHUNKS) float64 array
        Receives, in its first ``n`` columns, each centred chunk's middle row, its
        centre's offset from the line along the rows (px) and the width between its
        outlines (px), in chunk order.

    Returns
    -------
    n : int
        Chunks whose outlines were found, when at least two are and all agree on the
        fading side; else 0: the target is thin, both its run ends are sharp, or its
        outlines are not found in two chunks that agree.
    """
    if run_width_px < MIN_WIDE_RUN_PX:
        return 0
    reach = int(min(REACH_PER_RUN * run_width_px + 4, frame.shape[1]))
    profiles, chunk_rows = chunk_profiles(frame, row_step, slope, intercept_px, first_row, last_row,
                                          reach, -1.0 if dark else 1.0)
    n = 0
    sides = 0
    for chunk in range(CHUNKS):
        if math.isnan(chunk_rows[chunk]):
            continue
        centre, width, side = chunk_centre(profiles[chunk], run_width_px)
        if side:
            out[0, n] = chunk_rows[chunk]
            out[1, n] = centre
            out[2, n] = width
            n += 1
            sides += side
    if n < 2 or abs(sides) != n:
        return 0
    return n


def fit_centres(slope: float, intercept_px: float, chunks: np.ndarray) -> CentredLine:
    """The centre line through the chunk centres of ``chunk_centres``.

    Parameters
    ----------
    slope, intercept_px : float
        The line from the run centres, ``c = slope * r + intercept_px``.
    chunks : (3, n) float64 array
        ``chunk_centres``' ``out[:, :n]``, ``n >= 2``: rows, centre offsets (px) and widths (px).

    Returns
    -------
    CentredLine
        Turned through the centres where they span two rows or more and the turn is at
        most ``MAX_TURN_DEG``, else moved by their mean offset.
    """
    rows, centres, widths = chunks
    turn = 0.0
    offset = float(np.mean(centres))
    if len(set(rows)) >= 2:
        turn, at_zero = np.polyfit(rows, centres, 1)
        if abs(math.degrees(math.atan(slope + turn) - math.atan(slope))) <= MAX_TURN_DEG:
            offset = float(at_zero)
        else:
            turn = 0.0
    return CentredLine(slope + float(turn), intercept_px + offset, float(np.median(widths)),
                       chunks.shape[1])
