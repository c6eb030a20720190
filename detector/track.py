"""Multi-frame tracking of the detected line: ``Tracker.update(detection, dt_s) -> TrackState``.

The paper's next step is multi-frame processing that keeps short-term invariant
features of past detections. :class:`Tracker` keeps the line's state (steering
column at the middle row, angle from vertical, and their rates) in two
independent Kalman filters (constant acceleration by default), gates each new reliable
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

Brightness and location of past detections (the paper's short-term invariant
features): when ``update`` is given the frame, the tracker measures each
reliable line's look, its contrast against the water and its width
(:func:`line_look`), and keeps the track's recent look. A line looks unlike
another when its contrast or width differs by more than ``contrast_gate_ratio``
or ``width_gate_ratio``. An unlike detection is gated out unless it lies
within the least gates of the prediction. A candidate unlike the track
(or, for ``memory_frames`` after a loss, unlike the lost track, or farther
than ``reacquire_radius_cols`` from where it was last seen) needs
``unlike_confirm_frames`` to be confirmed, so another rope or the edge of a
fish school does not take over within a few frames. A candidate like the lost
track whose detection is strong is confirmed at once (fast re-acquisition).

:meth:`Tracker.prior` hands the caller what the next detection can use
(``Detector.detect(..., prior=...)``): while tracking or coasting, the
predicted line with a band around it (only feature points inside it vote; the
band widens with the prediction's uncertainty while coasting) and the polarity
the track has been found with (with ``polarity="auto"`` the detector keeps it
unless only the other one gives a reliable line); while tracking, the track's
contrast too (a threshold prior: the detector then asks feature points for a
share of it).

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
        measured with ``cabletrack evaluate --tracking`` on seed 1).
    drive_px, drive_deg : float
        Process noise: standard deviation of the unmodelled acceleration ("cv",
        px/s^2 and deg/s^2) or jerk ("ca", px/s^3 and deg/s^3).
    noise_px, noise_deg : float
        Measurement noise of a reliable detection, px and degrees.
    start_rate_px_s, start_rate_deg_s : float
        Standard deviation of a new line's unknown rates, px/s and deg/s: a
        candidate's second detection is gated against them, so they must cover a
        line sweeping across the frame while the vehicle turns.
    noise_votes_ref : float
        When > 0 the measurement variance is scaled by ``noise_votes_ref / votes``
        (a line fitted to fewer points scatters more). Off by default: it did not
        change the jitter/lag trade-off measurably.
    roi : bool
        Offer a region of interest in :meth:`Tracker.prior` while tracking or coasting.
    roi_min_half_width_px : float
        Least half-width of that band around the predicted line, px.
    adaptive_polarity : bool
        Offer the track's polarity in :meth:`Tracker.prior`.
    threshold_prior : bool
        Offer the track's contrast in :meth:`Tracker.prior`.
    contrast_gate_ratio, width_gate_ratio : float
        A line whose measured contrast (width) is more than this factor above or
        below the reference's is unlike it: gated out beyond the least gates, and
        as a candidate it needs ``unlike_confirm_frames``. 0 switches the look off
        (position only).
    look_smoothing : float
        Weight of a new measurement in the track's running look, 0..1.
    memory_frames : int
        Frames the lost track's look and last position stay the reference for new
        candidates.
    reacquire_radius_cols : float
        A candidate within this fraction of the frame width of where the lost
        track was last seen is near it.
    unlike_confirm_frames : int
        Consecutive consistent reliable detections that confirm a candidate unlike
        the reference (the track, or the remembered lost track).
    fast_confirm_margin : float
        A candidate like the lost track whose detection has at least this peak
        margin is confirmed at once (values above 1 switch this off).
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
    start_rate_px_s: float = field(default=600.0, metadata=_doc(
        "a new line's rate, one sigma, px/s", min=0.0, max=1e6))
    start_rate_deg_s: float = field(default=30.0, metadata=_doc(
        "a new line's angle rate, one sigma, deg/s", min=0.0, max=1e5))
    noise_votes_ref: float = field(default=0.0, metadata=_doc(
        "votes at which the measurement noise is noise_px / noise_deg; it scales as "
        "1/sqrt(votes) (0 = fixed noise)", min=0.0, max=1e6))
    roi: bool = field(default=True, metadata=_doc("offer a region of interest"))
    roi_min_half_width_px: float = field(default=24.0, metadata=_doc(
        "least ROI half-width, px", min=1.0, max=10000.0))
    adaptive_polarity: bool = field(default=True, metadata=_doc("offer the track's polarity"))
    threshold_prior: bool = field(default=True, metadata=_doc("offer the track's contrast"))
    contrast_gate_ratio: float = field(default=2.0, metadata=_doc(
        "contrast gate, ratio to the track's (0 = no look)", min=0.0, max=100.0))
    width_gate_ratio: float = field(default=1.6, metadata=_doc(
        "width gate, ratio to the track's", min=1.0, max=100.0))
    look_smoothing: float = field(default=0.2, metadata=_doc(
        "weight of a new contrast / width measurement", min=0.0, max=1.0))
    memory_frames: int = field(default=150, metadata=_doc(
        "frames the lost track's look and position are remembered", min=0, max=100000))
    reacquire_radius_cols: float = field(default=0.2, metadata=_doc(
        "near the lost track, fraction of the frame width", min=0.0, max=2.0))
    unlike_confirm_frames: int = field(default=90, metadata=_doc(
        "frames to confirm a candidate unlike the reference", min=1, max=1000))
    fast_confirm_margin: float = field(default=0.4, metadata=_doc(
        "peak margin that re-acquires a like candidate at once (> 1 = off)", min=0.0, max=1.01))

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
    contrast_gray : float or None
        The track's recent contrast against the water, gray levels (positive:
        on the polarity's side); None for no threshold prior.
    """

    slope: float
    intercept_px: float
    half_width_px: float | None
    polarity: str | None
    steering_x_px: float
    angle_deg: float
    contrast_gray: float | None = None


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
    contrast_gray, width_px : float or None
        The track's (or candidate's) running contrast, gray levels, and width,
        px; None when not measured.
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
    contrast_gray: float | None = None
    width_px: float | None = None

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

    def __init__(self, value: float, noise: float, drive: float, order: int, start_rate: float):
        self.x = np.zeros(order)
        self.x[0] = value
        self.noise2 = noise * noise
        self.drive2 = drive * drive
        # The derivatives are unknown at the start: the rate within +-start_rate (one
        # sigma), the acceleration within ten times that per second.
        self.p = np.diag([self.noise2] + [(start_rate * 10.0 ** k) ** 2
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


#: Width of the row window whose median is the water's level beside a voter, px: wide
#: enough that a target up to the detector's 40-px run limit stays under half of it.
LOOK_WINDOW_PX = 121

#: Voters sampled (evenly in scan order) to measure a line's look.
LOOK_SAMPLES = 24


@dataclass(frozen=True)
class Look:
    """How a line looks: a short-term invariant of the target.

    Attributes
    ----------
    contrast_gray : float
        Median over the sampled voters of the water's level minus the line's,
        gray levels, signed so that a line on its polarity's side is positive.
    width_px : float
        Median over the sampled voters of the run of pixels around the voter that
        stand out from the water by more than half of ``contrast_gray``, px.
    """

    contrast_gray: float
    width_px: float

    def like(self, other: "Look", params: TrackerParams) -> bool:
        """Contrast and width both within the params' gate ratios of ``other``'s."""
        if self.contrast_gray <= 0 or other.contrast_gray <= 0:
            return self.contrast_gray > 0 and other.contrast_gray > 0
        return (_within(self.contrast_gray / other.contrast_gray, params.contrast_gate_ratio)
                and _within(max(self.width_px, 1.0) / max(other.width_px, 1.0),
                            params.width_gate_ratio))

    def blend(self, new: "Look", weight: float) -> "Look":
        """The running look after ``new``, which gets ``weight`` (0..1)."""
        return Look(self.contrast_gray + weight * (new.contrast_gray - self.contrast_gray),
                    self.width_px + weight * (new.width_px - self.width_px))


def _within(ratio: float, limit: float) -> bool:
    """``ratio`` lies in ``[1 / limit, limit]``; any ratio does when ``limit`` is 0 (off)."""
    return limit <= 0 or 1.0 / limit <= ratio <= limit


def line_look(gray: np.ndarray, detection: Detection) -> Look | None:
    """Measure a detected line's contrast and width on its frame (see :class:`Look`).

    For up to ``LOOK_SAMPLES`` voters, the water's level is the median of a
    ``LOOK_WINDOW_PX``-wide window of the voter's row (the target covers less
    than half of it) and the line's level the mean of the 3 px at the voter.

    Parameters
    ----------
    gray : (rows, cols) uint8 array
        The frame the detection was made on.
    detection : Detection
        With ``features``, ``voter_mask`` and ``polarity_used``.

    Returns
    -------
    Look or None
        None without voters.
    """
    voters = detection.features[detection.voter_mask]
    if len(voters) == 0:
        return None
    pick = voters[np.linspace(0, len(voters) - 1, min(LOOK_SAMPLES, len(voters))).astype(int)]
    rows = pick[:, 0].astype(np.intp)
    centre = np.rint(pick[:, 1]).astype(np.intp)
    cols = gray.shape[1]
    span = np.arange(min(LOOK_WINDOW_PX, cols))
    # Windows are shifted inside the frame rather than cut, so each holds the same count.
    start = np.clip(centre - LOOK_WINDOW_PX // 2, 0, cols - span.size)
    window = gray[rows[:, None], start[:, None] + span[None, :]].astype(np.float32)
    water = np.median(window, axis=1)
    at = (centre - start)[:, None]
    line = window[np.arange(len(rows))[:, None], np.clip(at + np.arange(-1, 2), 0, span.size - 1)]
    sign = 1.0 if detection.polarity_used == "dark" else -1.0
    stand_out = sign * (water[:, None] - window)          # (samples, window) gray levels
    contrast = float(np.median(sign * (water - line.mean(axis=1))))
    # The run around the voter that stands out by more than half the contrast.
    off = stand_out <= 0.5 * max(contrast, 0.0)
    left = np.where(off & (span < at), span, -1).max(axis=1)
    right = np.where(off & (span > at), span, span.size).min(axis=1)
    return Look(contrast_gray=contrast, width_px=float(np.median(right - left - 1)))


class _Line:
    """Steering column and angle filters, the look, and the counters of one hypothesis."""

    def __init__(self, d: Detection, look: Look | None, params: TrackerParams):
        order = 3 if params.model == "ca" else 2
        self.x = _Axis(float(d.steering_x_px), params.noise_px, params.drive_px, order,
                       params.start_rate_px_s)
        self.a = _Axis(float(d.angle_deg), params.noise_deg, params.drive_deg, order,
                       params.start_rate_deg_s)
        self.streak = 1
        self.polarity = d.polarity_used
        self.look = look
        self.last_margin = d.peak_margin

    def predict(self, dt: float) -> None:
        self.x.predict(dt)
        self.a.predict(dt)

    def accepts(self, d: Detection, look: Look | None, params: TrackerParams) -> bool:
        """``d`` lies inside the position and angle gates, and, unless it lies within
        the least gates (``gate_min_px``, ``gate_min_deg``), does not look unlike the line.

        The gates widen while a line coasts, enough to take in another rope; the
        least gates do not, and there the look is no test: a target fading into
        a silt cloud and out again changes its look fast, not its place.
        """
        scale = _noise_scale(d, params)
        dx, sx = self.x.innovation(float(d.steering_x_px), scale)
        da, sa = self.a.innovation(float(d.angle_deg), scale)
        if not (abs(dx) <= max(params.gate_min_px, params.gate_sigma * sx)
                and abs(da) <= max(params.gate_min_deg, params.gate_sigma * sa)):
            return False
        return ((abs(dx) <= params.gate_min_px and abs(da) <= params.gate_min_deg)
                or _alike(look, self.look, params) is not False)

    def correct(self, d: Detection, look: Look | None, params: TrackerParams) -> None:
        scale = _noise_scale(d, params)
        self.x.correct(float(d.steering_x_px), scale)
        self.a.correct(float(d.angle_deg), scale)
        self.polarity = d.polarity_used
        self.last_margin = d.peak_margin
        if look is not None:
            self.look = look if self.look is None else self.look.blend(look, params.look_smoothing)


def _alike(look: Look | None, reference: Look | None, params: TrackerParams) -> bool | None:
    """``look.like(reference)``, or None when either is unknown or the look is off."""
    if look is None or reference is None or params.contrast_gate_ratio <= 0:
        return None
    return look.like(reference, params)


@dataclass
class _Memory:
    """The lost track: its look and where it was last seen, for ``age`` frames now."""

    look: Look | None
    x_px: float
    age: int = 0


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
    ...     d = detector.detect(gray, polarity="auto", prior=tracker.prior())
    ...     s = tracker.update(d, dt_s=1 / 30, gray=gray)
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
        self._last_seen_x_px = 0.0  # the track's column at its last accepted detection
        self._memory: _Memory | None = None

    @property
    def state(self) -> str:
        return self._state

    def update(self, detection: Detection, dt_s: float, gray: np.ndarray | None = None
               ) -> TrackState:
        """Take one frame's detection, ``dt_s`` seconds after the previous one.

        Parameters
        ----------
        detection : Detection
        dt_s : float
            Seconds since the previous frame.
        gray : (rows, cols) uint8 array or None
            The frame ``detection`` was made on; with it each reliable line's look
            is measured and used (see the module docstring). None: position only.

        Raises
        ------
        ValueError
            For a negative or non-finite ``dt_s``.
        """
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        self._frame_shape = tuple(detection.frame_shape)
        self._last_dt_s = dt_s if dt_s > 0 else self._last_dt_s
        usable = bool(detection.found and detection.reliable
                      and detection.steering_x_px is not None)
        look = line_look(gray, detection) if usable and gray is not None else None
        self._age_memory()
        for line in (self._track, self._candidate):
            if line is not None:
                line.predict(dt_s)
        if self._track is not None:
            gated_out = self._update_track(detection, look, usable)
        else:
            gated_out = False
            self._update_search(detection, look, usable)
        if self._state == "tracking":
            self._last_seen_x_px = float(self._track.x.x[0])
        return self._output(detection, gated_out)

    def prior(self) -> TrackPrior | None:
        """The predicted line for the next frame, or None without a track.

        The line, its band (the prediction runs one ``dt_s``, the last one seen,
        ahead; the band's half-width covers ``gate_sigma`` standard deviations of
        the column and of the angle over half the frame height, at least
        ``roi_min_half_width_px``: it widens by itself while coasting) and the
        polarity, as the params allow; the contrast only while ``tracking``,
        since a coasting track may have faded below it.
        """
        if self._track is None or self._frame_shape is None:
            return None
        p = self.params
        tracking = self._state == "tracking"
        rows = self._frame_shape[0]
        dt = self._last_dt_s
        x_axis, a_axis = self._track.x, self._track.a
        steering = x_axis.predicted(dt)[0]
        angle = max(-89.0, min(89.0, a_axis.predicted(dt)[0]))
        slope = math.tan(math.radians(angle))
        half_width = None
        if p.roi:
            sx = math.sqrt(x_axis.predicted(dt)[1] + x_axis.noise2)
            sa = math.sqrt(a_axis.predicted(dt)[1] + a_axis.noise2)
            half_width = max(p.roi_min_half_width_px,
                             p.gate_sigma * (sx + rows / 2 * math.radians(sa)))
        look = self._track.look
        return TrackPrior(slope=slope, intercept_px=steering - slope * rows / 2,
                          half_width_px=half_width,
                          polarity=self._track.polarity if p.adaptive_polarity else None,
                          steering_x_px=steering, angle_deg=angle,
                          contrast_gray=look.contrast_gray
                          if p.threshold_prior and tracking and look is not None else None)

    # --- internals ------------------------------------------------------------------
    def _update_track(self, d: Detection, look: Look | None, usable: bool) -> bool:
        """Tracking or coasting: correct the track, or coast and grow a challenger.
        Returns whether a reliable detection was gated out."""
        p = self.params
        if usable and self._track.accepts(d, look, p):
            self._track.correct(d, look, p)
            self._track.streak += 1
            self._misses = 0
            self._candidate = None
            self._state = "tracking"
            return False
        self._misses += 1
        self._track.streak = 0
        if not usable:
            self._candidate = None
        elif self._grow_candidate(d, look, _alike(look, self._track.look, p), fast=False):
            self._track, self._candidate = self._candidate, None  # the line really moved
            self._misses = 0
            self._state = "tracking"
            return True
        if self._misses > p.coast_frames:
            self._memory = _Memory(self._track.look, self._last_seen_x_px)
            self._track = None
            self._state = "lost"
        else:
            self._state = "coasting"
        return usable

    def _update_search(self, d: Detection, look: Look | None, usable: bool) -> None:
        """Searching or lost: grow a candidate and confirm it."""
        self._misses += 1
        if not usable:
            self._candidate = None
        elif self._grow_candidate(d, look, self._like_memory(d, look), fast=True):
            self._track, self._candidate = self._candidate, None
            self._misses = 0
            self._memory = None
            self._state = "tracking"
        else:
            self._state = "searching"

    def _like_memory(self, d: Detection, look: Look | None) -> bool | None:
        """Whether ``d`` looks like the remembered lost track and lies near where it was
        last seen; None without a memory or without looks (``update`` without frames)."""
        m = self._memory
        alike = None if m is None else _alike(look, m.look, self.params)
        if alike is None:
            return None
        cols = self._frame_shape[1]
        seen = min(max(m.x_px, 0.0), cols - 1.0)  # it may have left over an edge
        near = abs(float(d.steering_x_px) - seen) <= self.params.reacquire_radius_cols * cols
        return near and alike

    def _grow_candidate(self, d: Detection, look: Look | None, like: bool | None,
                        fast: bool) -> bool:
        """Add ``d`` to the candidate (or start a new one) and tell whether it is confirmed.

        ``like``: whether ``d`` is like the reference (the track, or the lost
        track); None without one. A candidate unlike it needs
        ``unlike_confirm_frames``; with ``fast``, one like it whose detection is
        strong a single frame; otherwise ``confirm_frames``.
        """
        p = self.params
        c = self._candidate
        if c is not None and c.accepts(d, look, p):
            c.correct(d, look, p)
            c.streak += 1
        else:
            c = self._candidate = _Line(d, look, p)
        if like is False:
            return c.streak >= p.unlike_confirm_frames
        if fast and like and c.last_margin >= p.fast_confirm_margin:
            return True
        return c.streak >= p.confirm_frames

    def _age_memory(self) -> None:
        """Forget the lost track after ``memory_frames``."""
        if self._memory is not None:
            self._memory.age += 1
            if self._memory.age > self.params.memory_frames:
                self._memory = None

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
            confidence = 0.3 * min(1.0, self._candidate.streak / p.confirm_frames)
        else:
            confidence = 0.0
        offset = None
        if steering is not None:
            offset = min(1.0, max(-1.0, (steering - cols / 2) / (cols / 2)))
        look = line.look if line is not None else None
        return TrackState(
            state=self._state, steering_x_px=steering, steering_offset=offset, angle_deg=angle,
            steering_rate_px_s=rate_x, angle_rate_deg_s=rate_a,
            confidence=float(max(0.0, min(1.0, confidence))),
            frames_since_reliable=0 if self._state == "tracking" else self._misses,
            raw_steering_x_px=d.steering_x_px, raw_reliable=bool(d.found and d.reliable),
            gated_out=gated_out, polarity=line.polarity if line is not None else None,
            contrast_gray=look.contrast_gray if look is not None else None,
            width_px=look.width_px if look is not None else None)
