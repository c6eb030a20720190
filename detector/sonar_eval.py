"""Scoring line detectors on sonar frames: ``cabletrack evaluate --sonar``.

A sonar frame is scored by masks, not by a line: a chain on a seabed is wavy, beaded or bent,
so no single line is its truth. A **hit** is a reliable line most of whose visible length
(the segment between its first and last voters, ``ends_px``) lies on the target's mask, within
``SONAR_TOLERANCE_FRACTION`` of the frame width. A frame without a target counts as a **false
reliable** when any reliable line is reported; wall frames (a straight bright wall, no target)
are counted apart, since a wall is a real line that the product should not steer onto.

The same rule scores the real frames (``tests/test_real_sonar.py``, with the dataset's masks)
and the generated ones (``sonar_scene``), whose seeds are split into tuning and report sets.
Each method is also timed on every frame, with OpenCV on one thread, so the table's ms/frame
and the speed ratio against the named baseline (``SONAR_BASELINE``, the LSD script of
``lsd_baseline``) come from the same run.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .baseline import single_threaded_opencv
from .detect import Detector
from .params import DetectorParams
from .scoring import LineMethod
from .sonar_scene import SONAR_NEGATIVES, render_sonar, sonar_specs
from .stats import clopper_pearson_upper

#: "Most of whose length lies on the target".
SONAR_HIT_COVERAGE = 0.5
#: How far a segment may stray from the target's mask and still lie on it, as a fraction of
#: the frame width: 1.5 % is 5 px on a 320 px ARIS frame, about the masks' own accuracy.
SONAR_TOLERANCE_FRACTION = 0.015
#: Points sampled along a segment to measure its coverage.
COVERAGE_SAMPLES = 64
SONAR_POLARITY = "bright"  # an acoustic return is brighter than the seabed
#: Frames of a default run: 4 kinds and 2 negatives, by 3 backgrounds, by 3 resolutions, 5 times.
SONAR_CASES = 270
SONAR_CONDITIONS = ("kind", "background", "resolution")
SONAR_BASELINE = "lsd"  # the row named for lsd_baseline.LSDBaseline, the typical script


def near_mask(mask: np.ndarray, tolerance_px: float) -> np.ndarray:
    """The pixels within ``tolerance_px`` of ``mask`` (``(rows, cols)`` bool), as uint8 0/1."""
    radius = max(int(round(tolerance_px)), 0)
    return cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))) if radius else mask.astype(np.uint8)


def mask_coverage(ends_px: tuple[tuple[float, float], tuple[float, float]] | None, mask: np.ndarray,
                  tolerance_px: float) -> float:
    """Fraction of a segment's length that lies on ``mask``, within ``tolerance_px``.

    Parameters
    ----------
    ends_px : ((row, col), (row, col)) or None
        The segment's ends, px of the frame (``Detection.ends_px``).
    mask : np.ndarray
        ``(rows, cols)`` bool, the target's pixels.
    tolerance_px : float
        A point within this distance of the mask counts as on it, px.

    Returns
    -------
    float
        In [0, 1]; 0 for no segment or an empty mask.
    """
    return near_coverage(ends_px, near_mask(mask, tolerance_px))


def near_coverage(ends_px: tuple[tuple[float, float], tuple[float, float]] | None, near: np.ndarray) -> float:
    """``mask_coverage`` with the mask already widened by its tolerance (``near_mask``), so
    that every method is scored on a frame's mask for the cost of one dilation."""
    if ends_px is None or not near.any():
        return 0.0
    (r0, c0), (r1, c1) = ends_px
    t = np.linspace(0.0, 1.0, COVERAGE_SAMPLES)
    rows = np.clip(np.round(r0 + (r1 - r0) * t).astype(int), 0, near.shape[0] - 1)
    cols = np.clip(np.round(c0 + (c1 - c0) * t).astype(int), 0, near.shape[1] - 1)
    return float(near[rows, cols].mean())


