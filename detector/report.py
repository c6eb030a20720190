"""The evaluation's plain-text tables: accuracy (:func:`format_table`), the field set of
issue 12 (:func:`format_field_table`) and tracking (:func:`format_tracking`), with the
verdicts on their targets. Formatting only; the
numbers come from ``scoring`` and ``tracking_eval``.
"""

from __future__ import annotations

from collections.abc import Sequence

from .scoring import NEGATIVES_SOURCE, SCENES_SOURCE, EvaluationReport, FieldReport, Scores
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


#: Issue 12's field-set targets for the default preset, on report seeds: the least hit
#: rate per tilt band, at each of ``TARGET_FIELD_RESOLUTIONS``; false reliable as above.
TARGET_FIELD_HIT_RATE: dict[str, float] = {"+-25": 0.95, "+-60": 0.95, "any": 0.90}
TARGET_FIELD_RESOLUTIONS: tuple[str, ...] = ("640x480", "1280x720", "1920x1080")


def _false_reliable_cell(s: Scores) -> str:
    """``k/N (ub)`` of a set's negatives, or ``-`` without any."""
    if not s.n_negatives:
        return "-"
    return f"{s.n_false_reliable}/{s.n_negatives} ({s.false_reliable_upper95:.3f})"


def _field_rows(report: FieldReport, title: str, rows: Sequence[tuple[str, list[Scores]]],
                negatives: bool) -> list[str]:
    """One table: a row per key, a column per method (hit rate, or false reliable k/N (ub))."""
    names = [m.name for m in report.methods]
    widths = [max(len(n), 17 if negatives else 6) for n in names]
    key_width = max(len(title), *(len(k) for k, _ in rows)) if rows else len(title)
    count = "neg" if negatives else "pos"
    lines = [f"{title:<{key_width}} {count:>5} " + " ".join(f"{n:>{w}}" for n, w in zip(names, widths))]
    for key, scores in rows:
        n = scores[0].n_negatives if negatives else scores[0].n_positives
        if not n:
            continue
        cells = [_false_reliable_cell(sc) if negatives else _fmt(sc.hit_rate, ".3f") for sc in scores]
        lines.append(f"{key:<{key_width}} {n:>5} " + " ".join(f"{c:>{w}}" for c, w in zip(cells, widths)))
    return lines


def field_targets(report: FieldReport, method: str = "default") -> dict[str, bool | None]:
    """Issue 12's targets for one method: ``{"<resolution> <band>": met, ...,
    "false_reliable": met, "false_reliable_upper95": met}``; None where no frame covers it."""
    m = next(x for x in report.methods if x.name == method)
    verdicts: dict[str, bool | None] = {}
    for res in TARGET_FIELD_RESOLUTIONS:
        for band, least in TARGET_FIELD_HIT_RATE.items():
            s = m.by_resolution_band.get(res, {}).get(band)
            verdicts[f"{res} {band}"] = None if s is None or s.hit_rate is None else s.hit_rate >= least
    o = m.overall
    verdicts["false_reliable"] = None if o.false_reliable_rate is None \
        else o.false_reliable_rate <= TARGET_FALSE_RELIABLE
    verdicts["false_reliable_upper95"] = None if o.false_reliable_upper95 is None \
        else o.false_reliable_upper95 <= TARGET_FALSE_RELIABLE
    return verdicts


def format_field_table(report: FieldReport) -> str:
    """The field run as plain-text tables: headline, hit rate by resolution and tilt band,
    by target and by background, false reliable by background and by resolution, and
    the verdicts on issue 12's targets for the default preset."""
    tolerance = report.hit_tolerance_fraction * 100
    lines = [f"field set, {report.split} seeds: {report.n_cases} frames with a target, "
             f"{report.n_negatives} without; {', '.join(report.resolutions)}", ""]
    width = max(6, *(len(m.name) for m in report.methods))
    lines.append(f"{'method':<{width}} {'hit':>6} {'steer25':>7} {'med line':>9} {'med ang':>8} "
                 f"{'false rel':>9} {'k/N':>8} {'95% ub':>6} {'ms/frame':>8}")
    for m in report.methods:
        s = m.overall
        steer = m.by_group["tilt_band"].get("+-25")
        lines.append(f"{m.name:<{width}} {_fmt(s.hit_rate, '.3f'):>6} "
                     f"{_fmt(steer.steering_hit_rate if steer else None, '.3f'):>7} "
                     f"{_fmt(s.median_line_error_px, '.1f'):>7}px {_fmt(s.median_angle_error_deg, '.2f'):>5}deg "
                     f"{_fmt(s.false_reliable_rate, '.3f'):>9} {s.n_false_reliable:>3}/{s.n_negatives:<4} "
                     f"{_fmt(s.false_reliable_upper95, '.3f'):>6} {_fmt(s.mean_ms, '.2f'):>8}")
    lines.append(f"hit = found, reliable, both ends of the true visible segment within {tolerance:g}% of the "
                 f"frame width of the detected line and at least {report.min_segment_overlap:.0%} of it "
                 f"covered by the detected segment (angles wrap at +-90 deg); steer25 = the paper-band rule "
                 f"(steering column at the middle row within {tolerance:g}%) on the +-25 band; errors over "
                 f"found positives; false rel = reliable lines on frames without a target, 95% ub its "
                 f"one-sided {CONFIDENCE:.0%} Clopper-Pearson upper bound. opencv: Canny + cv2.HoughLines "
                 f"over every orientation, a whole line (no segment ends: its overlap counts as full).")
    methods = report.methods
    pairs = [(f"{res} {band}", [m.by_resolution_band[res][band] for m in methods])
             for res in methods[0].by_resolution_band for band in methods[0].by_resolution_band[res]]
    lines += ["", "hit rate by resolution and tilt band"]
    lines += _field_rows(report, "resolution band", pairs, negatives=False)
    for dimension in ("target", "background", "resolution"):
        rows = [(v, [m.by_group[dimension][v] for m in methods]) for v in methods[0].by_group[dimension]]
        lines += ["", f"hit rate by {dimension}"]
        lines += _field_rows(report, dimension, rows, negatives=False)
    for dimension in ("background", "resolution"):
        rows = [(v, [m.by_group[dimension][v] for m in methods]) for v in methods[0].by_group[dimension]]
        lines += ["", f"false reliable by {dimension}: k/N (95% upper bound)"]
        lines += _field_rows(report, dimension, rows, negatives=True)
    if any(m.name == "default" for m in methods):
        verdicts = field_targets(report)
        wanted = ", ".join(f"{b} >= {v:g}" for b, v in TARGET_FIELD_HIT_RATE.items())
        lines += ["", f"targets, default preset ({report.split} seeds; hit {wanted} at each of "
                      f"{', '.join(TARGET_FIELD_RESOLUTIONS)}; false reliable <= {TARGET_FALSE_RELIABLE:g}):"]
        lines.append("  " + "; ".join(f"{k} {'-' if v is None else 'met' if v else 'MISSED'}"
                                      for k, v in verdicts.items()))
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
