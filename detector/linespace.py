"""One line space for both scan directions: pass geometry, input-frame lines and the heatmap.

The paper's slope/intercept accumulator has finite slopes only near vertical. Lines
of any orientation are found by two passes of the same detector: the *row* pass
scans rows of the processing frame for lines within 45 deg of vertical, and the
*column* pass scans the rows of its transpose, i.e. the columns, for lines within
45 deg of horizontal. Each pass reports its line as ``c = slope * r + intercept``
in its own frame. This module turns those into lines of the input frame, bands of
a prior into each pass's frame, and the passes' accumulators into one heatmap over
(angle from vertical, signed cross-track offset), which has no singularity.

Conventions (``DESIGN.md``): rows count down, columns across; the angle ``a`` from
vertical lies in (-90, 90] deg and is positive when the lower end lies further
right; the line's unit normal is ``n = (cos a, -sin a)`` in (col, row), and the
cross-track offset is ``(P - C) . n`` for a point P on the line and the frame
centre ``C = (cols / 2, rows / 2)``.

Pure: numpy, and numba for the heatmap's gather.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

ROWS, COLUMNS = "rows", "columns"
"""The two passes: scanning rows (steep lines) and scanning columns (shallow lines)."""

#: Largest angle from the scan's own vertical that one pass searches, degrees.
PASS_HALF_RANGE_DEG = 45.0


class PassAngles(NamedTuple):
    """Slope axes of the passes, degrees from each pass's own vertical.

    Attributes
    ----------
    rows : tuple of float
        Angles from vertical searched by the row pass, ``|a| <= 45``.
    columns : tuple of float
        Angles from horizontal searched by the column pass (empty up to 45 deg):
        ``b`` with ``90 - |b| <= angle_max_deg``, ``|b| <= 45``.
    """

    rows: tuple[float, ...]
    columns: tuple[float, ...]


def pass_angles(angles_deg: tuple[float, ...], angle_max_deg: float,
                angle_step_deg: float) -> PassAngles:
    """Split the params' slope axis (``DetectorParams.angles_deg``) between the passes.

    The column pass uses the same step, counted from horizontal, so that a near-horizontal
    line is searched as finely as a near-vertical one.
    """
    limit = PASS_HALF_RANGE_DEG + 1e-9
    rows = tuple(a for a in angles_deg if abs(a) <= limit)
    if angle_max_deg <= PASS_HALF_RANGE_DEG:
        return PassAngles(rows, ())
    n = int(math.floor(PASS_HALF_RANGE_DEG / angle_step_deg + 1e-9))
    columns = tuple(k * angle_step_deg for k in range(-n, n + 1)
                    if 90.0 - abs(k * angle_step_deg) <= angle_max_deg + 1e-9)
    return PassAngles(rows, columns)


def wrap_angle_deg(angle_deg: float) -> float:
    """``angle_deg`` moved by a multiple of 180 into (-90, 90]."""
    wrapped = (angle_deg + 90.0) % 180.0 - 90.0
    return 90.0 if wrapped == -90.0 else wrapped


def angle_difference_deg(a_deg: float, b_deg: float) -> float:
    """``a - b`` for line angles, which repeat every 180 deg: in [-90, 90)."""
    return (a_deg - b_deg + 90.0) % 180.0 - 90.0


def input_angle_deg(axis: str, pass_angle_deg: float) -> float:
    """The angle from vertical, in (-90, 90], of a pass's table angle."""
    if axis == ROWS:
        return pass_angle_deg
    return 90.0 - pass_angle_deg if pass_angle_deg >= 0 else -90.0 - pass_angle_deg


class FrameScale(NamedTuple):
    """How the processing frame maps onto the input frame (``frame_scale`` makes one).

    Attributes
    ----------
    input_shape, processing_shape : (rows, cols)
    row_px, col_px : float
        Input px per processing px down and across.
    origin_px : (row, col)
        Input px of the processing frame's (0, 0): the picture's corner inside black
        bars (``letterbox``), else (0, 0).
    """

    input_shape: tuple[int, int]
    processing_shape: tuple[int, int]
    row_px: float
    col_px: float
    origin_px: tuple[float, float] = (0.0, 0.0)


def frame_scale(input_shape: tuple[int, int], processing_shape: tuple[int, int],
                picture: tuple[int, int, int, int] | None = None) -> FrameScale:
    """The ``FrameScale`` of a frame of ``input_shape`` detected at ``processing_shape``.

    ``picture`` is the ``(top, bottom, left, right)`` input-px box that was detected
    (``letterbox.PictureBox``); None is the whole frame.
    """
    top, bottom, left, right = picture or (0, input_shape[0], 0, input_shape[1])
    return FrameScale(input_shape, processing_shape, (bottom - top) / processing_shape[0],
                      (right - left) / processing_shape[1], (float(top), float(left)))