@dataclass(frozen=True)
class SonarOutcome:
    """One method on one sonar frame.

    Attributes
    ----------
    groups : dict
        The frame's conditions: ``kind``, ``background``, ``resolution``.
    has_target : bool
    reliable : bool
        The method reported a reliable line.
    coverage : float
        ``mask_coverage`` of the reported segment on the target (0 without a target).
    ms : float
        Wall time of the method on the frame, ms.
    """

    groups: dict[str, str]
    has_target: bool
    reliable: bool
    coverage: float
    ms: float

    @property
    def hit(self) -> bool:
        return self.has_target and self.reliable and self.coverage > SONAR_HIT_COVERAGE


def target_near(gray: np.ndarray, target_mask: np.ndarray) -> np.ndarray:
    """A frame's target mask widened by the scoring tolerance (``near_mask``), once for every method."""
    return near_mask(target_mask, SONAR_TOLERANCE_FRACTION * gray.shape[1])


def score_sonar_frame(method: LineMethod, gray: np.ndarray, near_target: np.ndarray,
                      groups: dict[str, str]) -> SonarOutcome:
    """Run ``method`` on one frame at bright polarity and score it against ``near_target``
    (``target_near`` of the frame; all 0 where it has no target)."""
    start = time.perf_counter()
    d = method.detect(gray, polarity=SONAR_POLARITY)
    ms = (time.perf_counter() - start) * 1e3
    return SonarOutcome(groups, bool(near_target.any()), bool(d.reliable),
                        near_coverage(d.ends_px if d.found else None, near_target), ms)


@dataclass(frozen=True)
class SonarRate:
    """``k`` of ``n`` frames, with the one-sided 95 % upper bound of the rate."""

    k: int
    n: int

    @property
    def rate(self) -> float:
        return self.k / self.n if self.n else float("nan")

    @property
    def upper_95(self) -> float:
        return clopper_pearson_upper(self.k, self.n) if self.n else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {"k": self.k, "n": self.n, "rate": self.rate, "upper_95": self.upper_95}


@dataclass(frozen=True)
class SonarMethodReport:
    """One method over the whole set.

    Attributes
    ----------
    hit : SonarRate
        Hits over the frames with a target.
    hit_by : dict
        ``{condition: {value: SonarRate}}`` for each of ``SONAR_CONDITIONS``.
    false_reliable : SonarRate
        Reliable lines over the frames with neither target nor wall.
    wall_reliable : SonarRate
        Reliable lines over the wall frames (a figure, not a pass/fail).
    ms_median : float
        Median wall time per frame, ms (one core: OpenCV runs single-threaded).
    """

    name: str
    hit: SonarRate
    hit_by: dict[str, dict[str, SonarRate]]
    false_reliable: SonarRate
    wall_reliable: SonarRate
    ms_median: float

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "ms_median": self.ms_median, "hit": self.hit.to_dict(),
                "hit_by": {c: {v: r.to_dict() for v, r in by.items()} for c, by in self.hit_by.items()},
                "false_reliable": self.false_reliable.to_dict(), "wall_reliable": self.wall_reliable.to_dict()}


def sonar_method_report(name: str, outcomes: Sequence[SonarOutcome]) -> SonarMethodReport:
    """Summarise one method's outcomes by condition."""
    positives = [o for o in outcomes if o.has_target]
    plain = [o for o in outcomes if not o.has_target and o.groups["kind"] != "wall"]
    walls = [o for o in outcomes if o.groups["kind"] == "wall"]
    hit_by: dict[str, dict[str, SonarRate]] = {}
    for condition in SONAR_CONDITIONS:
        values = sorted({o.groups[condition] for o in positives})
        hit_by[condition] = {v: SonarRate(sum(o.hit for o in positives if o.groups[condition] == v),
                                          sum(o.groups[condition] == v for o in positives)) for v in values}
    return SonarMethodReport(name, SonarRate(sum(o.hit for o in positives), len(positives)), hit_by,
                             SonarRate(sum(o.reliable for o in plain), len(plain)),
                             SonarRate(sum(o.reliable for o in walls), len(walls)),
                             float(np.median([o.ms for o in outcomes])) if outcomes else float("nan"))


