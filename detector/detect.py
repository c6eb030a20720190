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

POLARITY_SIGNS = {"dark": features.DARK, "bright": features.BRIGHT}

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
    accumulator : (n_slopes, n_intercepts) int32 array, or None
        Votes (None when detected ``with_accumulator=False``), with axes ``slopes_deg`` (degrees) and ``intercepts_px`` (bin centres, px).
    histogram : (256,) int64 array
        Gray-level counts of the rows the threshold was taken from.
    frame_shape : (rows, cols)
    timings_ms : dict
        ``threshold`` (histogram and noise estimate), ``features`` (running
        background, segmentation and run scan), ``hough`` (votes, peak,
        refinement, runner-up) and ``total``, milliseconds.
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
    accumulator: np.ndarray | None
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
                    out[name] = None if value is None else value.tolist()
                continue
            if name == "ends_px" and value is not None:
                value = [list(value[0]), list(value[1])]
            elif name == "frame_shape":
                value = list(value)
            elif name == "timings_ms":
                value = dict(value)
            out[name] = value
        return out


class _Workspace:
    """Buffers and tables for one (params, frame shape); reused across frames."""

    def __init__(self, params: DetectorParams, rows: int, cols: int):
        self.tables = hough.build_tables(rows, cols, params.angles_deg, params.intercept_bin_px,
                                         params.row_step)
        for table in (self.tables.slopes_deg, self.tables.intercepts_px):
            table.flags.writeable = False  # shared by every Detection of this workspace
        scanned_rows = -(-rows // params.row_step)
        # A run plus its closing gap takes at least width_min_px + 1 columns.
        capacity = scanned_rows * (cols // (params.width_min_px + 1) + 1)
        # One slot per polarity, so "auto" can keep both candidates.
        self.points = [np.zeros((capacity, 2), np.float32) for _ in range(2)]
        self.masks = [np.zeros(capacity, np.bool_) for _ in range(2)]
        # Each point votes once per cell, and one row's points in one intercept bin lie
        # width_min_px + 1 px apart at least: int16 counts cannot overflow below that
        # bound, and take half the cache lines to clear, vote into and search.
        cell_votes_max = scanned_rows * -(-params.intercept_bin_px // (params.width_min_px + 1))
        votes_dtype = np.int16 if cell_votes_max <= np.iinfo(np.int16).max else np.int32
        self.accumulators = [np.zeros(self.tables.shape, votes_dtype) for _ in range(2)]
        self.scratch = np.zeros(self.tables.shape, votes_dtype)
        self.shape = (rows, cols)
        self.hist4 = np.zeros((4, 256), np.int32)
        self.diff_hist = np.zeros(256, np.int32)
        self.level_row = np.zeros((1, cols), np.uint8)
        # "auto" keeps each processed row's background for the second polarity.
        self.backgrounds = np.zeros((scanned_rows, cols), np.uint8)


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


def _keep_band(points: np.ndarray, n: int, prior: Any) -> int:
    """Compact the first ``n`` points to those within ``prior.half_width_px`` of its line."""
    head = points[:n]
    keep = np.abs(head[:, 1] - (float(prior.slope) * head[:, 0] + float(prior.intercept_px))) \
        <= float(prior.half_width_px)
    kept = int(np.count_nonzero(keep))
    if kept < n:
        head[:kept] = head[keep]
    return kept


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
        frame = np.full((48, 64), 150, np.uint8)
        frame[:, 30:34] = 40
        for params in (self._params.replace(polarity="auto"), DetectorParams.paper()):
            Detector(params).detect(frame)

    def detect(self, image: np.ndarray, polarity: str | None = None, *,
               with_accumulator: bool = True, prior: Any = None) -> Detection:
        """Find the longest near-vertical linear cluster of feature points.

        Parameters
        ----------
        image : (rows, cols) uint8 array, or a BGR(A) colour array
        polarity : {"dark", "bright", "auto"} or None
            Overrides ``params.polarity`` for this frame.
        with_accumulator : bool
            Copy the accumulator into the result. Without it ``accumulator`` is
            None and a frame allocates nothing in proportion to the accumulator.
        prior : object or None
            What past frames tell (e.g. ``track.TrackPrior``): any object with
            ``slope``, ``intercept_px`` and ``half_width_px``, and optionally
            ``polarity`` and ``contrast_gray``. When ``half_width_px`` is not
            None, only feature points within that many px (along the row) of the
            line ``c = slope * r + intercept_px`` vote, and ``total_points``,
            ``features`` and the runner-up are those of the band. With
            ``polarity`` "dark" or "bright" and ``polarity="auto"``, that
            polarity's line is kept unless only the other one is reliable. With
            ``contrast_gray`` (gray levels) in background mode, the contrast
            offset is at least ``PRIOR_CONTRAST_SHARE`` of it. None (the default)
            changes nothing.

        Raises
        ------
        ValueError
            For an array that is not an image (see ``as_gray``) or an unknown polarity.
        """
        start = time.perf_counter()
        params = self._params
        polarity = params.polarity if polarity is None else polarity
        if polarity not in POLARITY_SIGNS and polarity != "auto":
            raise ValueError(f"polarity must be dark, bright or auto, got {polarity!r}")
        gray = as_gray(image)
        rows, cols = gray.shape
        ws = self._workspace_for(params, rows, cols)

        histogram, mean_level, sigma = features.row_statistics(
            gray, 1 if params.threshold_rows == "all" else params.row_step,
            params.threshold_mode == "background", ws.hist4, ws.diff_hist)
        if params.threshold_mode == "mean":
            offset, window = 0.0, None
        else:
            offset = max(params.contrast_min_gray, params.contrast_noise_k * sigma)
            prior_contrast = getattr(prior, "contrast_gray", None) if prior is not None else None
            if prior_contrast is not None:
                offset = max(offset, PRIOR_CONTRAST_SHARE * float(prior_contrast))
            window = params.background_window_px
        after_threshold = time.perf_counter()

        candidates = ("dark", "bright") if polarity == "auto" else (polarity,)
        keep_backgrounds = window is not None and len(candidates) > 1
        levels = ws.backgrounds if keep_backgrounds else ws.level_row
        features_s = hough_s = 0.0
        found = []
        for slot, name in enumerate(candidates):
            t0 = time.perf_counter()
            scan = features.scan_rows(
                gray, row_step=params.row_step, sign=POLARITY_SIGNS[name],
                threshold=mean_level, background_window_px=window, contrast_offset=offset,
                width_min_px=params.width_min_px, width_max_px=params.width_max_px,
                gap_max_px=params.gap_max_px, noisy_row_max_points=params.noisy_row_max_points,
                drop_edge_runs=params.drop_edge_runs, points=ws.points[slot],
                levels=levels, levels_ready=keep_backgrounds and slot > 0)
            if prior is not None and getattr(prior, "half_width_px", None) is not None:
                scan = (_keep_band(ws.points[slot], scan[0], prior), scan[1], scan[2])
            t1 = time.perf_counter()
            line = hough.link(ws.points[slot], scan[0], ws.tables, ws.accumulators[slot],
                              ws.scratch, params.intercept_window_bins,
                              REFINE_ITERATIONS if params.refine else 0, ws.masks[slot])
            found.append((slot, name, scan, line, self._reliability(scan, line)))
            features_s += t1 - t0
            hough_s += time.perf_counter() - t1
        if len(found) == 1:
            chosen = found[0]
        else:
            # Reliable first, then the prior's polarity, then votes x margin.
            preferred = getattr(prior, "polarity", None) if prior is not None else None
            chosen = max(found, key=lambda c: (c[4][0], c[1] == preferred, c[3].votes * c[4][2]))
        slot, name, scan, line, reliability = chosen
        timings = {"threshold": (after_threshold - start) * 1e3, "features": features_s * 1e3,
                   "hough": hough_s * 1e3}
        detection = self._report(ws, slot, name, scan, line, reliability, mean_level, offset,
                                 histogram, with_accumulator, timings)
        timings["total"] = (time.perf_counter() - start) * 1e3
        return detection

    # --- internals ------------------------------------------------------------------
    def _workspace_for(self, params: DetectorParams, rows: int, cols: int) -> _Workspace:
        key = (rows, cols, params.angles_deg, params.intercept_bin_px, params.row_step,
               params.width_min_px)
        if self._workspace_key != key:
            self._workspace = _Workspace(params, rows, cols)
            self._workspace_key = key
        return self._workspace

    def _reliability(self, scan: tuple[int, int, int], line: hough.Link
                     ) -> tuple[bool, float, float]:
        """``(reliable, vote_fraction, peak_margin)`` of a candidate line.

        A refined line that left the searched angle range is never reliable: the
        Hough transform did not compare it with its rivals at that angle.
        """
        p = self._params
        if line.votes < MIN_LINE_POINTS:
            return False, 0.0, 0.0
        scanned_rows = scan[1] + scan[2]
        fraction = line.votes / scanned_rows
        margin = max(0.0, 1.0 - line.runner_up / line.votes)
        in_range = abs(math.degrees(math.atan(line.slope))) <= p.angle_max_deg + p.angle_step_deg
        reliable = (in_range and line.votes >= p.min_votes
                    and fraction >= p.min_vote_fraction and margin >= p.min_peak_margin
                    and fraction * margin >= p.min_line_score)
        return reliable, fraction, margin

    def _report(self, ws: _Workspace, slot: int, polarity: str, scan: tuple[int, int, int],
                line: hough.Link, reliability: tuple[bool, float, float], mean_level: float,
                offset: float, histogram: np.ndarray, with_accumulator: bool,
                timings_ms: dict[str, float]) -> Detection:
        n, rows_used, rows_bypassed = scan
        rows, cols = ws.shape
        reliable, fraction, margin = reliability
        found = line.votes >= MIN_LINE_POINTS
        points = ws.points[slot][:n].copy()
        if found:
            slope, intercept = line.slope, line.intercept_px
            steering = slope * (rows / 2) + intercept
            steering_offset = min(1.0, max(-1.0, (steering - cols / 2) / (cols / 2)))
            angle = math.degrees(math.atan(slope))
            ends = line.ends_px
            mask = ws.masks[slot][:n].copy()
        else:
            slope = intercept = steering = steering_offset = angle = ends = None
            mask = np.zeros(n, np.bool_)
        return _new_frozen(Detection, {
            "found": found, "reliable": reliable, "steering_x_px": steering,
            "steering_offset": steering_offset, "angle_deg": angle, "slope": slope,
            "intercept_px": intercept, "ends_px": ends, "votes": line.votes if found else 0,
            "total_points": n, "threshold": mean_level - POLARITY_SIGNS[polarity] * offset,
            "contrast_offset": offset, "polarity_used": polarity, "rows_used": rows_used,
            "rows_bypassed": rows_bypassed, "vote_fraction": fraction, "peak_margin": margin,
            "features": points, "voter_mask": mask,
            "accumulator": ws.accumulators[slot].astype(np.int32) if with_accumulator else None,
            "slopes_deg": ws.tables.slopes_deg, "intercepts_px": ws.tables.intercepts_px,
            "histogram": histogram, "frame_shape": (rows, cols), "timings_ms": timings_ms})
