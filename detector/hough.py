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

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class HoughTables:
    """Look-up tables and accumulator geometry for one frame shape.

    Attributes
    ----------
    slopes_deg : (n_slopes,) float64 array
        Line angle from vertical of each accumulator row, degrees.
    slopes : (n_slopes,) float64 array
        ``tan(slopes_deg)``, column px per row px.
    slope_times_row : (n_slopes, rows) float32 array
        ``slopes[s] * r``: the paper's look-up table.
    intercept_min_px : float
        Intercept at the lower edge of bin 0, px.
    intercept_bin_px : int
        Width of one intercept bin, px.
    intercepts_px : (n_intercepts,) float64 array
        Centre of each intercept bin, px.
    """

    slopes_deg: np.ndarray
    slopes: np.ndarray
    slope_times_row: np.ndarray
    intercept_min_px: float
    intercept_bin_px: int
    intercepts_px: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """Accumulator shape ``(n_slopes, n_intercepts)``."""
        return len(self.slopes), len(self.intercepts_px)


def build_tables(rows: int, cols: int, angles_deg: tuple[float, ...],
                 intercept_bin_px: int) -> HoughTables:
    """Tables covering every line through a ``rows`` x ``cols`` frame at ``angles_deg``.

    The intercept range is that of ``c - m * r`` over the frame's corners, so
    every point's vote lands inside the accumulator.
    """
    slopes_deg = np.asarray(angles_deg, dtype=np.float64)
    slopes = np.tan(np.radians(slopes_deg))
    slope_times_row = (slopes[:, None] * np.arange(rows)[None, :]).astype(np.float32)
    reach = float(np.abs(slopes).max()) * (rows - 1)
    intercept_min = -reach
    n_intercepts = int(math.floor((cols - 1 + 2 * reach) / intercept_bin_px)) + 1
    intercepts = intercept_min + (np.arange(n_intercepts) + 0.5) * intercept_bin_px
    return HoughTables(slopes_deg, slopes, slope_times_row, intercept_min,
                       intercept_bin_px, intercepts)


@njit(cache=True, nogil=True)
def _vote(points, n_points, slope_times_row, intercept_min, inv_bin, accumulator):
    accumulator[:, :] = 0
    n_slopes, n_bins = accumulator.shape
    for k in range(n_points):
        r = int(points[k, 0])
        c = points[k, 1]
        for s in range(n_slopes):
            b = int((c - slope_times_row[s, r] - intercept_min) * inv_bin)
            if 0 <= b < n_bins:
                accumulator[s, b] += 1


def vote(points: np.ndarray, n_points: int, tables: HoughTables,
         accumulator: np.ndarray) -> None:
    """Zero ``accumulator`` and add every point's votes to it.

    Parameters
    ----------
    points : (capacity, 2) float32 array
        ``(row, col)`` feature points; the first ``n_points`` are used.
    tables : HoughTables
    accumulator : (n_slopes, n_intercepts) int32 array, written in place.
    """
    _vote(points, n_points, tables.slope_times_row, tables.intercept_min_px,
          1.0 / tables.intercept_bin_px, accumulator)


@njit(cache=True, nogil=True)
def _window_peak(accumulator, window):
    n_slopes, n_bins = accumulator.shape
    best, best_s, best_b = -1, 0, 0
    centre = n_slopes // 2
    # Slopes are visited from vertical outwards, so a tie goes to the one nearest vertical.
    for k in range(n_slopes):
        s = centre + (k + 1) // 2 if k % 2 else centre - k // 2
        row = accumulator[s]
        total = 0
        for b in range(n_bins):
            total += row[b]
            if b >= window:
                total -= row[b - window]
            if total > best:
                best, best_s, best_b = total, s, b
    return best, best_s, max(best_b - window + 1, 0)


def window_peak(accumulator: np.ndarray, window_bins: int) -> tuple[int, int, int]:
    """The accumulator's peak, summing ``window_bins`` adjacent intercept bins.

    Returns
    -------
    votes, slope_index, first_bin : int
        The peak's vote count, its slope row and the first of its intercept bins.
        With ``window_bins == 1`` this is the paper's single highest cell.
    """
    return _window_peak(accumulator, window_bins)


@njit(cache=True, nogil=True)
def _voters(points, n_points, slope_times_row, intercept_min, inv_bin, slope_index,
            first_bin, window, mask):
    count = 0
    for k in range(n_points):
        r = int(points[k, 0])
        b = int((points[k, 1] - slope_times_row[slope_index, r] - intercept_min) * inv_bin)
        inside = first_bin <= b < first_bin + window
        mask[k] = inside
        count += inside
    return count


def voters(points: np.ndarray, n_points: int, tables: HoughTables, slope_index: int,
           first_bin: int, window_bins: int, mask: np.ndarray) -> int:
    """Flag the points that voted for a peak; returns how many did.

    ``mask`` is a (capacity,) bool array; its first ``n_points`` entries are written.
    """
    return _voters(points, n_points, tables.slope_times_row, tables.intercept_min_px,
                   1.0 / tables.intercept_bin_px, slope_index, first_bin, window_bins, mask)


@njit(cache=True, nogil=True)
def _add_votes(points, n_points, mask, slope_times_row, intercept_min, inv_bin,
               accumulator, weight):
    n_slopes, n_bins = accumulator.shape
    for k in range(n_points):
        if not mask[k]:
            continue
        r = int(points[k, 0])
        for s in range(n_slopes):
            b = int((points[k, 1] - slope_times_row[s, r] - intercept_min) * inv_bin)
            if 0 <= b < n_bins:
                accumulator[s, b] += weight


@njit(cache=True, nogil=True)
def _runner_up(points, n_points, mask, slope_times_row, intercept_min, inv_bin, accumulator,
               window):
    _add_votes(points, n_points, mask, slope_times_row, intercept_min, inv_bin, accumulator, -1)
    votes = _window_peak(accumulator, window)[0]
    _add_votes(points, n_points, mask, slope_times_row, intercept_min, inv_bin, accumulator, 1)
    return votes


def runner_up(points: np.ndarray, n_points: int, mask: np.ndarray, tables: HoughTables,
              accumulator: np.ndarray, window_bins: int) -> int:
    """Votes of the best line among the points that did *not* vote for the peak.

    The voters' votes are taken out of the accumulator, its peak is read, and
    they are put back, so ``accumulator`` is unchanged on return. Unlike a
    neighbourhood suppression, this cannot count the peak's own line twice.
    """
    return int(_runner_up(points, n_points, mask, tables.slope_times_row,
                          tables.intercept_min_px, 1.0 / tables.intercept_bin_px, accumulator,
                          window_bins))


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


def refine(points: np.ndarray, n_points: int, mask: np.ndarray, slope: float,
           intercept_px: float, tolerance_px: float, iterations: int = 2
           ) -> tuple[float, float, int]:
    """Least-squares refinement of a Hough line on its voters.

    Each iteration fits ``c = slope * r + intercept`` to the flagged points, then
    flags every point within ``tolerance_px`` (columns) of the fit. An iteration
    that would leave fewer than two points stops the refinement.

    Parameters
    ----------
    points : (capacity, 2) float32 array of ``(row, col)``; the first ``n_points`` are used.
    mask : (capacity,) bool array
        Voters on entry, final inliers on return.
    slope, intercept_px : float
        The Hough cell's line, returned unchanged if no fit can be made.

    Returns
    -------
    slope, intercept_px, n_inliers
    """
    s, b, count = _refine(points, n_points, mask, slope, intercept_px, tolerance_px, iterations)
    return float(s), float(b), int(count)
