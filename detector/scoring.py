"""Scoring one method against the ground truth, one rule for every method.

Each frame falls in exactly one class (:func:`frame_kind`):

* **positive**: a target within the paper's +-25 deg search range
  (``truth.in_range``). A *hit* is found, reliable and within
  ``HIT_TOLERANCE_FRACTION`` (2 %) of the frame width of the true steering
  column. Steering and angle errors are taken over the *found* positives,
  reliable or not (a found line that misses the middle row has no steering
  error and is no hit).
* **negative**: no target. A *false reliable* is a reliable line on it. Its rate
  is reported with its count ``k/N`` and a one-sided 95 % Clopper-Pearson upper
  bound (``stats.clopper_pearson_upper``).
* **tilt_out**: a target tilted beyond +-25 deg. It is neither a positive nor a
  negative in the headline numbers: it lies outside the paper's search range,
  so missing it is no failure, yet the line is really there, so a reliable
  answer is not a false alarm either. Its reliable rate (how often a controller
  is handed a steering value for such a frame) and its hit rate (how often that
  value is right, e.g. after a refinement that leaves the search range) are
  reported on their own.

The field set (issue 12: any orientation, native HD sizes) is scored by
:func:`score_field_frame` instead: every frame with a target is a positive, and
a hit is judged on the detected line against the true *visible segment*: the
segment's ends lie within the tolerance of the detected line (angle and
perpendicular cross-track error together, angles wrapping at +-90 deg) and the
detected segment covers at least half of it. The steering rule above is kept
alongside (``steering_hit``), so the paper's band keeps its old meaning.

Each method is given the polarity the vehicle controller would announce
(:func:`controller_polarity`). :func:`score_frame` reduces one detection to a
:class:`FrameOutcome`, :func:`summarise` any set of them to :class:`Scores`, and
:class:`EvaluationReport` holds a whole run's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from .clips import ClipSource
from .linespace import angle_difference_deg
from .scene import SceneTruth
from .stats import CONFIDENCE, clopper_pearson_upper, percentile, rate

#: A hit lies within this fraction of the frame width of the true steering column.
HIT_TOLERANCE_FRACTION = 0.02

POSITIVE, NEGATIVE, TILT_OUT = "positive", "negative", "tilt_out"

#: ``FrameOutcome.source`` of the generated scene set and of the extra negatives; a clip's
#: frames carry the clip's name.
SCENES_SOURCE = "scenes"
NEGATIVES_SOURCE = "negatives"


class LineMethod(Protocol):
    """Anything scored here: ``Detector`` and ``OpenCVBaseline``."""

    def detect(self, gray: np.ndarray, polarity: str | None = None) -> Any: ...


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
    cross_track_error_px, line_error_px, overlap : float or None
        Segment scoring (:func:`score_field_frame`, any orientation; None otherwise):
        see :class:`SegmentErrors`.
    segment_hit : bool or None
        Found, reliable, ``line_error_px`` within the tolerance and ``overlap`` at least
        ``MIN_SEGMENT_OVERLAP``; None when the frame is scored by the steering rule.
    groups : dict
        The frame's value on each reporting dimension (field set), e.g.
        ``{"resolution": "1280x720", "tilt_band": "+-60", ...}``.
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
    cross_track_error_px: float | None = None
    line_error_px: float | None = None
    overlap: float | None = None
    segment_hit: bool | None = None
    groups: dict[str, str] = field(default_factory=dict)

    @property
    def steering_hit(self) -> bool:
        """The paper-band rule: found, reliable and within the tolerance of the true
        steering column at the middle row."""
        return (self.kind != NEGATIVE and self.found and self.reliable
                and self.steering_error_px is not None and self.steering_error_px <= self.tolerance_px)

    @property
    def hit(self) -> bool:
        """The segment rule where the frame was scored by it, else the steering rule."""
        return self.steering_hit if self.segment_hit is None else self.segment_hit


def score_frame(method: LineMethod, gray: np.ndarray, truth: SceneTruth, source: str) -> FrameOutcome:
    """Run one method on one frame and compare with the truth.

    Parameters
    ----------
    method : LineMethod
        Called with the controller's polarity (:func:`controller_polarity`).
    gray : (rows, cols) uint8 array
    truth : SceneTruth
        The frame's ground truth.
    source : str
        Where the frame came from, copied to the outcome.

    Returns
    -------
    FrameOutcome
        With the wall time of the ``detect`` call, ms.
    """
    start = time.perf_counter()
    result = method.detect(gray, polarity=controller_polarity(truth))
    ms = (time.perf_counter() - start) * 1e3
    kind = frame_kind(truth)
    measured = kind != NEGATIVE and result.found
    # a line of any orientation may miss the middle row: no steering, so no hit by this rule
    steered = measured and result.steering_x_px is not None and truth.steering_x_px is not None
    return FrameOutcome(
        source=source, conditions=tuple(truth.conditions), kind=kind,
        found=bool(result.found), reliable=bool(result.reliable),
        steering_error_px=abs(result.steering_x_px - truth.steering_x_px) if steered else None,
        angle_error_deg=abs(angle_difference_deg(result.angle_deg, truth.angle_deg)) if measured else None,
        tolerance_px=HIT_TOLERANCE_FRACTION * gray.shape[1], ms=ms)


#: A segment hit covers at least this fraction of the true visible segment.
MIN_SEGMENT_OVERLAP = 0.5


@dataclass(frozen=True)
class LineGeometry:
    """A detected line in the contract's terms, input px.

    Attributes
    ----------
    angle_deg : float
        In (-90, 90], from vertical.
    cross_track_px : float
        Signed distance from the frame centre along ``n = (cos a, -sin a)`` (col, row).
    ends_px : ((r0, c0), (r1, c1)) or None
        The detected segment's ends; None for a method that returns a whole line.
    """

    angle_deg: float
    cross_track_px: float
    ends_px: tuple[tuple[float, float], tuple[float, float]] | None


def detected_line(result: Any, shape: tuple[int, int]) -> LineGeometry | None:
    """The line a method returned, or None when it found none.

    Reads ``cross_track_px`` where the result has it, else derives it from
    ``steering_x_px`` and ``angle_deg`` (a detector from before the any-orientation
    contract).

    Parameters
    ----------
    result : a ``Detection`` or ``BaselineResult``.
    shape : (rows, cols) of the frame.
    """
    if not result.found or result.angle_deg is None:
        return None
    cross = getattr(result, "cross_track_px", None)
    if cross is None:
        if result.steering_x_px is None:
            return None
        cross = (result.steering_x_px - shape[1] / 2) * math.cos(math.radians(result.angle_deg))
    ends = getattr(result, "ends_px", None)
    return LineGeometry(float(result.angle_deg), float(cross), ends)


def truth_line(truth: SceneTruth, shape: tuple[int, int]) -> LineGeometry:
    """The truth's line and visible segment (``cross_track_px`` derived from the
    steering column for sidecars older than it)."""
    cross = truth.cross_track_px
    if cross is None:
        cross = (truth.steering_x_px - shape[1] / 2) * math.cos(math.radians(truth.angle_deg))
    return LineGeometry(truth.angle_deg, cross, truth.ends_px)


@dataclass(frozen=True)
class SegmentErrors:
    """How a detected line compares with the true visible segment.

    Attributes
    ----------
    angle_error_deg : float
        ``|angle difference|`` with wrap-around at +-90 (89 and -89 are 2 deg apart).
    cross_track_error_px : float
        ``|cross_track_px|`` difference, the detected normal first turned to the truth's
        (a line's normal flips where its angle wraps from 90 to -90).
    line_error_px : float
        The larger distance of the true segment's two ends from the detected line:
        angle and offset errors together, over the target's visible length.
    overlap : float
        Fraction of the true segment covered by the detected one, projected on the true
        line, 0..1; 1 for a method that returns a whole line (no ends).
    """

    angle_error_deg: float
    cross_track_error_px: float
    line_error_px: float
    overlap: float


def segment_errors(found: LineGeometry, truth: LineGeometry, shape: tuple[int, int]) -> SegmentErrors:
    """Compare a detected line with the true one (see :class:`SegmentErrors`).

    Parameters
    ----------
    found, truth : LineGeometry
        ``truth.ends_px`` must be set (the visible segment).
    shape : (rows, cols) of the frame.
    """
    rows, cols = shape
    difference = angle_difference_deg(found.angle_deg, truth.angle_deg)
    flips = abs(found.angle_deg - truth.angle_deg) > 90.0
    cross = -found.cross_track_px if flips else found.cross_track_px
    a = math.radians(found.angle_deg)
    normal = (math.cos(a), -math.sin(a))                       # (col, row)
    distances = [abs((c - cols / 2) * normal[0] + (r - rows / 2) * normal[1] - found.cross_track_px)
                 for r, c in truth.ends_px]
    overlap = 1.0
    if found.ends_px is not None:
        t = math.radians(truth.angle_deg)
        along = (math.sin(t), math.cos(t))                     # (col, row)

        def position(point: tuple[float, float]) -> float:
            return (point[1] - cols / 2) * along[0] + (point[0] - rows / 2) * along[1]

        true_lo, true_hi = sorted(position(p) for p in truth.ends_px)
        found_lo, found_hi = sorted(position(p) for p in found.ends_px)
        covered = max(0.0, min(true_hi, found_hi) - max(true_lo, found_lo))
        overlap = covered / max(true_hi - true_lo, 1e-9)
    return SegmentErrors(abs(difference), abs(cross - truth.cross_track_px), max(distances), min(overlap, 1.0))


def score_field_frame(method: LineMethod, gray: np.ndarray, truth: SceneTruth, source: str,
                      groups: dict[str, str]) -> FrameOutcome:
    """Run one method on one frame of any orientation and score its segment.

    Every frame with a target is a positive. Its hit: found, reliable, the true visible
    segment's ends within ``HIT_TOLERANCE_FRACTION`` of the frame width of the detected
    line, and at least ``MIN_SEGMENT_OVERLAP`` of that segment covered by the detected
    one. The steering error (the paper-band rule) is kept where both lines cross the
    middle row.

    Parameters
    ----------
    method : LineMethod
        Called with the controller's polarity.
    gray : (rows, cols) uint8 array
    truth : SceneTruth
    source : str
        Copied to the outcome.
    groups : dict
        The frame's reporting dimensions, copied to the outcome.

    Returns
    -------
    FrameOutcome
    """
    start = time.perf_counter()
    result = method.detect(gray, polarity=controller_polarity(truth))
    ms = (time.perf_counter() - start) * 1e3
    shape = gray.shape[:2]
    tolerance = HIT_TOLERANCE_FRACTION * shape[1]
    base = dict(source=source, conditions=tuple(truth.conditions), found=bool(result.found),
                reliable=bool(result.reliable), tolerance_px=tolerance, ms=ms, groups=dict(groups))
    if not truth.has_target:
        return FrameOutcome(kind=NEGATIVE, steering_error_px=None, angle_error_deg=None, **base)
    found = detected_line(result, shape)
    if found is None:
        return FrameOutcome(kind=POSITIVE, steering_error_px=None, angle_error_deg=None,
                            segment_hit=False, **base)
    errors = segment_errors(found, truth_line(truth, shape), shape)
    steering = (abs(result.steering_x_px - truth.steering_x_px)
                if result.steering_x_px is not None and truth.steering_x_px is not None else None)
    hit = (bool(result.reliable) and errors.line_error_px <= tolerance
           and errors.overlap >= MIN_SEGMENT_OVERLAP)
    return FrameOutcome(kind=POSITIVE, steering_error_px=steering, angle_error_deg=errors.angle_error_deg,
                        cross_track_error_px=errors.cross_track_error_px, line_error_px=errors.line_error_px,
                        overlap=errors.overlap, segment_hit=hit, **base)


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
    steering_hit_rate : float or None
        Positives hit by the paper-band steering rule (found, reliable, within the
        tolerance at the middle row), whichever rule ``hit_rate`` uses.
    median_line_error_px, median_cross_track_error_px : float or None
        Over found positives scored by segment, px.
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
    steering_hit_rate: float | None = None
    median_line_error_px: float | None = None
    median_cross_track_error_px: float | None = None


def summarise(outcomes: Sequence[FrameOutcome]) -> Scores:
    """Scores of any subset of outcomes: a method's whole run, a condition, a source.

    Parameters
    ----------
    outcomes : sequence of FrameOutcome

    Returns
    -------
    Scores
        Rates and errors None where they cover no frame.
    """
    positives = [o for o in outcomes if o.kind == POSITIVE]
    negatives = [o for o in outcomes if o.kind == NEGATIVE]
    tilted = [o for o in outcomes if o.kind == TILT_OUT]
    found = [o for o in positives if o.found]
    steering = [o.steering_error_px for o in found if o.steering_error_px is not None]
    false_reliable = sum(o.reliable for o in negatives)
    return Scores(
        n_positives=len(positives), hit_rate=rate([o.hit for o in positives]),
        median_steering_error_px=percentile(steering, 50),
        p90_steering_error_px=percentile(steering, 90),
        median_angle_error_deg=percentile([o.angle_error_deg for o in found], 50),
        n_negatives=len(negatives), n_false_reliable=false_reliable,
        false_reliable_rate=rate([o.reliable for o in negatives]),
        false_reliable_upper95=(clopper_pearson_upper(false_reliable, len(negatives))
                                if negatives else None),
        n_tilt_out=len(tilted), tilt_out_reliable_rate=rate([o.reliable for o in tilted]),
        tilt_out_hit_rate=rate([o.hit for o in tilted]),
        mean_ms=float(np.mean([o.ms for o in outcomes])) if outcomes else None,
        steering_hit_rate=rate([o.steering_hit for o in positives]),
        median_line_error_px=percentile([o.line_error_px for o in found if o.line_error_px is not None], 50),
        median_cross_track_error_px=percentile(
            [o.cross_track_error_px for o in found if o.cross_track_error_px is not None], 50))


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


#: The field set's reporting dimensions, in report order (``FrameOutcome.groups`` keys).
DIMENSIONS: tuple[str, ...] = ("resolution", "tilt_band", "target", "background")


@dataclass(frozen=True)
class FieldMethodReport:
    """One method's field-set scores: overall, on each dimension's values, and on each
    (resolution, tilt band) pair (where the issue's targets are set).

    Attributes
    ----------
    name : str
    overall : Scores
    by_group : dict
        ``{dimension: {value: Scores}}``, values in order of first appearance.
    by_resolution_band : dict
        ``{resolution: {tilt band: Scores}}`` over the positives.
    """

    name: str
    overall: Scores
    by_group: dict[str, dict[str, Scores]]
    by_resolution_band: dict[str, dict[str, Scores]]


def field_method_report(name: str, outcomes: Sequence[FrameOutcome]) -> FieldMethodReport:
    """Group one method's field outcomes by ``DIMENSIONS`` (see :class:`FieldMethodReport`)."""
    by_group: dict[str, dict[str, Scores]] = {}
    for dimension in DIMENSIONS:
        values = list(dict.fromkeys(o.groups[dimension] for o in outcomes if dimension in o.groups))
        by_group[dimension] = {v: summarise([o for o in outcomes if o.groups.get(dimension) == v])
                               for v in values}
    by_pair = {res: {band: summarise([o for o in outcomes if o.groups.get("resolution") == res
                                      and o.groups.get("tilt_band") == band])
                     for band in by_group["tilt_band"]}
               for res in by_group["resolution"]}
    return FieldMethodReport(name, summarise(outcomes), by_group, by_pair)


@dataclass(frozen=True)
class FieldReport:
    """A whole field run: the frames and each method's scores.

    Attributes
    ----------
    split : str
        The seed split ("tuning" or "report").
    n_cases, n_negatives : int
        Frames with a target, and without.
    resolutions : list of str
    methods : list of FieldMethodReport
    hit_tolerance_fraction, min_segment_overlap : float
        The hit rule's constants.
    """

    split: str
    n_cases: int
    n_negatives: int
    resolutions: list[str]
    methods: list[FieldMethodReport]
    hit_tolerance_fraction: float = HIT_TOLERANCE_FRACTION
    min_segment_overlap: float = MIN_SEGMENT_OVERLAP
    outcomes: dict[str, list[FrameOutcome]] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict, without the per-frame outcomes."""
        return {
            "split": self.split, "n_cases": self.n_cases, "n_negatives": self.n_negatives,
            "resolutions": list(self.resolutions),
            "hit_tolerance_fraction": self.hit_tolerance_fraction,
            "min_segment_overlap": self.min_segment_overlap, "confidence": CONFIDENCE,
            "methods": [{"name": m.name, **asdict(m.overall),
                         "by_group": {d: {v: asdict(s) for v, s in values.items()}
                                      for d, values in m.by_group.items()},
                         "by_resolution_band": {r: {b: asdict(s) for b, s in bands.items()}
                                                for r, bands in m.by_resolution_band.items()}}
                        for m in self.methods],
        }
