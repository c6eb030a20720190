"""Accuracy against ground truth: ``cabletrack evaluate [--n N] [--negatives N] [--json]``.

Every method sees the same frames: a fixed, seeded, condition-balanced set of
generated scenes (``sampling.scene_set``), a fixed, seeded set of extra
negative scenes (``sampling.extra_negative_specs``, ``n`` of them unless told
otherwise) and every ``frame_step``-th frame of each bundled clip. A clip is
read from ``sample_videos/<name>.mp4`` and its ``.json`` sidecar when both
exist (so the codec's artefacts are part of the test); otherwise the same
frames are regenerated in memory with ``scenarios.video_frames``
(``clips.clip_frames``). The output says which.

Methods: the paper preset, the default preset, the OpenCV baseline "opencv"
(``baseline.OpenCVBaseline``: blur, Canny with thresholds from the gradient noise
level, ``cv2.HoughLines`` within +-25 deg of vertical) and, as a reference row
only, "opencv_median": the same pipeline with the common median rule for
Canny's thresholds. The median rule is not the named baseline because it finds
almost no edges at underwater contrasts (see the class).

``--field`` runs the field set of issue 12 instead (``run_field_evaluation``):
native frame sizes from 640x480 to 1920x1080 (and 4K on request), targets in tilt
bands of +-25, +-60 deg and any orientation, cables, ropes, chains and pipes over
open water, seafloor, sand ripples and patchy floors, and negatives of each
background alone; scored by segment, by condition; ``--split tuning`` draws the
seeds to choose parameters on, ``--split report`` (default) the ones to quote.

``--sonar`` runs the generated sonar set of issue 16 instead (``sonar_eval``): fan images
of chains, ropes, cables and pipes on flat, textured and rippled seabeds, with plain and
straight-wall negatives, at three sizes, scored by the target's mask and reported by
condition, on the same tuning and report seed split.

Every frame is scored by one rule for every method (``scoring``: positive,
negative or tilt_out). The condition-balanced set holds only one negative in
``len(CONDITIONS)``, too few to resolve a false-reliable rate of 0.02, hence the
extra negative scenes: the headline false-reliable rate is over every negative
(scene set, extra set and clips), printed with its count ``k/N`` and a one-sided
95 % Clopper-Pearson upper bound.

This module chooses the frames and the methods, runs them (:func:`run_evaluation`;
``--tracking``: ``tracking_eval.run_tracking``) and is the command line: only
:func:`main` prints. It also re-exports the names of the modules it was split into,
so ``from cabletrack.detector.evaluate import ...`` keeps working.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from .baseline import (CANNY_RULES, NOISE_RULE_FACTOR, THRESHOLD_SAMPLE_ROW_STEP, BaselineResult,
                       OpenCVBaseline, rho_theta_to_line, single_threaded_opencv)
from .clips import (CLIP_FRAME_STEP, GENERATED_ORIGIN, SAMPLE_VIDEOS_DIR, ClipSource, clip_frames,
                    clip_sources, read_sample_clip, truth_from_dict)
from .detect import Detector
from .params import DetectorParams, parse_assignment
from .report import (TARGET_FALSE_RELIABLE, TARGET_HIT_RATE, format_field_table, format_table,
                     format_tracking)
from .sampling import (DEFAULT_FIELD_RESOLUTIONS, FIELD_SHAPES, NEGATIVES_STREAM, SEED_SPLITS,
                       extra_negative_specs, field_cases, field_negative_cases, scene_set)
from .scenarios import VIDEO_SCENARIOS
from .scene import CONDITIONS, SceneTruth, render_scene
from .scoring import (HIT_TOLERANCE_FRACTION, NEGATIVE, NEGATIVES_SOURCE, POSITIVE, SCENES_SOURCE,
                      TILT_OUT, EvaluationReport, FieldReport, FrameOutcome, LineMethod, MethodReport,
                      Scores, controller_polarity, field_method_report, frame_kind, score_field_frame,
                      score_frame, summarise)
from .lsd_baseline import LSDBaseline
from .sonar_eval import SONAR_BASELINE, SONAR_CASES, format_sonar_table, run_sonar_evaluation
from .stats import CONFIDENCE, binomial_cdf, clopper_pearson_upper
from .tracking_eval import (DEFAULT_FPS, TARGET_PAIRS, TARGET_REACQUIRE_SLACK_FRAMES,
                            TARGET_TRACKING_RATIO, TrackingMethod, TrackingReport, TrackingScores,
                            run_tracking, summarise_tracking, tracking_methods, tracking_sources,
                            tracking_targets)

__all__ = [
    # this module
    "SCENE_SHAPE", "ABLATIONS", "evaluation_methods", "ablation_methods", "scene_frames",
    "negative_frames", "run_evaluation", "main",
    "FIELD_SOURCE", "FIELD_NEGATIVES_SOURCE", "FIELD_CASES", "FIELD_NEGATIVES", "QUICK_FIELD_CASES",
    "QUICK_FIELD_NEGATIVES", "field_methods", "run_field_evaluation",
    # baseline
    "CANNY_RULES", "NOISE_RULE_FACTOR", "THRESHOLD_SAMPLE_ROW_STEP", "BaselineResult",
    "OpenCVBaseline", "rho_theta_to_line", "single_threaded_opencv",
    # clips
    "CLIP_FRAME_STEP", "GENERATED_ORIGIN", "SAMPLE_VIDEOS_DIR", "ClipSource", "clip_frames",
    "clip_sources", "read_sample_clip", "truth_from_dict",
    # report
    "TARGET_FALSE_RELIABLE", "TARGET_HIT_RATE", "format_table", "format_tracking",
    # sampling
    "NEGATIVES_STREAM", "extra_negative_specs",
    # scoring
    "HIT_TOLERANCE_FRACTION", "NEGATIVE", "NEGATIVES_SOURCE", "POSITIVE", "SCENES_SOURCE",
    "TILT_OUT", "EvaluationReport", "FrameOutcome", "LineMethod", "MethodReport", "Scores",
    "controller_polarity", "frame_kind", "score_frame", "summarise",
    # stats
    "CONFIDENCE", "binomial_cdf", "clopper_pearson_upper",
    # tracking_eval
    "DEFAULT_FPS", "TARGET_PAIRS", "TARGET_REACQUIRE_SLACK_FRAMES", "TARGET_TRACKING_RATIO",
    "TrackingMethod", "TrackingReport", "TrackingScores", "run_tracking", "summarise_tracking",
    "tracking_methods", "tracking_sources", "tracking_targets",
]

#: Frame size of the generated scene set (the bundled clips keep their own).
SCENE_SHAPE = (480, 640)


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


def scene_frames(n: int, seed: int) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """The ``n`` generated evaluation scenes, rendered one at a time."""
    for spec in scene_set(n, seed=seed, shape=SCENE_SHAPE):
        yield render_scene(spec)


def negative_frames(n: int, seed: int) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """The ``n`` extra negative scenes, rendered one at a time."""
    for spec in extra_negative_specs(n, seed, shape=SCENE_SHAPE):
        yield render_scene(spec)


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


# --- the field set (issue 12) ---------------------------------------------------------------

#: ``FrameOutcome.source`` of the field set's positives and negatives.
FIELD_SOURCE = "field"
FIELD_NEGATIVES_SOURCE = "field_negatives"
#: The field set's cases and negatives unless told otherwise, and with ``--quick``.
FIELD_CASES, FIELD_NEGATIVES = 720, 240
QUICK_FIELD_CASES, QUICK_FIELD_NEGATIVES = 72, 24


def field_methods(candidates: dict[str, dict[str, Any]] | None = None,
                  baseline: bool = True) -> dict[str, LineMethod]:
    """The rows of a field (or ``--sonar``) run: the default preset, each candidate (the
    default preset with those overrides, by name) and, with ``baseline``, the OpenCV baseline
    searching every orientation."""
    methods: dict[str, LineMethod] = {"default": Detector(DetectorParams.default())}
    for name, overrides in (candidates or {}).items():
        methods[name] = Detector(DetectorParams.default(**overrides))
    if baseline:
        methods["opencv"] = OpenCVBaseline("noise", angle_max_deg=90.0)
    return methods


def run_field_evaluation(split: str = "report", n: int = FIELD_CASES, n_negatives: int = FIELD_NEGATIVES,
                         resolutions: Sequence[str] = DEFAULT_FIELD_RESOLUTIONS,
                         methods: dict[str, LineMethod] | None = None) -> FieldReport:
    """Score every method on the same field-set frames (``sampling.field_cases`` and
    ``field_negative_cases``), each rendered once, by segment (``score_field_frame``).

    Parameters
    ----------
    split : "tuning" or "report"
        The seed split: choose parameters on "tuning", quote figures from "report".
    n, n_negatives : int
        Cases with a target, cycling through every (resolution, tilt band, target,
        background); target-free cases, cycling through (resolution, background).
    resolutions : names of ``FIELD_SHAPES``.
    methods : dict or None
        The rows, by name; None means ``field_methods()``.

    Returns
    -------
    FieldReport
    """
    methods = field_methods() if methods is None else methods
    cases = [(FIELD_SOURCE, c) for c in field_cases(n, split, resolutions)]
    cases += [(FIELD_NEGATIVES_SOURCE, c) for c in field_negative_cases(n_negatives, split, resolutions)]
    outcomes: dict[str, list[FrameOutcome]] = {name: [] for name in methods}
    with single_threaded_opencv():
        for method in methods.values():
            if isinstance(method, Detector):
                method.warmup()
        for source, case in cases:
            gray, truth = render_scene(case.spec)
            for name, method in methods.items():
                outcomes[name].append(score_field_frame(method, gray, truth, source, case.groups()))
    return FieldReport(split=split, n_cases=n, n_negatives=n_negatives, resolutions=list(resolutions),
                       methods=[field_method_report(name, o) for name, o in outcomes.items()],
                       outcomes=outcomes)


def main(argv: list[str] | None = None) -> int:
    """``cabletrack evaluate [--n N] [--negatives N] [--seed S] [--no-clips] [--ablation]
    [--json]``, ``evaluate --field [--split tuning|report] [--quick] [--n N] [--negatives N]
    [--resolutions NAME...] [--candidate NAME:PARAM=VALUE,...]... [--no-baseline] [--json]``
    or ``evaluate --sonar [--split tuning|report] [--n N] [--candidate ...]... [--no-baseline] [--json]``
    or ``evaluate --tracking [--streams NAME...] [--frames N] [--seed S] [--no-clips]
    [--no-generated] [--json]``."""
    parser = argparse.ArgumentParser(prog="cabletrack evaluate",
                                     description="Accuracy on generated scenes and the bundled clips.")
    parser.add_argument("--n", type=int, default=None,
                        help=f"number of generated scenes (400; with --field: cases with a target, "
                             f"{FIELD_CASES})")
    parser.add_argument("--negatives", type=int, default=None, metavar="N",
                        help="number of extra negative scenes, from their own seed stream "
                             f"(default: the same as --n; with --field {FIELD_NEGATIVES}; 0 for none)")
    parser.add_argument("--field", action="store_true",
                        help="the field set (issue 12): native sizes, any tilt, cables, ropes, chains "
                             "and pipes over water, seafloor, ripples and patchy floors, scored by "
                             "segment, by resolution, tilt band, target and background")
    parser.add_argument("--sonar", action="store_true",
                        help="the generated sonar set (issue 16): fan images of chains, ropes, cables and "
                             "pipes on flat, textured and rippled seabeds, with plain and straight-wall "
                             "negatives, at bright polarity, scored by the target's mask, by condition")
    parser.add_argument("--split", choices=tuple(SEED_SPLITS), default="report",
                        help="with --field or --sonar: the seed split; tune on 'tuning', report on "
                             "'report' (report)")
    parser.add_argument("--quick", action="store_true",
                        help=f"with --field: a smoke run of {QUICK_FIELD_CASES} cases and "
                             f"{QUICK_FIELD_NEGATIVES} negatives")
    parser.add_argument("--resolutions", nargs="+", default=list(DEFAULT_FIELD_RESOLUTIONS),
                        choices=tuple(FIELD_SHAPES), metavar="NAME",
                        help=f"with --field: frame sizes, of {', '.join(FIELD_SHAPES)} "
                             f"(default: {' '.join(DEFAULT_FIELD_RESOLUTIONS)})")
    parser.add_argument("--candidate", action="append", default=[], metavar="NAME:PARAM=VALUE,...",
                        help="with --field or --sonar: an extra row, the default preset with these "
                             "overrides (repeatable), e.g. w80:width_max_px=80,background_window_px=241")
    parser.add_argument("--no-baseline", action="store_true",
                        help="with --field: no OpenCV row; with --sonar: no LSD row")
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
    if args.n is not None and args.n < 1:
        parser.error("--n must be at least 1")
    if args.negatives is not None and args.negatives < 0:
        parser.error("--negatives must be at least 0")
    if args.sonar:
        try:
            candidates = dict(_parse_candidate(text) for text in args.candidate)
        except ValueError as error:
            parser.error(str(error))
        methods = field_methods(candidates, baseline=False)
        if not args.no_baseline:
            methods[SONAR_BASELINE] = LSDBaseline()
        sonar = run_sonar_evaluation(split=args.split, n=args.n or SONAR_CASES, methods=methods)
        print(json.dumps(sonar.to_dict(), indent=2) if args.json else format_sonar_table(sonar))
        return 0
    if args.field:
        try:
            candidates = dict(_parse_candidate(text) for text in args.candidate)
            methods = field_methods(candidates, baseline=not args.no_baseline)
        except ValueError as error:
            parser.error(str(error))
        n = args.n or (QUICK_FIELD_CASES if args.quick else FIELD_CASES)
        negatives = args.negatives if args.negatives is not None else (
            QUICK_FIELD_NEGATIVES if args.quick else FIELD_NEGATIVES)
        field = run_field_evaluation(split=args.split, n=n, n_negatives=negatives,
                                     resolutions=args.resolutions, methods=methods)
        print(json.dumps(field.to_dict(), indent=2) if args.json else format_field_table(field))
        return 0
    report = run_evaluation(n=400 if args.n is None else args.n, seed=args.seed,
                            include_clips=not args.no_clips,
                            n_negatives=args.negatives,
                            methods=ablation_methods() if args.ablation else None)
    print(json.dumps(report.to_dict(), indent=2) if args.json else format_table(report))
    return 0


def _parse_candidate(text: str) -> tuple[str, dict[str, Any]]:
    """``"NAME:PARAM=VALUE,PARAM=VALUE"`` as ``(NAME, {PARAM: value})``, checked against
    ``DetectorParams`` (ValueError naming the problem)."""
    name, sep, assignments = text.partition(":")
    if not sep or not name.strip() or not assignments.strip():
        raise ValueError(f"--candidate: expected NAME:PARAM=VALUE[,PARAM=VALUE...], got {text!r}")
    overrides = dict(parse_assignment(part) for part in assignments.split(","))
    DetectorParams.default(**overrides)
    return name.strip(), overrides


if __name__ == "__main__":
    sys.exit(main())
