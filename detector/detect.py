"""``Detector.detect(gray) -> Detection``: feature points, Hough linking and the report."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from . import features, hough
from .params import DetectorParams

#: A line needs at least two points; below that nothing is reported as found.
MIN_LINE_POINTS = 2

_SIGNS = {"dark": features.DARK, "bright": features.BRIGHT}


@dataclass(frozen=True, eq=False)
class Detection:
    """One frame's result. Positions are in px of the input frame, ``(row, col)``.

    Attributes
    ----------
    found : bool
        A Hough peak with at least two voters exists.
    reliable : bool
        The peak passes the params' vote, vote-fraction and margin tests.
    steering_x_px : float or None
        Column of the line at the middle row (``rows / 2``).
    steering_offset : float or None
        ``(steering_x_px - cols/2) / (cols/2)`` clipped to [-1, 1]; negative = left.
    angle_deg : float or None
        ``degrees(atan(slope))``; positive when the lower end lies further right.
    slope, intercept_px : float or None
        The line ``c = slope * r + intercept_px``.
    ends_px : ((r0, c0), (r1, c1)) or None
        First and last voter in scan order: the visible ends.
    votes : int
        Points on the line (the peak's voters, or the refined inliers).
    total_points : int
        Feature points found in the rows used.
    threshold : float
        Gray level separating target from background. With a running background
        it is the frame's mean effective threshold (mean level minus/plus the
        contrast offset), shown against the histogram.
    contrast_offset : float
        Least difference from the running background, gray levels (0 in mean mode).
    polarity_used : {"dark", "bright"}
    rows_used, rows_bypassed : int
        Scanned rows kept, and scanned rows dropped as noisy.
    vote_fraction : float
        ``votes / (rows_used + rows_bypassed)``.
    peak_margin : float
        ``1 - runner_up / votes``, the runner-up being the best line among the
        non-voters; 0 when there is no peak.
    features : (N, 2) float32 array
        ``(row, col)`` feature points; ``voter_mask`` (N,) bool flags the voters.
    accumulator : (n_slopes, n_intercepts) int32 array
        Votes, with axes ``slopes_deg`` (degrees) and ``intercepts_px`` (bin centres, px).
    histogram : (256,) int64 array
        Gray-level counts of the rows the threshold was taken from.
    frame_shape : (rows, cols)
    timings_ms : dict
        ``threshold``, ``features``, ``hough`` and ``total``, milliseconds.
    """

    found: bool
    reliable: bool
    steering_x_px: float | None
    steering_offset: float | None
    angle_deg: float | None
    slope: float | None
    intercept_px: float | None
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
    features: np.ndarray
    voter_mask: np.ndarray
    accumulator: np.ndarray
    slopes_deg: np.ndarray
    intercepts_px: np.ndarray
    histogram: np.ndarray
    frame_shape: tuple[int, int]
    timings_ms: dict[str, float]

    _ARRAYS = ("features", "voter_mask", "accumulator", "slopes_deg", "intercepts_px",
               "histogram")

    def to_dict(self, arrays: bool = False) -> dict[str, Any]:
        """JSON-safe dict with the attribute names as keys; big arrays only if ``arrays``."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if name in self._ARRAYS:
                if arrays:
                    out[name] = value.tolist()
                continue
            if name == "ends_px" and value is not None:
                value = [list(value[0]), list(value[1])]
            elif name == "frame_shape":
                value = list(value)
            elif name == "timings_ms":
                value = dict(value)
            out[name] = value
        return out


@dataclass(frozen=True)
class _Line:
    """A candidate line for one polarity, before it becomes a Detection."""

    polarity: str
    threshold: float
    n_points: int
    rows_used: int
    rows_bypassed: int
    votes: int
    slope: float
    intercept_px: float
    mask: np.ndarray
    margin: float

    @property
    def score(self) -> float:
        return self.votes * self.margin


