"""The evaluation's plain-text tables: accuracy (:func:`format_table`) and tracking
(:func:`format_tracking`), with the verdicts on their targets. Formatting only; the
numbers come from ``scoring`` and ``tracking_eval``.
"""

from __future__ import annotations

from collections.abc import Sequence

from .scoring import NEGATIVES_SOURCE, SCENES_SOURCE, EvaluationReport
from .stats import CONFIDENCE
from .tracking_eval import TARGET_REACQUIRE_SLACK_FRAMES, TrackingReport, TrackingScores

#: Accuracy targets of issue 2, section 5, for the default preset (printed, not enforced).
TARGET_HIT_RATE = 0.95
TARGET_FALSE_RELIABLE = 0.02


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
