"""Drawing that more than one view shares: the annotated frame, the line across the
frame, the accumulator as a heatmap and its peak.

The MJPEG stream and the viser panel show the same annotated frame; Rerun and viser show
the same accumulator heatmap; Rerun draws the detected and the true line with the same
geometry as the annotated frame. Colours come from :mod:`palette`.
"""

from __future__ import annotations

import cv2
import numpy as np

from cabletrack.app.sinks import palette
from cabletrack.detector import Detection

VOTER_BGR, OTHER_POINT_BGR, LINE_BGR, END_BGR, STEERING_BGR, CENTRE_BGR = map(palette.bgr, (
    palette.VOTER, palette.OTHER_POINT, palette.LINE, palette.END, palette.STEERING, palette.CENTRE))
VIRIDIS_RGB = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0, ::-1].copy()


def line_segment(slope: float, intercept_px: float, last_row: float) -> np.ndarray:
    """The line ``col = slope * row + intercept_px`` from row 0 to ``last_row``.

    Returns
    -------
    np.ndarray
        ``(2, 2)`` float, ``[[col, row], ...]`` (x, y) of its two ends, px.
    """
    return np.array([[intercept_px, 0.0], [slope * last_row + intercept_px, float(last_row)]])


def annotate(gray: np.ndarray, d: Detection) -> np.ndarray:
    """The frame in colour with features (voters green, others orange), the line, its ends,
    the image centre and the steering marker on the middle row.

    Parameters
    ----------
    gray : np.ndarray
        ``(rows, cols)`` uint8, the frame the detection was made on.
    d : Detection
        Its detection.

    Returns
    -------
    np.ndarray
        ``(rows, cols, 3)`` uint8, BGR (OpenCV's order, ready for ``imencode``).
    """
    image = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    rows, cols = gray.shape
    if len(d.features):
        points = np.rint(d.features).astype(np.int32)
        r, c = points[:, 0].clip(0, rows - 1), points[:, 1].clip(0, cols - 1)
        voters = d.voter_mask.astype(bool)
        image[r[~voters], c[~voters]] = OTHER_POINT_BGR
        image[r[voters], c[voters]] = VOTER_BGR
    middle = rows // 2
    cv2.line(image, (cols // 2, middle - 12), (cols // 2, middle + 12), CENTRE_BGR, 1)
    if d.found:
        top, bottom = map(tuple, np.rint(line_segment(d.slope, d.intercept_px, rows - 1)).astype(int).tolist())
        cv2.line(image, top, bottom, LINE_BGR, 1, cv2.LINE_AA)
        for r_end, c_end in d.ends_px or ():
            cv2.circle(image, (int(round(c_end)), int(round(r_end))), 5, END_BGR, 1, cv2.LINE_AA)
        x = int(round(d.steering_x_px))
        cv2.drawMarker(image, (x, middle), STEERING_BGR, cv2.MARKER_TRIANGLE_UP, 14, 2)
        label = f"{d.steering_offset:+.2f} {'ok' if d.reliable else 'unreliable'}"
        cv2.putText(image, label, (min(max(x - 40, 0), cols - 130), middle + 26),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, STEERING_BGR, 1, cv2.LINE_AA)
    else:
        cv2.putText(image, "no line", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, LINE_BGR, 1, cv2.LINE_AA)
    return image


def colormapped(accumulator: np.ndarray) -> np.ndarray:
    """The accumulator as an RGB heatmap (viridis, scaled to its own peak).

    Parameters
    ----------
    accumulator : np.ndarray
        ``(n_slopes, n_intercepts)`` vote counts.

    Returns
    -------
    np.ndarray
        ``(n_slopes, n_intercepts, 3)`` uint8, RGB.
    """
    peak = int(accumulator.max())
    scaled = (accumulator * (255.0 / peak)).astype(np.uint8) if peak > 0 else np.zeros(accumulator.shape, np.uint8)
    return VIRIDIS_RGB[scaled]


def hough_peak(accumulator: np.ndarray | None) -> tuple[int, int] | None:
    """``(slope index, intercept index)`` of the accumulator's highest cell (the first of a
    tie), or None for a missing or empty accumulator."""
    if accumulator is None or not accumulator.size:
        return None
    i, j = np.unravel_index(int(np.argmax(accumulator)), accumulator.shape)
    return int(i), int(j)
