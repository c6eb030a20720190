"""Multi-frame tracking of the detected line: ``Tracker.update(detection, dt_s) -> TrackState``.

The paper's next step is multi-frame processing that keeps short-term invariant
features of past detections. :class:`Tracker` keeps the line's state in a
parametrisation without a singularity, valid at any orientation: its angle from
vertical and its cross-track offset (the signed perpendicular distance from the
frame centre, ``Detection.cross_track_px``), each with its rates, in two
independent Kalman filters (constant acceleration by default). The angle wraps
around at +-90 degrees (89 and -89 degrees are 2 degrees apart); the same line at
``angle - 180`` has the opposite offset, so the offset flips sign when the angle
wraps (:func:`aligned`). The steering column at the middle row follows from the
two and is None where the tracked line does not cross the middle row inside the
frame (:func:`steering_column`).

The tracker gates each new reliable detection against the prediction, and runs
a small state machine with hysteresis:

``searching``
    No confirmed track. Reliable detections build a candidate; after
    ``confirm_frames`` consecutive reliable detections that each fall inside
    the candidate's gate, the candidate becomes the track.
``tracking``
    The last detection was reliable and inside the gate. Only this state is a
    steering suggestion the controller should act on (``TrackState.reliable``).
``coasting``
    The track is kept on prediction alone while detections are unreliable or
    gated out. The prediction's rates decay while coasting
    (``coast_half_life_s``): the motion model alone would extrapolate the last
    speed and acceleration until the track is lost, and drift the prediction
    (and the band it hands the detector) away from a target that has stopped or
    turned. Reliable detections that are gated out build a *challenger*
    candidate; if it is confirmed it replaces the track (the line really moved).
``lost``
    ``coast_frames`` frames in a row without an accepted detection. The next
    reliable detection starts a candidate (``searching``).

Brightness and location of past detections (the paper's short-term invariant
features): when ``update`` is given the frame, the tracker measures each
reliable line's look, its contrast against the water and its width across the
line (:func:`line_look`), and keeps the track's recent look. A line looks unlike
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
predicted line (angle and cross-track offset) with a band around it (only
feature points inside it vote; the band widens with the prediction's
uncertainty while coasting) and the polarity the track has been found with
(with ``polarity="auto"`` the detector keeps it unless only the other one gives
a reliable line); while tracking, the track's contrast too (a threshold prior:
the detector then asks feature points for a share of it).

Sizes. The px-valued params are px of a frame ``reference_cols`` wide; on a frame
of another width they scale with it, as the motion and the detector's scatter do
in input px (a 1920-column frame sees the same sway three times as many px
wide as a 640-column one).

Pure: no I/O, no logging.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from . import linespace
from .linespace import wrap_angle_deg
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
    coast_half_life_s : float
        Half-life of the prediction's rates (speed, acceleration) while coasting,
        s; 0 keeps them (the motion model's own extrapolation). The prediction then
        runs at most ``speed * half_life / ln 2`` past the last accepted line instead
        of ``speed * coast time``. 1 s: on ``evaluate --tracking --seed 1`` it halves
        the coasting prediction's median error and raises its p90 a little (a faded
        target that keeps swaying); 0.5 s and 2 s did worse on one or the other.
    gate_sigma : float
        Gate on the innovation, in standard deviations of the predicted measurement.
    gate_min_px, gate_min_deg : float
        Least gate half-widths, px (cross-track) and degrees (so a well-settled
        filter still accepts the detector's own scatter).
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
        Least half-width of that band around the predicted line, px across the line.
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
        A candidate within this fraction of the frame's extent across the line
        (its width for a vertical line, its height for a horizontal one) of where
        the lost track was last seen is near it.
    unlike_confirm_frames : int
        Consecutive consistent reliable detections that confirm a candidate unlike
        the reference (the track, or the remembered lost track).
    fast_confirm_margin : float
        A candidate like the lost track whose detection has at least this peak
        margin is confirmed at once (values above 1 switch this off).
    reference_cols : int
        The px-valued params (``gate_min_px``, ``drive_px``, ``noise_px``,
        ``start_rate_px_s``, ``roi_min_half_width_px``) are px of a frame this
        many columns wide, and scale with the input frame's width.
    """

    confirm_frames: int = field(default=3, metadata=_doc("frames to confirm", min=1, max=100))
    coast_frames: int = field(default=15, metadata=_doc("frames coasted before lost", min=0, max=10000))
    coast_half_life_s: float = field(default=1.0, metadata=_doc(
        "half-life of the predicted rates while coasting, s (0 = kept)", min=0.0, max=1000.0))
    gate_sigma: float = field(default=4.0, metadata=_doc("gate, sigmas", min=0.5, max=100.0))
    gate_min_px: float = field(default=12.0, metadata=_doc("least gate, px", min=0.0, max=10000.0))
    gate_min_deg: float = field(default=4.0, metadata=_doc("least gate, deg", min=0.0, max=90.0))
    model: str = field(default="ca", metadata=_doc("cv: constant velocity; ca: constant acceleration"))
    drive_px: float = field(default=3000.0, metadata=_doc(
        "process noise of the offset: acceleration (cv, px/s^2) or jerk (ca, px/s^3)", min=0.0, max=1e7))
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
        "near the lost track, fraction of the frame's extent across the line", min=0.0, max=2.0))
    unlike_confirm_frames: int = field(default=90, metadata=_doc(
        "frames to confirm a candidate unlike the reference", min=1, max=1000))
    fast_confirm_margin: float = field(default=0.4, metadata=_doc(
        "peak margin that re-acquires a like candidate at once (> 1 = off)", min=0.0, max=1.01))
    reference_cols: int = field(default=640, metadata=_doc(
        "frame width the px-valued params are given for; they scale with the frame's", min=1,
        max=100000))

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
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class TrackPrior:
    """What the tracker expects in the next frame, for ``Detector.detect(..., prior=...)``.

    Attributes
    ----------
    angle_deg : float
        The predicted line's angle from vertical, degrees in (-90, 90].
    cross_track_px : float
        Its signed distance from the frame centre, px (``Detection.cross_track_px``).
    half_width_px : float or None
        Half-width, across the line, of the band around it that feature points
        must lie in to vote, px; None for no region of interest.
    polarity : {"dark", "bright"} or None
        The polarity the track has been found with; None for no preference.
    contrast_gray : float or None
        The track's recent contrast against the water, gray levels (positive:
        on the polarity's side); None for no threshold prior.
    """

    angle_deg: float
    cross_track_px: float
    half_width_px: float | None
    polarity: str | None
    contrast_gray: float | None = None


