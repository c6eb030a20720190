"""Click to calibrate, for the REST API and the viser panel alike.

A click on the live frame names a position in input-frame px. :func:`calibrate` measures the
target there on the newest frame (``detector.calibrate.propose``), checks the proposed
params against what the service accepts, and detects the line on the same frame with them:
the preview. Nothing is applied. Confirming is an ordinary params change of the proposal's
``changes`` (``PATCH /api/params`` for REST clients, the params store for the viser panel),
so it is validated, versioned and echoed to every UI like any other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cabletrack.app.params_store import ParamsState
from cabletrack.app.results import FrameResult
from cabletrack.app.sinks.base import QueuedSink
from cabletrack.detector import Detection, Detector, DetectorParams
from cabletrack.detector.calibrate import Calibration, propose

#: How a client confirms a proposal: the params route, with the proposal's changes as body.
CONFIRM = {"method": "PATCH", "path": "/api/params"}


class CalibrationError(ValueError):
    """A click that cannot be calibrated on; ``kind`` says why, for the status code."""

    def __init__(self, kind: str, message: str, errors: list[tuple[str, str]] | None = None):
        super().__init__(message)
        self.kind = kind  # "no_frame" | "bad_click" | "no_target" | "params"
        self.errors = errors or []


class LatestFrame(QueuedSink):
    """Keeps the newest processed frame, the one a click on the live view lands on."""

    def __init__(self) -> None:
        super().__init__("calibration", max_frames=1)
        self.result: FrameResult | None = None

    def handle_frame(self, result: FrameResult) -> None:
        self.result = result


@dataclass(frozen=True)
class Proposal:
    """A calibration of one click: the measurement and proposal, the frame it was made on, the
    params version it changes and the preview detection on that frame with the proposal."""

    x_px: float
    y_px: float
    result: FrameResult
    base_version: int
    calibration: Calibration
    preview: Detection

    @property
    def changes(self) -> dict[str, Any]:
        return self.calibration.changes

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: the frame it was made on, the proposal (``changes``, ``params``), what was
        measured, the explanation, the preview detection with the proposal, the frame's own
        detection with the live params, and how to confirm."""
        measured = self.calibration.to_dict()
        return {
            "frame_index": self.result.frame_index, "source_frame": self.result.source_frame,
            "frame_shape": list(self.result.gray.shape), "x": self.x_px, "y": self.y_px,
            "base_version": self.base_version, "changes": measured.pop("changes"),
            "params": measured.pop("params"), "explanation": measured.pop("explanation"),
            "measured": measured, "preview": self.preview.to_dict(),
            "current": self.result.detection.to_dict(), "confirm": {**CONFIRM, "body": self.changes},
        }


def calibrate(result: FrameResult | None, x_px: float, y_px: float, state: ParamsState,
              params_errors: Callable[[DetectorParams], list[tuple[str, str]]]) -> Proposal:
    """Propose params from the target at ``(x_px, y_px)`` of ``result``'s frame, with a preview.

    Parameters
    ----------
    result : FrameResult or None
        The frame clicked on; None before the first frame.
    x_px, y_px : float
        Column and row of the click, input px.
    state : ParamsState
        The params in force, which the proposal changes.
    params_errors : callable
        ``params_errors(proposed)`` lists why the service would refuse the proposal.

    Returns
    -------
    Proposal

    Raises
    ------
    CalibrationError
    """
    if result is None:
        raise CalibrationError("no_frame", "no frame yet: start a source, then click on its target")
    rows, cols = result.gray.shape
    if not (0 <= x_px < cols and 0 <= y_px < rows):
        raise CalibrationError("bad_click", f"the click ({x_px:g}, {y_px:g}) lies outside the current "
                                            f"{cols}x{rows} frame")
    try:
        calibration = propose(result.gray, x_px, y_px, state.params)
    except ValueError as exc:
        raise CalibrationError("no_target", str(exc)) from None
    errors = params_errors(calibration.params)
    if errors:
        raise CalibrationError("params", "the proposal cannot run on this source: "
                               + "; ".join(f"{name}: {problem}" for name, problem in errors), errors)
    preview = Detector(calibration.params).detect(result.gray)
    return Proposal(x_px, y_px, result, state.version, calibration, preview)
