"""``Detector.detect(gray) -> Detection``: feature points, Hough linking and the report.

One frame's stages (threshold, feature points, Hough linking, reliability and the
choice of polarity) run in one compiled call, ``_detect_frame``: at ``row_step=10``
a 640x480 frame takes about 0.1 ms, and every return to Python between the stages
cost a few percent of it. Python around it validates the input, keeps the
workspace and builds the ``Detection``.
"""

from __future__ import annotations

import functools
import math
import struct
import time
from collections import namedtuple
from dataclasses import dataclass
from typing import Any, NamedTuple

import cv2
import numpy as np
from numba import njit

from . import axis, downscale, features, hough, letterbox, linespace, sonar
from .clock import CLOCK_GETTIME, CLOCK_ID, monotonic_ns
from .params import DetectorParams

#: A line needs at least two points; below that nothing is reported as found.
MIN_LINE_POINTS = 2

POLARITY_SIGNS = {"dark": features.DARK, "bright": features.BRIGHT}

#: Polarities in the order of the workspace's slots; "auto" tries both.
SLOT_POLARITIES = ("dark", "bright")
_POLARITY_CODES = {"dark": 0, "bright": 1, "auto": 2}
_AUTO = 2

#: Share of a prior's target contrast (``prior.contrast_gray``) that a pixel must
#: differ from the running background by, at least, in background mode: the
#: track's own brightness raises the threshold above fainter clutter.
PRIOR_CONTRAST_SHARE = 0.4

#: Least-squares passes when ``params.refine``: fit the voters, re-take the points near
#: the fit, and fit those again.
REFINE_ITERATIONS = 2