@dataclass(frozen=True)
class TrackState:
    """The tracker's output for one frame.

    Attributes
    ----------
    state : {"searching", "tracking", "coasting", "lost"}
    angle_deg : float or None
        Smoothed angle from vertical, degrees in (-90, 90] (the prediction while
        coasting; the candidate's estimate while searching; None when there is none).
    cross_track_px : float or None
        Smoothed signed distance from the frame centre to the line, px
        (``Detection.cross_track_px``); it flips sign when the angle wraps at +-90.
    steering_x_px : float or None
        Column where that line crosses the middle row, px; None also when it does
        not cross it inside the frame (a line near horizontal).
    steering_offset : float or None
        ``(steering_x_px - cols/2) / (cols/2)``, in [-1, 1].
    cross_track_rate_px_s, angle_rate_deg_s : float or None
        Rates of the offset and the angle, px/s and deg/s.
    confidence : float
        0..1; high only while tracking, decays while coasting, 0 when lost.
    frames_since_reliable : int
        Frames since the last accepted detection (0 on an accepted frame).
    raw_steering_x_px, raw_cross_track_px : float or None
        This frame's detected steering column and offset (None when nothing was
        found, the column also when the line misses the middle row).
    raw_reliable : bool
        This frame's detection was reliable.
    gated_out : bool
        This frame's reliable detection was rejected by the gate.
    polarity : str or None
        The track's polarity.
    contrast_gray, width_px : float or None
        The track's (or candidate's) running contrast, gray levels, and width
        across the line, px; None when not measured.
    """

    state: str
    angle_deg: float | None
    cross_track_px: float | None
    steering_x_px: float | None
    steering_offset: float | None
    cross_track_rate_px_s: float | None
    angle_rate_deg_s: float | None
    confidence: float
    frames_since_reliable: int
    raw_steering_x_px: float | None
    raw_cross_track_px: float | None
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


# --- line geometry --------------------------------------------------------------------

