"""Slope/intercept Hough transform with swapped axes, after the paper.

Rows run down and columns across, so a near-vertical line is ``c = m * r + b``
with a finite slope ``m``. Each feature point ``(r, c)`` votes, for every slope
of the table, in the intercept bin of ``b = c - m * r``. The products ``m * r``
come from a look-up table built once per parameters and frame height, as the
paper did to avoid floating-point work per vote.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit


#: Fixed-point fraction bits of the look-up table; 2**16 keeps frames up to 32k px wide in int32.
FIXED_BITS = 16
FIXED_ONE = 1 << FIXED_BITS


@dataclass(frozen=True, eq=False)
class HoughTables:
    """Look-up tables and accumulator geometry for one frame shape.

    Attributes
    ----------
    slopes_deg : (n_slopes,) float64 array
        Line angle from vertical of each accumulator row, degrees.
    slopes : (n_slopes,) float64 array
        ``tan(slopes_deg)``, column px per row px.
    row_bins : (ceil(rows / row_step), n_slopes) int32 array
        The paper's slope look-up table, in fixed point, for the processed rows
        ``r = i * row_step`` only: ``row_bins[i, s] = (slopes[s] * r +
        intercept_min_px) / intercept_bin_px * 2**FIXED_BITS``. A point ``(r, c)``
        votes at slope ``s`` in bin ``(fixed(c) - row_bins[r / row_step, s]) >>
        FIXED_BITS`` with ``fixed(c) = c / intercept_bin_px * 2**FIXED_BITS``:
        integer work only. Row-major so one point's slopes are adjacent in memory,
        and compact so that skipped rows take no cache lines.
    row_step : int
        Only rows ``0, row_step, 2*row_step, ...`` may hold points.
    intercept_min_px : float
        Intercept at the lower edge of bin 0, px.
    intercept_bin_px : int
        Width of one intercept bin, px.
    intercepts_px : (n_intercepts,) float64 array
        Centre of each intercept bin, px.
    """

    slopes_deg: np.ndarray
    slopes: np.ndarray
    row_bins: np.ndarray
    row_step: int
    intercept_min_px: float
    intercept_bin_px: int
    intercepts_px: np.ndarray

    @property
    def fixed_scale(self) -> float:
        """Multiplier from a column in px to fixed-point bins."""
        return FIXED_ONE / self.intercept_bin_px

    @property
    def row_scale(self) -> float:
        """Multiplier from a point's row in px to its row of ``row_bins``."""
        return 1.0 / self.row_step

    @property
    def shape(self) -> tuple[int, int]:
        """Accumulator shape ``(n_slopes, n_intercepts)``."""
        return len(self.slopes), len(self.intercepts_px)


#: Largest accumulator, n_slopes x n_intercepts cells (64 MiB of int32; a Detector keeps three).
#: Legal params can ask for far more: 89 deg in 0.05 deg steps with 1 px bins is 3 GB at 640x480.
MAX_ACCUMULATOR_CELLS = 2**24


def _reach_px(rows: int, slopes: np.ndarray) -> float:
    """Largest ``|m * r|`` over the frame: how far intercepts reach beyond the columns, px."""
    return float(np.abs(slopes).max()) * (rows - 1)


def accumulator_cells(rows: int, cols: int, angles_deg: tuple[float, ...],
                      intercept_bin_px: int) -> int:
    """Cells (n_slopes x n_intercepts) of the accumulator ``build_tables`` makes.

    Parameters
    ----------
    rows, cols : int
        Frame shape, px.
    angles_deg : tuple of float
        Slope axis, degrees from vertical (``DetectorParams.angles_deg``).
    intercept_bin_px : int
        Width of one intercept bin, px.

    Returns
    -------
    int
        The count to compare with ``MAX_ACCUMULATOR_CELLS`` before anything is allocated.
    """
    slopes = np.tan(np.radians(np.asarray(angles_deg, dtype=np.float64)))
    n_intercepts = int(math.floor((cols - 1 + 2 * _reach_px(rows, slopes)) / intercept_bin_px)) + 1
    return len(slopes) * n_intercepts


