"""Accuracy against ground truth: ``cabletrack evaluate [--n N] [--negatives N] [--json]``.

Every method sees the same frames: a fixed, seeded, condition-balanced set of
generated scenes (``synthetic.scene_set``), a fixed, seeded set of extra
negative scenes (:func:`extra_negative_specs`, ``n`` of them unless told
otherwise) and every ``frame_step``-th frame of each bundled clip. A clip is
read from ``sample_videos/<name>.mp4`` and its ``.json`` sidecar when both
exist (so the codec's artefacts are part of the test); otherwise the same
frames are regenerated in memory with ``synthetic.video_frames``. The output
says which.

Methods: the paper preset, the default preset, the OpenCV baseline "opencv"
(:class:`OpenCVBaseline`: blur, Canny with thresholds from the gradient noise
level, ``cv2.HoughLines`` within +-25 deg of vertical) and, as a reference row
only, "opencv_median": the same pipeline with the common median rule for
Canny's thresholds. The median rule is not the named baseline because it finds
almost no edges at underwater contrasts (see the class). Each method is given
the polarity the vehicle controller would announce (:func:`controller_polarity`).

Scoring (one function, :func:`score_frame`, for every method)
--------------------------------------------------------------
Each frame falls in exactly one class (:func:`frame_kind`):

* **positive**: a target within the paper's +-25 deg search range
  (``truth.in_range``). A *hit* is found, reliable and within
  ``HIT_TOLERANCE_FRACTION`` (2 %) of the frame width of the true steering
  column. Steering and angle errors are taken over the *found* positives,
  reliable or not.
* **negative**: no target. A *false reliable* is a reliable line on it. The
  condition-balanced set holds only one negative in ``len(CONDITIONS)``, too few
  to resolve a false-reliable rate of 0.02, hence the extra negative scenes. The
  headline rate is over every negative (scene set, extra set and clips) and is
  printed with its count ``k/N`` and a one-sided 95 % Clopper-Pearson upper
  bound (:func:`clopper_pearson_upper`).
* **tilt_out**: a target tilted beyond +-25 deg. It is neither a positive nor a
  negative in the headline numbers: it lies outside the paper's search range,
  so missing it is no failure, yet the line is really there, so a reliable
  answer is not a false alarm either. Its reliable rate (how often a controller
  is handed a steering value for such a frame) and its hit rate (how often that
  value is right, e.g. after a refinement that leaves the search range) are
  reported on their own.

This module does no file I/O except :func:`read_sample_clip`, which reads a
bundled clip; only :func:`main` prints.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from cabletrack.resources import bundled_clips_dir

from .detect import Detector
from .params import DetectorParams
from .track import Tracker, TrackerParams
from .synthetic import (CONDITIONS, SAMPLE_SCENARIOS, VIDEO_SCENARIOS, SceneSpec, SceneTruth,
                        random_spec, render_scene, scene_set, video_frames)

#: The bundled clips of a checkout, or None: an install without them scores regenerated clips.
SAMPLE_VIDEOS_DIR: Path | None = bundled_clips_dir()

#: A hit lies within this fraction of the frame width of the true steering column.
HIT_TOLERANCE_FRACTION = 0.02

#: Every this-many-th clip frame is scored: neighbouring frames are nearly equal,
#: so this keeps the run short without losing the clips' variety.
CLIP_FRAME_STEP = 3

#: Frame size of the generated scene set (the bundled clips keep their own).
SCENE_SHAPE = (480, 640)

POSITIVE, NEGATIVE, TILT_OUT = "positive", "negative", "tilt_out"
SCENES_SOURCE = "scenes"
NEGATIVES_SOURCE = "negatives"

#: Salt of the extra negatives' seed stream: spec ``i`` is drawn from
#: ``default_rng([seed, NEGATIVES_STREAM, i])``, never from the scene set's
#: ``default_rng([seed, i])``, so adding negatives leaves the scene set unchanged.
NEGATIVES_STREAM = 0x6E6567  # "neg"

#: Confidence of the upper bound printed for the false-reliable rate (one-sided).
CONFIDENCE = 0.95

#: Accuracy targets of issue 2, section 5, for the default preset (printed, not enforced).
TARGET_HIT_RATE = 0.95
TARGET_FALSE_RELIABLE = 0.02
GENERATED_ORIGIN = "generated in memory"


# --- the OpenCV baseline ----------------------------------------------------------------

@dataclass(frozen=True)
class BaselineResult:
    """What the scoring reads from a detection, as the baseline produces it.

    Attributes
    ----------
    found, reliable : bool
        Equal: a line is only returned above the vote threshold.
    steering_x_px : float or None
        Column of the line at the middle row, px.
    angle_deg : float or None
        Angle from vertical, degrees; positive when the lower end lies further right.
    votes : int
        Accumulator votes of the line (edge pixels on it).
    timings_ms : dict
        ``blur`` (including the median), ``canny``, ``hough`` and ``total``, ms.
    """

    found: bool
    reliable: bool
    steering_x_px: float | None
    angle_deg: float | None
    votes: int
    timings_ms: dict[str, float]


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
    and [155 deg, 180 deg), which is the +-25 deg band around vertical; the line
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
        Largest line angle from vertical searched, degrees.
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
        self._theta_bands_rad = ((0.0, math.radians(angle_max_deg)),
                                 (math.pi - math.radians(angle_max_deg), math.pi - step / 2))
        self._votes_fraction = votes_fraction

    def detect(self, gray: np.ndarray, polarity: str | None = None) -> BaselineResult:
        """Find the strongest near-vertical edge line.

        Parameters
        ----------
        gray : (rows, cols) uint8 array
        polarity : ignored; edges have no polarity. Accepted so every method is
            called the same way.
        """
        start = time.perf_counter()
        rows = gray.shape[0]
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
        slope, intercept = rho_theta_to_line(best[0], best[1])
        return BaselineResult(True, True, slope * rows / 2 + intercept,
                              math.degrees(math.atan(slope)), int(best[2]), timings)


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


class LineMethod(Protocol):
    """Anything scored here: ``Detector`` and ``OpenCVBaseline``."""

    def detect(self, gray: np.ndarray, polarity: str | None = None) -> Any: ...


def evaluation_methods() -> dict[str, LineMethod]:
    """The rows of the table, by name: both presets, the OpenCV baseline (noise rule)
    and the median-rule reference."""
    return {"paper": Detector(DetectorParams.paper()),
            "default": Detector(DetectorParams.default()),
            "opencv": OpenCVBaseline("noise"),
            "opencv_median": OpenCVBaseline("median")}


#: Each of the default preset's departures from the paper, undone one at a time.
ABLATIONS: dict[str, dict[str, Any]] = {
    "-background": {"threshold_mode": "mean"},
    "-gaps": {"gap_max_px": 0},
    "-edge_runs": {"drop_edge_runs": False},
    "-window": {"intercept_window_bins": 1},
    "-refine": {"refine": False},
    "-line_score": {"min_line_score": 0.0},
    "-margin": {"min_peak_margin": 0.0, "min_line_score": 0.0},
    "-fraction": {"min_vote_fraction": 0.0, "min_line_score": 0.0},
}


def ablation_methods() -> dict[str, LineMethod]:
    """The default preset, then the default with each of ``ABLATIONS`` undone."""
    methods: dict[str, LineMethod] = {"default": Detector(DetectorParams.default())}
    for suffix, overrides in ABLATIONS.items():
        methods["default" + suffix] = Detector(DetectorParams.default(**overrides))
    return methods


@contextlib.contextmanager
def single_threaded_opencv() -> Iterator[None]:
    """Run OpenCV on one thread inside the block (fair timing on one core), then restore."""
    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


# --- frames -------------------------------------------------------------------------------

@dataclass(frozen=True)
class ClipSource:
    """Where one clip's frames came from.

    Attributes
    ----------
    name : str
        The ``SAMPLE_SCENARIOS`` key.
    origin : str
        ``"sample_videos/<name>.mp4"`` or ``GENERATED_ORIGIN``.
    frame_step : int
        Every ``frame_step``-th frame is scored.
    """

    name: str
    origin: str
    frame_step: int


def controller_polarity(truth: SceneTruth) -> str:
    """The polarity the vehicle controller would announce for this frame.

    The controller knows its lights (the paper's constraint 2c), not whether a
    target is present: "bright" under the spotlight, "dark" in natural light,
    on negatives too.
    """
    return "bright" if truth.lighting == "spotlight" else "dark"


def frame_kind(truth: SceneTruth) -> str:
    """``POSITIVE``, ``NEGATIVE`` or ``TILT_OUT`` (see the module docstring)."""
    if not truth.has_target:
        return NEGATIVE
    return POSITIVE if truth.in_range else TILT_OUT


def truth_from_dict(data: dict[str, Any]) -> SceneTruth:
    """Inverse of ``SceneTruth.to_dict`` (a sidecar's per-frame entry)."""
    ends = data.get("ends_px")
    return SceneTruth(**{**data, "conditions": tuple(data["conditions"]),
                         "ends_px": None if ends is None else (tuple(ends[0]), tuple(ends[1]))})


def read_sample_clip(name: str, frame_step: int,
                     directory: Path | None = SAMPLE_VIDEOS_DIR) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """Every ``frame_step``-th frame of a bundled clip with its sidecar truth.

    Reads ``<directory>/<name>.mp4`` and ``<name>.json``; stops at the shorter
    of the two.

    Yields
    ------
    gray : (rows, cols) uint8 array
    truth : SceneTruth
    """
    sidecar = json.loads((directory / f"{name}.json").read_text())
    capture = cv2.VideoCapture(str(directory / f"{name}.mp4"))
    try:
        for index, truth in enumerate(sidecar["frames"]):
            if index % frame_step:
                if not capture.grab():
                    return
                continue
            ok, frame = capture.read()
            if not ok:
                return
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame, \
                truth_from_dict(truth)
    finally:
        capture.release()


def clip_sources(frame_step: int = CLIP_FRAME_STEP,
                 directory: Path | None = SAMPLE_VIDEOS_DIR) -> list[ClipSource]:
    """One ``ClipSource`` per sample scenario: the bundled file when it exists."""
    sources = []
    for name in SAMPLE_SCENARIOS:
        bundled = directory is not None and (directory / f"{name}.mp4").is_file() \
            and (directory / f"{name}.json").is_file()
        origin = f"{directory.name}/{name}.mp4" if bundled else GENERATED_ORIGIN
        sources.append(ClipSource(name, origin, frame_step))
    return sources


def clip_frames(source: ClipSource,
                directory: Path | None = SAMPLE_VIDEOS_DIR) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """The scored frames of one clip, from its file or regenerated."""
    if source.origin == GENERATED_ORIGIN:
        return islice(video_frames(source.name), 0, None, source.frame_step)
    return read_sample_clip(source.name, source.frame_step, directory)


def scene_frames(n: int, seed: int) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """The ``n`` generated evaluation scenes, rendered one at a time."""
    for spec in scene_set(n, seed=seed, shape=SCENE_SHAPE):
        yield render_scene(spec)


def extra_negative_specs(n: int, seed: int = 0,
                         shape: tuple[int, int] = SCENE_SHAPE) -> list[SceneSpec]:
    """The fixed set of extra negative scenes: ``n`` specs with no target.

    Spec ``i`` is ``random_spec(default_rng([seed, NEGATIVES_STREAM, i]), shape,
    condition="negative")``: it depends only on ``(seed, i, shape)``, so a longer
    set extends a shorter one, and its stream is not the scene set's.
    """
    return [random_spec(np.random.default_rng([seed, NEGATIVES_STREAM, i]), shape,
                        condition="negative") for i in range(n)]


def negative_frames(n: int, seed: int) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """The ``n`` extra negative scenes, rendered one at a time."""
    for spec in extra_negative_specs(n, seed):
        yield render_scene(spec)


# --- scoring ------------------------------------------------------------------------------

@dataclass(frozen=True)
class FrameOutcome:
    """One method's result on one frame, reduced to what the scores need.

    Attributes
    ----------
    source : str
        ``"scenes"`` or the clip name.
    conditions : tuple of str
        The truth's condition tags.
    kind : str
        ``POSITIVE``, ``NEGATIVE`` or ``TILT_OUT``.
    found, reliable : bool
    steering_error_px, angle_error_deg : float or None
        Absolute errors, for found frames with a target (positive or tilt_out).
    tolerance_px : float
        Hit tolerance for this frame's width, px.
    ms : float
        Wall time of the ``detect`` call, ms.
    """

    source: str
    conditions: tuple[str, ...]
    kind: str
    found: bool
    reliable: bool
    steering_error_px: float | None
    angle_error_deg: float | None
    tolerance_px: float
    ms: float

    @property
    def hit(self) -> bool:
        return (self.kind != NEGATIVE and self.found and self.reliable
                and self.steering_error_px <= self.tolerance_px)


def score_frame(method: LineMethod, gray: np.ndarray, truth: SceneTruth, source: str) -> FrameOutcome:
    """Run one method on one frame and compare with the truth."""
    start = time.perf_counter()
    result = method.detect(gray, polarity=controller_polarity(truth))
    ms = (time.perf_counter() - start) * 1e3
    kind = frame_kind(truth)
    measured = kind != NEGATIVE and result.found
    return FrameOutcome(
        source=source, conditions=tuple(truth.conditions), kind=kind,
        found=bool(result.found), reliable=bool(result.reliable),
        steering_error_px=abs(result.steering_x_px - truth.steering_x_px) if measured else None,
        angle_error_deg=abs(result.angle_deg - truth.angle_deg) if measured else None,
        tolerance_px=HIT_TOLERANCE_FRACTION * gray.shape[1], ms=ms)


@dataclass(frozen=True)
class Scores:
    """Summary of a set of frame outcomes. Rates and errors are None on no frames.

    Attributes
    ----------
    n_positives : int
    hit_rate : float or None
        Hits over positives.
    median_steering_error_px, p90_steering_error_px : float or None
        Over found positives, px.
    median_angle_error_deg : float or None
        Over found positives, degrees.
    n_negatives : int
    n_false_reliable : int
        Reliable lines on negatives.
    false_reliable_rate : float or None
        ``n_false_reliable / n_negatives``.
    false_reliable_upper95 : float or None
        One-sided 95 % Clopper-Pearson upper bound of that rate.
    n_tilt_out : int
    tilt_out_reliable_rate, tilt_out_hit_rate : float or None
        Reliable lines, and hits, over frames with a target beyond +-25 deg.
    mean_ms : float or None
        Mean wall time per frame, ms.
    """

    n_positives: int
    hit_rate: float | None
    median_steering_error_px: float | None
    p90_steering_error_px: float | None
    median_angle_error_deg: float | None
    n_negatives: int
    n_false_reliable: int
    false_reliable_rate: float | None
    false_reliable_upper95: float | None
    n_tilt_out: int
    tilt_out_reliable_rate: float | None
    tilt_out_hit_rate: float | None
    mean_ms: float | None


def binomial_cdf(k: int, n: int, p: float) -> float:
    """``P(X <= k)`` for ``X ~ Binomial(n, p)``, summed exactly in log space."""
    if p <= 0.0 or k >= n:
        return 1.0
    if p >= 1.0:
        return 0.0
    return _binomial_cdf(_log_binomial_coefficients(k, n), n, p)


def _log_binomial_coefficients(k: int, n: int) -> np.ndarray:
    """``log C(n, i)`` for ``i = 0..k``."""
    lgamma_n = math.lgamma(n + 1)
    return np.array([lgamma_n - math.lgamma(i + 1) - math.lgamma(n - i + 1)
                     for i in range(k + 1)])


def _binomial_cdf(log_coefficients: np.ndarray, n: int, p: float) -> float:
    i = np.arange(len(log_coefficients), dtype=np.float64)
    log_terms = log_coefficients + i * math.log(p) + (n - i) * math.log1p(-p)
    return float(min(1.0, np.exp(log_terms).sum()))


def clopper_pearson_upper(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided Clopper-Pearson upper confidence bound of a binomial rate.

    The largest ``p`` still consistent with ``k`` or fewer events in ``n``
    trials: ``P(X <= k | n, p) = 1 - confidence``. For ``k = 0`` that is
    ``1 - (1 - confidence) ** (1 / n)``, about ``3 / n`` at 95 % (the rule of
    three); otherwise it is found by bisection on :func:`binomial_cdf`.

    Parameters
    ----------
    k : int
        Events, ``0 <= k <= n``.
    n : int
        Trials, at least 1.
    confidence : float
        In (0, 1).
    """
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"expected 0 <= k <= n and n >= 1, got k={k}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    alpha = 1.0 - confidence
    if k == n:
        return 1.0
    if k == 0:
        return 1.0 - alpha ** (1.0 / n)
    log_coefficients = _log_binomial_coefficients(k, n)
    low, high = k / n, 1.0  # cdf(low) > alpha >= cdf(high); the cdf falls with p
    for _ in range(60):
        middle = (low + high) / 2
        if _binomial_cdf(log_coefficients, n, middle) > alpha:
            low = middle
        else:
            high = middle
    return high


def _rate(flags: Sequence[bool]) -> float | None:
    return float(np.mean(flags)) if len(flags) else None


def _percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def summarise(outcomes: Sequence[FrameOutcome]) -> Scores:
    """Scores of any subset of outcomes: a method's whole run, a condition, a source."""
    positives = [o for o in outcomes if o.kind == POSITIVE]
    negatives = [o for o in outcomes if o.kind == NEGATIVE]
    tilted = [o for o in outcomes if o.kind == TILT_OUT]
    found = [o for o in positives if o.found]
    steering = [o.steering_error_px for o in found]
    false_reliable = sum(o.reliable for o in negatives)
    return Scores(
        n_positives=len(positives), hit_rate=_rate([o.hit for o in positives]),
        median_steering_error_px=_percentile(steering, 50),
        p90_steering_error_px=_percentile(steering, 90),
        median_angle_error_deg=_percentile([o.angle_error_deg for o in found], 50),
        n_negatives=len(negatives), n_false_reliable=false_reliable,
        false_reliable_rate=_rate([o.reliable for o in negatives]),
        false_reliable_upper95=(clopper_pearson_upper(false_reliable, len(negatives))
                                if negatives else None),
        n_tilt_out=len(tilted), tilt_out_reliable_rate=_rate([o.reliable for o in tilted]),
        tilt_out_hit_rate=_rate([o.hit for o in tilted]),
        mean_ms=float(np.mean([o.ms for o in outcomes])) if outcomes else None)


@dataclass(frozen=True)
class MethodReport:
    """One method's scores overall, per condition tag and per frame source."""

    name: str
    overall: Scores
    by_condition: dict[str, Scores]
    by_source: dict[str, Scores]


@dataclass(frozen=True)
class EvaluationReport:
    """The whole evaluation: what was scored and each method's scores.

    Attributes
    ----------
    n_scenes, seed : int
        The generated scene set.
    n_extra_negatives : int
        The extra negative scenes (same ``seed``, their own stream).
    clips : list of ClipSource
    frames_by_source : dict
        Frames scored per source (``"scenes"``, ``"negatives"`` and each clip name).
    conditions : list of str
        Condition tags seen, in ``CONDITIONS`` order, then any others.
    methods : list of MethodReport
    hit_tolerance_fraction : float
    """

    n_scenes: int
    seed: int
    n_extra_negatives: int
    clips: list[ClipSource]
    frames_by_source: dict[str, int]
    conditions: list[str]
    methods: list[MethodReport]
    hit_tolerance_fraction: float = HIT_TOLERANCE_FRACTION
    outcomes: dict[str, list[FrameOutcome]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict, without the per-frame outcomes."""
        return {
            "n_scenes": self.n_scenes, "seed": self.seed,
            "n_extra_negatives": self.n_extra_negatives,
            "hit_tolerance_fraction": self.hit_tolerance_fraction,
            "confidence": CONFIDENCE,
            "clips": [asdict(c) for c in self.clips],
            "frames_by_source": dict(self.frames_by_source),
            "conditions": list(self.conditions),
            "methods": [{"name": m.name, **asdict(m.overall),
                         "by_condition": {k: asdict(v) for k, v in m.by_condition.items()},
                         "by_source": {k: asdict(v) for k, v in m.by_source.items()}}
                        for m in self.methods],
        }


def _ordered_conditions(outcomes: Sequence[FrameOutcome]) -> list[str]:
    seen = {tag for o in outcomes for tag in o.conditions}
    return [c for c in CONDITIONS if c in seen] + sorted(seen - set(CONDITIONS))


def _method_report(name: str, outcomes: list[FrameOutcome], conditions: list[str],
                   sources: list[str]) -> MethodReport:
    return MethodReport(
        name=name, overall=summarise(outcomes),
        by_condition={c: summarise([o for o in outcomes if c in o.conditions]) for c in conditions},
        by_source={s: summarise([o for o in outcomes if o.source == s]) for s in sources})


def run_evaluation(n: int = 400, seed: int = 0, include_clips: bool = True,
                   n_negatives: int | None = None,
                   methods: dict[str, LineMethod] | None = None) -> EvaluationReport:
    """Score every method on the same frames.

    Parameters
    ----------
    n : int
        Number of generated scenes.
    seed : int
        Seed of the scene set and of the extra negatives.
    include_clips : bool
        Also score the bundled clips (every ``CLIP_FRAME_STEP``-th frame).
    n_negatives : int or None
        Number of extra negative scenes; None means ``n``.
    methods : dict or None
        The rows, by name; None means ``evaluation_methods()``.

    Returns
    -------
    EvaluationReport
    """
    n_negatives = n if n_negatives is None else n_negatives
    methods = evaluation_methods() if methods is None else methods
    clips = clip_sources() if include_clips else []
    frame_sources = [(SCENES_SOURCE, scene_frames(n, seed))]
    if n_negatives:
        frame_sources.append((NEGATIVES_SOURCE, negative_frames(n_negatives, seed)))
    frame_sources += [(clip.name, clip_frames(clip)) for clip in clips]
    outcomes: dict[str, list[FrameOutcome]] = {name: [] for name in methods}
    frames_by_source: dict[str, int] = {}
    with single_threaded_opencv():
        for detector in methods.values():
            if isinstance(detector, Detector):
                detector.warmup()  # keep JIT compilation out of the per-frame times
        for source, frames in frame_sources:
            count = 0
            for gray, truth in frames:
                for name, method in methods.items():
                    outcomes[name].append(score_frame(method, gray, truth, source))
                count += 1
            frames_by_source[source] = count
    conditions = _ordered_conditions(next(iter(outcomes.values())))
    return EvaluationReport(
        n_scenes=n, seed=seed, n_extra_negatives=n_negatives, clips=clips,
        frames_by_source=frames_by_source,
        conditions=conditions,
        methods=[_method_report(name, o, conditions, list(frames_by_source))
                 for name, o in outcomes.items()],
        outcomes=outcomes)


# --- tracking ------------------------------------------------------------------------------

#: Frame interval of a stream without its own rate, s.
DEFAULT_FPS = 30.0

#: Tracking targets of issue 5: the tracked output at most this fraction of the per-frame
#: detection's jitter and false-reliable frames, and no worse median steering error.
TARGET_TRACKING_RATIO = 0.5

#: Our own criterion for re-acquisition ("not much slower than per-frame"): the tracked
#: median frames to re-acquire after a loss at most this many above the per-frame median.
TARGET_REACQUIRE_SLACK_FRAMES = 2

#: Pairs (tracked, per-frame) that the targets are checked for: with the controller's
#: polarity, and with polarity "auto".
TARGET_PAIRS: tuple[tuple[str, str], ...] = (("track+priors", "detect"),
                                             ("track+priors(auto)", "detect(auto)"))


def tracking_sources(include_clips: bool = True, include_generated: bool = True,
                     names: Sequence[str] | None = None, n_frames: int | None = None,
                     seed: int = 0, directory: Path | None = SAMPLE_VIDEOS_DIR
                     ) -> list[tuple[str, str, float, Any]]:
    """``(stream, origin, fps, frames factory)`` for every tracking stream.

    Streams: ``clip:<name>`` (every frame of a bundled clip) and ``gen:<name>``
    (every ``VIDEO_SCENARIOS`` entry rendered by ``video_frames`` with layout
    seed ``seed``). ``names`` keeps only streams whose scenario name is listed;
    ``n_frames`` caps each stream.
    """
    out = []
    keep = (lambda name: True) if names is None else (lambda name: name in names)
    if include_clips:
        for clip in clip_sources(1, directory):
            if keep(clip.name) and clip.origin != GENERATED_ORIGIN:
                fps = float(json.loads((directory / f"{clip.name}.json").read_text())
                            .get("fps", DEFAULT_FPS))
                out.append((f"clip:{clip.name}", clip.origin, fps,
                            lambda c=clip: islice(clip_frames(c, directory), n_frames)))
    if include_generated:
        for name in VIDEO_SCENARIOS:
            if keep(name):
                out.append((f"gen:{name}", f"{GENERATED_ORIGIN}, seed {seed}", DEFAULT_FPS,
                            lambda n=name: video_frames(n, n_frames, seed=seed)))
    return out


@dataclass(frozen=True)
class TrackingMethod:
    """One row of the tracking table.

    Attributes
    ----------
    name : str
    tracker : TrackerParams or None
        None: per-frame detection, reported when reliable.
    controller_polarity : bool
        Detect with the controller's polarity; otherwise with "auto" (and the
        tracker's prior, whose polarity it then prefers when the params offer it).
    """

    name: str
    tracker: TrackerParams | None
    controller_polarity: bool = True


def tracking_methods() -> list[TrackingMethod]:
    """Per-frame detection and the tracker with each prior added in turn."""
    plain = TrackerParams(roi=False, adaptive_polarity=False, threshold_prior=False,
                          contrast_gate_ratio=0.0)
    roi = plain.replace(roi=True)
    look = roi.replace(contrast_gate_ratio=TrackerParams().contrast_gate_ratio)
    priors = look.replace(threshold_prior=True)
    return [TrackingMethod("detect", None),
            TrackingMethod("track", plain),
            TrackingMethod("track+roi", roi),
            TrackingMethod("track+roi+look", look),
            TrackingMethod("track+priors", priors),
            TrackingMethod("detect(auto)", None, controller_polarity=False),
            TrackingMethod("track+priors(auto)", priors.replace(adaptive_polarity=True),
                           controller_polarity=False)]


@dataclass(frozen=True)
class TrackingScores:
    """Tracking figures of one method on a set of streams.

    Attributes
    ----------
    n_frames, n_positives, n_negatives : int
        Frames; frames with a target (any angle); frames without.
    reported_rate : float or None
        Positives with a reported steering (detection: reliable; tracker: state
        ``tracking``) over positives.
    median_steering_error_px, p90_steering_error_px : float or None
        ``|steering - truth|`` over reported positives, px.
    rms_jitter_px, median_jitter_px : float or None
        RMS and median of ``delta(steering - truth)`` over consecutive frames that
        are both reported positives, px: the frame-to-frame change of the steering
        that the target's own motion does not explain (a true sway moves the
        steering and the truth alike and is not counted; a jump to a distractor
        and back is).
    n_jitter_pairs : int
    n_false_reliable : int
        Reported frames without a target.
    reacquire_frames : list of int
        For each return of the target after frames without one, the frames from
        its return to the first reported frame (0: reported on the first frame
        back); a target that leaves again, or a stream that ends, first counts
        the frames it was there.
    """

    n_frames: int
    n_positives: int
    n_negatives: int
    reported_rate: float | None
    median_steering_error_px: float | None
    p90_steering_error_px: float | None
    rms_jitter_px: float | None
    median_jitter_px: float | None
    n_jitter_pairs: int
    n_false_reliable: int
    reacquire_frames: list[int]

    @property
    def median_reacquire_frames(self) -> float | None:
        return float(np.median(self.reacquire_frames)) if self.reacquire_frames else None


def _track_stream(method: TrackingMethod, detector: Detector, frames: Any, fps: float
                  ) -> list[tuple[bool, bool, float | None]]:
    """``(has_target, reported, signed error px)`` per frame of one stream."""
    tracker = Tracker(method.tracker) if method.tracker is not None else None
    out = []
    for gray, truth in frames:
        prior = tracker.prior() if tracker is not None else None
        polarity = controller_polarity(truth) if method.controller_polarity else "auto"
        d = detector.detect(gray, polarity=polarity, with_accumulator=False, prior=prior)
        if tracker is None:
            reported, steering = bool(d.found and d.reliable), d.steering_x_px
        else:
            state = tracker.update(d, 1.0 / fps, gray=gray)
            reported, steering = state.reliable, state.steering_x_px
        error = (steering - truth.steering_x_px
                 if reported and truth.has_target and steering is not None else None)
        out.append((bool(truth.has_target), reported, error))
    return out


def summarise_tracking(streams: Sequence[list[tuple[bool, bool, float | None]]]
                       ) -> TrackingScores:
    """Tracking scores over per-frame ``(has_target, reported, signed error)`` streams."""
    errors, jitter, reacquire = [], [], []
    n = n_pos = n_neg = n_false = n_reported = 0
    for frames in streams:
        previous = None
        waiting_since = None  # index where the target reappeared after a loss, until reported
        had_target = None     # None before the first frame: the start is no loss
        for i, (has_target, reported, error) in enumerate(frames):
            n += 1
            if has_target:
                n_pos += 1
                if had_target is False:
                    waiting_since = i
                if reported:
                    n_reported += 1
                    errors.append(abs(error))
                    if previous is not None:
                        jitter.append(error - previous)
                    if waiting_since is not None:
                        reacquire.append(i - waiting_since)
                        waiting_since = None
                previous = error if reported else None
            else:
                n_neg += 1
                n_false += reported
                previous = None
                if waiting_since is not None:  # gone again before it was reported
                    reacquire.append(i - waiting_since)
                    waiting_since = None
            had_target = has_target
        if waiting_since is not None:
            reacquire.append(len(frames) - waiting_since)
    jitter_px = np.asarray(jitter, float)
    return TrackingScores(
        n_frames=n, n_positives=n_pos, n_negatives=n_neg,
        reported_rate=n_reported / n_pos if n_pos else None,
        median_steering_error_px=_percentile(errors, 50),
        p90_steering_error_px=_percentile(errors, 90),
        rms_jitter_px=float(np.sqrt(np.mean(jitter_px ** 2))) if jitter else None,
        median_jitter_px=_percentile(np.abs(jitter_px), 50), n_jitter_pairs=len(jitter),
        n_false_reliable=n_false, reacquire_frames=reacquire)


def tracking_targets(tracked: TrackingScores, baseline: TrackingScores) -> dict[str, bool | None]:
    """The issue's targets for ``tracked`` against ``baseline`` (None: nothing to compare).

    ``jitter_halved``: RMS jitter at most ``TARGET_TRACKING_RATIO`` of the baseline's;
    ``false_reliable_halved``: false-reliable frames at most that fraction of the
    baseline's (so none when it has none); ``median_error_not_worse``;
    ``reacquire_not_much_slower`` (our own criterion): median frames to re-acquire at
    most ``TARGET_REACQUIRE_SLACK_FRAMES`` above the baseline's.
    """
    def at_most(a: float | None, b: float | None, factor: float = 1.0, slack: float = 0.0
                ) -> bool | None:
        return None if a is None or b is None else a <= factor * b + slack

    return {
        "jitter_halved": at_most(tracked.rms_jitter_px, baseline.rms_jitter_px,
                                 TARGET_TRACKING_RATIO),
        "false_reliable_halved": (None if not baseline.n_negatives else
                                  tracked.n_false_reliable
                                  <= TARGET_TRACKING_RATIO * baseline.n_false_reliable),
        "median_error_not_worse": at_most(tracked.median_steering_error_px,
                                          baseline.median_steering_error_px),
        "reacquire_not_much_slower": at_most(tracked.median_reacquire_frames,
                                             baseline.median_reacquire_frames,
                                             slack=TARGET_REACQUIRE_SLACK_FRAMES),
    }


@dataclass(frozen=True)
class TrackingReport:
    """Tracking against per-frame detection on every stream.

    Attributes
    ----------
    streams : list of dict
        ``name``, ``origin``, ``fps`` and ``frames`` of each stream.
    methods : list of str
    overall : dict
        Method name -> TrackingScores over every stream.
    by_stream : dict
        Stream name -> method name -> TrackingScores.
    seed : int
        Layout seed of the generated streams.
    """

    streams: list[dict[str, Any]]
    methods: list[str]
    overall: dict[str, TrackingScores]
    by_stream: dict[str, dict[str, TrackingScores]]
    seed: int = 0

    def target_pairs(self) -> list[tuple[str, str]]:
        """The ``TARGET_PAIRS`` whose two methods were both run."""
        return [pair for pair in TARGET_PAIRS if set(pair) <= set(self.methods)]

    def targets(self) -> dict[str, Any]:
        """``"tracked vs baseline"`` -> ``{"overall": targets, "by_stream": {stream: targets}}``."""
        return {f"{t} vs {b}": {
                    "overall": tracking_targets(self.overall[t], self.overall[b]),
                    "by_stream": {k: tracking_targets(v[t], v[b]) for k, v in self.by_stream.items()}}
                for t, b in self.target_pairs()}

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict."""
        def scores(s: TrackingScores) -> dict[str, Any]:
            return {**asdict(s), "median_reacquire_frames": s.median_reacquire_frames}
        return {"streams": self.streams, "methods": self.methods, "seed": self.seed,
                "overall": {m: scores(s) for m, s in self.overall.items()},
                "by_stream": {k: {m: scores(s) for m, s in v.items()}
                              for k, v in self.by_stream.items()},
                "targets": self.targets()}


def run_tracking(include_clips: bool = True, include_generated: bool = True,
                 names: Sequence[str] | None = None, n_frames: int | None = None,
                 methods: Sequence[TrackingMethod] | None = None, seed: int = 0
                 ) -> TrackingReport:
    """Run every tracking method over every stream (each frame once per method)."""
    methods = tracking_methods() if methods is None else list(methods)
    detector = Detector(DetectorParams.default())
    detector.warmup()
    streams, by_stream = [], {}
    per_method: dict[str, list] = {m.name: [] for m in methods}
    for stream, origin, fps, make_frames in tracking_sources(include_clips, include_generated,
                                                             names, n_frames, seed):
        frames = list(make_frames())  # rendered once, shared by every method
        streams.append({"name": stream, "origin": origin, "fps": fps, "frames": len(frames)})
        by_stream[stream] = {}
        for m in methods:
            result = _track_stream(m, detector, frames, fps)
            per_method[m.name].append(result)
            by_stream[stream][m.name] = summarise_tracking([result])
    overall = {m.name: summarise_tracking(per_method[m.name]) for m in methods}
    return TrackingReport(streams=streams, methods=[m.name for m in methods],
                          overall=overall, by_stream=by_stream, seed=seed)


def _verdicts(targets: dict[str, bool | None]) -> str:
    """``jit PASS  frel PASS  err MISS  reacq -`` for one targets dict."""
    labels = {"jitter_halved": "jit", "false_reliable_halved": "frel",
              "median_error_not_worse": "err", "reacquire_not_much_slower": "reacq"}
    return "  ".join(f"{labels[k]} {'-' if v is None else 'PASS' if v else 'MISS'}"
                     for k, v in targets.items())


def format_tracking(report: TrackingReport) -> str:
    """The tracking report as a plain-text table, per stream and overall, plus the targets."""
    width = max(12, *(len(m) for m in report.methods))
    head = (f"{'stream':<22} {'method':<{width}} {'frames':>6} {'pos':>5} {'reported':>8} "
            f"{'med err':>8} {'p90 err':>8} {'jit rms':>8} {'jit p50':>8} {'false rel':>9} "
            f"{'reacq':>8}")
    lines = [head]

    def row(label: str, name: str, s: TrackingScores) -> str:
        reacq = ("-" if not s.reacquire_frames else
                 f"{s.median_reacquire_frames:g}/{max(s.reacquire_frames)}")
        return (f"{label:<22} {name:<{width}} {s.n_frames:>6} {s.n_positives:>5} "
                f"{_fmt(s.reported_rate, '.3f'):>8} "
                f"{_fmt(s.median_steering_error_px, '.2f'):>6}px "
                f"{_fmt(s.p90_steering_error_px, '.2f'):>6}px "
                f"{_fmt(s.rms_jitter_px, '.3f'):>6}px "
                f"{_fmt(s.median_jitter_px, '.3f'):>6}px "
                f"{s.n_false_reliable:>4}/{s.n_negatives:<4} {reacq:>8}")

    targets = report.targets()
    for stream in report.streams:
        for k, name in enumerate(report.methods):
            lines.append(row(stream["name"] if k == 0 else "", name,
                             report.by_stream[stream["name"]][name]))
        for pair, t in targets.items():
            lines.append(f"{'':<22} targets, {pair}: {_verdicts(t['by_stream'][stream['name']])}")
    for k, name in enumerate(report.methods):
        lines.append(row("overall" if k == 0 else "", name, report.overall[name]))
    lines.append(
        f"generated streams: layout seed {report.seed}. reported = positives with a steering "
        "reported (detect: reliable; track: state tracking); errors over reported positives; "
        "jitter = RMS and median of delta(steering - truth) over consecutive reported "
        "positives (the truth's own motion taken out); false rel = reported frames / frames "
        "without a target; reacq = frames from the target's return after a loss to the first "
        "reported frame, median/max. (auto) rows get no controller polarity.")
    for pair, t in targets.items():
        tracked, baseline = pair.split(" vs ")
        s, b = report.overall[tracked], report.overall[baseline]
        lines.append(
            f"targets overall, {pair}: {_verdicts(t['overall'])}  (jitter rms "
            f"{_fmt(s.rms_jitter_px, '.3f')} vs {_fmt(b.rms_jitter_px, '.3f')} px; false "
            f"reliable {s.n_false_reliable} vs {b.n_false_reliable}; median error "
            f"{_fmt(s.median_steering_error_px, '.2f')} vs "
            f"{_fmt(b.median_steering_error_px, '.2f')} px; reacq median "
            f"{_fmt(s.median_reacquire_frames, 'g')} vs {_fmt(b.median_reacquire_frames, 'g')}"
            f" frames, at most +{TARGET_REACQUIRE_SLACK_FRAMES} is our own criterion)")
    return "\n".join(lines)


# --- output ---------------------------------------------------------------------------------

def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _format_headline(report: EvaluationReport) -> list[str]:
    first = report.methods[0].overall
    tolerance = report.hit_tolerance_fraction * 100
    width = max(len(m.name) for m in report.methods)
    counts = [f"{m.overall.n_false_reliable}/{m.overall.n_negatives}" for m in report.methods]
    count_width = max(5, *(len(c) for c in counts))
    lines = [f"{'method':<{width}} {'hit':>6} {'med err':>8} {'p90 err':>8} {'med ang':>9} "
             f"{'false rel':>9} {'k/N':>{count_width}} {'95% ub':>6} "
             f"{'tilt rel':>8} {'tilt hit':>8} {'ms/frame':>8}"]
    for m, count in zip(report.methods, counts):
        s = m.overall
        lines.append(f"{m.name:<{width}} {_fmt(s.hit_rate, '.3f'):>6} "
                     f"{_fmt(s.median_steering_error_px, '.1f'):>6}px "
                     f"{_fmt(s.p90_steering_error_px, '.1f'):>6}px "
                     f"{_fmt(s.median_angle_error_deg, '.2f'):>6}deg "
                     f"{_fmt(s.false_reliable_rate, '.3f'):>9} {count:>{count_width}} "
                     f"{_fmt(s.false_reliable_upper95, '.3f'):>6} "
                     f"{_fmt(s.tilt_out_reliable_rate, '.3f'):>8} "
                     f"{_fmt(s.tilt_out_hit_rate, '.3f'):>8} {_fmt(s.mean_ms, '.2f'):>8}")
    lines.append(f"hit = found, reliable and within {tolerance:g}% of the frame width, over "
                 f"{first.n_positives} in-range positives; errors over found positives; "
                 f"false rel = k reliable lines on N negatives (scene set, extra negatives "
                 f"and clips), 95% ub its one-sided {CONFIDENCE:.0%} Clopper-Pearson upper "
                 f"bound; tilt = tilt_out, {first.n_tilt_out} frames with a target beyond "
                 f"+-25 deg, in neither.")
    lines.append("opencv (the baseline): 5x5 blur, Canny with thresholds from the gradient "
                 "noise level, cv2.HoughLines within +-25 deg. opencv_median (reference only): "
                 "the same with the common 0.66/1.33 x median gray level rule, which finds "
                 "almost no edges at underwater contrasts.")
    default = next((m.overall for m in report.methods if m.name == "default"), None)
    if default is not None and default.hit_rate is not None \
            and default.false_reliable_upper95 is not None:
        hit_ok = default.hit_rate >= TARGET_HIT_RATE
        rate_ok = default.false_reliable_rate <= TARGET_FALSE_RELIABLE
        bound_ok = default.false_reliable_upper95 <= TARGET_FALSE_RELIABLE
        resolved = "resolved" if bound_ok else f"not resolved by {default.n_negatives} negatives"
        lines.append(
            f"targets, default preset: hit {default.hit_rate:.3f} (>= {TARGET_HIT_RATE:g}: "
            f"{'met' if hit_ok else 'MISSED'}); false rel {default.false_reliable_rate:.3f} "
            f"(<= {TARGET_FALSE_RELIABLE:g}: {'met' if rate_ok else 'MISSED'}; 95% upper bound "
            f"{default.false_reliable_upper95:.3f} "
            f"{'<=' if bound_ok else '>'} {TARGET_FALSE_RELIABLE:g}: {resolved})")
    return lines


def _format_breakdown(report: EvaluationReport, title: str, keys: Sequence[str],
                      attribute: str) -> list[str]:
    """A table of hit rates (positives) and false-reliable rates (negatives) per key.

    Keys with neither (a tag only tilt_out frames carry) are left out.
    """
    names = [m.name for m in report.methods]
    cells_width = [max(7, len(n)) for n in names]
    width = max(len(title), *(len(k) for k in keys))
    cells = " ".join(f"{n:>{w}}" for n, w in zip(names, cells_width))
    group = len(cells)
    lines = [f"{title:<{width}} {'pos':>5} {cells}   {'neg':>5} {cells}",
             f"{'':<{width}} {'':>5} {'hit rate':^{group}}   {'':>5} {'false reliable':^{group}}"]
    for key in keys:
        scores = [getattr(m, attribute)[key] for m in report.methods]
        if not scores[0].n_positives and not scores[0].n_negatives:
            continue
        hits = " ".join(f"{_fmt(s.hit_rate, '.3f'):>{w}}" for s, w in zip(scores, cells_width))
        false = " ".join(f"{_fmt(s.false_reliable_rate, '.3f'):>{w}}"
                         for s, w in zip(scores, cells_width))
        lines.append(f"{key:<{width}} {scores[0].n_positives:>5} {hits}   "
                     f"{scores[0].n_negatives:>5} {false}")
    return lines


def format_table(report: EvaluationReport) -> str:
    """The evaluation as plain-text tables: headline, by condition, by source."""
    sources = [f"{report.frames_by_source.get(SCENES_SOURCE, 0)} generated scenes "
               f"(seed {report.seed})"]
    if report.n_extra_negatives:
        sources.append(f"{report.frames_by_source.get(NEGATIVES_SOURCE, 0)} extra negative "
                       f"scenes (seed {report.seed}, own stream)")
    sources += [f"clip {c.name}: {report.frames_by_source.get(c.name, 0)} frames "
                f"(1 in {c.frame_step}) from {c.origin}" for c in report.clips]
    lines = ["frames: " + "; ".join(sources), ""]
    lines += _format_headline(report)
    lines += ["", *_format_breakdown(report, "condition", report.conditions, "by_condition")]
    lines += ["", *_format_breakdown(report, "source", list(report.frames_by_source),
                                     "by_source")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``cabletrack evaluate [--n N] [--negatives N] [--seed S] [--no-clips] [--ablation]
    [--json]``, or ``evaluate --tracking [--streams NAME...] [--frames N] [--seed S]
    [--no-clips] [--no-generated] [--json]``."""
    parser = argparse.ArgumentParser(prog="cabletrack evaluate",
                                     description="Accuracy on generated scenes and the bundled clips.")
    parser.add_argument("--n", type=int, default=400, help="number of generated scenes (400)")
    parser.add_argument("--negatives", type=int, default=None, metavar="N",
                        help="number of extra negative scenes, from their own seed stream "
                             "(default: the same as --n; 0 for none)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the scene set and the extra negatives; with --tracking "
                             "the layout seed of the generated streams (0)")
    parser.add_argument("--no-clips", action="store_true", help="score the generated scenes only")
    parser.add_argument("--ablation", action="store_true",
                        help="rows: the default preset with each of its changes undone in turn")
    parser.add_argument("--tracking", action="store_true",
                        help="tracked output against per-frame detection on the clips and "
                             "generated video streams")
    parser.add_argument("--streams", nargs="+", default=None, metavar="NAME",
                        help="with --tracking: only these scenarios / streams")
    parser.add_argument("--frames", type=int, default=None, metavar="N",
                        help="with --tracking: at most N frames per stream")
    parser.add_argument("--no-generated", action="store_true",
                        help="with --tracking: the bundled clips only")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    args = parser.parse_args(argv)
    if args.tracking:
        if args.frames is not None and args.frames < 1:
            parser.error("--frames must be at least 1")
        known = set(VIDEO_SCENARIOS)
        unknown = sorted(set(args.streams or ()) - known)
        if unknown:
            parser.error(f"unknown stream(s) {', '.join(unknown)}; expected any of "
                         f"{', '.join(sorted(known))}")
        tracking = run_tracking(include_clips=not args.no_clips,
                                include_generated=not args.no_generated,
                                names=args.streams, n_frames=args.frames, seed=args.seed)
        print(json.dumps(tracking.to_dict(), indent=2) if args.json
              else format_tracking(tracking))
        return 0
    if args.n < 1:
        parser.error("--n must be at least 1")
    if args.negatives is not None and args.negatives < 0:
        parser.error("--negatives must be at least 0")
    report = run_evaluation(n=args.n, seed=args.seed, include_clips=not args.no_clips,
                            n_negatives=args.negatives,
                            methods=ablation_methods() if args.ablation else None)
    print(json.dumps(report.to_dict(), indent=2) if args.json else format_table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