def aligned(angle_deg: float, cross_track_px: float, reference_deg: float) -> tuple[float, float]:
    """The same line as ``(angle_deg + 180 k, (-1)^k cross_track_px)``, with the angle
    nearest ``reference_deg`` (so that 89 and -89 degrees lie 2 apart).

    The line at angle ``a`` and offset ``d`` is the one at ``a - 180`` and ``-d``: its
    normal n = (cos a, -sin a) turns round.
    """
    k = round((reference_deg - angle_deg) / 180.0)
    return angle_deg + 180.0 * k, -cross_track_px if k % 2 else cross_track_px


#: ``|cos(angle)|`` below which a line counts as horizontal (within 1e-7 degrees): at 90
#: degrees the cosine is 6e-17, not 0.
HORIZONTAL_COS = 2e-9


def line_of(angle_deg: float, cross_track_px: float, shape: tuple[int, int]) -> linespace.Line:
    """The line at ``angle_deg`` and ``cross_track_px`` from the centre of a ``shape`` frame,
    as the detector's ``linespace.Line`` (slope and intercept None when horizontal)."""
    rows, cols = shape
    a = math.radians(angle_deg)
    point = (rows / 2 - cross_track_px * math.sin(a), cols / 2 + cross_track_px * math.cos(a))
    if abs(math.cos(a)) < HORIZONTAL_COS:
        return linespace.Line(angle_deg, None, None, point)
    slope = math.tan(a)
    return linespace.Line(angle_deg, slope, point[1] - point[0] * slope, point)


def steering_column(angle_deg: float, cross_track_px: float, shape: tuple[int, int]
                    ) -> float | None:
    """Column where the line crosses row ``rows / 2``, px, or None where it does not cross
    it inside the frame or runs along it (``linespace.steering_x_px``, as the detector's).

    Parameters
    ----------
    angle_deg : float
        Angle from vertical, degrees.
    cross_track_px : float
        Signed distance from the frame centre (cols/2, rows/2), px.
    shape : (rows, cols)
    """
    return linespace.steering_x_px(line_of(angle_deg, cross_track_px, shape), shape)


def extent_along_px(angle_deg: float, shape: tuple[int, int]) -> float:
    """Half the frame's extent along a line at ``angle_deg``: the farthest any pixel lies
    from the centre in the line's direction u = (sin a, cos a) (col, row), px."""
    rows, cols = shape
    a = math.radians(angle_deg)
    return cols / 2 * abs(math.sin(a)) + rows / 2 * abs(math.cos(a))