def build_tables(rows: int, cols: int, angles_deg: tuple[float, ...],
                 intercept_bin_px: int, row_step: int = 1) -> HoughTables:
    """Tables covering every line through a ``rows`` x ``cols`` frame at ``angles_deg``.

    The look-up table holds the rows ``0, row_step, 2*row_step, ...`` only.

    The intercept range is that of ``c - m * r`` over the frame's corners, so
    every point's vote lands inside the accumulator.
    """
    cells = accumulator_cells(rows, cols, angles_deg, intercept_bin_px)
    slopes_deg = np.asarray(angles_deg, dtype=np.float64)
    slopes = np.tan(np.radians(slopes_deg))
    n_intercepts = cells // len(slopes)
    if cells > MAX_ACCUMULATOR_CELLS:
        raise ValueError(
            f"the Hough accumulator for a {rows}x{cols} frame would have {len(slopes)} slopes x "
            f"{n_intercepts} intercept bins, over the {MAX_ACCUMULATOR_CELLS} cell limit: raise "
            "angle_step_deg or intercept_bin_px, lower angle_max_deg, or use a smaller frame")
    intercept_min = -_reach_px(rows, slopes)
    row_bins = np.rint((np.arange(0, rows, row_step)[:, None] * slopes[None, :] + intercept_min)
                       * (FIXED_ONE / intercept_bin_px)).astype(np.int32)
    intercepts = intercept_min + (np.arange(n_intercepts) + 0.5) * intercept_bin_px
    return HoughTables(slopes_deg, slopes, row_bins, row_step, intercept_min,
                       intercept_bin_px, intercepts)


@njit(cache=True, nogil=True, inline="always")
def _lut_row(points, k, row_bins, row_scale):
    # A point's row is an exact multiple of the row step: 1 / row_step times it, rounded.
    return row_bins[int(points[k, 0] * row_scale + 0.5)]


@njit(cache=True, nogil=True, inline="always")
def _bin(points, k, row_bins, row_scale, fixed_scale, s):
    return ((np.int64(points[k, 1] * fixed_scale) - _lut_row(points, k, row_bins, row_scale)[s])
            >> FIXED_BITS)


@njit(cache=True, nogil=True)
def _add_votes(points, n_points, mask, selected, row_bins, row_scale, fixed_scale, accumulator,
               weight):
    """Add ``weight`` for each point, or only for those with ``mask[k] == selected``."""
    n_slopes, n_bins = accumulator.shape
    for k in range(n_points):
        if mask is not None and mask[k] != selected:
            continue
        column = np.int64(points[k, 1] * fixed_scale)
        lut = _lut_row(points, k, row_bins, row_scale)
        for s in range(n_slopes):
            b = (column - lut[s]) >> FIXED_BITS
            if 0 <= b < n_bins:
                accumulator[s, b] += weight


@njit(cache=True, nogil=True)
def _window_sums_max(row, window, sums):
    """Largest sum of ``window`` adjacent entries of ``row`` (0 if it has fewer).

    ``sums`` is scratch as long as ``row``. Adding shifted copies of the row, instead
    of keeping a running total, leaves no carried dependency: each pass compiles to SIMD.
    """
    n = row.shape[0] - window + 1
    if n <= 0:
        return 0
    for b in range(n):
        sums[b] = row[b]
    for j in range(1, window):
        shifted = row[j:j + n]  # a slice: indices provably non-negative, so SIMD
        for b in range(n):
            sums[b] += shifted[b]
    best = 0
    for b in range(n):
        best = max(best, sums[b])
    return best