class Line(NamedTuple):
    """A line of the input frame.

    Attributes
    ----------
    angle_deg : float
        In (-90, 90]; 90 is horizontal.
    slope, intercept_px : float or None
        ``c = slope * r + intercept_px``; None for an exactly horizontal line.
    point_px : (row, col)
        A point on the line, input px.
    """

    angle_deg: float
    slope: float | None
    intercept_px: float | None
    point_px: tuple[float, float]


def input_line(axis: str, slope: float, intercept_px: float, scale: FrameScale) -> Line:
    """A pass's line ``c = slope * r + intercept_px`` (its own frame's px) in the input frame.

    The column pass's frame is the transposed processing frame: its rows are the
    processing frame's columns.
    """
    row0, col0 = scale.origin_px
    if axis == ROWS:
        input_slope = slope * scale.col_px / scale.row_px
        col_at_row0 = col0 + intercept_px * scale.col_px
        return Line(math.degrees(math.atan(input_slope)), input_slope,
                    col_at_row0 - input_slope * row0, (row0, col_at_row0))
    # row = m * (col - col0) + b in the input frame
    m = slope * scale.row_px / scale.col_px
    b = row0 + intercept_px * scale.row_px
    angle = math.degrees(math.atan2(1.0, m))
    if angle > 90.0:
        angle -= 180.0
    if m == 0.0:
        return Line(90.0, None, None, (b, col0))
    return Line(angle, 1.0 / m, col0 - b / m, (b, col0))


def input_point(axis: str, row: float, col: float, scale: FrameScale) -> tuple[float, float]:
    """A pass frame's ``(row, col)`` as input px ``(row, col)``."""
    if axis == COLUMNS:
        row, col = col, row
    return scale.origin_px[0] + row * scale.row_px, scale.origin_px[1] + col * scale.col_px


def input_points(axis: str, points: np.ndarray, scale: FrameScale) -> np.ndarray:
    """``input_point`` for an (N, 2) float32 array of ``(row, col)``: a new float32 array, or
    ``points`` itself where they are input px already (the row pass at native size)."""
    row0, col0 = scale.origin_px
    if axis == ROWS and scale.input_shape == scale.processing_shape and not (row0 or col0):
        return points
    out = np.empty_like(points)
    row, col = (1, 0) if axis == COLUMNS else (0, 1)
    np.multiply(points[:, row], np.float32(scale.row_px), out=out[:, 0])
    np.multiply(points[:, col], np.float32(scale.col_px), out=out[:, 1])
    if row0 or col0:
        out += np.array([row0, col0], np.float32)
    return out


def cross_track_px(line: Line, shape: tuple[int, int]) -> float:
    """Signed distance from the centre of a ``shape`` frame to ``line`` along its normal, px."""
    a = math.radians(line.angle_deg)
    row, col = line.point_px
    return (col - shape[1] / 2) * math.cos(a) - (row - shape[0] / 2) * math.sin(a)


def same_line(a: Line, b: Line, shape: tuple[int, int], angle_tolerance_deg: float,
              offset_tolerance_px: float) -> bool:
    """``a`` and ``b`` are one line: within ``angle_tolerance_deg`` and, in cross-track offset
    from the centre of a ``shape`` frame, within ``offset_tolerance_px``."""
    return (abs(angle_difference_deg(a.angle_deg, b.angle_deg)) <= angle_tolerance_deg
            and abs(cross_track_px(a, shape) - cross_track_px(b, shape)) <= offset_tolerance_px)


def steering_x_px(line: Line, shape: tuple[int, int]) -> float | None:
    """The column where ``line`` crosses row ``rows / 2``, or None outside the frame."""
    if line.slope is None:
        return None
    rows, cols = shape
    row, col = line.point_px
    x = col + (rows / 2 - row) * line.slope
    return x if -0.5 <= x <= cols - 0.5 else None


class Band(NamedTuple):
    """A prior's band in one pass's frame: points within ``half_width_px`` along the scan."""

    slope: float
    intercept_px: float
    half_width_px: float


def pass_band(axis: str, angle_deg: float, cross_track: float, half_width_px: float,
              scale: FrameScale) -> Band | None:
    """The band of perpendicular half width ``half_width_px`` (input px) around the line at
    ``angle_deg`` and ``cross_track`` (input px), in the pass's frame; None where that pass
    cannot hold it (the line runs along its scan lines)."""
    a = math.radians(angle_deg)
    rows, cols = scale.input_shape
    # A point of the line, from the picture's corner (the processing frame's origin).
    p_col = cols / 2 + cross_track * math.cos(a) - scale.origin_px[1]
    p_row = rows / 2 - cross_track * math.sin(a) - scale.origin_px[0]
    if axis == ROWS:
        if abs(math.cos(a)) < 1e-6:
            return None
        m = math.tan(a)
        return Band(m * scale.row_px / scale.col_px, (p_col - m * p_row) / scale.col_px,
                    half_width_px / abs(math.cos(a)) / scale.col_px)
    if abs(math.sin(a)) < 1e-6:
        return None
    m = math.cos(a) / math.sin(a)  # row = m * col + b
    return Band(m * scale.col_px / scale.row_px, (p_row - m * p_col) / scale.row_px,
                half_width_px / abs(math.sin(a)) / scale.row_px)


