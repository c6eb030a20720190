"""Speed against the OpenCV baseline: ``cabletrack bench [--json] [--quick]``.

Every method is timed in the same run on the same frames: a few fixed generated
scenes rendered at 640x480, 1280x720 and 1920x1080. They carry the generator's
raw sensor noise (sigma about 1.5-4 gray levels), so they are noisier than the
codec-smoothed bundled clips and the real JPEG frames (about 0.2-1.3); the
header says which conditions and noise levels were timed.

Methods: the paper and the default presets at ``row_step`` 1, 5 and 10, the
default preset on the same scenes transposed ("default/across": the target lies
near horizontal, so the row pass finds no reliable line and the column pass runs
too; the default preset's dearer case), the paper preset without its noisy-row
bypass ("full", the paper's starting point)
and the OpenCV pipeline of ``evaluate`` (blur, Canny, ``cv2.HoughLines``):
"opencv", THE baseline, with Canny thresholds from the gradient noise level;
every speed-up and target is taken against it. "opencv_median", with the
common median rule, is a reference row only: it finds almost no edges at
underwater contrasts, and is faster only because it then has almost nothing
to vote for.

Method of measurement
---------------------
* One core: OpenCV is set to one thread for the run (the numba kernels are
  single-threaded anyway), so the detector and the baseline compete fairly.
* Warm-up first: ``Detector.warmup()`` compiles the kernels, then every method
  sees every frame once untimed (workspaces, caches).
* ``time.perf_counter`` around each ``detect`` call; medians, which ignore the
  occasional preemption on a shared machine. Stage times are the medians of
  the detector's own ``timings_ms``.
* Interleaved: each repeat runs every method on every frame, in a fresh
  seeded random order per frame, so slow drift of the machine hits all
  methods alike, and no method always runs right after the same other one
  (a fixed order lets a method inherit its predecessor's warm caches: code
  and data of the same kernels, or of OpenCV's).
  The garbage collector is paused while timing.

Only :func:`main` prints.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from .detect import Detector
from .evaluate import LineMethod, OpenCVBaseline, controller_polarity, single_threaded_opencv
from .params import DetectorParams
from .synthetic import render_scene, scene_set

SHAPES: tuple[tuple[int, int], ...] = ((480, 640), (720, 1280), (1080, 1920))
ROW_STEPS: tuple[int, ...] = (1, 5, 10)
PRESET_NAMES: tuple[str, ...] = ("paper", "default")

#: The benchmark frames: the first scenes of this seeded, condition-balanced set.
BENCH_SEED = 1
BENCH_FRAMES = 6

#: Seed of the random order the methods run in (see "Interleaved" above).
ORDER_SEED = 0

BASELINE = "opencv"                # noise-level Canny thresholds: the baseline
MEDIAN_BASELINE = "opencv_median"  # median-rule Canny thresholds: a reference row
PAPER_FULL = "paper/full"
ACROSS = "default/across"

#: Targets of issue 2, section 5 (checked on the first shape, every row).
TARGET_PAPER_VS_BASELINE = 4.0
TARGET_DEFAULT_VS_BASELINE = 2.0
TARGET_DEFAULT_STEP10_VS_STEP1 = 6.0
#: Issue 12: the default preset on native 1920x1080 frames against the baseline on the same.
TARGET_DEFAULT_VS_BASELINE_HD = 8.0
HD_SHAPE = (1080, 1920)


@dataclass(frozen=True)
class MethodSpec:
    """One timed configuration.

    Attributes
    ----------
    key : str
        ``"<preset>/step<k>"``, ``"paper/full"``, ``"opencv"`` or ``"opencv_median"``.
    preset : str or None
        ``"paper"`` or ``"default"``; None for a baseline.
    row_step : int
    noisy_row_max_points : int or None
        The preset's noisy-row limit, None when rows are never bypassed.
    canny_rule : str or None
        A baseline's Canny threshold rule; None for a preset.
    transposed : bool
        Run on the frames transposed (``ACROSS``).
    """

    key: str
    preset: str | None
    row_step: int
    noisy_row_max_points: int | None
    canny_rule: str | None = None
    transposed: bool = False

    def build(self) -> LineMethod:
        if self.preset is None:
            return OpenCVBaseline(self.canny_rule)
        params = DetectorParams.preset(self.preset, row_step=self.row_step,
                                       noisy_row_max_points=self.noisy_row_max_points)
        return _OnTransposed(Detector(params)) if self.transposed else Detector(params)


class _OnTransposed:
    """A detector timed on each frame turned a right angle (transposed and resized back to
    the frame's shape), made once per frame outside the timing."""

    def __init__(self, detector: Detector):
        self._detector = detector
        self._transposed: dict[int, np.ndarray] = {}

    def detect(self, gray: np.ndarray, polarity: str | None = None):
        key = id(gray)
        if key not in self._transposed:  # the scene turned a right angle, squeezed to the shape
            self._transposed[key] = cv2.resize(np.ascontiguousarray(gray.T), gray.shape[::-1],
                                               interpolation=cv2.INTER_AREA)
        return self._detector.detect(self._transposed[key], polarity=polarity)


def method_specs() -> list[MethodSpec]:
    """Every configuration timed at each shape: baselines, presets x row steps, paper full."""
    specs = [MethodSpec(BASELINE, None, 1, None, "noise"),
             MethodSpec(MEDIAN_BASELINE, None, 1, None, "median")]
    for preset in PRESET_NAMES:
        noisy = DetectorParams.preset(preset).noisy_row_max_points
        specs += [MethodSpec(f"{preset}/step{k}", preset, k, noisy) for k in ROW_STEPS]
    specs.append(MethodSpec(ACROSS, "default", 1, DetectorParams.default().noisy_row_max_points,
                            transposed=True))
    specs.append(MethodSpec(PAPER_FULL, "paper", 1, None))
    return specs


@dataclass(frozen=True)
class BenchRow:
    """Median timings of one method at one frame shape.

    Attributes
    ----------
    shape : (rows, cols)
    method : MethodSpec
    total_ms : float
        Median wall time of ``detect``, ms.
    stages_ms : dict
        Median of each stage, ms: ``threshold``, ``features``, ``hough`` for the
        detector; ``blur``, ``canny``, ``hough`` for the baseline.
    speedup_vs_opencv : float
        The baseline ``"opencv"``'s ``total_ms`` over this ``total_ms`` at the same shape.
    speedup_vs_opencv_median : float
        The same against the reference ``"opencv_median"``.
    samples : int
        Timed calls.
    """

    shape: tuple[int, int]
    method: MethodSpec
    total_ms: float
    stages_ms: dict[str, float]
    speedup_vs_opencv: float
    speedup_vs_opencv_median: float
    samples: int


@dataclass(frozen=True)
class TargetCheck:
    """One speed target: a measured ratio against its goal (None: shown, no goal)."""

    name: str
    ratio: float
    target: float | None
    note: str = ""

    @property
    def met(self) -> bool | None:
        return None if self.target is None else self.ratio >= self.target


@dataclass(frozen=True)
class BenchReport:
    """Every row, the paper's table and the target checks.

    Attributes
    ----------
    rows : list of BenchRow
        Every method at every shape.
    repeats, frames_per_shape : int
        Each method was timed ``repeats * frames_per_shape`` times per shape.
    frame_conditions : list of str
        The condition each benchmark scene was drawn for.
    frame_noise_sigmas : list of float
        Each benchmark scene's sensor noise sigma, gray levels.
    frame_jpeg_qualities : list of int or None
        Each scene's JPEG quality, None when not compressed.
    opencv_threads : int
        Always 1: one core.
    """

    rows: list[BenchRow]
    repeats: int
    frames_per_shape: int
    frame_conditions: list[str]
    frame_noise_sigmas: list[float]
    frame_jpeg_qualities: list[int | None]
    opencv_threads: int = 1

    def row(self, shape: tuple[int, int], key: str) -> BenchRow:
        return next(r for r in self.rows if r.shape == shape and r.method.key == key)

    @property
    def shapes(self) -> list[tuple[int, int]]:
        return list(dict.fromkeys(r.shape for r in self.rows))

    def paper_table(self, shape: tuple[int, int]) -> list[tuple[str, BenchRow, float]]:
        """The paper's own table shape: (label, row, speed-up vs full) for the paper preset."""
        full = self.row(shape, PAPER_FULL)
        labels = ((PAPER_FULL, "full"), ("paper/step1", "noisy rows bypassed"),
                  ("paper/step5", "one row in 5"), ("paper/step10", "one row in 10"))
        return [(label, self.row(shape, key), full.total_ms / self.row(shape, key).total_ms)
                for key, label in labels]

    def targets(self) -> list[TargetCheck]:
        """Issue 2's speed targets, on the first (smallest) shape, and issue 12's at 1080p."""
        shape = self.shapes[0]
        base = self.row(shape, BASELINE)
        paper1, paper10 = self.row(shape, "paper/step1"), self.row(shape, "paper/step10")
        default1, default10 = self.row(shape, "default/step1"), self.row(shape, "default/step10")
        share = paper10.stages_ms["threshold"] / paper10.total_ms
        return [
            TargetCheck("paper vs opencv, every row", base.total_ms / paper1.total_ms,
                        TARGET_PAPER_VS_BASELINE),
            TargetCheck("default vs opencv, every row", base.total_ms / default1.total_ms,
                        TARGET_DEFAULT_VS_BASELINE),
            TargetCheck("default row_step 10 vs row_step 1", default1.total_ms / default10.total_ms,
                        TARGET_DEFAULT_STEP10_VS_STEP1),
            TargetCheck("paper row_step 10 vs row_step 1", paper1.total_ms / paper10.total_ms,
                        None, f"the paper's wall: threshold is {share:.0%} of the frame"),
            TargetCheck("default across (column pass too) vs opencv, every row",
                        base.total_ms / self.row(shape, ACROSS).total_ms, None,
                        "the same scenes transposed"),
        ] + self._hd_targets()

    def _hd_targets(self) -> list[TargetCheck]:
        if HD_SHAPE not in self.shapes:
            return []
        base = self.row(HD_SHAPE, BASELINE)
        return [TargetCheck("1920x1080: default vs opencv on the same native frames",
                            base.total_ms / self.row(HD_SHAPE, "default/step1").total_ms,
                            TARGET_DEFAULT_VS_BASELINE_HD),
                TargetCheck("1920x1080: default across vs opencv",
                            base.total_ms / self.row(HD_SHAPE, ACROSS).total_ms, None)]

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict: rows, paper tables and target checks."""
        return {
            "repeats": self.repeats, "frames_per_shape": self.frames_per_shape,
            "frame_conditions": list(self.frame_conditions),
            "frame_noise_sigmas": list(self.frame_noise_sigmas),
            "frame_jpeg_qualities": list(self.frame_jpeg_qualities),
            "baseline": BASELINE, "opencv_threads": self.opencv_threads,
            "rows": [{"shape": list(r.shape), **asdict(r.method), "total_ms": r.total_ms,
                      "stages_ms": dict(r.stages_ms), "speedup_vs_opencv": r.speedup_vs_opencv,
                      "speedup_vs_opencv_median": r.speedup_vs_opencv_median,
                      "samples": r.samples} for r in self.rows],
            "paper_table": {f"{s[1]}x{s[0]}": [{"label": label, "total_ms": row.total_ms,
                                               "speedup_vs_full": speedup}
                                              for label, row, speedup in self.paper_table(s)]
                            for s in self.shapes},
            "targets": [{**asdict(t), "met": t.met} for t in self.targets()],
        }


def bench_frames(shape: tuple[int, int], n_frames: int) -> list[tuple[np.ndarray, str]]:
    """The first ``n_frames`` benchmark scenes at ``shape``, with the controller's polarity."""
    frames = []
    for spec in scene_set(n_frames, seed=BENCH_SEED, shape=shape):
        gray, truth = render_scene(spec)
        frames.append((gray, controller_polarity(truth)))
    return frames


def time_methods(methods: dict[str, LineMethod], frames: Sequence[tuple[np.ndarray, str]],
                 repeats: int) -> dict[str, list[tuple[float, dict[str, float]]]]:
    """Interleaved timing of every method on every frame.

    Returns
    -------
    dict
        Per method key, one ``(wall_ms, stage_timings_ms)`` pair per timed call.
    """
    keys = list(methods)
    samples: dict[str, list[tuple[float, dict[str, float]]]] = {k: [] for k in keys}
    for gray, polarity in frames:  # untimed pass: workspaces, caches
        for key in keys:
            methods[key].detect(gray, polarity=polarity)
    order_rng = np.random.default_rng(ORDER_SEED)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(repeats):
            for gray, polarity in frames:
                for key in order_rng.permutation(keys):
                    start = time.perf_counter()
                    result = methods[key].detect(gray, polarity=polarity)
                    samples[key].append(((time.perf_counter() - start) * 1e3, result.timings_ms))
    finally:
        if gc_was_enabled:
            gc.enable()
    return samples


def _median_ms(samples: list[tuple[float, dict[str, float]]]) -> float:
    return float(np.median([wall for wall, _ in samples]))


def _median_row(shape: tuple[int, int], spec: MethodSpec,
                samples: dict[str, list[tuple[float, dict[str, float]]]]) -> BenchRow:
    own = samples[spec.key]
    total = _median_ms(own)
    stages = {name: float(np.median([t[name] for _, t in own]))
              for name in own[0][1] if name != "total"}
    return BenchRow(shape, spec, total, stages, _median_ms(samples[BASELINE]) / total,
                    _median_ms(samples[MEDIAN_BASELINE]) / total, len(own))


def run_bench(repeats: int = 50, shapes: Sequence[tuple[int, int]] = SHAPES,
              quick: bool = False) -> BenchReport:
    """Time every method at every shape.

    Parameters
    ----------
    repeats : int
        Timed passes over the frames per shape.
    shapes : sequence of (rows, cols)
        Frame sizes; the first is where the targets are checked.
    quick : bool
        Two frames and two repeats per shape: a smoke run, not a measurement.

    Returns
    -------
    BenchReport
    """
    if quick:
        repeats, n_frames = 2, 2
    else:
        n_frames = BENCH_FRAMES
    specs = method_specs()
    Detector().warmup()
    rows = []
    with single_threaded_opencv():
        for shape in shapes:
            frames = bench_frames(tuple(shape), n_frames)
            samples = time_methods({s.key: s.build() for s in specs}, frames, repeats)
            rows += [_median_row(tuple(shape), s, samples) for s in specs]
    specs_used = scene_set(n_frames, seed=BENCH_SEED)
    return BenchReport(rows, repeats, n_frames, [s.condition for s in specs_used],
                       [float(s.noise_sigma) for s in specs_used],
                       [s.jpeg_quality for s in specs_used])


def _stages_text(stages: dict[str, float]) -> str:
    return "  ".join(f"{name} {ms:6.2f}" for name, ms in stages.items())


def format_bench(report: BenchReport) -> str:
    """Per-shape tables, the paper's table and the target checks, as plain text."""
    scenes = ", ".join(
        f"{condition} (sigma {sigma:.1f}{'' if quality is None else f', JPEG q{quality}'})"
        for condition, sigma, quality in zip(report.frame_conditions, report.frame_noise_sigmas,
                                              report.frame_jpeg_qualities))
    lines = [f"one core (OpenCV threads = {report.opencv_threads}); median of "
             f"{report.repeats} repeats x {report.frames_per_shape} frames per shape; "
             "speed-up = baseline ms / method ms",
             f"frames: the first {report.frames_per_shape} generated scenes of the "
             f"condition-balanced set (seed {BENCH_SEED}): {scenes}",
             "  with the generator's raw sensor noise (sigma in gray levels): noisier than the "
             "codec-smoothed bundled clips and the real JPEG frames (estimated sigma about "
             "0.2-1.3)",
             f"baseline: {BASELINE} (Canny thresholds from the gradient noise level); "
             f"{MEDIAN_BASELINE} is a reference only: its median rule finds almost no edges at "
             "underwater contrasts, so it is faster only for having almost nothing to vote for"]
    for shape in report.shapes:
        lines += ["", f"{shape[1]}x{shape[0]}",
                  f"  {'method':<15} {'ms/frame':>8} {'vs opencv':>10} {'vs opencv_median':>16}"
                  "   median stage ms"]
        for r in (r for r in report.rows if r.shape == shape):
            lines.append(f"  {r.method.key:<15} {r.total_ms:8.2f} {r.speedup_vs_opencv:9.2f}x "
                         f"{r.speedup_vs_opencv_median:15.2f}x   {_stages_text(r.stages_ms)}")
    lines += ["", "paper preset, the paper's table (speed-up vs full)"]
    for shape in report.shapes:
        cells = "  ".join(f"{label} {row.total_ms:.2f} ms ({speedup:.1f}x)"
                          for label, row, speedup in report.paper_table(shape))
        lines.append(f"  {shape[1]}x{shape[0]}: {cells}")
    first = report.shapes[0]
    lines += ["", f"targets at {first[1]}x{first[0]} (and at 1920x1080 where named)"]
    for t in report.targets():
        verdict = "no target" if t.met is None else \
            f"target >= {t.target:g}x: {'met' if t.met else 'MISSED'}"
        note = f"; {t.note}" if t.note else ""
        lines.append(f"  {t.name}: {t.ratio:.2f}x ({verdict}{note})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``cabletrack bench [--json] [--quick]``."""
    parser = argparse.ArgumentParser(prog="cabletrack bench",
                                     description="Speed against the OpenCV baseline, one core.")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--quick", action="store_true", help="a short smoke run, not a measurement")
    args = parser.parse_args(argv)
    report = run_bench(quick=args.quick)
    print(json.dumps(report.to_dict(), indent=2) if args.json else format_bench(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