@njit(cache=True, nogil=True)
def _window_peak(accumulator, window):
    n_slopes, n_bins = accumulator.shape
    centre = n_slopes // 2
    best, best_s = -1, centre
    # One row, not proportional to the accumulator; int32 whatever the accumulator's dtype.
    sums = np.empty(n_bins, np.int32)
    # A row's window sums are at most window x its largest cell. Rows whose bound is
    # below what the row with the largest cell reaches cannot hold the peak and are
    # skipped: a line's few rows are summed instead of all of them. The visiting order,
    # and with it the tie rule, is unchanged.
    row_max = np.empty(n_slopes, np.int32)
    top = 0
    for s in range(n_slopes):
        row = accumulator[s]
        largest = np.int32(0)
        for b in range(n_bins):
            largest = max(largest, np.int32(row[b]))
        row_max[s] = largest
        if largest > row_max[top]:
            top = s
    reached = _window_sums_max(accumulator[top], window, sums)
    # Slopes are visited from vertical outwards, so a tie goes to the one nearest vertical.
    for k in range(n_slopes):
        s = centre + (k + 1) // 2 if k % 2 else centre - k // 2
        if window * row_max[s] < reached:
            continue
        votes = _window_sums_max(accumulator[s], window, sums)
        if votes > best:
            best, best_s = votes, s
    # Only the winning slope needs the position of its best window.
    row = accumulator[best_s]
    total = 0
    for b in range(n_bins):
        total += row[b]
        if b >= window:
            total -= row[b - window]
        if total == best:
            return best, best_s, max(b - window + 1, 0)
    return best, best_s, 0


@njit(cache=True, nogil=True)
def _voters(points, n_points, row_bins, row_scale, fixed_scale, slope_index, first_bin, window,
            mask):
    count = 0
    for k in range(n_points):
        b = _bin(points, k, row_bins, row_scale, fixed_scale, slope_index)
        inside = first_bin <= b < first_bin + window
        mask[k] = inside
        count += inside
    return count


@njit(cache=True, nogil=True)
def runner_up(points, n_points, mask, votes, row_bins, row_scale, fixed_scale, accumulator,
              scratch, window):
    """Peak votes (``window`` bins summed) of the points not flagged in ``mask``.

    ``accumulator`` holds every point's votes and is left as it was; ``scratch`` is all
    zero and left all zero; ``votes`` is the number of flagged points.
    """
    # Either vote the other points into the scratch accumulator and take them out again,
    # which leaves it zero for the next frame without clearing it (it is usually out of
    # the cache), or take the line's votes out of the accumulator and put them back:
    # whichever moves fewer votes.
    if n_points - votes < votes:
        _add_votes(points, n_points, mask, False, row_bins, row_scale, fixed_scale, scratch, 1)
        best = _window_peak(scratch, window)[0]
        _add_votes(points, n_points, mask, False, row_bins, row_scale, fixed_scale, scratch, -1)
        return best
    _add_votes(points, n_points, mask, True, row_bins, row_scale, fixed_scale, accumulator, -1)
    best = _window_peak(accumulator, window)[0]
    _add_votes(points, n_points, mask, True, row_bins, row_scale, fixed_scale, accumulator, 1)
    return best


@njit(cache=True, nogil=True, inline="always")
def voter_tolerance_px(window_bins, intercept_bin_px):
    """How far from a refined line (px, along the row) a point still votes for it: half
    the peak window."""
    return window_bins * intercept_bin_px / 2


@njit(cache=True, nogil=True)
def _refine(points, n_points, mask, slope, intercept, tolerance, iterations):
    for _ in range(iterations):
        count = 0
        sum_r = 0.0
        sum_c = 0.0
        for k in range(n_points):
            if mask[k]:
                count += 1
                sum_r += points[k, 0]
                sum_c += points[k, 1]
        if count < 2:
            break
        mean_r = sum_r / count
        mean_c = sum_c / count
        srr = 0.0
        src = 0.0
        for k in range(n_points):
            if mask[k]:
                dr = points[k, 0] - mean_r
                srr += dr * dr
                src += dr * (points[k, 1] - mean_c)
        if srr <= 1e-9:
            break  # all voters on one row: no slope to fit
        fit_slope = src / srr
        fit_intercept = mean_c - fit_slope * mean_r
        near = 0
        for k in range(n_points):
            if abs(points[k, 1] - (fit_slope * points[k, 0] + fit_intercept)) <= tolerance:
                near += 1
        if near < 2:
            break
        for k in range(n_points):
            mask[k] = abs(points[k, 1] - (fit_slope * points[k, 0] + fit_intercept)) <= tolerance
        slope = fit_slope
        intercept = fit_intercept
    count = 0
    for k in range(n_points):
        count += mask[k]
    return slope, intercept, count


