"""Drawing that more than one view shares: the annotated frame, the line across the
frame at any orientation, the accumulator (over angle and cross-track offset) as a
heatmap and its peak.

The MJPEG stream and the viser panel show the same annotated frame; Rerun and viser show
the same accumulator heatmap; Rerun draws the detected and the true line with the same
geometry as the annotated frame. Colours come from :mod:`palette`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from cabletrack.app.sinks import palette
from cabletrack.detector import Detection
from cabletrack.detector.track import TrackState

VOTER_BGR, OTHER_POINT_BGR, LINE_BGR, END_BGR, STEERING_BGR, CENTRE_BGR = map(palette.bgr, (
    palette.VOTER, palette.OTHER_POINT, palette.LINE, palette.END, palette.STEERING, palette.CENTRE))
VIRIDIS_RGB = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0, ::-1].copy()


def frame_line(angle_deg: float, cross_track_px: float, shape: tuple[int, int]) -> np.ndarray | None:
    """The part of a line that lies in the frame, at any orientation.

    Parameters
    ----------
    angle_deg : float
        From vertical, degrees (DESIGN.md: 90 is horizontal).
    cross_track_px : float
        Signed distance from the frame centre (cols/2, rows/2) along the normal
        n = (cos a, -sin a) in (col, row), px.
    shape : (rows, cols)

    Returns
    -------
    np.ndarray or None
        ``(2, 2)`` float, ``[[col, row], ...]`` (x, y) of its two ends on the frame's
        edge (the outer pixel centres, 0 .. cols - 1 and 0 .. rows - 1), px; None when
        the line misses the frame.
    """
    rows, cols = shape
    a = math.radians(angle_deg)
    normal, along = np.array([math.cos(a), -math.sin(a)]), np.array([math.sin(a), math.cos(a)])
    base = np.array([cols / 2, rows / 2]) + cross_track_px * normal
    low, high = -math.inf, math.inf
    for k, limit in ((0, cols - 1.0), (1, rows - 1.0)):  # clip base + t * along to each slab
        if abs(along[k]) < 1e-12:
            if not 0.0 <= base[k] <= limit:
                return None
            continue
        t0, t1 = sorted(((0.0 - base[k]) / along[k], (limit - base[k]) / along[k]))
        low, high = max(low, t0), min(high, t1)
    if low > high:
        return None
    return np.array([base + low * along, base + high * along])


def preview_shape(shape: tuple[int, int], width_px: int | None) -> tuple[int, int]:
    """``(rows, cols)`` of a frame of ``shape`` shown at most ``width_px`` wide (None: as it is),
    its aspect kept; never larger than the frame."""
    rows, cols = shape
    if width_px is None or width_px >= cols:
        return rows, cols
    return max(1, round(rows * width_px / cols)), width_px


def annotate(gray: np.ndarray, d: Detection, track: TrackState | None = None,
             width_px: int | None = None) -> np.ndarray:
    """The frame in colour with features (voters green, others orange), the line (any
    orientation), its ends, the image centre and, where the line crosses the middle row,
    the steering marker there; with ``track``, the tracker's line and its state too.

    Parameters
    ----------
    gray : np.ndarray
        ``(rows, cols)`` uint8, the frame the detection was made on.
    d : Detection
        Its detection.
    track : TrackState or None
        The tracker's view after this frame: what ``/api/steering`` tells the controller
        to act on (its line also while the detection has none, when coasting).
    width_px : int or None
        Draw on the frame scaled down to this width (:func:`preview_shape`), the overlays
        placed at that scale: a view needs no more pixels than it shows, and the drawing and
        the JPEG of a 1080p frame cost about four times those of a 960-px one. None: full size.

    Returns
    -------
    np.ndarray
        ``(rows, cols, 3)`` uint8 at :func:`preview_shape`, BGR (OpenCV's order, ready for ``imencode``).
    """
    rows, cols = gray.shape
    out_rows, out_cols = preview_shape((rows, cols), width_px)
    if (out_rows, out_cols) != (rows, cols):
        gray = cv2.resize(gray, (out_cols, out_rows), interpolation=cv2.INTER_AREA)
    image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    # Every position below is in input px (DESIGN.md); at(...) places it in the picture.
    scale = np.array([out_cols / cols, out_rows / rows])

    def at(x_px: float, y_px: float) -> tuple[int, int]:
        return int(round(x_px * scale[0])), int(round(y_px * scale[1]))

    if len(d.features):
        points = np.rint(d.features * scale[::-1]).astype(np.int32)
        r, c = points[:, 0].clip(0, out_rows - 1), points[:, 1].clip(0, out_cols - 1)
        voters = d.voter_mask.astype(bool)
        image[r[~voters], c[~voters]] = OTHER_POINT_BGR
        image[r[voters], c[voters]] = VOTER_BGR
    centre_x, middle = at(cols // 2, rows // 2)
    cv2.line(image, (centre_x, middle - 12), (centre_x, middle + 12), CENTRE_BGR, 1)
    if track is not None:
        _draw_track(image, track, (rows, cols), at)
    if not d.found:
        cv2.putText(image, "no line", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, LINE_BGR, 1, cv2.LINE_AA)
        return image
    line = frame_line(d.angle_deg, d.cross_track_px, (rows, cols))
    if line is not None:
        cv2.line(image, at(*line[0]), at(*line[1]), LINE_BGR, 1, cv2.LINE_AA)
    for r_end, c_end in d.ends_px or ():
        cv2.circle(image, at(c_end, r_end), 5, END_BGR, 1, cv2.LINE_AA)
    verdict = "ok" if d.reliable else "unreliable"
    if d.steering_x_px is not None:
        x, _ = at(d.steering_x_px, 0)
        cv2.drawMarker(image, (x, middle), STEERING_BGR, cv2.MARKER_TRIANGLE_UP, 14, 2)
        cv2.putText(image, f"{d.steering_offset:+.2f} {verdict}", (min(max(x - 40, 0), out_cols - 130), middle + 26),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, STEERING_BGR, 1, cv2.LINE_AA)
    else:  # the line misses the middle row: no steering column, the offset across the line instead
        cv2.putText(image, f"{d.angle_deg:+.0f} deg, cross-track {d.cross_track_px:+.0f} px {verdict}",
                    (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, STEERING_BGR, 1, cv2.LINE_AA)
    return image


def _draw_track(image: np.ndarray, track: TrackState, shape: tuple[int, int],
                at: Callable[[float, float], tuple[int, int]]) -> None:
    """The tracker's line (thin, the steering colour) and its state and confidence, top right;
    ``shape`` is the input frame's, ``at`` places its px in ``image``."""
    cols = image.shape[1]
    if track.angle_deg is not None and track.cross_track_px is not None:
        line = frame_line(track.angle_deg, track.cross_track_px, shape)
        if line is not None:
            cv2.line(image, at(*line[0]), at(*line[1]), STEERING_BGR, 1, cv2.LINE_AA)
    text = f"track: {track.state} {track.confidence:.2f}"
    (width, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    cv2.putText(image, text, (max(cols - width - 8, 0), 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, STEERING_BGR, 1,
                cv2.LINE_AA)


def colormapped(accumulator: np.ndarray) -> np.ndarray:
    """The accumulator as an RGB heatmap (viridis, scaled to its own peak).

    Parameters
    ----------
    accumulator : np.ndarray
        ``(n_angles, n_offsets)`` vote counts (``Detection.accumulator``).

    Returns
    -------
    np.ndarray
        ``(n_angles, n_offsets, 3)`` uint8, RGB.
    """
    peak = int(accumulator.max())
    scaled = (accumulator * (255.0 / peak)).astype(np.uint8) if peak > 0 else np.zeros(accumulator.shape, np.uint8)
    return VIRIDIS_RGB[scaled]


def hough_peak(accumulator: np.ndarray | None) -> tuple[int, int] | None:
    """``(angle index, offset index)`` of the accumulator's highest cell (the first of a
    tie), or None for a missing or empty accumulator."""
    if accumulator is None or not accumulator.size:
        return None
    i, j = np.unravel_index(int(np.argmax(accumulator)), accumulator.shape)
    return int(i), int(j)
