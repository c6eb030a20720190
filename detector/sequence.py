"""Detection and tracking over a sequence of frames: what the live worker and a batch review share.

:class:`SequenceAnalyser` owns a detector and a :class:`~cabletrack.detector.track.Tracker`
and decides when the track carries over from one frame to the next. The live service's
worker (``app/pipeline.py``) and ``cabletrack review`` both run frames through it, so a
recorded video gives the same answers in a review as it did live, for the same params.

The track restarts (the tracker is reset before its prior is used) on the first frame, after
a gap of more than ``TRACK_MAX_GAP_S`` of scene time, when scene time goes back (a loop, a
seek back, a switch between a file's media time and a camera's clock), when the frame shape
changes, after :meth:`SequenceAnalyser.restart`, and when a params change alters a param in
``TRACK_RESET_PARAMS`` (the polarity: the track's look belongs to it).

Pure: arrays in, dataclasses out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .detect import Detection, Detector
from .params import DetectorParams
from .track import Tracker, TrackState

TRACK_MAX_GAP_S = 1.0
"""A longer gap in scene time between frames (a reconnect, a stall) restarts the track, s."""

TRACK_RESET_PARAMS: tuple[str, ...] = ("polarity",)
"""Params whose change invalidates the track."""


@dataclass(frozen=True, eq=False)
class FrameAnalysis:
    """One frame's detection and the track after it.

    Attributes
    ----------
    detection : Detection
        The frame's own detection (with the track's prior, when priors are on).
    track : TrackState
        The tracker's state after the detection.
    dt_s : float
        Scene time since the previous frame of the track, s; 0 where the track restarted.
    """

    detection: Detection
    track: TrackState
    dt_s: float


class SequenceAnalyser:
    """Detect and track the frames of one sequence, in order.

    Parameters
    ----------
    params : DetectorParams
    track_priors : bool
        Hand the tracker's prediction to each detection (``Tracker.prior``); False detects
        every frame on its own.
    detector_factory : callable
        Builds the detector from params: ``Detector``, or the OpenCV baseline for comparisons.
    """

    def __init__(self, params: DetectorParams, *, track_priors: bool = True,
                 detector_factory: Callable[[DetectorParams], Detector] = Detector):
        self._detector = detector_factory(params)
        self._tracker = Tracker()
        self._track_priors = track_priors
        self._last_scene_s: float | None = None
        self._shape: tuple[int, ...] | None = None

    @property
    def params(self) -> DetectorParams:
        return self._detector.params

    @params.setter
    def params(self, params: DetectorParams) -> None:
        """New params for the next frame; the track restarts if a ``TRACK_RESET_PARAMS`` one changed."""
        old = self._detector.params
        if any(getattr(old, k) != getattr(params, k) for k in TRACK_RESET_PARAMS):
            self.restart()
        self._detector.params = params

    @property
    def last_scene_s(self) -> float | None:
        """Scene time of the last frame analysed, s; None before the first and after a restart."""
        return self._last_scene_s

    def restart(self) -> None:
        """Start the track afresh at the next frame (a seek, a new source)."""
        self._last_scene_s = None

    def analyse(self, gray: np.ndarray, scene_s: float) -> FrameAnalysis:
        """Detect the line in ``gray`` and update the track.

        Parameters
        ----------
        gray : (rows, cols) uint8 array
        scene_s : float
            The frame's scene time, s: media time for a file, capture time for a live source.

        Returns
        -------
        FrameAnalysis
        """
        dt_s = self._track_step(scene_s, gray.shape)
        prior = self._tracker.prior() if self._track_priors else None
        detection = self._detector.detect(gray, prior=prior)
        return FrameAnalysis(detection, self._tracker.update(detection, dt_s, gray=gray), dt_s)

    def _track_step(self, scene_s: float, shape: tuple[int, ...]) -> float:
        """Seconds of scene time since the last frame, resetting the tracker first when the
        track cannot carry over (see the module docstring)."""
        last, self._last_scene_s = self._last_scene_s, scene_s
        previous_shape, self._shape = self._shape, tuple(shape)
        if last is None or not 0.0 < scene_s - last <= TRACK_MAX_GAP_S or previous_shape != self._shape:
            self._tracker.reset()
            return 0.0
        return scene_s - last