class Link(NamedTuple):
    """The line that the accumulator's peak stands for.

    Attributes
    ----------
    peak_votes : int
        Votes in the peak's window of the accumulator.
    slope_index, first_bin : int
        The peak's accumulator row and first intercept bin.
    votes : int
        Points on the line: the peak's voters, or the refined inliers.
    slope, intercept_px : float
        The line ``c = slope * r + intercept_px``: the peak's cell centre, or the fit.
    runner_up : int
        Votes of the best line among the points that are *not* on this line: the
        line's votes are taken out of the accumulator, its peak read, and the votes
        put back (or, when fewer, the other points are voted alone into the scratch).
        Unlike a suppressed neighbourhood, this cannot count the line twice.
    ends_px : ((r0, c0), (r1, c1))
        The first and last point on the line in scan order (its visible ends), px;
        meaningless when fewer than two points are on it.
    """

    peak_votes: int
    slope_index: int
    first_bin: int
    votes: int
    slope: float
    intercept_px: float
    runner_up: int
    ends_px: tuple[tuple[float, float], tuple[float, float]]


@njit(cache=True, nogil=True)
def link(points, n_points, row_bins, row_scale, fixed_scale, slopes, intercept_min_px,
         intercept_bin_px, accumulator, scratch, window_bins, refine_iterations, mask):
    """Vote, take the peak, flag its voters, refine, and measure the runner-up.

    Parameters
    ----------
    points : (capacity, 2) float32 array
        ``(row, col)`` feature points in scan order; the first ``n_points`` are used.
        Rows are multiples of the tables' row step.
    row_bins, row_scale, fixed_scale, slopes, intercept_min_px, intercept_bin_px
        The ``HoughTables`` fields and properties of the same names (the bin width
        as a float).
    accumulator : (n_slopes, n_intercepts) int16 or int32 array
        Zeroed and filled with the votes. int16 only when no cell can get more than
        32767 votes.
    scratch : (n_slopes, n_intercepts) array of the accumulator's dtype
        Work space for the runner-up: all zero, and left all zero.
    window_bins : int
        Adjacent intercept bins summed when picking the peak (1 = the paper's cell).
    refine_iterations : int
        Least-squares refinements: each fits ``c = slope * r + intercept`` to the
        flagged points, then flags every point within half the peak window of the
        fit. An iteration that would leave fewer than two points stops. 0 = none.
    mask : (capacity,) bool array
        Receives the voters (or the refined inliers) in its first ``n_points`` entries.

    Returns
    -------
    Link
    """
    accumulator[:, :] = 0
    _add_votes(points, n_points, None, True, row_bins, row_scale, fixed_scale, accumulator, 1)
    peak_votes, s, b = _window_peak(accumulator, window_bins)
    votes = _voters(points, n_points, row_bins, row_scale, fixed_scale, s, b, window_bins, mask)
    slope = slopes[s]
    intercept = intercept_min_px + (b + window_bins / 2) * intercept_bin_px
    if refine_iterations > 0 and votes >= 2:
        tolerance_px = voter_tolerance_px(window_bins, intercept_bin_px)
        slope, intercept, votes = _refine(points, n_points, mask, slope, intercept, tolerance_px,
                                          refine_iterations)
    second = 0
    first = 0
    last = 0
    if votes >= 2:
        second = runner_up(points, n_points, mask, votes, row_bins, row_scale, fixed_scale,
                           accumulator, scratch, window_bins)
        first = -1
        for k in range(n_points):
            if mask[k]:
                if first < 0:
                    first = k
                last = k
    ends = ((np.float64(points[first, 0]), np.float64(points[first, 1])),
            (np.float64(points[last, 0]), np.float64(points[last, 1])))
    return Link(peak_votes, s, b, votes, slope, intercept, second, ends)