@dataclass(frozen=True, eq=False)
class Detection:
    """One frame's result. Positions are in px of the input frame, ``(row, col)``.

    Attributes
    ----------
    found : bool
        A Hough peak with at least two voters exists.
    reliable : bool
        Every test of ``reliability_checks`` passed.
    steering_x_px : float or None
        Column where the line crosses the middle row (``rows / 2``); None where it
        does not cross it inside the frame.
    steering_offset : float or None
        ``(steering_x_px - cols/2) / (cols/2)`` in [-1, 1]; negative = left.
    angle_deg : float or None
        Angle from vertical in (-90, 90]; positive when the lower end lies further
        right, 90 when horizontal.
    slope, intercept_px : float or None
        The line ``c = slope * r + intercept_px``, ``slope = tan(angle_deg)``; None
        when the line is horizontal.
    cross_track_px : float or None
        Signed distance from the frame centre to the line along its normal
        ``(cos a, -sin a)`` in (col, row): positive when a near-vertical line lies
        right of centre.
    ends_px : ((r0, c0), (r1, c1)) or None
        First and last voter along the line: the visible ends.
    votes : int
        Points on the line (the peak's voters, or the refined inliers).
    total_points : int
        Feature points found in the scan lines used (rows, and columns when
        ``angle_max_deg`` > 45).
    threshold : float
        Gray level separating target from background. With a running background
        it is the frame's mean effective threshold (mean level minus/plus the
        contrast offset), shown against the histogram.
    contrast_offset : float
        Least difference from the running background, gray levels (0 in mean mode), of
        the scan that found the line: raised where a contrast retry's line was kept
        (``DetectorParams.contrast_retry``).
    polarity_used : {"dark", "bright"}
    rows_used, rows_bypassed : int
        Scan lines (rows, and columns) kept, and dropped as noisy.
    vote_fraction : float
        ``votes`` per scan line of the line's pass (rows for a line within 45 deg of
        vertical, else columns) that the line crosses inside the frame
        (``crossed_lines``): the share of the votes it could have.
    peak_margin : float
        ``1 - runner_up / votes``, the runner-up being the best line among the
        non-voters (for a pipe centred by ``wide_targets``, among the points beyond
        its outlines), in either pass; 0 when there is no peak.
    reliability_checks : list of dict
        ``{"name", "value", "limit", "passed"}``, one per test that decides ``reliable``.
    unreliable_reason : str or None
        The first failed test as one sentence; without a line, what the scan saw (no
        feature points, or points that do not line up) and the settings that most often
        cause it. None when reliable.
    features : (N, 2) float32 array
        ``(row, col)`` feature points; ``voter_mask`` (N,) bool flags the voters.
    accumulator : (n_angles, n_offsets) int32 array, or None
        The passes' votes over one line space (see ``linespace.LineSpaceMap``), with
        axes ``angles_deg`` (ascending, degrees) and ``offsets_px`` (bin centres of the
        cross-track offset, px); None when detected ``with_accumulator=False``.
    histogram : (256,) int64 array
        Gray-level counts of the processing frame's rows the threshold was taken from.
    frame_shape, processing_shape : (rows, cols)
        The input frame, and the frame the detector ran on: the picture inside any
        black bars (``letterbox``), averaged down to ``processing_width_px``.
    timings_ms : dict
        ``threshold`` (downscaling, histogram and noise estimate), ``features``
        (running background, segmentation and run scan), ``hough`` (votes, peak,
        refinement, runner-up, a wide target's chunk centres) and ``total``, milliseconds.
    """

    found: bool
    reliable: bool
    steering_x_px: float | None
    steering_offset: float | None
    angle_deg: float | None
    slope: float | None
    intercept_px: float | None
    cross_track_px: float | None
    ends_px: tuple[tuple[float, float], tuple[float, float]] | None
    votes: int
    total_points: int
    threshold: float
    contrast_offset: float
    polarity_used: str
    rows_used: int
    rows_bypassed: int
    vote_fraction: float
    peak_margin: float
    reliability_checks: list[dict[str, Any]]
    unreliable_reason: str | None
    features: np.ndarray
    voter_mask: np.ndarray
    accumulator: np.ndarray | None
    angles_deg: np.ndarray
    offsets_px: np.ndarray
    histogram: np.ndarray
    frame_shape: tuple[int, int]
    processing_shape: tuple[int, int]
    timings_ms: dict[str, float]

    _ARRAYS = ("features", "voter_mask", "accumulator", "angles_deg", "offsets_px",
               "histogram")

    def to_dict(self, arrays: bool = False) -> dict[str, Any]:
        """JSON-safe dict with the attribute names as keys; big arrays only if ``arrays``."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if name in self._ARRAYS:
                if arrays:
                    out[name] = None if value is None else value.tolist()
                continue
            if name == "ends_px" and value is not None:
                value = [list(value[0]), list(value[1])]
            elif name in ("frame_shape", "processing_shape"):
                value = list(value)
            elif name == "timings_ms":
                value = dict(value)
            elif name == "reliability_checks":
                value = [dict(check) for check in value]
            out[name] = value
        return out


#: The params and tables as the per-frame kernel reads them.
_SETTINGS_FIELDS = [
    ("threshold_row_step", np.int64), ("with_noise", np.bool_),
    ("contrast_min_gray", np.float64), ("contrast_noise_k", np.float64),
    ("background_window_px", np.int64),  # 0: the global (mean) threshold
    ("row_step", np.int64), ("width_min_px", np.int64), ("width_max_px", np.int64),
    ("gap_max_px", np.int64), ("bars_only", np.bool_), ("wide_targets", np.bool_),
    ("contrast_retry", np.bool_),
    ("noisy_row_max_points", np.int64),  # 0: no bypass
    ("drop_edge_runs", np.bool_),
    ("row_scale", np.float64), ("fixed_scale", np.float64), ("intercept_min_px", np.float64),
    ("intercept_bin_px", np.float64), ("intercept_window_bins", np.int64),
    ("refine_iterations", np.int64), ("min_votes", np.int64), ("min_vote_fraction", np.float64),
    ("min_peak_margin", np.float64), ("min_line_score", np.float64),
    ("angle_floor_deg", np.float64),  # a refined line outside [floor, limit] (its pass's
    ("angle_limit_deg", np.float64),  # own angles) is never reliable
    ("clock_gettime", np.int64), ("clock_id", np.int64),  # see clock.monotonic_ns
]

#: What the per-frame kernel reports besides the arrays, by field name: the threshold and
#: noise, the chosen slot's scan and line (in the pass's own frame) under ``Detection``'s names (``votes`` to ``last_col`` are
#: meaningless below ``MIN_LINE_POINTS`` votes), and the stage times, ns.
_FRAME_FIELDS = [
    ("mean_level", np.float64), ("contrast_offset", np.float64),
    ("slot", np.int64),  # SLOT_POLARITIES index with "auto", else 0
    ("total_points", np.int64), ("rows_used", np.int64), ("rows_bypassed", np.int64),
    ("reliable", np.bool_), ("vote_fraction", np.float64), ("peak_margin", np.float64),
    ("votes", np.int64), ("slope", np.float64), ("intercept_px", np.float64),
    ("noise_sigma", np.float64),
    ("run_width_px", np.float64),  # median run width at the line with wide_targets, else 0
    ("centre_chunks", np.int64),  # a wide target's agreeing chunk centres (axis.chunk_centres)
    ("retry_offset", np.float64),  # a contrast retry's offset (features.retry_offset), 0: none
    ("first_row", np.float64), ("first_col", np.float64),  # ends_px, in scan order
    ("last_row", np.float64), ("last_col", np.float64),
    ("threshold_ns", np.int64), ("features_ns", np.int64), ("hough_ns", np.int64),
]

#: One (1,) record per workspace: ``_settings`` fills the settings, ``_detect_frame`` writes
#: the frame's fields, ``detect`` reads them (``_FRAME_LAYOUT``, ``_frame_fields``). One
#: argument for both: a second record argument costs the kernel's dispatch a few us cold.
_KERNEL_RECORD = np.dtype(_SETTINGS_FIELDS + _FRAME_FIELDS, align=True)


def _settings(params: DetectorParams, tables: hough.HoughTables, angle_floor_deg: float,
              angle_limit_deg: float) -> np.ndarray:
    """A (1,) ``_KERNEL_RECORD`` array holding ``params`` and ``tables`` (frame fields 0).

    A line refined to an angle (from its pass's vertical) outside ``angle_floor_deg`` ..
    ``angle_limit_deg`` is never reliable.
    """
    background = params.threshold_mode == "background"
    settings = np.zeros(1, _KERNEL_RECORD)
    settings[[name for name, _ in _SETTINGS_FIELDS]] = (
        1 if params.threshold_rows == "all" else params.row_step, background,
        params.contrast_min_gray, params.contrast_noise_k,
        params.background_window_px if background else 0,
        params.row_step, params.width_min_px, params.width_max_px, params.gap_max_px,
        params.bars_only, params.wide_targets, params.contrast_retry,
        params.noisy_row_max_points or 0, params.drop_edge_runs,
        tables.row_scale, tables.fixed_scale, tables.intercept_min_px,
        float(tables.intercept_bin_px), params.intercept_window_bins,
        REFINE_ITERATIONS if params.refine else 0, params.min_votes, params.min_vote_fraction,
        params.min_peak_margin, params.min_line_score,
        angle_floor_deg, angle_limit_deg, CLOCK_GETTIME, CLOCK_ID)
    return settings


def _record_reader(dtype: np.dtype, names: list[str]) -> tuple[struct.Struct, Any]:
    """``(layout, fields)``: ``fields(layout.unpack_from(buffer))`` reads ``names`` by name.

    ``buffer`` is one ``dtype`` record's bytes (``array.view(np.uint8).data``, made once),
    and ``fields`` makes a named tuple of them without the Python-level ``_make``.
    Unlike indexing the record it gives Python's ``bool``, ``int`` and ``float``,
    as a ``Detection`` holds, in about a third of the time of ``ndarray.item()``
    alone. ``dtype`` may hold float64, int64 and bool fields.
    """
    codes = {np.dtype(np.float64): "d", np.dtype(np.int64): "q", np.dtype(np.bool_): "?"}
    layout, end = "=", 0
    for name in names:
        field, offset = dtype.fields[name][:2]
        pad = offset - end
        layout += (f"{pad}x" if pad else "") + codes[field]
        end = offset + field.itemsize
    return struct.Struct(layout), functools.partial(tuple.__new__, namedtuple("_Frame", names))


_FRAME_LAYOUT, _frame_fields = _record_reader(_KERNEL_RECORD, [name for name, _ in _FRAME_FIELDS])


class _Workspace:
    """Buffers and tables for one pass of one (params, frame shape); reused across frames.

    ``rows`` and ``cols`` are the shape of the frame the pass scans (for the column
    pass, the transposed processing frame), ``angles_deg`` its slope axis and
    ``angle_floor_deg``/``angle_limit_deg`` the range a refined line must stay in.
    """

    def __init__(self, params: DetectorParams, rows: int, cols: int,
                 angles_deg: tuple[float, ...], angle_floor_deg: float, angle_limit_deg: float):
        self.angle_range_deg = (angle_floor_deg, angle_limit_deg)
        self.tables = hough.build_tables(rows, cols, angles_deg, params.intercept_bin_px,
                                         params.row_step)
        for table in (self.tables.slopes_deg, self.tables.intercepts_px):
            table.flags.writeable = False  # shared by every Detection of this workspace
        scanned_rows = -(-rows // params.row_step)
        # A run plus its closing gap takes at least width_min_px + 1 columns.
        capacity = scanned_rows * (cols // (params.width_min_px + 1) + 1)
        # One slot per polarity (SLOT_POLARITIES), so "auto" can keep both candidates.
        self.points = np.zeros((2, capacity, 2), np.float32)
        self.masks = np.zeros((2, capacity), np.bool_)
        # Each point votes once per cell, and one row's points in one intercept bin lie
        # width_min_px + 1 px apart at least: int16 counts cannot overflow below that
        # bound, and take half the cache lines to clear, vote into and search.
        cell_votes_max = scanned_rows * -(-params.intercept_bin_px // (params.width_min_px + 1))
        votes_dtype = np.int16 if cell_votes_max <= np.iinfo(np.int16).max else np.int32
        # One per polarity slot, and the runner-up's scratch last.
        self.accumulators = np.zeros((3, *self.tables.shape), votes_dtype)
        self.shape = (rows, cols)
        # Four interleaved gray-level histograms, and the noise's difference histogram.
        self.counts = np.zeros((5, 256), np.int32)
        # Reference levels: each processed row's background (``features.row_backgrounds``),
        # or, with the global threshold, the threshold in the first row.
        self.background_total = np.zeros(scanned_rows, np.int32)
        self.levels = np.zeros((scanned_rows, cols), np.uint8)
        # The column pass's frame: the processing frame transposed, of which only the
        # scanned rows are ever written; made on the column pass's first frame.
        self.transposed: np.ndarray | None = None
        # The scanned lines as the columns of one buffer, (line length, lines), and their
        # running means: the backgrounds' input and scratch (``prepare``).
        self.lines = np.empty((cols, scanned_rows), np.uint8)
        self.means = np.empty_like(self.lines)
        # A wide target's chunk centres, as the kernel found them (``axis.chunk_centres``).
        self.chunks = np.zeros((3, axis.CHUNKS))
        self.use(params)

    def prepare(self, frame: np.ndarray, axis: str) -> np.ndarray:
        """The frame this pass scans (for columns, ``frame`` transposed, only its scanned rows
        written), with each scanned line's running background made in ``levels``."""
        step = self.row_step
        if axis == linespace.ROWS:
            scanned = frame
            if self.background_window_px:
                lines = cv2.transpose(frame[::step] if step > 1 else frame, self.lines)
        else:
            if self.transposed is None:
                self.transposed = np.zeros(self.shape, np.uint8)
            scanned = self.transposed
            if step > 1:
                lines = self.lines
                np.copyto(lines, frame[:, ::step])
                scanned[::step] = lines.T
            else:
                lines = frame
                cv2.transpose(frame, scanned)
        if self.background_window_px:
            features.scan_line_backgrounds(lines, self.background_window_px,
                                           self.background_total, self.means, self.levels)
        return scanned

    def centred(self, scanned: np.ndarray, fields: Any, points: np.ndarray,
                voters: np.ndarray) -> Any:
        """``fields`` with the line moved onto a wide, half-shaded target's centre line
        (``axis.fit_centres`` through the chunk centres the kernel found), its ends on the
        new line at the same rows; as they are when the kernel found none
        (``centre_chunks`` 0: always so with ``wide_targets`` off, or without a line).

        A centred target's own runs scatter across its measured width (growth splits
        them, its halves differ), and those off the run-centre line vote for lines
        parallel to it inside it: the same pipe, no rival. The runner-up is taken again
        among the points outside it, and ``reliable`` judged again with that margin.
        ``points`` and ``voters`` are the pass's, in its own px.
        """
        if not fields.centre_chunks:
            return fields
        centred = axis.fit_centres(fields.slope, fields.intercept_px,
                                   self.chunks[:, :fields.centre_chunks])
        record = self.kernel_args[0]
        reliable, fraction, margin = _judge_without_target(
            record, points, voters, centred.slope, centred.intercept_px, 0.5 * centred.width_px,
            fields.votes, crossed_lines(centred.slope, centred.intercept_px, *scanned.shape,
                                        self.row_step),
            self.tables.row_bins, self.accumulators[fields.slot], self.accumulators[2])
        return fields._replace(vote_fraction=fraction,
            slope=centred.slope, intercept_px=centred.intercept_px,
            first_col=centred.slope * fields.first_row + centred.intercept_px,
            last_col=centred.slope * fields.last_row + centred.intercept_px,
            peak_margin=margin, reliable=reliable)

    def use(self, params: DetectorParams) -> None:
        """Take the thresholds of ``params`` (whose tables and buffers these are)."""
        self.row_step = params.row_step
        self.background_window_px = params.background_window_px \
            if params.threshold_mode == "background" else 0
        # The kernel's arguments after the per-frame ones: one attribute for detect to read.
        record = _settings(params, self.tables, *self.angle_range_deg)
        self.record_bytes = record.view(np.uint8).data  # for _FRAME_LAYOUT.unpack_from
        self.kernel_args = (record, self.counts, self.levels, self.points, self.masks,
                            self.accumulators, self.tables.row_bins, self.tables.slopes,
                            self.chunks)


def as_gray(image: np.ndarray) -> np.ndarray:
    """Validate a frame and return it as a C-contiguous, writable 2-D uint8 array.

    Colour arrays (rows, cols, 3|4), taken as OpenCV's BGR(A), are converted to
    gray. Integer or float arrays are accepted when every value is a finite
    gray level in 0..255.

    Raises
    ------
    ValueError
        With a message that says what was expected.
    """
    if type(image) is np.ndarray and image.dtype == np.uint8 and image.ndim == 2:
        flags = image.flags
        if flags.c_contiguous and flags.writeable and image.shape[0] >= 2 \
                and image.shape[1] >= 2:
            return image  # already a gray frame, as from a camera: nothing to check further
    if not isinstance(image, np.ndarray):
        raise ValueError(f"expected a numpy array (rows, cols) of uint8, got {type(image).__name__}")
    if image.size == 0:
        raise ValueError(f"expected a non-empty image, got shape {image.shape}")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(_as_uint8(image), cv2.COLOR_BGR2GRAY if image.shape[2] == 3
                             else cv2.COLOR_BGRA2GRAY)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim != 2:
        raise ValueError("expected a 2-D gray image (rows, cols) or a colour image "
                         f"(rows, cols, 3|4), got shape {image.shape}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise ValueError(f"expected an image of at least 2x2 px, got shape {image.shape}")
    gray = np.ascontiguousarray(_as_uint8(image))
    # A read-only array is another type to the compiled kernel: it would be compiled
    # anew, seconds of stall in a live stream, so it is copied instead.
    return gray if gray.flags.writeable else gray.copy()


def _as_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.bool_ or not (np.issubdtype(image.dtype, np.integer)
                                       or np.issubdtype(image.dtype, np.floating)):
        raise ValueError(f"expected uint8 gray levels, got dtype {image.dtype}")
    if np.issubdtype(image.dtype, np.floating) and not np.isfinite(image).all():
        raise ValueError("expected finite gray levels, got NaN or infinity")
    low, high = image.min(), image.max()
    if low < 0 or high > 255:
        raise ValueError(f"expected gray levels in 0..255, got values from {low} to {high} "
                         f"(dtype {image.dtype}); scale the image to uint8 first")
    if np.issubdtype(image.dtype, np.floating):
        return np.rint(image).astype(np.uint8)
    return image.astype(np.uint8)


def _new_frozen(cls: type, values: dict[str, Any]) -> Any:
    """``cls(**values)`` for a frozen dataclass with neither defaults nor ``__post_init__``.

    The generated ``__init__`` sets each field through ``object.__setattr__``, and
    keyword packing copies the dict again: together about 8 us for Detection's 25
    fields, 8 % of a 640x480 frame at ``row_step=10``. ``values`` must name every
    field (``tests/test_detector.py`` checks that ``detect`` does).
    """
    instance = object.__new__(cls)
    instance.__dict__.update(values)
    return instance


#: ``prior`` of ``_detect_frame``: band (0/1), slope, intercept_px, half_width_px (in the
#: pass's frame, see ``linespace.pass_band``), contrast_gray (NaN: none), the preferred
#: polarity (0 none, 1 dark, 2 bright) and the least contrast offset (gray levels; 0: none,
#: and a contrast retry's scan when above 0).
_NO_PRIOR = np.array([0.0, 0.0, 0.0, 0.0, math.nan, 0.0, 0.0])

#: ``heatmap`` and ``cells`` of ``_detect_frame`` for a frame without the heatmap.
_NO_HEATMAP = np.zeros((0, 0), np.int32)

#: ``given_stats`` of ``_detect_frame`` that asks it to measure the frame itself.
_MEASURE_STATS = np.array([math.nan, math.nan])


def _prior_vector(band: linespace.Band | None, contrast: float | None,
                  polarity: str | None, least_offset: float = 0.0) -> np.ndarray:
    """What ``_detect_frame`` reads of a prior (see ``Detector.detect``) and of a retry."""
    return np.array([*((1.0, *band) if band is not None else (0.0, 0.0, 0.0, 0.0)),
                     math.nan if contrast is None else float(contrast),
                     1.0 if polarity == "dark" else 2.0 if polarity == "bright" else 0.0,
                     least_offset])


@njit(cache=True, nogil=True)
def _keep_band(points, n, slope, intercept, half_width):
    """Compact the first ``n`` points to those within ``half_width`` px of the line.

    In float32, as the points are, so that a point on the band's edge falls the
    same way whatever computes it.
    """
    slope32, intercept32, half32 = np.float32(slope), np.float32(intercept), np.float32(half_width)
    kept = 0
    for k in range(n):
        row, col = points[k, 0], points[k, 1]
        if abs(col - (slope32 * row + intercept32)) <= half32:
            points[kept, 0] = row
            points[kept, 1] = col
            kept += 1
    return kept


@njit(cache=True, nogil=True)
def _reliability(settings, votes, runner_up, slope, rows_scanned):
    """``(reliable, vote_fraction, peak_margin)`` of a candidate line.

    A refined line that left the searched angle range is never reliable: the
    Hough transform did not compare it with its rivals at that angle.
    """
    if votes < MIN_LINE_POINTS:
        return False, 0.0, 0.0
    fraction = votes / rows_scanned
    margin = max(0.0, 1.0 - runner_up / votes)
    angle = abs(math.degrees(math.atan(slope)))
    in_range = settings.angle_floor_deg <= angle <= settings.angle_limit_deg
    reliable = (in_range and votes >= settings.min_votes
                and fraction >= settings.min_vote_fraction
                and margin >= settings.min_peak_margin
                and fraction * margin >= settings.min_line_score)
    return reliable, fraction, margin


@njit(cache=True, nogil=True)
def crossed_lines(slope, intercept, rows, cols, row_step):
    """Scan lines (rows ``k * row_step``) on which the line ``c = slope * r + intercept``
    lies inside the ``rows`` x ``cols`` frame: the most voters it can have. At least 1."""
    if abs(slope) < 1e-12:
        return -(-rows // row_step) if 0.0 <= intercept <= cols - 1 else 1
    a = -intercept / slope
    b = (cols - 1 - intercept) / slope
    low = max(0.0, min(a, b))
    high = min(rows - 1.0, max(a, b))
    if high < low:
        return 1
    return max(1, int(math.floor(high / row_step)) - int(math.ceil(low / row_step)) + 1)


@njit(cache=True, nogil=True)
def _judge_without_target(record, points, voters, slope, intercept, half_width_px, votes,
                          scan_lines, row_bins, accumulator, scratch):
    """``_reliability`` of a centred wide target's line, its runner-up taken among the
    points beyond ``half_width_px`` (plus the voters' tolerance) of its axis
    ``c = slope * r + intercept``, and never among its voters."""
    s = record[0]
    n = points.shape[0]
    own = np.empty(n, np.bool_)
    reach = half_width_px + hough.voter_tolerance_px(s.intercept_window_bins, s.intercept_bin_px)
    count = 0
    for k in range(n):
        own[k] = voters[k] or abs(points[k, 1] - (slope * points[k, 0] + intercept)) <= reach
        count += own[k]
    second = hough.runner_up(points, n, own, count, row_bins, s.row_scale, s.fixed_scale,
                             accumulator, scratch, s.intercept_window_bins)
    return _reliability(s, votes, second, slope, scan_lines)


class _Candidate(NamedTuple):
    """One polarity's scan and line, as ``_candidate`` makes it inside compiled code.

    Attributes
    ----------
    slot : int
        The workspace slot its points, voter flags and votes are in.
    n_points, rows_used, rows_bypassed : int
        ``Detection.total_points``, ``rows_used`` and ``rows_bypassed``.
    reliable : bool
    vote_fraction, peak_margin : float
    line : hough.Link
    features_ns, hough_ns : int
        The stage times, ns.
    """

    slot: int
    n_points: int
    rows_used: int
    rows_bypassed: int
    reliable: bool
    vote_fraction: float
    peak_margin: float
    line: hough.Link
    run_width_px: float
    features_ns: int
    hough_ns: int


@njit(cache=True, nogil=True)
def _detect_frame(gray, polarity, prior, given_stats, heatmap, cells, record, counts, levels,
                  points, masks, accumulators, row_bins, slopes, chunks):
    """One frame, from the threshold to the chosen line.

    Parameters
    ----------
    gray : (rows, cols) C-contiguous uint8 array
    polarity : int
        0 dark, 1 bright, 2 auto (both, in slots 0 and 1).
    prior : (6,) float64 array
        See ``_NO_PRIOR``.
    given_stats : (2,) float64 array
        ``(mean_level, noise_sigma)`` of this frame from an earlier pass, or NaNs to
        measure them here (the column pass scans the same pixels as the row pass).
    heatmap : (n_angles, n_offsets) int32 array
        The frame's line-space heatmap, which takes the chosen slot's votes
        (``linespace.gather_max``); a (0, 0) array for none.
    cells : (n_slopes, n_intercepts) int32 array
        This pass's ``linespace.LineSpaceMap.cells``; (0, 0) without a heatmap.
    record, counts, levels, points, masks, accumulators, row_bins, slopes, chunks
        ``_Workspace.kernel_args``: the (1,) ``_KERNEL_RECORD`` (the settings,
        and the frame's fields, written here), the workspace's buffers and the
        ``HoughTables`` fields. ``points``, ``masks`` and ``accumulators``
        have a leading axis of one slot per polarity (``accumulators`` one more,
        the runner-up's scratch). ``chunks`` receives a wide target's chunk
        centres (``axis.chunk_centres``, counted in the record's ``centre_chunks``).

    Returns
    -------
    histogram : (256,) int64 array
        All zero when ``given_stats`` are used.
    features : (n, 2) float32 array
    voter_mask : (n,) bool array
        The arrays a ``Detection`` owns, made here (each numpy call in Python
        costs microseconds when its code is out of the cache); the voter flags
        are all False when no line is found. Everything else is in ``record``:
        a returned named tuple costs more to box for Python than the whole
        Hough stage at ``row_step=10``. The chosen line's votes stay in
        ``accumulators[slot]`` until the next frame.
    """
    s = record[0]
    start = monotonic_ns(s.clock_gettime, s.clock_id)
    if math.isnan(given_stats[0]):
        histogram = np.empty(256, np.int64)
        mean_level, sigma = features.row_statistics(gray, s.threshold_row_step, s.with_noise,
                                                    counts[:4], counts[4], histogram)
    else:
        histogram = np.zeros(256, np.int64)
        mean_level, sigma = given_stats[0], given_stats[1]
    offset = 0.0
    if s.background_window_px > 0:
        # max() as Python's: the later value wins only when larger (and never a NaN).
        offset = s.contrast_min_gray
        if s.contrast_noise_k * sigma > offset:
            offset = s.contrast_noise_k * sigma
        if PRIOR_CONTRAST_SHARE * prior[4] > offset:
            offset = PRIOR_CONTRAST_SHARE * prior[4]
        if prior[6] > offset:
            offset = prior[6]
    threshold_end = monotonic_ns(s.clock_gettime, s.clock_id)

    if polarity != _AUTO:
        chosen = _candidate(gray, s, polarity, 0, mean_level, offset, prior, levels, points,
                            masks, accumulators, row_bins, slopes)
        features_ns, hough_ns = chosen.features_ns, chosen.hough_ns
    else:
        # Both scans read the same backgrounds.
        dark = _candidate(gray, s, 0, 0, mean_level, offset, prior, levels, points, masks,
                          accumulators, row_bins, slopes)
        bright = _candidate(gray, s, 1, 1, mean_level, offset, prior, levels, points, masks,
                            accumulators, row_bins, slopes)
        # Reliable first, then the prior's polarity, then votes x margin; a tie keeps dark.
        dark_preferred, bright_preferred = prior[5] == 1, prior[5] == 2
        if bright.reliable != dark.reliable:
            better = bright.reliable
        elif bright_preferred != dark_preferred:
            better = bright_preferred
        else:
            better = (bright.line.votes * bright.peak_margin
                      > dark.line.votes * dark.peak_margin)
        chosen = bright if better else dark
        features_ns = dark.features_ns + bright.features_ns  # both scans
        hough_ns = dark.hough_ns + bright.hough_ns
    slot = chosen.slot
    line = chosen.line
    n = chosen.n_points
    dark_scan = polarity == 0 or (polarity == _AUTO and slot == 0)
    centre_chunks = 0
    if chosen.run_width_px >= axis.MIN_WIDE_RUN_PX:
        # Here rather than from Python: on most wide targets no chunk is centred, and from
        # Python the profiles and the four chunks' centres took five compiled calls, about
        # 20 us at row_step 10, as much as the rest of the Hough stage.
        centre_start = monotonic_ns(s.clock_gettime, s.clock_id)
        (first_row, _), (last_row, _) = line.ends_px
        centre_chunks = axis.chunk_centres(gray, s.row_step, line.slope, line.intercept_px,
                                           first_row, last_row, dark_scan, chosen.run_width_px,
                                           chunks)
        hough_ns += monotonic_ns(s.clock_gettime, s.clock_id) - centre_start
    if heatmap.size:
        linespace.gather_max(heatmap, accumulators[slot], cells)
    found_points = points[slot, :n].copy()
    voters = masks[slot, :n].copy() if line.votes >= MIN_LINE_POINTS else np.zeros(n, np.bool_)
    retry_offset = 0.0
    if s.contrast_retry and s.background_window_px > 0 and prior[6] == 0.0 \
            and line.votes >= MIN_LINE_POINTS and not chosen.reliable:
        retry_offset = features.retry_offset(gray, levels, s.row_step, points[slot], masks[slot],
                                             n, not dark_scan)
    s.retry_offset = retry_offset
    s.mean_level = mean_level
    s.noise_sigma = sigma
    s.run_width_px = chosen.run_width_px
    s.centre_chunks = centre_chunks
    s.contrast_offset = offset
    s.slot = slot
    s.total_points = n
    s.rows_used = chosen.rows_used
    s.rows_bypassed = chosen.rows_bypassed
    s.reliable = chosen.reliable
    s.vote_fraction = chosen.vote_fraction
    s.peak_margin = chosen.peak_margin
    s.votes = line.votes
    s.slope = line.slope
    s.intercept_px = line.intercept_px
    (s.first_row, s.first_col), (s.last_row, s.last_col) = line.ends_px
    s.threshold_ns = threshold_end - start
    s.features_ns = features_ns
    s.hough_ns = hough_ns
    return histogram, found_points, voters


@njit(cache=True, nogil=True)
def _candidate(gray, s, candidate, slot, mean_level, offset, prior, levels, points, masks,
               accumulators, row_bins, slopes):
    """Scan, band, link and judge one polarity (0 dark, 1 bright) into ``slot``: a ``_Candidate``."""
    scan_start = monotonic_ns(s.clock_gettime, s.clock_id)
    n, rows_used, rows_bypassed = features.scan_rows(
        gray, s.row_step, features.DARK if candidate == 0 else features.BRIGHT, mean_level,
        s.background_window_px > 0, offset, s.bars_only, s.width_min_px, s.width_max_px,
        s.gap_max_px,
        s.noisy_row_max_points, s.drop_edge_runs, points[slot], levels)
    if prior[0]:
        n = _keep_band(points[slot], n, prior[1], prior[2], prior[3])
    hough_start = monotonic_ns(s.clock_gettime, s.clock_id)
    line = hough.link(points[slot], n, row_bins, s.row_scale, s.fixed_scale, slopes,
                      s.intercept_min_px, s.intercept_bin_px, accumulators[slot],
                      accumulators[2], s.intercept_window_bins, s.refine_iterations,
                      masks[slot])
    run_width = 0.0
    if s.wide_targets and line.votes >= MIN_LINE_POINTS:
        # Measured here, where the scan's levels are at hand, for ``_Workspace.centred``.
        background = s.background_window_px > 0
        shift = features.contrast_shift(offset) if background else 0
        (first_row, _), (last_row, _) = line.ends_px
        run_width = axis.median_run_width_px(gray, levels, s.row_step, background, line.slope,
                                             line.intercept_px, first_row, last_row,
                                             1 if candidate == 0 else -1, shift)
    reliable, fraction, margin = _reliability(
        s, line.votes, line.runner_up, line.slope,
        crossed_lines(line.slope, line.intercept_px, gray.shape[0], gray.shape[1], s.row_step))
    hough_end = monotonic_ns(s.clock_gettime, s.clock_id)
    return _Candidate(slot, n, rows_used, rows_bypassed, reliable, fraction, margin, line, run_width,
                      hough_start - scan_start, hough_end - hough_start)


#: A prior's band is searched by each pass whose angles lie within this of the prior's
#: angle, degrees: a line turning through 45 deg is then seen by both passes.
PRIOR_PASS_OVERLAP_DEG = 10.0

#: A reliable line of the row pass at most this far inside its 45 deg edge ends the search
#: without the column pass: a line near the vehicle's own axis is the one it follows, and
#: a frame with one costs a single pass.
EARLY_EXIT_MARGIN_DEG = 5.0

#: Lines of the two passes closer than this in angle (degrees) and than the peak window
#: in offset are one line seen twice near 45 deg, not rivals.
SAME_LINE_ANGLE_DEG = 3.0


class _PassResult(NamedTuple):
    """One pass's kernel output, its line in the input frame and its scan."""

    axis: str
    fields: Any  # the kernel record's frame fields (``_frame_fields``)
    histogram: np.ndarray
    points: np.ndarray  # (n, 2) float32, input px
    voters: np.ndarray  # (n,) bool
    line: linespace.Line | None
    angle_range_deg: tuple[float, float]
    background_ns: int  # the scan lines' backgrounds (and the transpose), made in Python
    band: Any  # the prior's band this pass searched (linespace.pass_band), or None


#: A contrast retry's line is kept only where it is the first scan's line: within this
#: many degrees, and this many processing px apart across it at the frame's centre. The
#: retry only clears away the faint clutter that made the first line's rivals.
RETRY_SAME_ANGLE_DEG = 2.0
RETRY_SAME_OFFSET_PX = 8.0
#: ... and covers at least this share of the scan lines it crosses (``min_vote_fraction``
#: asks 0.3 of any line): a retry has taken evidence away, so what remains must be a long
#: line. The 11 retried lines that became hits on the field set's tuning seeds covered
#: 0.56-1.18; a wall line of the real frame ``TonehavenE_frame1380.jpg``, beside the
#: labelled stripe, covered 0.41 (this limit was set after seeing that frame).
RETRY_MIN_VOTE_FRACTION = 0.5


def _run_pass(frame: np.ndarray, code: int, axis: str, ws: "_Workspace", band: Any,
              prior_vector: np.ndarray, stats: np.ndarray, heatmap: np.ndarray,
              cells: np.ndarray, scale: linespace.FrameScale) -> _PassResult:
    """One pass's kernel on ``frame`` (the column pass on its transpose), its wide target
    centred and its line and points in input px."""
    prepare_start = time.perf_counter_ns()
    scanned = ws.prepare(frame, axis)
    prepare_ns = time.perf_counter_ns() - prepare_start
    histogram, points, mask = _detect_frame(scanned, code, prior_vector, stats, heatmap, cells,
                                            *ws.kernel_args)
    r = ws.centred(scanned, _frame_fields(_FRAME_LAYOUT.unpack_from(ws.record_bytes)),
                   points, mask)
    line = linespace.input_line(axis, r.slope, r.intercept_px, scale) \
        if r.votes >= MIN_LINE_POINTS else None
    return _PassResult(axis, r, histogram, linespace.input_points(axis, points, scale), mask,
                       line, ws.angle_range_deg, prepare_ns, band)


def processing_shape(params: DetectorParams, rows: int, cols: int) -> tuple[int, int]:
    """The (rows, cols) a ``rows`` x ``cols`` frame is detected at (``processing_width_px``)."""
    width = params.processing_width_px
    if width is None or cols <= width:
        return rows, cols
    return max(2, round(rows * width / cols)), width


def accumulator_cells(params: DetectorParams, rows: int, cols: int) -> int:
    """Cells of the largest accumulator ``Detector`` makes for a ``rows`` x ``cols`` frame.

    The number to compare with ``hough.MAX_ACCUMULATOR_CELLS`` before anything is
    allocated: each pass's accumulator is checked against it on its own.
    """
    processing = processing_shape(params, rows, cols)
    angles = linespace.pass_angles(params.angles_deg, params.angle_max_deg, params.angle_step_deg)
    cells = hough.accumulator_cells(*processing, angles.rows, params.intercept_bin_px)
    if angles.columns:
        cells = max(cells, hough.accumulator_cells(processing[1], processing[0], angles.columns,
                                                   params.intercept_bin_px))
    return cells


class _Geometry:
    """The passes' workspaces and the heatmap map for one (params, input shape, picture box)."""

    def __init__(self, params: DetectorParams, shape: tuple[int, int],
                 picture: letterbox.PictureBox):
        processing = processing_shape(params, *picture.shape)
        self.picture = picture
        self.scale = linespace.frame_scale(shape, processing, picture)
        angles = linespace.pass_angles(params.angles_deg, params.angle_max_deg,
                                       params.angle_step_deg)
        # A refined line may leave its pass's own angles towards the other pass's, which
        # compared it with the rivals there: only the search's outer limit binds it.
        step = params.angle_step_deg
        self.workspaces: list[tuple[str, _Workspace]] = [
            (linespace.ROWS, _Workspace(params, *processing, angles.rows, 0.0,
                                        params.angle_max_deg + step))]
        if angles.columns:
            floor = max(0.0, 90.0 - params.angle_max_deg - step)
            self.workspaces.append((linespace.COLUMNS, _Workspace(
                params, processing[1], processing[0], angles.columns, floor, 90.0)))
        self._line_space: linespace.LineSpaceMap | None = None
        self._intercept_bin_px = params.intercept_bin_px

    def use(self, params: DetectorParams) -> None:
        for _, ws in self.workspaces:
            ws.use(params)

    @property
    def line_space(self) -> linespace.LineSpaceMap:
        """Built on first use: only frames detected with the accumulator need it."""
        if self._line_space is None:
            self._line_space = linespace.LineSpaceMap(
                [(axis, ws.tables.slopes_deg, ws.tables.slopes, ws.tables.intercepts_px)
                 for axis, ws in self.workspaces], self._intercept_bin_px, self.scale)
        return self._line_space


class Detector:
    """The cable-line detector. Keeps its tables and buffers between frames.

    Not thread-safe: use one ``Detector`` per thread.

    Examples
    --------
    >>> det = Detector(DetectorParams.default())
    >>> d = det.detect(gray, polarity="dark")
    >>> d.steering_x_px, d.votes, d.total_points
    """

    def __init__(self, params: DetectorParams | None = None):
        self._params = params if params is not None else DetectorParams.default()
        self._geometry: _Geometry | None = None
        self._geometry_key: tuple | None = None
        self._geometry_params: DetectorParams | None = None  # whose settings it holds

    @property
    def params(self) -> DetectorParams:
        return self._params

    @params.setter
    def params(self, params: DetectorParams) -> None:
        if not isinstance(params, DetectorParams):
            raise ValueError(f"expected DetectorParams, got {type(params).__name__}")
        self._params = params

    def warmup(self) -> None:
        """Compile every kernel now, so the first live frame is not stalled by the JIT.

        Both accumulator widths are compiled: params that need int32 votes (tall
        frames, wide intercept bins) would otherwise stall the stream that sets them.
        """
        frame = np.full((48, 64), 150, np.uint8)
        frame[:, 30:34] = 40
        for params in (self._params.replace(polarity="auto"), DetectorParams.paper()):
            Detector(params).detect(frame)
        # More votes per cell than int16 holds: 400 rows x ceil(256 / 3) bins' worth.
        tall = np.full((400, 16), 150, np.uint8)
        tall[:, 6:9] = 40
        Detector(DetectorParams.default(intercept_bin_px=256, angle_max_deg=25.0)).detect(tall)

    def detect(self, image: np.ndarray, polarity: str | None = None, *,
               with_accumulator: bool = True, prior: Any = None) -> Detection:
        """Find the longest linear cluster of feature points.

        Parameters
        ----------
        image : (rows, cols) uint8 array, or a BGR(A) colour array
        polarity : {"dark", "bright", "auto"} or None
            Overrides ``params.polarity`` for this frame.
        with_accumulator : bool
            Make the line-space heatmap. Without it ``accumulator`` is None and a
            frame allocates nothing in proportion to the accumulator.
        prior : object or None
            What past frames tell (e.g. ``track.TrackPrior``): any object with
            ``angle_deg``, ``cross_track_px`` and ``half_width_px``, and optionally
            ``polarity`` and ``contrast_gray``. When ``half_width_px`` is not None,
            only feature points within that many px (across the line) of the line
            at ``angle_deg`` and ``cross_track_px`` vote, only the passes whose
            angles lie within ``PRIOR_PASS_OVERLAP_DEG`` of it run, and
            ``total_points``, ``features`` and the runner-up are those of the band.
            With ``polarity`` "dark" or "bright" and ``polarity="auto"``, that
            polarity's line is kept unless only the other one is reliable. With
            ``contrast_gray`` (gray levels) in background mode, the contrast offset
            is at least ``PRIOR_CONTRAST_SHARE`` of it. None changes nothing.

        Raises
        ------
        ValueError
            For an array that is not an image (see ``as_gray``) or an unknown polarity.
        """
        start = time.perf_counter()
        params = self._params
        polarity = params.polarity if polarity is None else polarity
        code = _POLARITY_CODES.get(polarity) if isinstance(polarity, str) else None
        if code is None:
            raise ValueError(f"polarity must be dark, bright or auto, got {polarity!r}")
        gray = as_gray(image)
        picture = letterbox.picture_box(gray)
        geometry = self._geometry
        if geometry is None or params is not self._geometry_params \
                or geometry.scale.input_shape != gray.shape or geometry.picture != picture:
            geometry = self._geometry_for(params, gray.shape, picture)
        scale = geometry.scale
        frame = downscale.processing_frame(letterbox.picture(gray, picture), scale.processing_shape)
        if params.sonar_normalise:
            frame = sonar.range_normalised(frame)
        kernel_start = time.perf_counter()
        # Each pass gathers its votes into the heatmap in its kernel; a pass that does not
        # run leaves its angles at 0.
        heatmap = np.zeros(geometry.line_space.shape, np.int32) if with_accumulator else None
        passes = self._run_passes(frame, code, prior, geometry, heatmap)
        same_line_px = params.intercept_window_bins * params.intercept_bin_px * scale.col_px
        chosen, rival = _choose(passes, same_line_px, scale.input_shape)
        if chosen.line is not None and not chosen.fields.reliable \
                and chosen.fields.retry_offset > chosen.fields.contrast_offset:
            retried = self._retry(frame, code, prior, geometry, chosen)
            if retried is not None:
                passes = [retried if p is chosen else p for p in passes]
                chosen, rival = _choose(passes, same_line_px, scale.input_shape)
        detection = self._report(params, polarity, code, passes, chosen, rival, geometry,
                                 heatmap)
        r = passes[0].fields
        timings = detection.timings_ms
        timings["threshold"] = (kernel_start - start) * 1e3 + r.threshold_ns * 1e-6
        timings["features"] = sum(p.fields.features_ns + p.background_ns for p in passes) * 1e-6
        timings["hough"] = sum(p.fields.hough_ns for p in passes) * 1e-6
        timings["total"] = (time.perf_counter() - start) * 1e3
        return detection

    # --- internals ------------------------------------------------------------------
    def _geometry_for(self, params: DetectorParams, shape: tuple[int, int],
                      picture: letterbox.PictureBox) -> _Geometry:
        """The geometry for new params, a new frame shape or new black bars (``detect`` keeps
        the last)."""
        key = (shape, picture, params.processing_width_px, params.angles_deg, params.angle_max_deg,
               params.intercept_bin_px, params.row_step, params.width_min_px)
        if self._geometry_key != key:
            geometry = self._geometry = _Geometry(params, shape, picture)
            self._geometry_key = key
        else:  # same tables and buffers, other thresholds
            geometry = self._geometry
            geometry.use(params)
        self._geometry_params = params
        return geometry

    @staticmethod
    def _run_passes(frame: np.ndarray, code: int, prior: Any, geometry: _Geometry,
                    heatmap: np.ndarray | None) -> list[_PassResult]:
        """Each pass's kernel on ``frame`` (the column pass on its transpose), gathering its
        votes into ``heatmap`` (None: no heatmap)."""
        scale = geometry.scale
        cells = geometry.line_space.cells if heatmap is not None else None
        if heatmap is None:
            heatmap = _NO_HEATMAP
        half_width = getattr(prior, "half_width_px", None) if prior is not None else None
        contrast = getattr(prior, "contrast_gray", None) if prior is not None else None
        preferred = getattr(prior, "polarity", None) if prior is not None else None
        runs = [(axis, ws, None) for axis, ws in geometry.workspaces]
        if half_width is not None:
            angle = float(prior.angle_deg)
            banded = [(axis, ws, linespace.pass_band(axis, angle, float(prior.cross_track_px),
                                                     float(half_width), scale))
                      for axis, ws in geometry.workspaces
                      if (abs(angle) if axis == linespace.ROWS else 90.0 - abs(angle))
                      <= linespace.PASS_HALF_RANGE_DEG + PRIOR_PASS_OVERLAP_DEG]
            # A prior outside every pass (a steep prior for a shallow-only search) bands none.
            runs = [run for run in banded if run[2] is not None] or runs
        stats = _MEASURE_STATS
        out = []
        for axis, ws, band in runs:
            prior_vector = _NO_PRIOR if band is None and contrast is None and preferred is None \
                else _prior_vector(band, contrast, preferred)
            result = _run_pass(frame, code, axis, ws, band, prior_vector, stats, heatmap,
                               _NO_HEATMAP if cells is None else cells[axis], scale)
            out.append(result)
            r = result.fields
            if band is None and r.reliable and \
                    abs(_pass_angle_deg(result)) <= linespace.PASS_HALF_RANGE_DEG - EARLY_EXIT_MARGIN_DEG:
                break  # a reliable line well inside the row pass: the vehicle's line, found
            stats = np.array([r.mean_level, r.noise_sigma])
        return out

    @staticmethod
    def _retry(frame: np.ndarray, code: int, prior: Any, geometry: _Geometry,
               chosen: _PassResult) -> _PassResult | None:
        """The chosen pass scanned again at its contrast retry's offset
        (``features.retry_offset``), or None where that scan's line is not reliable or not
        the same line (``RETRY_SAME_ANGLE_DEG``, ``RETRY_SAME_OFFSET_PX``).

        Only the chosen pass is retried, so that the retry can confirm the frame's line but
        never pick another: a deeper wall line beside a faint stripe stays unreliable. The
        heatmap stays the first scan's.
        """
        r = chosen.fields
        ws = dict(geometry.workspaces)[chosen.axis]
        contrast = getattr(prior, "contrast_gray", None) if prior is not None else None
        # With "auto", only the chosen polarity (its slot's) is scanned again.
        retried = _run_pass(frame, r.slot if code == _AUTO else code, chosen.axis, ws, chosen.band,
                            _prior_vector(chosen.band, contrast, None, r.retry_offset),
                            np.array([r.mean_level, r.noise_sigma]), _NO_HEATMAP, _NO_HEATMAP,
                            geometry.scale)
        if not retried.fields.reliable or retried.line is None \
                or retried.fields.vote_fraction < RETRY_MIN_VOTE_FRACTION \
                or not linespace.same_line(retried.line, chosen.line, geometry.scale.input_shape,
                                           RETRY_SAME_ANGLE_DEG,
                                           RETRY_SAME_OFFSET_PX * geometry.scale.col_px):
            return None
        # The slot names the polarity for "auto" (see ``_report``); the retry's one scan
        # was in slot 0.
        return retried._replace(fields=retried.fields._replace(slot=r.slot),
                                histogram=chosen.histogram)

    def _report(self, params: DetectorParams, polarity: str, code: int,
                passes: list[_PassResult], chosen: _PassResult,
                rival: _PassResult | None, geometry: _Geometry,
                heatmap: np.ndarray | None) -> Detection:
        """The ``Detection`` of the chosen pass's line (or of no line), with ``heatmap`` as
        its accumulator."""
        scale = geometry.scale
        shape = scale.input_shape
        first = passes[0].fields
        features_all = np.concatenate([p.points for p in passes]) if len(passes) != 1 \
            else passes[0].points
        if chosen.line is not None:
            r = chosen.fields
            line = chosen.line
            voters = chosen.voters if len(passes) == 1 else np.concatenate(
                [p.voters if p is chosen else np.zeros(len(p.points), np.bool_) for p in passes])
            steering = linespace.steering_x_px(line, shape)
            offset_px = None if steering is None else \
                min(1.0, max(-1.0, (steering - shape[1] / 2) / (shape[1] / 2)))
            ends = (linespace.input_point(chosen.axis, r.first_row, r.first_col, scale),
                    linespace.input_point(chosen.axis, r.last_row, r.last_col, scale))
            margin = r.peak_margin
            if rival is not None:
                margin = min(margin, max(0.0, 1.0 - rival.fields.votes / r.votes))
            checks = _reliability_checks(params, r.votes, r.vote_fraction, margin,
                                         _pass_angle_deg(chosen), chosen.angle_range_deg,
                                         line.angle_deg)
            position = {"steering_x_px": steering, "steering_offset": offset_px,
                        "angle_deg": line.angle_deg, "slope": line.slope,
                        "intercept_px": line.intercept_px,
                        "cross_track_px": linespace.cross_track_px(line, shape),
                        "ends_px": ends, "votes": r.votes}
        else:
            r = chosen.fields
            voters = np.zeros(len(features_all), np.bool_)
            margin = 0.0
            checks = []
            position = {"steering_x_px": None, "steering_offset": None, "angle_deg": None,
                        "slope": None, "intercept_px": None, "cross_track_px": None,
                        "ends_px": None, "votes": 0}
        reliable = bool(checks) and all(check["passed"] for check in checks)
        if code == _AUTO:
            polarity = SLOT_POLARITIES[r.slot]
        axes = _EMPTY_AXES if heatmap is None else geometry.line_space.axes
        mean_level, contrast_offset = first.mean_level, chosen.fields.contrast_offset
        return _new_frozen(Detection, {
            "found": position["angle_deg"] is not None, "reliable": reliable, **position,
            "total_points": len(features_all),
            "threshold": mean_level - POLARITY_SIGNS[polarity] * contrast_offset,
            "contrast_offset": contrast_offset, "polarity_used": polarity,
            "rows_used": sum(p.fields.rows_used for p in passes),
            "rows_bypassed": sum(p.fields.rows_bypassed for p in passes),
            "vote_fraction": r.vote_fraction if position["votes"] else 0.0,
            "peak_margin": margin, "reliability_checks": checks,
            "unreliable_reason": None if reliable else _unreliable_reason(
                checks, params, polarity, len(features_all)),
            "features": features_all, "voter_mask": voters, "accumulator": heatmap,
            "angles_deg": axes.angles_deg, "offsets_px": axes.offsets_px,
            "histogram": passes[0].histogram,
            "frame_shape": shape, "processing_shape": scale.processing_shape,
            "timings_ms": {}})


_EMPTY_AXES = linespace.HeatmapAxes(np.zeros(0), np.zeros(0))
for _axis in _EMPTY_AXES:
    _axis.flags.writeable = False


def _pass_angle_deg(result: _PassResult) -> float:
    """The chosen line's angle from its own pass's vertical, degrees."""
    return math.degrees(math.atan(result.fields.slope))


def _choose(passes: list[_PassResult], same_line_px: float,
            shape: tuple[int, int]) -> tuple[_PassResult, _PassResult | None]:
    """The pass whose line is reported, and the other pass's line if it is a rival.

    Reliable first, then votes x margin, as between polarities. The other pass's
    line is a rival only when it is reliable in its own pass: a diffuse band, as a
    smooth shading gives, has many lines of similar votes there and is no line. And
    it is no rival when it is the same line seen by both passes near 45 deg: within
    ``SAME_LINE_ANGLE_DEG`` and ``same_line_px`` of cross-track offset.
    """
    if len(passes) == 1:
        return passes[0], None  # most frames: the row pass's line (or none), with no rival
    found = [p for p in passes if p.line is not None]
    if not found:
        return passes[0], None
    chosen = max(found, key=lambda p: (p.fields.reliable, p.fields.votes * p.fields.peak_margin))
    rivals = [p for p in found if p is not chosen and p.fields.reliable]
    if not rivals:
        return chosen, None
    other = rivals[0]
    same = linespace.same_line(other.line, chosen.line, shape, SAME_LINE_ANGLE_DEG, same_line_px)
    return chosen, None if same else other


def _reliability_checks(params: DetectorParams, votes: int, fraction: float, margin: float,
                        pass_angle_deg: float, pass_range_deg: tuple[float, float],
                        angle_deg: float) -> list[dict[str, Any]]:
    """The tests that decide ``reliable``, as ``Detection.reliability_checks``."""
    floor, limit = pass_range_deg
    return [
        {"name": "votes", "value": votes, "limit": params.min_votes,
         "passed": votes >= params.min_votes},
        {"name": "vote_fraction", "value": fraction, "limit": params.min_vote_fraction,
         "passed": fraction >= params.min_vote_fraction},
        {"name": "peak_margin", "value": margin, "limit": params.min_peak_margin,
         "passed": margin >= params.min_peak_margin},
        {"name": "line_score", "value": fraction * margin, "limit": params.min_line_score,
         "passed": fraction * margin >= params.min_line_score},
        {"name": "angle_deg", "value": angle_deg, "limit": params.angle_max_deg,
         "passed": floor <= abs(pass_angle_deg) <= limit},
    ]


_REASONS = {
    "votes": "only {value} points lie on the line, fewer than min_votes {limit}",
    "vote_fraction": "the line covers {value:.0%} of the scan lines, less than "
                     "min_vote_fraction {limit:.0%}",
    "peak_margin": "a rival line is nearly as strong (peak_margin {value:.2f} < {limit:.2f})",
    "line_score": "vote_fraction x peak_margin {value:.2f} is below min_line_score {limit:.2f}",
    "angle_deg": "the fitted line at {value:+.1f} deg left the searched angle range",
}


def _unreliable_reason(checks: list[dict[str, Any]], params: DetectorParams, polarity: str,
                       total_points: int) -> str:
    """One sentence for the first failed check, or, with no line at all, what the scan saw
    and the settings that most often cause it."""
    for check in checks:
        if not check["passed"]:
            return _REASONS[check["name"]].format(**check)
    side = "either side" if polarity == "auto" else f"the {polarity} side"
    widths = f"{params.width_min_px}-{params.width_max_px} processing px"
    if total_points == 0:
        return (f"no feature points: no run on {side} of the threshold is {widths} wide; "
                "a target of the other polarity (lighting), one wider than width_max_px or "
                "fainter than contrast_min_gray gives none")
    return (f"no line: the {total_points} feature points do not line up within "
            f"angle_max_deg {params.angle_max_deg:g}; a target wider than width_max_px "
            f"({params.width_max_px} processing px) leaves only scattered points")