class HeatmapAxes(NamedTuple):
    """Axes of the line-space heatmap: ``angles_deg`` (ascending) and ``offsets_px`` (input px)."""

    angles_deg: np.ndarray
    offsets_px: np.ndarray


class LineSpaceMap:
    """Where the passes' accumulator cells fall in one (angle, cross-track offset) heatmap.

    Each heatmap cell takes the most votes of the accumulator cells whose line
    falls in it (a max, not a sum, so that the heatmap's peak is a real cell's
    count). The map is built once per geometry; a frame costs one ``gather_max``
    per pass.

    Parameters
    ----------
    passes : sequence of (axis, slopes_deg, slopes, intercepts_px)
        Each pass's table angles (degrees), their tangents and its intercept bin
        centres (its own frame's px).
    intercept_bin_px : float
        Intercept bin width, processing px: the offset bin is that many input px across.
    scale : FrameScale

    Attributes
    ----------
    cells : dict
        Per axis, an (n_slopes, n_intercepts) int32 array: each accumulator cell's
        heatmap cell as a flat index, or -1 for a line beyond the heatmap's offsets.
        Dense rather than a list of pairs: it is read in order, and takes fewer cache
        lines than the pairs' indices.
    shape : (n_angles, n_offsets)
    axes : HeatmapAxes
    """

    def __init__(self, passes, intercept_bin_px: float, scale: FrameScale):
        rows, cols = scale.input_shape
        nominal = np.array(sorted({round(input_angle_deg(axis, a), 9)
                                   for axis, slopes_deg, _, _ in passes for a in slopes_deg}))
        bin_px = intercept_bin_px * scale.col_px
        half = int(math.ceil(math.hypot(rows, cols) / 2 / bin_px))
        offsets = np.arange(-half, half + 1) * bin_px
        self.cells: dict[str, np.ndarray] = {}
        for axis, slopes_deg, slopes, intercepts in passes:
            s_index, b_index = np.meshgrid(np.arange(len(slopes)), np.arange(len(intercepts)),
                                           indexing="ij")
            angle = np.array([input_angle_deg(axis, a) for a in slopes_deg])[s_index]
            offset = self._offsets(axis, np.asarray(slopes)[s_index],
                                   np.asarray(intercepts)[b_index], angle, scale)
            row = np.searchsorted(nominal, np.round(angle, 9))
            col = np.rint(offset / bin_px).astype(np.int64) + half
            inside = (col >= 0) & (col < len(offsets))
            cells = np.where(inside, row * len(offsets) + col, -1).astype(np.int32)
            cells.flags.writeable = False  # shared by every frame of this geometry
            self.cells[axis] = cells
        self.shape = (len(nominal), len(offsets))
        self.axes = HeatmapAxes(nominal, offsets)

    @staticmethod
    def _offsets(axis, slope, intercept, angle_deg, scale: FrameScale) -> np.ndarray:
        rows, cols = scale.input_shape
        row0, col0 = scale.origin_px
        a = np.radians(angle_deg)
        if axis == ROWS:
            # The line's column at the middle row, c - cols/2 along the normal.
            col = col0 + (slope * scale.col_px / scale.row_px) * (rows / 2 - row0) \
                + intercept * scale.col_px
            return (col - cols / 2) * np.cos(a)
        row = row0 + (slope * scale.row_px / scale.col_px) * (cols / 2 - col0) \
            + intercept * scale.row_px
        return -(row - rows / 2) * np.sin(a)


@njit(cache=True, nogil=True)
def gather_max(heatmap, votes, cells):
    """Each heatmap cell as the most of itself and the votes of the accumulator cells in it.

    Parameters
    ----------
    heatmap : (n_angles, n_offsets) int32 array, C-contiguous
        Updated in place; all zero before a frame's first pass.
    votes : (n_slopes, n_intercepts) int16 or int32 array
        One pass's accumulator.
    cells : (n_slopes, n_intercepts) int32 array
        That pass's ``LineSpaceMap.cells``.
    """
    flat = heatmap.reshape(-1)
    n_slopes, n_bins = votes.shape
    for s in range(n_slopes):
        row = votes[s]
        targets = cells[s]
        # Most cells hold no vote (at row_step 10, nine in ten), and a zero changes no
        # heatmap cell: four at a time are tested and passed over, which costs less than
        # the store each cell would make, and than a branch per cell, which mispredicts.
        b = 0
        while b + 4 <= n_bins:
            if row[b] | row[b + 1] | row[b + 2] | row[b + 3]:
                for k in range(b, b + 4):
                    t = targets[k]
                    if t >= 0:
                        flat[t] = max(flat[t], row[k])
            b += 4
        for k in range(b, n_bins):
            t = targets[k]
            if t >= 0:
                flat[t] = max(flat[t], row[k])
