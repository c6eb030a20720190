"""The OpenCV baseline every method is measured against: blur, Canny, ``cv2.HoughLines``.

:class:`OpenCVBaseline` answers like ``Detector`` (``detect(gray, polarity)``) with the
fields the scoring reads; :func:`single_threaded_opencv` pins OpenCV to one core so that
it is timed on the same terms as the single-threaded detector.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from .detect import Detection
from .params import DetectorParams


@dataclass(frozen=True)
class BaselineResult:
    """What the scoring reads from a detection, as the baseline produces it.

    Attributes
    ----------
    found, reliable : bool
        Equal: a line is only returned above the vote threshold.
    steering_x_px : float or None
        Column of the line at the middle row, px; None when it crosses that row
        outside the frame (or is horizontal).
    angle_deg : float or None
        Angle from vertical in (-90, 90], degrees; positive when the lower end lies
        further right.
    votes : int
        Accumulator votes of the line (edge pixels on it).
    timings_ms : dict
        ``blur`` (including the median), ``canny``, ``hough`` and ``total``, ms.
    cross_track_px : float or None
        Signed distance from the frame centre to the line along ``n = (cos a, -sin a)``
        in (col, row), px.
    ends_px : None
        Always: ``cv2.HoughLines`` returns whole lines, not segments.
    """

    found: bool
    reliable: bool
    steering_x_px: float | None
    angle_deg: float | None
    votes: int
    timings_ms: dict[str, float]
    cross_track_px: float | None = None
    ends_px: None = None


def rho_theta_to_line(rho_px: float, theta_rad: float) -> tuple[float, float]:
    """Convert an OpenCV Hough line to the project's ``c = slope * r + intercept_px``.

    OpenCV's line is ``x cos(theta) + y sin(theta) = rho`` with x the column and
    y the row, so ``c = rho / cos(theta) - tan(theta) * r``.

    Parameters
    ----------
    rho_px : float
        Signed distance of the line from the top-left corner, px.
    theta_rad : float
        Angle of the line's normal from the column axis, radians; near 0 or pi
        for a near-vertical line (never pi/2, which is horizontal).

    Returns
    -------
    slope : float
        Column px per row px.
    intercept_px : float
        Column of the line at row 0, px.
    """
    return -math.tan(theta_rad), rho_px / math.cos(theta_rad)


def rho_theta_to_contract(rho_px: float, theta_rad: float,
                          shape: tuple[int, int]) -> tuple[float, float]:
    """Convert an OpenCV Hough line to the contract's ``(angle_deg, cross_track_px)``.

    OpenCV's normal ``(cos theta, sin theta)`` in (col, row) is the contract's
    ``n = (cos a, -sin a)`` with ``a = -theta`` for theta below 90 deg, and its
    opposite with ``a = 180 deg - theta`` from 90 deg on (so that a lies in (-90, 90]).

    Parameters
    ----------
    rho_px, theta_rad : float
        OpenCV's line ``x cos(theta) + y sin(theta) = rho``, theta in [0, pi).
    shape : (rows, cols) of the frame.

    Returns
    -------
    angle_deg : float
        In (-90, 90].
    cross_track_px : float
        Signed distance from the frame centre ``(cols / 2, rows / 2)``, px.
    """
    rows, cols = shape
    from_centre = rho_px - (cols / 2) * math.cos(theta_rad) - (rows / 2) * math.sin(theta_rad)
    if theta_rad < math.pi / 2:
        return -math.degrees(theta_rad), from_centre
    return 180.0 - math.degrees(theta_rad), -from_centre


CANNY_RULES: tuple[str, ...] = ("noise", "median")

#: The "noise" rule's high Canny threshold, in multiples of the median gradient
#: magnitude. Picked on scene_set seed 1, not on the evaluation's seed 0 (nor its
#: extra negatives): 2.5-3 scored best; lower lets sensor noise through, higher
#: loses faint targets.
NOISE_RULE_FACTOR = 3.0

#: Both rules take their statistic from one row in this many: a median barely
#: changes, and the baseline should not pay for a full-frame pass it does not need.
THRESHOLD_SAMPLE_ROW_STEP = 8


class OpenCVBaseline:
    """The textbook pipeline: 5x5 Gaussian blur, Canny, ``cv2.HoughLines``.

    ``cv2.HoughLines`` (1 px, 1 deg) is called twice, for normals in [0, 25 deg]
    and [155 deg, 180 deg), which is the +-25 deg band around vertical (with
    ``angle_max_deg`` 90: once, over every orientation); the line
    with more votes wins (OpenCV returns each call's strongest line first). The
    vote threshold is a quarter of the frame height, so a returned line spans at
    least a quarter of the frame in edge pixels and ``found`` and ``reliable``
    mean the same.

    Canny's thresholds follow one of two rules:

    * ``"noise"`` (the baseline, "opencv"): high = ``NOISE_RULE_FACTOR`` times
      the median L1 gradient magnitude (the sensor-noise level on a mostly
      empty frame), low = half of it. The factor was chosen on scene_set seed
      1, not on the evaluation's frames.
    * ``"median"`` (a reference, "opencv_median"): the common rule, 0.66 and
      1.33 times the median gray level of the blurred frame. It scales with the
      background's brightness, not with the target's contrast: on a background
      of gray level 130 the high threshold is 172, which a target needs about
      85 gray levels of contrast to reach, so at underwater contrasts it finds
      almost no edges. It is faster only because it then has almost nothing
      to vote for.

    Canny marks both edges of a cable, so the line is usually one of its edges:
    the steering is off by about half the target's width, which is within the
    hit tolerance for thin targets but not for wide ones.

    Parameters
    ----------
    canny_rule : {"noise", "median"}
    angle_max_deg : float
        Largest line angle from vertical searched, degrees; 90 for any orientation.
    votes_fraction : float
        Vote threshold as a fraction of the frame height.
    """

    def __init__(self, canny_rule: str = "noise", angle_max_deg: float = 25.0,
                 votes_fraction: float = 0.25):
        if canny_rule not in CANNY_RULES:
            raise ValueError(f"canny_rule must be one of {', '.join(CANNY_RULES)}, got {canny_rule!r}")
        self.canny_rule = canny_rule
        step = math.radians(1.0)
        self._theta_step_rad = step
        # OpenCV includes max_theta when the span is a whole number of steps; the second
        # band stops half a step short of pi, whose line is theta = 0's, already searched.
        if angle_max_deg >= 90.0:
            self._theta_bands_rad = ((0.0, math.pi - step / 2),)
        else:
            self._theta_bands_rad = ((0.0, math.radians(angle_max_deg)),
                                     (math.pi - math.radians(angle_max_deg), math.pi - step / 2))
        self._votes_fraction = votes_fraction

    def detect(self, gray: np.ndarray, polarity: str | None = None) -> BaselineResult:
        """Find the strongest edge line within the angle range.

        Parameters
        ----------
        gray : (rows, cols) uint8 array
        polarity : ignored; edges have no polarity. Accepted so every method is
            called the same way.

        Returns
        -------
        BaselineResult
        """
        start = time.perf_counter()
        rows, cols = gray.shape[:2]
        blurred = cv2.GaussianBlur(gray, (5, 5), 0)
        lower, upper = (_median_rule(blurred) if self.canny_rule == "median"
                        else _noise_rule(blurred))
        after_blur = time.perf_counter()
        edges = cv2.Canny(blurred, lower, upper)
        after_canny = time.perf_counter()
        best = None
        for low, high in self._theta_bands_rad:
            lines = cv2.HoughLinesWithAccumulator(edges, 1.0, self._theta_step_rad,
                                                  int(rows * self._votes_fraction),
                                                  min_theta=low, max_theta=high)
            if lines is not None and len(lines):
                rho, theta, votes = (float(v) for v in lines.reshape(-1, 3)[0])
                if best is None or votes > best[2]:
                    best = (rho, theta, votes)
        end = time.perf_counter()
        timings = {"blur": (after_blur - start) * 1e3, "canny": (after_canny - after_blur) * 1e3,
                   "hough": (end - after_canny) * 1e3, "total": (end - start) * 1e3}
        if best is None:
            return BaselineResult(False, False, None, None, 0, timings)
        angle_deg, cross_track = rho_theta_to_contract(best[0], best[1], (rows, cols))
        steering = None
        cos_a = math.cos(math.radians(angle_deg))
        if abs(cos_a) > 1e-9 and 0 <= cols / 2 + cross_track / cos_a <= cols - 1:
            steering = cols / 2 + cross_track / cos_a
        return BaselineResult(True, True, steering, angle_deg, int(best[2]), timings,
                              cross_track_px=cross_track)


def _median_rule(blurred: np.ndarray) -> tuple[float, float]:
    """Canny thresholds 0.66 and 1.33 times the median gray level, on a subsample of rows."""
    sample = blurred[::THRESHOLD_SAMPLE_ROW_STEP]
    cumulative = cv2.calcHist([sample], [0], None, [256], [0, 256]).ravel().cumsum()
    median = float(np.searchsorted(cumulative, cumulative[-1] / 2))
    return max(0.0, 0.66 * median), min(255.0, 1.33 * median)


def _noise_rule(blurred: np.ndarray) -> tuple[float, float]:
    """Canny thresholds from the median L1 gradient magnitude, on a subsample of rows.

    The magnitude is Canny's own (3x3 Sobel, |gx| + |gy|), so the scales match. It
    saturates at 255 in uint8, which leaves the median (a noise level of a few
    gray levels) exact.
    """
    sample = blurred[::THRESHOLD_SAMPLE_ROW_STEP]
    magnitude = cv2.add(cv2.convertScaleAbs(cv2.Sobel(sample, cv2.CV_16S, 1, 0)),
                        cv2.convertScaleAbs(cv2.Sobel(sample, cv2.CV_16S, 0, 1)))
    cumulative = cv2.calcHist([magnitude], [0], None, [256], [0, 256]).ravel().cumsum()
    median = float(np.searchsorted(cumulative, cumulative[-1] / 2))
    upper = NOISE_RULE_FACTOR * max(median, 1.0)
    return upper / 2, upper


@contextlib.contextmanager
def single_threaded_opencv() -> Iterator[None]:
    """Run OpenCV on one thread inside the block (fair timing on one core), then restore."""
    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


class BaselineDetector:
    """The OpenCV baseline behind ``Detector``'s interface, for comparisons in the live
    service: its tracker, guidance and sinks then run on the baseline's line.

    ``detect`` returns a :class:`~cabletrack.detector.detect.Detection` with the baseline's
    line (``reliable`` = ``found``: above the vote threshold), no feature points, no
    visible ends (``cv2.HoughLines`` gives whole lines), a 1 x 1 empty accumulator and the
    frame's histogram; ``threshold`` is the frame's mean gray level, as the baseline has
    none. Only ``angle_max_deg`` of the params applies.
    """

    def __init__(self, params: DetectorParams):
        self.params = params

    @property
    def params(self) -> DetectorParams:
        return self._params

    @params.setter
    def params(self, params: DetectorParams) -> None:
        self._params = params
        self._baseline = OpenCVBaseline(angle_max_deg=min(params.angle_max_deg, 90.0))

    def warmup(self) -> None:
        """Nothing to compile."""

    def detect(self, gray: np.ndarray, polarity: str | None = None, prior: object = None) -> Detection:
        """The baseline's line in ``gray`` ((rows, cols) uint8) as a Detection; ``polarity``
        names the polarity reported (edges have none) and ``prior`` is ignored."""
        rows, cols = gray.shape
        r = self._baseline.detect(gray)
        histogram = np.bincount(gray.ravel(), minlength=256).astype(np.int64)
        limit = int(rows * self._baseline._votes_fraction)
        polarity = polarity or self._params.polarity
        found = r.found
        line = _line_fields(r.angle_deg, r.cross_track_px, r.steering_x_px, (rows, cols)) if found else \
            dict.fromkeys(("steering_x_px", "steering_offset", "angle_deg", "slope", "intercept_px",
                           "cross_track_px"))
        return Detection(
            found=found, reliable=found, **line, ends_px=None, votes=r.votes, total_points=0,
            threshold=float(gray.mean()), contrast_offset=0.0,
            polarity_used=polarity if polarity in ("dark", "bright") else "dark",
            rows_used=rows, rows_bypassed=0, vote_fraction=r.votes / rows if found else 0.0,
            peak_margin=1.0 if found else 0.0,
            reliability_checks=[{"name": "votes", "value": float(r.votes), "limit": float(limit), "passed": found}],
            unreliable_reason=None if found else
            f"no edge line reached {limit} votes (a quarter of the frame's height) in Canny's edges",
            features=np.zeros((0, 2), np.float32), voter_mask=np.zeros(0, np.bool_),
            accumulator=np.zeros((1, 1), np.int32), angles_deg=np.zeros(1), offsets_px=np.zeros(1),
            histogram=histogram, frame_shape=(rows, cols), processing_shape=(rows, cols),
            timings_ms=dict(r.timings_ms))


def _line_fields(angle_deg: float, cross_track_px: float, steering_x_px: float | None,
                 shape: tuple[int, int]) -> dict[str, float | None]:
    """Detection's position fields of the line at ``angle_deg`` and ``cross_track_px``."""
    rows, cols = shape
    slope = None if angle_deg == 90.0 else math.tan(math.radians(angle_deg))
    # c = slope * r + intercept through the point cross_track_px along n from the centre.
    a = math.radians(angle_deg)
    centre_c, centre_r = cols / 2 + cross_track_px * math.cos(a), rows / 2 - cross_track_px * math.sin(a)
    intercept = None if slope is None else centre_c - slope * centre_r
    offset = None if steering_x_px is None else min(1.0, max(-1.0, (steering_x_px - cols / 2) / (cols / 2)))
    return {"steering_x_px": steering_x_px, "steering_offset": offset, "angle_deg": angle_deg, "slope": slope,
            "intercept_px": intercept, "cross_track_px": cross_track_px}
