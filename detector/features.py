"""Feature points: threshold selection and the row run-length scan.

A feature point is the centre of a horizontal run of pixels on the target's side
of the threshold whose length lies between the width limits. The work is split
in two steps, each on the processed rows only and each compiled with numba, so
that the detector's per-frame kernel composes the first and last without returning to
Python:

1. ``row_statistics``: gray-level histogram (the paper's threshold is its mean)
   and a robust estimate of the sensor noise.
2. ``row_backgrounds`` (when the threshold is local): each processed row's running
   background, made across rows at once (``running_mean_down`` of the transposed
   rows), so that its work is SIMD rather than one running sum per row.
3. ``scan_rows``: the run-length scan. One row at a time, it compares the row with
   the global threshold or with its background shifted by the contrast offset into
   a row-sized mask (never a frame-sized one), reads that mask 64 bits (eight
   pixels) at a time and only stops where it changes, so its cost follows the
   number of run ends, not the frame's area.

All steps write into caller-owned buffers: a frame allocates nothing in
proportion to its size.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

DARK, BRIGHT = 1, -1
"""Polarity signs: the target lies below (DARK) or above (BRIGHT) the threshold."""

#: Noise is estimated on at most this many evenly spaced processed rows.
NOISE_ROWS = 8


@njit(cache=True, nogil=True, inline="always")
def _count_levels(values, hist4):
    # Four interleaved histograms avoid a store-to-load stall on equal neighbours.
    n = values.shape[0]
    quad = n - n % 4
    for c in range(0, quad, 4):
        hist4[0, values[c]] += 1
        hist4[1, values[c + 1]] += 1
        hist4[2, values[c + 2]] += 1
        hist4[3, values[c + 3]] += 1
    for c in range(quad, n):
        hist4[0, values[c]] += 1


@njit(cache=True, nogil=True, inline="always")
def _merge_levels(hist4, out):
    for level in range(256):
        out[level] = hist4[0, level] + hist4[1, level] + hist4[2, level] + hist4[3, level]


@njit(cache=True, nogil=True)
def row_statistics(gray, row_step, with_noise, hist4, diff_hist, histogram):
    """Histogram of the rows ``0, row_step, 2*row_step, ...``, its mean, and the noise.

    Parameters
    ----------
    gray : (rows, cols) uint8 array, at least 2 columns
    row_step : int
        1 histograms the whole frame, as the paper did.
    with_noise : bool
        Also estimate the sensor noise, from at most ``NOISE_ROWS`` of those rows.
    hist4 : (4, 256) int32 scratch array
        Half the cache lines of int64; a bin would overflow only past 8 Gpx.
    diff_hist : (256,) int32 scratch array
    histogram : (256,) int64 array
        Receives the gray-level counts.

    Returns
    -------
    mean_level : float
        The histogram's mean gray level: the paper's threshold.
    noise_sigma : float
        Robust sensor-noise sigma, gray levels, or 0 without ``with_noise``. For
        Gaussian noise of sigma ``s`` two neighbours differ with sigma
        ``s * sqrt(2)``, so the median ``|difference|`` is ``0.6745 * s * sqrt(2)``;
        the median ignores the few large differences at real edges.
    """
    rows, cols = gray.shape
    scanned = -(-rows // row_step)
    noise_step = row_step * max(1, scanned // NOISE_ROWS) if with_noise else 0
    hist4[:, :] = 0
    for r in range(0, rows, row_step):
        _count_levels(gray[r], hist4)
    _merge_levels(hist4, histogram)
    total = 0
    level_sum = 0
    for level in range(256):
        total += histogram[level]
        level_sum += level * histogram[level]
    mean_level = level_sum / total
    if noise_step == 0:
        return mean_level, 0.0  # a float64, as on the other return
    hist4[:, :] = 0
    pairs = 0
    differences = np.empty(cols - 1, np.uint8)
    for r in range(0, rows, noise_step):
        # |g(c) - g(c - 1)| in uint8 first, a loop that compiles to SIMD, then counted.
        right = gray[r, 1:]
        left = gray[r, :cols - 1]
        for c in range(cols - 1):
            differences[c] = np.uint8(max(right[c], left[c]) - min(right[c], left[c]))
        _count_levels(differences, hist4)
        pairs += cols - 1
    _merge_levels(hist4, diff_hist)
    # Median |difference|, interpolated inside its bin: |d| = k covers [k - 0.5, k + 0.5)
    # of the continuous difference, and |d| = 0 covers [0, 0.5).
    half = pairs / 2.0
    below = 0
    level = 0
    while below + diff_hist[level] < half:
        below += diff_hist[level]
        level += 1
    low, width = (0.0, 0.5) if level == 0 else (level - 0.5, 1.0)
    median = low + width * (half - below) / max(diff_hist[level], 1)
    return mean_level, median / (0.6745 * np.sqrt(2.0))


@njit(cache=True, nogil=True, inline="always")
def _extended_row(src, j, scratch):
    """Row ``j`` of ``src`` extended beyond its rows by point reflection, ``g(-x) = 2 g(0) -
    g(x)`` (and likewise past the last row), as int32 in ``scratch``; a window wider than
    the frame reads the reflection's far end for rows beyond it."""
    n = src.shape[0]
    if 0 <= j < n:
        row = src[j]
        for c in range(scratch.shape[0]):
            scratch[c] = np.int32(row[c])
        return scratch
    edge = src[0] if j < 0 else src[n - 1]
    row = src[min(max(-j if j < 0 else 2 * (n - 1) - j, 0), n - 1)]
    for c in range(scratch.shape[0]):
        scratch[c] = np.int32(2) * np.int32(edge[c]) - np.int32(row[c])
    return scratch


