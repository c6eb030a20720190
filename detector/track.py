"""Multi-frame tracking of the detected line: ``Tracker.update(detection, dt_s) -> TrackState``.

The paper's next step is multi-frame processing that keeps short-term invariant
features of past detections. :class:`Tracker` keeps the line's state (steering
column at the middle row, angle from vertical, and their rates) in two
independent constant-velocity Kalman filters, gates each new reliable
detection against the prediction, and runs a small state machine with
hysteresis:

``searching``
    No confirmed track. Reliable detections build a candidate; after
    ``confirm_frames`` consecutive reliable detections that each fall inside
    the candidate's gate, the candidate becomes the track.
``tracking``
    The last detection was reliable and inside the gate. Only this state is a
    steering suggestion the controller should act on (``TrackState.reliable``).
``coasting``
    The track is kept on prediction alone while detections are unreliable or
    gated out. Reliable detections that are gated out build a *challenger*
    candidate; if it is confirmed it replaces the track (the line really moved).
``lost``
    ``coast_frames`` frames in a row without an accepted detection. The next
    reliable detection starts a candidate (``searching``).

:meth:`Tracker.prior` hands the caller what the next detection can use: the
predicted line with a band around it (for ``Detector.detect(..., prior=...)``,
which then only links feature points inside the band) and the polarity the
track has been found with.

Pure: no I/O, no logging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .detect import Detection

STATES: tuple[str, ...] = ("searching", "tracking", "coasting", "lost")
MODELS: tuple[str, ...] = ("cv", "ca")


def _doc(text: str, **limits: Any) -> dict[str, Any]:
    return {"doc": text, **limits}


@dataclass(frozen=True)
class TrackerParams:
    """Knobs of :class:`Tracker`. Raises ``ValueError`` on out-of-range fields.

    Attributes
    ----------
    confirm_frames : int
        Consecutive consistent reliable detections that confirm a track.
    coast_frames : int
        Frames the track is kept on prediction alone before it is lost.
    gate_sigma : float
        Gate on the innovation, in standard deviations of the predicted measurement.
    gate_min_px, gate_min_deg : float
        Least gate half-widths, px and degrees (so a well-settled filter still
        accepts the detector's own scatter).
    model : {"cv", "ca"}
        Motion model of both filters: constant velocity, or constant acceleration
        (the default: it follows a sway with less lag for the same smoothing,
        measured with ``python -m detector evaluate --tracking`` on seed 1).
    drive_px, drive_deg : float
        Process noise: standard deviation of the unmodelled acceleration ("cv",
        px/s^2 and deg/s^2) or jerk ("ca", px/s^3 and deg/s^3).
    noise_px, noise_deg : float
        Measurement noise of a reliable detection, px and degrees.
    noise_votes_ref : float
        When > 0 the measurement variance is scaled by ``noise_votes_ref / votes``
        (a line fitted to fewer points scatters more). Off by default: it did not
        change the jitter/lag trade-off measurably.
    roi : bool
        Offer a region of interest in :meth:`Tracker.prior` while tracking.
    roi_min_half_width_px : float
        Least half-width of that band around the predicted line, px.
    adaptive_polarity : bool
        Offer the track's polarity in :meth:`Tracker.prior`.
    """

    confirm_frames: int = field(default=3, metadata=_doc("frames to confirm", min=1, max=100))
    coast_frames: int = field(default=15, metadata=_doc("frames coasted before lost", min=0, max=10000))
    gate_sigma: float = field(default=4.0, metadata=_doc("gate, sigmas", min=0.5, max=100.0))
    gate_min_px: float = field(default=12.0, metadata=_doc("least gate, px", min=0.0, max=10000.0))
    gate_min_deg: float = field(default=4.0, metadata=_doc("least gate, deg", min=0.0, max=90.0))
    model: str = field(default="ca", metadata=_doc("cv: constant velocity; ca: constant acceleration"))
    drive_px: float = field(default=3000.0, metadata=_doc(
        "process noise of the column: acceleration (cv, px/s^2) or jerk (ca, px/s^3)", min=0.0, max=1e7))
    drive_deg: float = field(default=300.0, metadata=_doc(
        "process noise of the angle: acceleration (cv, deg/s^2) or jerk (ca, deg/s^3)", min=0.0, max=1e6))
    noise_px: float = field(default=0.3, metadata=_doc("measurement noise, px", min=1e-3, max=1e4))
    noise_deg: float = field(default=0.15, metadata=_doc("measurement noise, deg", min=1e-3, max=90.0))
    noise_votes_ref: float = field(default=0.0, metadata=_doc(
        "votes at which the measurement noise is noise_px / noise_deg; it scales as "
        "1/sqrt(votes) (0 = fixed noise)", min=0.0, max=1e6))
    roi: bool = field(default=True, metadata=_doc("offer a region of interest"))
    roi_min_half_width_px: float = field(default=24.0, metadata=_doc(
        "least ROI half-width, px", min=1.0, max=10000.0))
    adaptive_polarity: bool = field(default=True, metadata=_doc("offer the track's polarity"))

    def __post_init__(self) -> None:
        problems = []
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "model":
                if value not in MODELS:
                    problems.append(f"  model: must be one of {', '.join(MODELS)}, got {value!r}")
                continue
            if isinstance(f.default, bool):
                if not isinstance(value, bool):
                    problems.append(f"  {f.name}: must be true or false, got {value!r}")
                continue
            is_int = isinstance(value, int) and not isinstance(value, bool)
            if isinstance(f.default, int) and not is_int:
                problems.append(f"  {f.name}: must be an integer, got {value!r}")
                continue
            if not (is_int or isinstance(value, float)) or not math.isfinite(value):
                problems.append(f"  {f.name}: must be a finite number, got {value!r}")
                continue
            low, high = f.metadata["min"], f.metadata["max"]
            if not low <= value <= high:
                problems.append(f"  {f.name}: must lie in [{low}, {high}], got {value!r}")
        if problems:
            raise ValueError("invalid TrackerParams:\n" + "\n".join(problems))

    def replace(self, **changes: Any) -> "TrackerParams":
        """A validated copy with ``changes`` applied."""
        import dataclasses
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class TrackPrior:
    """What the tracker expects in the next frame, for ``Detector.detect(..., prior=...)``.

    Attributes
    ----------
    slope, intercept_px : float
        The predicted line ``c = slope * r + intercept_px``.
    half_width_px : float or None
        Half-width of the band around that line that feature points must lie in
        to vote; None for no region of interest.
    polarity : {"dark", "bright"} or None
        The polarity the track has been found with; None for no preference.
    steering_x_px, angle_deg : float
        The same prediction as steering column and angle.
    """

    slope: float
    intercept_px: float
    half_width_px: float | None
    polarity: str | None
    steering_x_px: float
    angle_deg: float


@dataclass(frozen=True)
class TrackState:
    """The tracker's output for one frame.

    Attributes
    ----------
    state : {"searching", "tracking", "coasting", "lost"}
    steering_x_px : float or None
        Smoothed steering column at the middle row, px (the prediction while
        coasting; the candidate's estimate while searching; None when there is none).
    steering_offset : float or None
        ``(steering_x_px - cols/2) / (cols/2)`` clipped to [-1, 1].
    angle_deg : float or None
        Smoothed angle from vertical, degrees.
    steering_rate_px_s, angle_rate_deg_s : float or None
        Rates of the two, px/s and deg/s.
    confidence : float
        0..1; high only while tracking, decays while coasting, 0 when lost.
    frames_since_reliable : int
        Frames since the last accepted detection (0 on an accepted frame).
    raw_steering_x_px : float or None
        This frame's detected steering column (None when nothing was found).
    raw_reliable : bool
        This frame's detection was reliable.
    gated_out : bool
        This frame's reliable detection was rejected by the gate.
    polarity : str or None
        The track's polarity.
    """

    state: str
    steering_x_px: float | None
    steering_offset: float | None
    angle_deg: float | None
    steering_rate_px_s: float | None
    angle_rate_deg_s: float | None
    confidence: float
    frames_since_reliable: int
    raw_steering_x_px: float | None
    raw_reliable: bool
    gated_out: bool
    polarity: str | None

    @property
    def reliable(self) -> bool:
        """A steering suggestion to act on: the state is ``tracking``."""
        return self.state == "tracking"

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict of the fields plus ``reliable``."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["reliable"] = self.reliable
        return out


class _Axis:
    """A Kalman filter on one scalar and its derivatives.

    ``order`` 2 is constant velocity (value, rate; white acceleration of standard
    deviation ``drive``), 3 is constant acceleration (value, rate, acceleration;
    white jerk of standard deviation ``drive``), which follows a sway without lag.
    """

    def __init__(self, value: float, noise: float, drive: float, order: int):
        self.x = np.zeros(order)
        self.x[0] = value
        self.noise2 = noise * noise
        self.drive2 = drive * drive
        # The derivatives are unknown at the start: wide priors.
        self.p = np.diag([self.noise2] + [(50.0 * noise * 10.0 ** k) ** 2
                                          for k in range(order - 1)])

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.x)
        f = np.eye(n)
        for k in range(1, n):
            f += np.diag(np.full(n - k, dt ** k / math.factorial(k)), k)
        g = np.array([dt ** (n - i) / math.factorial(n - i) for i in range(n)])
        return f, g

    def predict(self, dt: float) -> None:
        f, g = self._transition(dt)
        self.x = f @ self.x
        self.p = f @ self.p @ f.T + self.drive2 * np.outer(g, g)

    def predicted(self, dt: float) -> tuple[float, float]:
        """``(value, variance)`` ``dt`` ahead, without changing the filter."""
        f, g = self._transition(dt)
        p = f @ self.p @ f.T + self.drive2 * np.outer(g, g)
        return float((f @ self.x)[0]), float(p[0, 0])

    def innovation(self, z: float, scale: float = 1.0) -> tuple[float, float]:
        """``(z - predicted value, its standard deviation)``; ``scale`` multiplies the
        measurement variance."""
        return z - self.x[0], math.sqrt(self.p[0, 0] + scale * self.noise2)

    def correct(self, z: float, scale: float = 1.0) -> None:
        s = self.p[0, 0] + scale * self.noise2
        k = self.p[:, 0] / s
        self.x = self.x + k * (z - self.x[0])
        self.p = self.p - np.outer(k, self.p[0, :])
        self.p = (self.p + self.p.T) / 2


def _noise_scale(d: Detection, params: TrackerParams) -> float:
    """Measurement variance multiplier: a line fitted to ``votes`` points scatters as
    ``1 / votes``, so ``noise_votes_ref / votes`` (1 when ``noise_votes_ref`` is 0)."""
    if params.noise_votes_ref <= 0 or d.votes <= 0:
        return 1.0
    return params.noise_votes_ref / d.votes


class _Line:
    """Steering column and angle filters, plus the counters of one hypothesis."""

    def __init__(self, d: Detection, params: TrackerParams):
        order = 3 if params.model == "ca" else 2
        self.x = _Axis(float(d.steering_x_px), params.noise_px, params.drive_px, order)
        self.a = _Axis(float(d.angle_deg), params.noise_deg, params.drive_deg, order)
        self.streak = 1
        self.polarity = d.polarity_used

    def predict(self, dt: float) -> None:
        self.x.predict(dt)
        self.a.predict(dt)

    def accepts(self, d: Detection, params: TrackerParams) -> bool:
        scale = _noise_scale(d, params)
        dx, sx = self.x.innovation(float(d.steering_x_px), scale)
        da, sa = self.a.innovation(float(d.angle_deg), scale)
        return (abs(dx) <= max(params.gate_min_px, params.gate_sigma * sx)
                and abs(da) <= max(params.gate_min_deg, params.gate_sigma * sa))

    def correct(self, d: Detection, params: TrackerParams) -> None:
        scale = _noise_scale(d, params)
        self.x.correct(float(d.steering_x_px), scale)
        self.a.correct(float(d.angle_deg), scale)
        self.polarity = d.polarity_used


class Tracker:
    """Keeps one line across frames; see the module docstring for the states.

    Parameters
    ----------
    params : TrackerParams or None
        None for the defaults.

    Examples
    --------
    >>> tracker = Tracker()
    >>> for gray in frames:
    ...     prior = tracker.prior()
    ...     d = detector.detect(gray, polarity=prior.polarity if prior else None, prior=prior)
    ...     s = tracker.update(d, dt_s=1 / 30)
    ...     if s.reliable:
    ...         steer(s.steering_offset)
    """

    def __init__(self, params: TrackerParams | None = None):
        self.params = params if params is not None else TrackerParams()
        self.reset()

    def reset(self) -> None:
        """Forget everything: back to ``searching``."""
        self._state = "searching"
        self._track: _Line | None = None
        self._candidate: _Line | None = None
        self._misses = 0
        self._frame_shape: tuple[int, int] | None = None
        self._last_dt_s = 1.0 / 30.0

    @property
    def state(self) -> str:
        return self._state

    def update(self, detection: Detection, dt_s: float) -> TrackState:
        """Take one frame's detection, ``dt_s`` seconds after the previous one.

        Raises
        ------
        ValueError
            For a negative or non-finite ``dt_s``.
        """
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        p = self.params
        self._frame_shape = tuple(detection.frame_shape)
        self._last_dt_s = dt_s if dt_s > 0 else self._last_dt_s
        usable = bool(detection.found and detection.reliable
                      and detection.steering_x_px is not None)
        gated_out = False
        if self._track is not None:
            self._track.predict(dt_s)
        if self._candidate is not None:
            self._candidate.predict(dt_s)

        if self._track is not None:  # tracking or coasting
            if usable and self._track.accepts(detection, p):
                self._track.correct(detection, p)
                self._track.streak += 1
                self._misses = 0
                self._candidate = None
                self._state = "tracking"
            else:
                gated_out = usable
                self._misses += 1
                self._track.streak = 0
                if usable:
                    self._grow_candidate(detection)
                    if self._candidate.streak >= p.confirm_frames:  # the line really moved
                        self._track, self._candidate = self._candidate, None
                        self._misses = 0
                        self._state = "tracking"
                else:
                    self._candidate = None
                if self._state != "tracking" or self._misses:
                    if self._misses > p.coast_frames:
                        self._track = None
                        self._state = "lost"
                    else:
                        self._state = "coasting"
        else:  # searching or lost
            self._misses += 1
            if usable:
                self._grow_candidate(detection)
                if self._candidate.streak >= p.confirm_frames:
                    self._track, self._candidate = self._candidate, None
                    self._misses = 0
                    self._state = "tracking"
                else:
                    self._state = "searching"
            else:
                self._candidate = None
        return self._output(detection, gated_out)

    def prior(self) -> TrackPrior | None:
        """The predicted line for the next frame, or None without a confirmed track.

        Only while ``tracking`` (a coasting track may have left its band, so the
        next detection searches the whole frame). The prediction runs one
        ``dt_s`` (the last one seen) ahead; the band's half-width covers
        ``gate_sigma`` standard deviations of the column and of the angle over
        half the frame height, at least ``roi_min_half_width_px``.
        """
        if self._state != "tracking" or self._track is None or self._frame_shape is None:
            return None
        p = self.params
        rows = self._frame_shape[0]
        dt = self._last_dt_s
        x_axis, a_axis = self._track.x, self._track.a
        steering = x_axis.predicted(dt)[0]
        angle = a_axis.predicted(dt)[0]
        angle = max(-89.0, min(89.0, angle))
        slope = math.tan(math.radians(angle))
        half_width = None
        if p.roi:
            sx = math.sqrt(x_axis.predicted(dt)[1] + x_axis.noise2)
            sa = math.sqrt(a_axis.predicted(dt)[1] + a_axis.noise2)
            half_width = max(p.roi_min_half_width_px,
                             p.gate_sigma * (sx + rows / 2 * math.radians(sa)))
        return TrackPrior(slope=slope, intercept_px=steering - slope * rows / 2,
                          half_width_px=half_width,
                          polarity=self._track.polarity if p.adaptive_polarity else None,
                          steering_x_px=steering, angle_deg=angle)

    # --- internals ------------------------------------------------------------------
    def _grow_candidate(self, d: Detection) -> None:
        c = self._candidate
        if c is not None and c.accepts(d, self.params):
            c.correct(d, self.params)
            c.streak += 1
        else:
            self._candidate = _Line(d, self.params)

    def _output(self, d: Detection, gated_out: bool) -> TrackState:
        p = self.params
        cols = self._frame_shape[1]
        line = self._track if self._track is not None else self._candidate
        if line is None:
            steering = angle = rate_x = rate_a = None
        else:
            steering, rate_x = float(line.x.x[0]), float(line.x.x[1])
            angle, rate_a = float(line.a.x[0]), float(line.a.x[1])
        if self._state == "tracking":
            confidence = min(1.0, 0.6 + 0.4 * self._track.streak / (2 * p.confirm_frames))
        elif self._state == "coasting":
            confidence = 0.5 * (1.0 - self._misses / (p.coast_frames + 1))
        elif self._state == "searching" and self._candidate is not None:
            confidence = 0.3 * self._candidate.streak / p.confirm_frames
        else:
            confidence = 0.0
        offset = None
        if steering is not None:
            offset = min(1.0, max(-1.0, (steering - cols / 2) / (cols / 2)))
        return TrackState(
            state=self._state, steering_x_px=steering, steering_offset=offset, angle_deg=angle,
            steering_rate_px_s=rate_x, angle_rate_deg_s=rate_a,
            confidence=float(max(0.0, min(1.0, confidence))),
            frames_since_reliable=0 if self._state == "tracking" else self._misses,
            raw_steering_x_px=d.steering_x_px, raw_reliable=bool(d.found and d.reliable),
            gated_out=gated_out, polarity=line.polarity if line is not None else None)