def extent_across_px(angle_deg: float, shape: tuple[int, int]) -> float:
    """Half the frame's extent across a line at ``angle_deg`` (along its normal), px:
    the largest ``|cross_track_px|`` of a line that still touches the frame."""
    rows, cols = shape
    a = math.radians(angle_deg)
    return cols / 2 * abs(math.cos(a)) + rows / 2 * abs(math.sin(a))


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

    def _step(self, dt: float, damping: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance ``dt`` ahead. ``damping`` (0..1) scales the derivatives
        before the step; the covariance grows as the undamped model says, so a band
        built on it keeps widening while the mean stops running away."""
        f, g = self._transition(dt)
        x = self.x.copy()
        x[1:] *= damping
        return f @ x, f @ self.p @ f.T + self.drive2 * np.outer(g, g)

    def predict(self, dt: float, damping: float = 1.0) -> None:
        self.x, self.p = self._step(dt, damping)

    def predicted(self, dt: float, damping: float = 1.0) -> tuple[float, float]:
        """``(value, variance)`` ``dt`` ahead, without changing the filter."""
        x, p = self._step(dt, damping)
        return float(x[0]), float(p[0, 0])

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


#: Least width of the window across the line whose median is the water's level beside
#: a voter, px.
LOOK_WINDOW_MIN_PX = 121

#: That window's width as a fraction of the frame width: a target up to 12 % of the frame
#: wide (a pipe) stays under half of it.
LOOK_WINDOW_COLS = 0.3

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
        Median over the sampled voters of the run of pixels across the line around
        the voter that stand out from the water by more than half of
        ``contrast_gray``, px.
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

    For up to ``LOOK_SAMPLES`` voters, the frame is sampled (nearest pixel, 1 px apart)
    along the line's normal through the voter, over a window ``LOOK_WINDOW_COLS`` of
    the frame width wide (at least ``LOOK_WINDOW_MIN_PX``; samples beyond the frame's
    edge repeat the edge). The water's level is the window's median (the target
    covers less than half of it), the line's level the mean of the 3 samples at the
    voter.

    Parameters
    ----------
    gray : (rows, cols) uint8 array
        The frame the detection was made on.
    detection : Detection
        With ``features``, ``voter_mask``, ``angle_deg`` and ``polarity_used``.

    Returns
    -------
    Look or None
        None without voters.
    """
    voters = detection.features[detection.voter_mask]
    if len(voters) == 0 or detection.angle_deg is None:
        return None
    pick = voters[np.linspace(0, len(voters) - 1, min(LOOK_SAMPLES, len(voters))).astype(int)]
    rows, cols = gray.shape
    half = max(LOOK_WINDOW_MIN_PX, int(LOOK_WINDOW_COLS * cols)) // 2
    span = np.arange(-half, half + 1)
    a = math.radians(detection.angle_deg)
    # Along n = (cos a, -sin a) in (col, row).
    sample_rows = np.clip(np.rint(pick[:, :1] - span * math.sin(a)), 0, rows - 1).astype(np.intp)
    sample_cols = np.clip(np.rint(pick[:, 1:] + span * math.cos(a)), 0, cols - 1).astype(np.intp)
    window = gray[sample_rows, sample_cols].astype(np.float32)   # (samples, 2 half + 1)
    water = np.median(window, axis=1)
    line = window[:, half - 1:half + 2]
    sign = 1.0 if detection.polarity_used == "dark" else -1.0
    stand_out = sign * (water[:, None] - window)
    contrast = float(np.median(sign * (water - line.mean(axis=1))))
    # The run around the voter that stands out by more than half the contrast.
    off = stand_out <= 0.5 * max(contrast, 0.0)
    left = np.where(off & (span < 0), span, -half - 1).max(axis=1)
    right = np.where(off & (span > 0), span, half + 1).min(axis=1)
    return Look(contrast_gray=contrast, width_px=float(np.median(right - left - 1)))


@dataclass(frozen=True)
class _Measurement:
    """What the tracker reads of a reliable detection."""

    angle_deg: float
    cross_track_px: float
    votes: int
    polarity: str
    peak_margin: float


class _Line:
    """Cross-track and angle filters, the look, and the counters of one hypothesis.

    The angle filter runs on an angle kept in (-90, 90]: when it wraps, the offset's
    filter turns round with it (:meth:`_wrap`); measurements are aligned to it first.
    """

    def __init__(self, m: _Measurement, look: Look | None, params: TrackerParams, px_scale: float):
        order = 3 if params.model == "ca" else 2
        self.d = _Axis(m.cross_track_px, params.noise_px * px_scale, params.drive_px * px_scale,
                       order, params.start_rate_px_s * px_scale)
        self.a = _Axis(m.angle_deg, params.noise_deg, params.drive_deg, order,
                       params.start_rate_deg_s)
        self.streak = 1
        self.polarity = m.polarity
        self.look = look
        self.last_margin = m.peak_margin

    def _wrap(self) -> None:
        wrapped = wrap_angle_deg(self.a.x[0])
        turns = round((self.a.x[0] - wrapped) / 180.0)
        if turns:
            self.a.x[0] = wrapped
            if turns % 2:
                self.d.x = -self.d.x  # the covariance is unchanged by a sign flip of all of it

    def predict(self, dt: float, damping: float = 1.0) -> None:
        self.d.predict(dt, damping)
        self.a.predict(dt, damping)
        self._wrap()

    def innovations(self, m: _Measurement, params: TrackerParams
                    ) -> tuple[float, float, float, float]:
        """``(d innovation, its sigma, angle innovation, its sigma)`` of ``m``, aligned."""
        scale = _noise_scale(m, params)
        angle, offset = aligned(m.angle_deg, m.cross_track_px, self.a.x[0])
        return (*self.d.innovation(offset, scale), *self.a.innovation(angle, scale))

    def accepts(self, m: _Measurement, look: Look | None, params: TrackerParams,
                px_scale: float) -> bool:
        """``m`` lies inside the offset and angle gates, and, unless it lies within
        the least gates (``gate_min_px``, ``gate_min_deg``), does not look unlike the line.

        The gates widen while a line coasts, enough to take in another rope; the
        least gates do not, and there the look is no test: a target fading into
        a silt cloud and out again changes its look fast, not its place.
        """
        dd, sd, da, sa = self.innovations(m, params)
        gate_px = params.gate_min_px * px_scale
        if not (abs(dd) <= max(gate_px, params.gate_sigma * sd)
                and abs(da) <= max(params.gate_min_deg, params.gate_sigma * sa)):
            return False
        return ((abs(dd) <= gate_px and abs(da) <= params.gate_min_deg)
                or _alike(look, self.look, params) is not False)

    def correct(self, m: _Measurement, look: Look | None, params: TrackerParams) -> None:
        scale = _noise_scale(m, params)
        angle, offset = aligned(m.angle_deg, m.cross_track_px, self.a.x[0])
        self.d.correct(offset, scale)
        self.a.correct(angle, scale)
        self._wrap()
        self.polarity = m.polarity
        self.last_margin = m.peak_margin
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
    angle_deg: float
    cross_track_px: float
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
    ...     if s.reliable and s.steering_offset is not None:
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
        self._px_scale = 1.0
        self._last_dt_s = 1.0 / 30.0
        self._last_seen: tuple[float, float] = (0.0, 0.0)  # (angle, offset) when last accepted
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
        self._px_scale = self._frame_shape[1] / self.params.reference_cols
        self._last_dt_s = dt_s if dt_s > 0 else self._last_dt_s
        m = None
        if (detection.found and detection.reliable and detection.angle_deg is not None
                and detection.cross_track_px is not None):
            m = _Measurement(float(detection.angle_deg), float(detection.cross_track_px),
                             int(detection.votes), detection.polarity_used,
                             float(detection.peak_margin))
        look = line_look(gray, detection) if m is not None and gray is not None else None
        self._age_memory()
        if self._track is not None:
            self._track.predict(dt_s, self._coast_damping(dt_s))
        if self._candidate is not None:
            self._candidate.predict(dt_s)
        if self._track is not None:
            gated_out = self._update_track(m, look)
        else:
            gated_out = False
            self._update_search(m, look)
        if self._state == "tracking":
            self._last_seen = (float(self._track.a.x[0]), float(self._track.d.x[0]))
        return self._output(detection, gated_out)

    def prior(self) -> TrackPrior | None:
        """The predicted line for the next frame, or None without a track.

        The line, its band (the prediction runs one ``dt_s``, the last one seen,
        ahead, with the rates damped as while coasting after a miss; the band's
        half-width covers ``gate_sigma`` standard deviations of the offset and of
        the angle over half the frame's extent along the line, at least
        ``roi_min_half_width_px``: it widens by itself while coasting) and the
        polarity, as the params allow; the contrast only while ``tracking``,
        since a coasting track may have faded below it.
        """
        if self._track is None or self._frame_shape is None:
            return None
        p = self.params
        tracking = self._state == "tracking"
        dt = self._last_dt_s
        damping = self._coast_damping(dt)
        d_axis, a_axis = self._track.d, self._track.a
        offset, offset_var = d_axis.predicted(dt, damping)
        angle, angle_var = a_axis.predicted(dt, damping)
        wrapped = wrap_angle_deg(angle)
        _, offset = aligned(angle, offset, wrapped)
        half_width = None
        if p.roi:
            sd = math.sqrt(offset_var + d_axis.noise2)
            sa = math.sqrt(angle_var + a_axis.noise2)
            lever = extent_along_px(wrapped, self._frame_shape)
            half_width = max(p.roi_min_half_width_px * self._px_scale,
                             p.gate_sigma * (sd + lever * math.radians(sa)))
        look = self._track.look
        return TrackPrior(angle_deg=wrapped, cross_track_px=offset, half_width_px=half_width,
                          polarity=self._track.polarity if p.adaptive_polarity else None,
                          contrast_gray=look.contrast_gray
                          if p.threshold_prior and tracking and look is not None else None)

    # --- internals ------------------------------------------------------------------
    def _coast_damping(self, dt_s: float) -> float:
        """Factor on the track's rates over the next ``dt_s``: below 1 once a frame was
        missed (the track coasts), 1 while it is tracking."""
        half_life = self.params.coast_half_life_s
        if self._misses == 0 or half_life <= 0:
            return 1.0
        return 0.5 ** (dt_s / half_life)

    def _update_track(self, m: _Measurement | None, look: Look | None) -> bool:
        """Tracking or coasting: correct the track, or coast and grow a challenger.
        Returns whether a reliable detection was gated out."""
        p = self.params
        if m is not None and self._track.accepts(m, look, p, self._px_scale):
            self._track.correct(m, look, p)
            self._track.streak += 1
            self._misses = 0
            self._candidate = None
            self._state = "tracking"
            return False
        self._misses += 1
        self._track.streak = 0
        if m is None:
            self._candidate = None
        elif self._grow_candidate(m, look, _alike(look, self._track.look, p), fast=False):
            self._track, self._candidate = self._candidate, None  # the line really moved
            self._misses = 0
            self._state = "tracking"
            return True
        if self._misses > p.coast_frames:
            self._memory = _Memory(self._track.look, *self._last_seen)
            self._track = None
            self._state = "lost"
        else:
            self._state = "coasting"
        return m is not None

    def _update_search(self, m: _Measurement | None, look: Look | None) -> None:
        """Searching or lost: grow a candidate and confirm it."""
        self._misses += 1
        if m is None:
            self._candidate = None
        elif self._grow_candidate(m, look, self._like_memory(m, look), fast=True):
            self._track, self._candidate = self._candidate, None
            self._misses = 0
            self._memory = None
            self._state = "tracking"
        else:
            self._state = "searching"

    def _like_memory(self, m: _Measurement, look: Look | None) -> bool | None:
        """Whether ``m`` looks like the remembered lost track and lies near where it was
        last seen; None without a memory or without looks (``update`` without frames)."""
        memory = self._memory
        alike = None if memory is None else _alike(look, memory.look, self.params)
        if alike is None:
            return None
        extent = extent_across_px(memory.angle_deg, self._frame_shape)
        seen = min(max(memory.cross_track_px, -extent), extent)  # it may have left over an edge
        _, offset = aligned(m.angle_deg, m.cross_track_px, memory.angle_deg)
        near = abs(offset - seen) <= self.params.reacquire_radius_cols * 2 * extent
        return near and alike

    def _grow_candidate(self, m: _Measurement, look: Look | None, like: bool | None,
                        fast: bool) -> bool:
        """Add ``m`` to the candidate (or start a new one) and tell whether it is confirmed.

        ``like``: whether ``m`` is like the reference (the track, or the lost
        track); None without one. A candidate unlike it needs
        ``unlike_confirm_frames``; with ``fast``, one like it whose detection is
        strong a single frame; otherwise ``confirm_frames``.
        """
        p = self.params
        c = self._candidate
        if c is not None and c.accepts(m, look, p, self._px_scale):
            c.correct(m, look, p)
            c.streak += 1
        else:
            c = self._candidate = _Line(m, look, p, self._px_scale)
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
            angle = offset = rate_d = rate_a = steering = offset_cols = None
        else:
            offset, rate_d = float(line.d.x[0]), float(line.d.x[1])
            angle, rate_a = float(line.a.x[0]), float(line.a.x[1])
            steering = steering_column(angle, offset, self._frame_shape)
            offset_cols = (None if steering is None
                           else min(1.0, max(-1.0, (steering - cols / 2) / (cols / 2))))
        if self._state == "tracking":
            confidence = min(1.0, 0.6 + 0.4 * self._track.streak / (2 * p.confirm_frames))
        elif self._state == "coasting":
            confidence = 0.5 * (1.0 - self._misses / (p.coast_frames + 1))
        elif self._state == "searching" and self._candidate is not None:
            confidence = 0.3 * min(1.0, self._candidate.streak / p.confirm_frames)
        else:
            confidence = 0.0
        look = line.look if line is not None else None
        return TrackState(
            state=self._state, angle_deg=angle, cross_track_px=offset, steering_x_px=steering,
            steering_offset=offset_cols, cross_track_rate_px_s=rate_d, angle_rate_deg_s=rate_a,
            confidence=float(max(0.0, min(1.0, confidence))),
            frames_since_reliable=0 if self._state == "tracking" else self._misses,
            raw_steering_x_px=d.steering_x_px, raw_cross_track_px=d.cross_track_px,
            raw_reliable=bool(d.found and d.reliable),
            gated_out=gated_out, polarity=line.polarity if line is not None else None,
            contrast_gray=look.contrast_gray if look is not None else None,
            width_px=look.width_px if look is not None else None)