@njit(cache=True, nogil=True)
def running_mean_down(src, window, total, out):
    """Mean of ``window`` rows centred on each row of ``src``, column by column.

    Beyond the first and last row the frame is extended by point reflection
    (``g(-x) = 2 g(0) - g(x)``), so a brightness ramp towards the edge, as under
    vignetting, gives a background equal to the ramp itself instead of the bias of a
    mirror image, which would turn the edge into a phantom line. The window moves one
    row at a time, adding the row it enters and taking out the row it leaves: every
    step is one pass across the columns with no carried dependency, so it compiles to
    SIMD, unlike a running sum along a row.

    Parameters
    ----------
    src : (n, m) C-contiguous uint8 array
    window : int
        Rows averaged, >= 1; the window of row i is ``[i - window // 2, i + window - 1 - window // 2]``.
    total : (m,) int32 scratch array
    out : (n, m) uint8 array
        Receives the means, rounded to whole gray levels and clipped to 0..255.
    """
    n = src.shape[0]
    m = total.shape[0]
    left = window // 2
    right = window - 1 - left
    entering = np.empty_like(total)
    leaving = np.empty_like(total)
    total[:] = 0
    for j in range(-left, right + 1):
        row = _extended_row(src, j, entering)
        for c in range(m):
            total[c] += row[c]
    inverse = np.float32(1.0 / window)
    for i in range(n):
        out_row = out[i]
        if i > 0 and i - 1 - left >= 0 and i + right < n:
            # Both rows inside the frame, as for all but a window's length of rows: no
            # copy of either row.
            new_row = src[i + right]
            old_row = src[i - 1 - left]
            for c in range(m):
                total[c] += np.int32(new_row[c]) - np.int32(old_row[c])
        elif i > 0:
            new = _extended_row(src, i + right, entering)
            old = _extended_row(src, i - 1 - left, leaving)
            for c in range(m):
                total[c] += new[c] - old[c]
        for c in range(m):
            value = np.float32(total[c]) * inverse + np.float32(0.5)
            out_row[c] = np.uint8(min(max(value, np.float32(0.0)), np.float32(255.0)))


