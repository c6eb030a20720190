"""Tracking against per-frame detection: ``cabletrack evaluate --tracking``.

Every method runs over whole streams, frame after frame: the bundled clips and the
generated ``VIDEO_SCENARIOS``. A method is per-frame detection (a steering reported when
the detection is reliable) or the :class:`~.track.Tracker` with some of its priors (a
steering reported while it is tracking). :func:`summarise_tracking` scores the reported
steering against the truth (errors, jitter, false reliable frames, frames to re-acquire)
and :func:`tracking_targets` checks the tracker's targets against per-frame detection.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from itertools import islice
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .clips import GENERATED_ORIGIN, SAMPLE_VIDEOS_DIR, clip_fps, clip_frames, clip_sources
from .detect import Detector
from .params import DetectorParams
from .scenarios import VIDEO_SCENARIOS, video_frames
from .scoring import controller_polarity
from .stats import percentile
from .track import Tracker, TrackerParams

#: Frame rate of a stream that gives none (every generated one), frames per second.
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

    Parameters
    ----------
    include_clips, include_generated : bool
        Which of the two kinds of stream to list.
    names : sequence of str or None
        Scenario names to keep; None keeps all.
    n_frames : int or None
        At most this many frames per stream; None for the whole stream.
    seed : int
        Layout seed of the generated streams.
    directory : Path or None
        The folder of the bundled clips; None lists no clip stream.

    Returns
    -------
    list of (str, str, float, callable)
        Stream name, origin, frames per second, and a function returning a fresh
        iterator of ``(gray (rows, cols) uint8, SceneTruth)``.
    """
    out = []
    keep = (lambda name: True) if names is None else (lambda name: name in names)
    if include_clips:
        for clip in clip_sources(1, directory):
            if keep(clip.name) and clip.origin != GENERATED_ORIGIN:
                fps = clip_fps(clip.name, directory, DEFAULT_FPS)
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
    """Per-frame detection, the tracker with each prior added in turn, and the tracker
    whose prediction keeps its rates while coasting (``coast_half_life_s=0``)."""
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
            TrackingMethod("track+priors(undamped)", priors.replace(coast_half_life_s=0.0)),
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
    n_coasted : int
        Positives the tracker coasted through with a steering column predicted (0 for
        per-frame detection).
    median_coast_error_px, p90_coast_error_px : float or None
        ``|predicted steering - truth|`` over those frames, px: how far the prediction
        (and the band it hands the detector) drifts from the target while coasting.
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
    n_coasted: int
    median_coast_error_px: float | None
    p90_coast_error_px: float | None
    reacquire_frames: list[int]

    @property
    def median_reacquire_frames(self) -> float | None:
        return float(np.median(self.reacquire_frames)) if self.reacquire_frames else None


class FrameOutcome(NamedTuple):
    """One frame of a tracked stream, as :func:`summarise_tracking` scores it."""

    has_target: bool
    reported: bool
    error_px: float | None               # reported steering - truth, px (None unless both)
    coast_error_px: float | None = None  # predicted steering - truth while coasting, px


def _track_stream(method: TrackingMethod, detector: Detector, frames: Any, fps: float
                  ) -> list[FrameOutcome]:
    """The outcome of every frame of one stream."""
    tracker = Tracker(method.tracker) if method.tracker is not None else None
    out = []
    for gray, truth in frames:
        prior = tracker.prior() if tracker is not None else None
        polarity = controller_polarity(truth) if method.controller_polarity else "auto"
        d = detector.detect(gray, polarity=polarity, with_accumulator=False, prior=prior)
        coasting = False
        if tracker is None:
            reported, steering = bool(d.found and d.reliable), d.steering_x_px
        else:
            state = tracker.update(d, 1.0 / fps, gray=gray)
            reported, steering = state.reliable, state.steering_x_px
            coasting = state.state == "coasting"
        known = truth.has_target and steering is not None and truth.steering_x_px is not None
        error = steering - truth.steering_x_px if known else None
        out.append(FrameOutcome(bool(truth.has_target), reported, error if reported else None,
                                error if coasting else None))
    return out


def summarise_tracking(streams: Sequence[Sequence[FrameOutcome | tuple]]) -> TrackingScores:
    """Tracking scores over per-frame outcome streams.

    Parameters
    ----------
    streams : sequence of sequences of FrameOutcome (or tuples of its fields)
        Per stream, per frame: a target is there, a steering was reported, the
        reported steering minus the true one, px (None unless both, or when either
        line misses the middle row inside the frame: not scored), and the
        coasting prediction's steering minus the true one (None unless coasting).

    Returns
    -------
    TrackingScores
        Jitter and re-acquisition are taken within a stream, never across two.
    """
    errors, jitter, reacquire, coast_errors = [], [], [], []
    n = n_pos = n_neg = n_false = n_reported = 0
    for frames in streams:
        previous = None
        waiting_since = None  # index where the target reappeared after a loss, until reported
        had_target = None     # None before the first frame: the start is no loss
        for i, outcome in enumerate(frames):
            has_target, reported, error, coast_error = FrameOutcome(*outcome)
            n += 1
            if coast_error is not None:
                coast_errors.append(abs(coast_error))
            if has_target:
                n_pos += 1
                if had_target is False:
                    waiting_since = i
                if reported:
                    n_reported += 1
                    if error is not None:  # None: the line does not cross the middle row in the frame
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
        median_steering_error_px=percentile(errors, 50),
        p90_steering_error_px=percentile(errors, 90),
        rms_jitter_px=float(np.sqrt(np.mean(jitter_px ** 2))) if jitter else None,
        median_jitter_px=percentile(np.abs(jitter_px), 50), n_jitter_pairs=len(jitter),
        n_false_reliable=n_false, n_coasted=len(coast_errors),
        median_coast_error_px=percentile(coast_errors, 50),
        p90_coast_error_px=percentile(coast_errors, 90), reacquire_frames=reacquire)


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
    """Run every tracking method over every stream (each frame once per method).

    Parameters
    ----------
    include_clips, include_generated, names, n_frames, seed
        Which streams, as :func:`tracking_sources` takes them.
    methods : sequence of TrackingMethod or None
        The rows; None means ``tracking_methods()``.

    Returns
    -------
    TrackingReport
    """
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