class _Workspace:
    """Buffers and tables for one (params, frame shape); reused across frames."""

    def __init__(self, params: DetectorParams, rows: int, cols: int):
        self.tables = hough.build_tables(rows, cols, params.angles_deg, params.intercept_bin_px)
        for table in (self.tables.slopes_deg, self.tables.intercepts_px):
            table.flags.writeable = False  # shared by every Detection of this workspace
        scanned_rows = -(-rows // params.row_step)
        # A run plus its closing gap takes at least width_min_px + 1 columns.
        capacity = scanned_rows * (cols // (params.width_min_px + 1) + 1)
        # One slot per polarity, so "auto" can keep both candidates.
        self.points = [np.zeros((capacity, 2), np.float32) for _ in range(2)]
        self.masks = [np.zeros(capacity, np.bool_) for _ in range(2)]
        self.accumulators = [np.zeros(self.tables.shape, np.int32) for _ in range(2)]
        self.hist4 = np.zeros((4, 256), np.int64)
        self.diff_hist = np.zeros(256, np.int64)
        self.background, self.difference, self.mask = (
            np.zeros((scanned_rows, cols), np.uint8) for _ in range(3))


def as_gray(image: np.ndarray) -> np.ndarray:
    """Validate a frame and return it as a C-contiguous 2-D uint8 array.

    Colour arrays (rows, cols, 3|4), taken as OpenCV's BGR(A), are converted to
    gray. Integer or float arrays are accepted when every value is a finite
    gray level in 0..255.

    Raises
    ------
    ValueError
        With a message that says what was expected.
    """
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
    return np.ascontiguousarray(_as_uint8(image))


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
        self._workspace: _Workspace | None = None
        self._workspace_key: tuple | None = None

    @property
    def params(self) -> DetectorParams:
        return self._params

    @params.setter
    def params(self, params: DetectorParams) -> None:
        if not isinstance(params, DetectorParams):
            raise ValueError(f"expected DetectorParams, got {type(params).__name__}")
        self._params = params

    def warmup(self) -> None:
        """Compile every kernel now, so the first live frame is not stalled by the JIT."""
        rows, cols = 48, 64
        frame = np.full((rows, cols), 150, np.uint8)
        frame[:, 30:34] = 40
        for params in (self._params.replace(polarity="auto"), DetectorParams.paper()):
            Detector(params).detect(frame)

    def detect(self, image: np.ndarray, polarity: str | None = None) -> Detection:
        """Find the longest near-vertical linear cluster of feature points.

        Parameters
        ----------
        image : (rows, cols) uint8 array, or a BGR(A) colour array
        polarity : {"dark", "bright", "auto"} or None
            Overrides ``params.polarity`` for this frame.

        Raises
        ------
        ValueError
            For an array that is not an image (see ``as_gray``) or an unknown polarity.
        """
        start = time.perf_counter()
        params = self._params
        polarity = params.polarity if polarity is None else polarity
        if polarity not in ("dark", "bright", "auto"):
            raise ValueError(f"polarity must be dark, bright or auto, got {polarity!r}")
        gray = as_gray(image)
        rows, cols = gray.shape
        ws = self._workspace_for(params, rows, cols)

        processed = gray[::params.row_step]
        stats_step = 1 if params.threshold_rows == "all" else params.row_step
        histogram, mean_level, sigma = features.row_statistics(
            gray, stats_step, params.threshold_mode == "background", ws.hist4, ws.diff_hist)
        if params.threshold_mode == "mean":
            offset, background = 0.0, None
        else:
            offset = max(params.contrast_min_gray, params.contrast_noise_k * sigma)
            background = features.running_background(processed, params.background_window_px,
                                                     ws.background)
        after_threshold = time.perf_counter()

        candidates = ("dark", "bright") if polarity == "auto" else (polarity,)
        features_s = hough_s = 0.0
        lines = []
        for slot, name in enumerate(candidates):
            t0 = time.perf_counter()
            sign = _SIGNS[name]
            mask = features.target_mask(processed, sign, mean_level, background, offset,
                                        ws.difference, ws.mask)
            n, rows_used, rows_bypassed = features.scan_mask(
                mask, row_step=params.row_step, width_min_px=params.width_min_px,
                width_max_px=params.width_max_px, gap_max_px=params.gap_max_px,
                noisy_row_max_points=params.noisy_row_max_points,
                drop_edge_runs=params.drop_edge_runs, points=ws.points[slot])
            t1 = time.perf_counter()
            lines.append(self._link(ws, slot, name, n, rows_used, rows_bypassed,
                                    mean_level - sign * offset))
            features_s += t1 - t0
            hough_s += time.perf_counter() - t1
        best = max(range(len(lines)), key=lambda k: (self._is_reliable(lines[k]), lines[k].score))
        timings = {"threshold": (after_threshold - start) * 1e3, "features": features_s * 1e3,
                   "hough": hough_s * 1e3, "total": (time.perf_counter() - start) * 1e3}
        return self._report(ws, best, lines[best], offset, histogram, rows, cols, timings)

    # --- internals ------------------------------------------------------------------
    def _workspace_for(self, params: DetectorParams, rows: int, cols: int) -> _Workspace:
        key = (rows, cols, params.angles_deg, params.intercept_bin_px, params.row_step,
               params.width_min_px)
        if self._workspace_key != key:
            self._workspace = _Workspace(params, rows, cols)
            self._workspace_key = key
        return self._workspace

    def _link(self, ws: _Workspace, slot: int, polarity: str, n: int, rows_used: int,
              rows_bypassed: int, threshold: float) -> _Line:
        """Hough vote, peak, voters, optional refinement and the runner-up margin."""
        params, tables = self._params, ws.tables
        points, mask, acc = ws.points[slot], ws.masks[slot], ws.accumulators[slot]
        window = params.intercept_window_bins
        hough.vote(points, n, tables, acc)
        peak_votes, s, b = hough.window_peak(acc, window)
        votes = hough.voters(points, n, tables, s, b, window, mask) if n else 0
        slope = float(tables.slopes[s])
        intercept = tables.intercept_min_px + (b + window / 2) * tables.intercept_bin_px
        if params.refine and votes >= MIN_LINE_POINTS:
            slope, intercept, votes = hough.refine(points, n, mask, slope, intercept,
                                                   window * tables.intercept_bin_px / 2)
        margin = 0.0
        if votes >= MIN_LINE_POINTS:
            rest = hough.runner_up(points, n, mask, tables, acc, window)
            margin = max(0.0, 1.0 - rest / votes)
        return _Line(polarity, threshold, n, rows_used, rows_bypassed, votes, slope,
                     intercept, mask, margin)

    def _is_reliable(self, line: _Line) -> bool:
        p = self._params
        scanned = line.rows_used + line.rows_bypassed
        return (line.votes >= max(p.min_votes, MIN_LINE_POINTS)
                and line.votes >= p.min_vote_fraction * scanned
                and line.margin >= p.min_peak_margin)

    def _report(self, ws: _Workspace, slot: int, line: _Line, offset: float,
                histogram: np.ndarray, rows: int, cols: int,
                timings_ms: dict[str, float]) -> Detection:
        n = line.n_points
        pts = ws.points[slot][:n].copy()
        found = line.votes >= MIN_LINE_POINTS
        mask = ws.masks[slot][:n].copy() if found else np.zeros(n, np.bool_)
        scanned = line.rows_used + line.rows_bypassed
        position: dict[str, Any] = dict(steering_x_px=None, steering_offset=None,
                                        angle_deg=None, slope=None, intercept_px=None,
                                        ends_px=None)
        if found:
            steering = line.slope * (rows / 2) + line.intercept_px
            voter_rows = np.flatnonzero(mask)
            first, last = pts[voter_rows[0]], pts[voter_rows[-1]]
            position = dict(
                steering_x_px=float(steering),
                steering_offset=float(np.clip((steering - cols / 2) / (cols / 2), -1.0, 1.0)),
                angle_deg=math.degrees(math.atan(line.slope)),
                slope=float(line.slope), intercept_px=float(line.intercept_px),
                ends_px=((float(first[0]), float(first[1])), (float(last[0]), float(last[1]))))
        return Detection(
            found=found, reliable=found and self._is_reliable(line), **position,
            votes=int(line.votes) if found else 0, total_points=int(n),
            threshold=float(line.threshold), contrast_offset=float(offset),
            polarity_used=line.polarity, rows_used=int(line.rows_used),
            rows_bypassed=int(line.rows_bypassed),
            vote_fraction=float(line.votes / scanned) if found and scanned else 0.0,
            peak_margin=float(line.margin) if found else 0.0,
            features=pts, voter_mask=mask, accumulator=ws.accumulators[slot].copy(),
            slopes_deg=ws.tables.slopes_deg, intercepts_px=ws.tables.intercepts_px,
            histogram=histogram, frame_shape=(rows, cols), timings_ms=timings_ms)