@njit(cache=True, nogil=True, inline="always")
def _background_resumes(pixels, reference, start, last, bright):
    """A bar, not a step: a little beyond each end of the run ``[start, last]`` the row is
    back at least half way from the run's centre level to its background. The dark side of
    a step edge is a run too, as the running background there is still half way up the
    step, but beyond its far end the row stays as dark as the run. An end too near the
    frame's edge to look beyond passes."""
    cols = pixels.shape[0]
    reach = 2 + (last - start + 1) // 4
    centre = np.int32(pixels[(start + last) // 2])
    sign = np.int32(-1) if bright else np.int32(1)
    for c in (start - reach, last + reach):
        if 0 <= c < cols:
            # dark: g(c) - centre >= (b(c) - centre) / 2, in integers
            if sign * (2 * np.int32(pixels[c]) - centre - np.int32(reference[c])) < 0:
                return False
    return True


#: An outline: the mean of the 3 px just inside a run end differs from that of the 3 px
#: just outside it by at least this share of the difference 6-8 px inside and 7-9 px
#: outside, and by at least the contrast offset. A blurred outline passes (the step is
#: over within a few px); haze, shading and seabed patches ramp over tens of px and fail,
#: and so do the steps that pixel noise makes where a faint glow's run happens to end.
OUTLINE_SHARE = 0.5


@njit(cache=True, nogil=True, inline="always")
def _mean3(pixels, first, step):
    return (np.int32(pixels[first]) + np.int32(pixels[first + step])
            + np.int32(pixels[first + 2 * step])) / 3.0


@njit(cache=True, nogil=True, inline="always")
def _outline_at(pixels, end, outward, step_min):
    """The run end ``end`` is a sharp step of at least ``step_min`` gray levels, looking
    ``outward`` (-1 left, +1 right); False where the frame's edge is too near to look."""
    cols = pixels.shape[0]
    if not 0 <= end - 8 * outward < cols or not 0 <= end + 9 * outward < cols:
        return False
    near = abs(_mean3(pixels, end, -outward) - _mean3(pixels, end + outward, outward))
    far = abs(_mean3(pixels, end - 6 * outward, -outward) - _mean3(pixels, end + 7 * outward, outward))
    return far > 0.0 and near >= OUTLINE_SHARE * far and near >= step_min


@njit(cache=True, nogil=True, inline="always")
def _has_outline(pixels, start, last, step_min):
    """Both ends of the run ``[start, last]`` are sharp steps: the outlines of a stripe or
    a pipe's shaded half. A glow or haze band beside a sharp horizon has one."""
    return _outline_at(pixels, start, -1, step_min) and _outline_at(pixels, last, 1, step_min)


#: With ``bars_only``, a run joins the row's run before it across a gap (longer than
#: ``gap_max_px``) of at most this share of the joined run's length, when the joined run
#: is a bar with an outline at both ends: a pipe's specular stripe or a patch of growth
#: splits the pipe into pieces whose centres are off its axis, while two cables side by
#: side lie further apart than their widths. On the field set's tuning seeds 0.2, 0.3
#: and 0.4 gave a hit rate of 0.922, 0.925 and 0.929 (pipes 0.789, 0.800, 0.811); 0.3
#: keeps two 5 px cables 6 px apart as two.
JOIN_GAP_SHARE = 0.3


@njit(cache=True, nogil=True, inline="always")
def _emit(points, n, row, start, last, width_min, width_max, first_ok, last_ok, pixels,
          reference, bars_only, bright, step_min, before_start, before_last, before_kept):
    """Keep (or not) the run ``[start, last]`` as a point after ``n`` points; with
    ``bars_only``, first try it joined to the row's run before it, ``[before_start,
    before_last]`` (``before_start`` -1: none), kept as the last point or not
    (``before_kept``). Returns the new point count and the run now before the next:
    ``(n, start, last, kept)``."""
    if n >= points.shape[0]:
        return n, start, last, False
    if bars_only and before_start >= 0:
        span = last - before_start + 1
        if (span <= width_max and JOIN_GAP_SHARE * span >= start - before_last - 1
                and before_start >= first_ok and last <= last_ok
                and _background_resumes(pixels, reference, before_start, last, bright)
                and _has_outline(pixels, before_start, last, step_min)):
            at = n - 1 if before_kept else n
            points[at, 0] = row
            points[at, 1] = 0.5 * (before_start + last)
            return at + 1, before_start, last, True
    width = last - start + 1
    kept = ((width_min <= width) & (width <= width_max) & (start >= first_ok)
            & (last <= last_ok))
    if kept and bars_only:
        # Past half the width limit, bands of haze, glow and seabed shading are as wide as
        # targets; of those only targets have an outline at both ends.
        kept = _background_resumes(pixels, reference, start, last, bright) and (
            2 * width <= width_max or _has_outline(pixels, start, last, step_min))
    # Written whether kept or not, and counted only if kept: whether a noisy run is
    # kept is a coin toss that a branch would mispredict half the time.
    points[n, 0] = row
    points[n, 1] = 0.5 * (start + last)
    return n + kept, start, last, kept


@njit(cache=True, nogil=True)
def _scan_rows(gray, row_step, levels, shift, bars_only, bright, width_min, width_max,
               gap_max, noisy_max, drop_edge_runs, points):
    rows, cols = gray.shape
    n_rows = -(-rows // row_step)
    words_per_row = -(-cols // 8)
    padded = words_per_row * 8
    # Edge runs end at the first or last column; the padding columns are always 0.
    first_ok, last_ok = (1, cols - 2) if drop_edge_runs else (0, padded)
    # A row never holds more than padded / 2 runs, so this limit never bypasses one.
    row_limit = noisy_max if noisy_max > 0 else padded
    eight = np.uint64(8)
    one = np.uint64(1)
    # Without gap bridging a lone on-pixel can never be part of a kept run (width_min
    # >= 2), so it is cleared before the scan: on a noisy mask, as the paper's mean
    # threshold gives, that removes about half the run ends, each a likely branch miss.
    # With bridging it might be bridged into a run, so every pixel is kept.
    clear_lone = gap_max == 0
    high = np.uint64(56)
    # One row's mask (one byte per pixel, 0 or 1) between two zero words, and where it
    # changes. The row's mask is made here rather than in a frame-sized buffer, whose
    # cache misses cost more than the comparison. Each of these loops carries no
    # dependency and compiles to SIMD, so the scan below only stops at words that change.
    scanned = np.zeros(words_per_row + 2, np.uint64)
    row_mask = scanned.view(np.uint8)[8:8 + cols]
    changed = np.empty(words_per_row, np.uint64)
    shift_u8 = np.uint8(shift)
    shift_top = np.uint8(255 - shift)
    n = 0
    bypassed = 0
    for r in range(n_rows):
        row_first_point = n
        row = np.float32(r * row_step)
        start = -1     # the open run, possibly bridging small gaps: [start, last]
        last = -1
        before_start = -1  # the row's run before it, and whether it was kept
        before_last = -1
        before_kept = False
        pixels = gray[r * row_step]
        reference = levels[r if levels.shape[0] > 1 else 0]
        # The reference shifted by the offset with saturation, in uint8 throughout so that
        # the loop compiles to whole SIMD registers.
        if bright:
            for c in range(cols):
                row_mask[c] = pixels[c] > np.uint8(min(reference[c], shift_top) + shift_u8)
        else:
            for c in range(cols):
                row_mask[c] = pixels[c] < np.uint8(reference[c] - min(reference[c], shift_u8))
        if clear_lone:
            for w in range(words_per_row):
                word = scanned[w + 1]
                neighbours = ((word << eight) | (scanned[w] >> high) | (word >> eight)
                              | (scanned[w + 2] << high))
                changed[w] = word & neighbours
            for w in range(words_per_row):
                scanned[w + 1] = changed[w]
        # Byte k of `changed[w]` is 1 where pixel 8w + k differs from the pixel before it.
        for w in range(words_per_row):
            changed[w] = scanned[w + 1] ^ ((scanned[w + 1] << eight) | (scanned[w] >> high))
        for w in range(words_per_row):
            changes = changed[w]
            if not changes:
                continue
            word = scanned[w + 1]
            while changes:
                bit = trailing_zeros(changes)
                changes &= changes - one
                c = w * 8 + (bit >> 3)
                if (word >> np.uint64(bit)) & one:
                    if start >= 0 and c - last - 1 > gap_max:
                        n, before_start, before_last, before_kept = _emit(
                            points, n, row, start, last, width_min, width_max, first_ok,
                            last_ok, pixels, reference, bars_only, bright, shift, before_start,
                            before_last, before_kept)
                        start = -1
                    if start < 0:
                        start = c
                else:
                    last = c - 1
            if n - row_first_point > row_limit:
                break  # the row is bypassed whatever the rest of it holds
        if scanned[words_per_row] >> high and w == words_per_row - 1:
            last = padded - 1  # the row ends on target: its last run closes at the edge
        if start >= 0:
            n = _emit(points, n, row, start, last, width_min, width_max, first_ok, last_ok,
                      pixels, reference, bars_only, bright, shift, before_start, before_last,
                      before_kept)[0]
        if n - row_first_point > row_limit:
            n = row_first_point
            bypassed += 1
    return n, n_rows - bypassed, bypassed


@njit(cache=True, nogil=True, inline="always")
def contrast_shift(contrast_offset):
    """The whole gray levels a pixel must differ from its background by, more than:
    ``b - g > offset  <=>  b - g > floor(offset)`` (and the same for ``g - b``); past 254
    no pixel is on target, which a shift of 255 gives too."""
    return min(math.floor(contrast_offset), 255)


@njit(cache=True, nogil=True)
def scan_rows(gray, row_step, sign, threshold, backgrounds, contrast_offset, bars_only,
              width_min_px, width_max_px, gap_max_px, noisy_row_max_points, drop_edge_runs,
              points, levels):
    """Run centres of the target's pixels in the rows ``0, row_step, 2*row_step, ...``.

    A pixel is on target when it lies on the target's side of the global
    ``threshold`` (dark ``<``, bright ``>``: the paper's segmentation), or, with
    ``backgrounds``, when it is darker (brighter) than its row's running background
    (``row_backgrounds``) by more than ``contrast_offset`` gray levels. Both tests
    are exact for integer gray levels.

    Parameters
    ----------
    gray : (rows, cols) C-contiguous uint8 array
    row_step : int
    sign : {DARK, BRIGHT}
    threshold : float
        Global threshold, gray levels in 0..255; used without backgrounds.
    backgrounds : bool
        ``levels`` holds each processed row's running background.
    contrast_offset : float
        Least difference from the background, gray levels (>= 0).
    bars_only : bool
        With ``backgrounds``: keep a run only where the row is back at least half way to
        its background a little beyond both ends (``_background_resumes``), and a run
        longer than ``width_max_px / 2`` only where both its ends are sharp steps
        (``_has_outline``); and join a run to the one before it across a short gap
        (``JOIN_GAP_SHARE``) where the two make such a bar.
    width_min_px, width_max_px : int
        Inclusive limits on a run's length, px.
    gap_max_px : int
        Off-target gaps up to this length inside a run are bridged, px.
    noisy_row_max_points : int
        A row with more runs than this contributes none (the paper's noisy-row
        bypass); 0 bypasses no row.
    drop_edge_runs : bool
        Ignore runs touching the first or last column: they are cut off by the
        frame, so their centres are wrong, and a running background is biased there.
    points : (capacity, 2) float32 array
        Receives ``(row, col)`` run centres in frame px, in scan order (top to
        bottom, left to right). Runs beyond the capacity are dropped.
    levels : (1, cols) or (ceil(rows / row_step), cols) uint8 array
        With ``backgrounds``, one background row per processed row, left as it is;
        else scratch that receives the threshold.

    Returns
    -------
    n_points, rows_used, rows_bypassed : int
    """
    if not backgrounds:
        # g < t  <=>  g < ceil(t);  g > t  <=>  g > floor(t).
        levels[:1, :] = math.ceil(threshold) if sign == DARK else math.floor(threshold)
        shift = 0
        levels = levels[:1]
    else:
        shift = contrast_shift(contrast_offset)
    return _scan_rows(gray, row_step, levels, shift, bars_only and backgrounds, sign == BRIGHT,
                      width_min_px, width_max_px, gap_max_px, noisy_row_max_points,
                      drop_edge_runs, points)


#: The contrast retry (``DetectorParams.contrast_retry``): the raised offset is this share of
#: this quantile of the points' depths, ...
RETRY_DEPTH_SHARE = 0.5
RETRY_DEPTH_QUANTILE = 0.95
#: ... and there is a retry only where the line's voters are at least this many times as
#: deep as the frame's points (median against median): a line standing out from faint
#: texture, not one structure among others as deep. Tuning seeds, against the default
#: before the retry: (0.95, 0.5) and (0.99, 0.5) without the stand-out test 0.925 ->
#: 0.956; but three real pool frames became reliable on wall lines.
RETRY_STANDOUT = 1.5


@njit(cache=True, nogil=True)
def retry_offset(gray, levels, row_step, points, voters, n, bright):
    """The contrast offset of a retry, gray levels; 0.0 for none.

    A point's depth is how far the mean of the 3 px around it lies on the target's side
    of its line's background, in whole gray levels (0 to 255).

    Parameters
    ----------
    gray : (rows, cols) uint8 array
        The scanned frame.
    levels : (ceil(rows / row_step), cols) uint8 array
        Each scanned line's running background.
    row_step : int
    points : (capacity, 2) float32 array
        The scan's ``(row, col)`` points; the first ``n`` are read.
    voters : (capacity,) bool array
        The line's voters among them.
    n : int
    bright : bool

    Returns
    -------
    float
        ``RETRY_DEPTH_SHARE`` of the ``RETRY_DEPTH_QUANTILE`` depth where the voters'
        median depth is at least ``RETRY_STANDOUT`` times the points', else 0.0.
    """
    cols = gray.shape[1]
    every = np.zeros(256, np.int32)
    voting = np.zeros(256, np.int32)
    n_voters = 0
    for k in range(n):
        r = int(points[k, 0])
        c = min(max(int(points[k, 1] + 0.5), 1), cols - 2)
        depth = np.float64(levels[r // row_step, c]) - _mean3(gray[r], c - 1, 1)
        if bright:
            depth = -depth
        level = min(max(int(depth + 0.5), 0), 255)
        every[level] += 1
        if voters[k]:
            voting[level] += 1
            n_voters += 1
    if n_voters == 0:
        return 0.0
    if _quantile_level(voting, n_voters, 0.5) < RETRY_STANDOUT * _quantile_level(every, n, 0.5):
        return 0.0
    return RETRY_DEPTH_SHARE * _quantile_level(every, n, RETRY_DEPTH_QUANTILE)


@njit(cache=True, nogil=True, inline="always")
def _quantile_level(histogram, total, q):
    """The least level with at least ``q`` of ``total`` counts at or below it."""
    below = 0
    for level in range(histogram.shape[0]):
        below += histogram[level]
        if below >= q * total:
            return level
    return histogram.shape[0] - 1


def scan_line_backgrounds(lines_across: np.ndarray, window: int, total: np.ndarray,
                          means: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Running background of scan lines: the mean of a ``window``-px long window centred on
    each pixel along its line, rounded to whole gray levels.

    The lines come as the columns of ``lines_across``, so that ``running_mean_down``
    averages along all of them at once, which is SIMD across the lines, unlike one
    running sum per line; a frame costs in proportion to its processed lines.

    Parameters
    ----------
    lines_across : (length, n_lines) C-contiguous uint8 array
        Column j is scan line j (for rows, the transposed processed rows).
    window : int
        Background length, px (more than the widest target, so the target barely moves it).
    total : (n_lines,) int32 scratch array
    means : (length, n_lines) uint8 scratch array
    out : (n_lines, length) uint8 array
        Receives the backgrounds, one row per scan line; returned.
    """
    running_mean_down(lines_across, window, total, means)
    return cv2.transpose(means, out)