@dataclass(frozen=True)
class SonarReport:
    """Every method on the same generated sonar frames."""

    split: str
    n: int
    methods: list[SonarMethodReport]

    def to_dict(self) -> dict[str, Any]:
        return {"split": self.split, "n": self.n, "methods": [m.to_dict() for m in self.methods]}


def run_sonar_evaluation(split: str = "report", n: int = SONAR_CASES,
                         methods: dict[str, LineMethod] | None = None) -> SonarReport:
    """Score every method on the same generated sonar frames (``sonar_scene.sonar_specs``),
    each rendered once.

    Parameters
    ----------
    split : "tuning" or "report"
        The seed split: choose parameters on "tuning", quote figures from "report".
    n : int
        Frames, cycling through every (resolution, kind or negative, background).
    methods : dict or None
        The rows, by name; None means the default preset alone (``evaluate --sonar`` adds
        its candidates, as ``evaluate.field_methods`` makes them).

    Returns
    -------
    SonarReport
    """
    methods = {"default": Detector(DetectorParams.default())} if methods is None else methods
    outcomes: dict[str, list[SonarOutcome]] = {name: [] for name in methods}
    with single_threaded_opencv():
        for method in methods.values():
            if isinstance(method, Detector):
                method.warmup()
        for spec in sonar_specs(n, split):
            gray, truth = render_sonar(spec)
            groups = {"kind": truth.kind, "background": truth.background, "resolution": truth.resolution}
            near_target = target_near(gray, truth.target_mask)
            for name, method in methods.items():
                outcomes[name].append(score_sonar_frame(method, gray, near_target, groups))
    return SonarReport(split, n, [sonar_method_report(name, o) for name, o in outcomes.items()])


def format_sonar_table(report: SonarReport) -> str:
    """The report as text: one line per method, then hit rates by condition."""

    def cell(r: SonarRate) -> str:
        return f"{r.rate:.3f} {f'{r.k}/{r.n}':>7}"

    lines = [f"sonar set, {report.split} seeds, {report.n} frames (negatives: {', '.join(SONAR_NEGATIVES)})",
             f"{'method':12} {'hit':>13} {'false rel':>13} {'95% ub':>7} {'walls rel':>13} {'ms/frame':>9}"]
    for m in report.methods:
        lines.append(f"{m.name:12} {cell(m.hit):>13} {cell(m.false_reliable):>13} "
                     f"{m.false_reliable.upper_95:7.3f} {cell(m.wall_reliable):>13} {m.ms_median:9.2f}")
    baseline = next((m for m in report.methods if m.name == SONAR_BASELINE), None)
    if baseline is not None:
        lines += [f"{m.name} is {baseline.ms_median / m.ms_median:.1f}x as fast as {SONAR_BASELINE} (median "
                  "ms/frame, one core, this run)" for m in report.methods if m is not baseline and m.ms_median > 0]
    for condition in SONAR_CONDITIONS:
        values = list(report.methods[0].hit_by[condition]) if report.methods else []
        lines += ["", f"{'hit by ' + condition:17} " + " ".join(f"{v:>10}" for v in values)]
        for m in report.methods:
            lines.append(f"{m.name:17} " + " ".join(f"{m.hit_by[condition][v].rate:10.3f}" for v in values))
    lines += ["", f"hit = reliable, and more than {SONAR_HIT_COVERAGE:.0%} of the segment between its first and "
                  f"last voters within {SONAR_TOLERANCE_FRACTION:.1%} of the frame width of the target's mask; "
                  "false rel = reliable on frames with neither target nor wall, 95% ub its one-sided "
                  "Clopper-Pearson bound; walls rel = reliable on straight-wall frames (a figure)"]
    return "\n".join(lines)
