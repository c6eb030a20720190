"""Scoring one method against the ground truth, one rule for every method.

Each frame falls in exactly one class (:func:`frame_kind`):

* **positive**: a target within the paper's +-25 deg search range
  (``truth.in_range``). A *hit* is found, reliable and within
  ``HIT_TOLERANCE_FRACTION`` (2 %) of the frame width of the true steering
  column. Steering and angle errors are taken over the *found* positives,
  reliable or not.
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

Each method is given the polarity the vehicle controller would announce
(:func:`controller_polarity`). :func:`score_frame` reduces one detection to a
:class:`FrameOutcome`, :func:`summarise` any set of them to :class:`Scores`, and
:class:`EvaluationReport` holds a whole run's.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from .clips import ClipSource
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
    steering = [o.steering_error_px for o in found]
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
