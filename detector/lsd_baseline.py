"""The typical sonar line script, as a named baseline: OpenCV's LSD and segment clustering.

Issue 16 measures the sonar detector against the script a vision engineer would write first:
``cv2.createLineSegmentDetector`` on the frame, segments grouped into lines by direction and
offset, and the line with the most segment length reported, reliable when that length is a
fair part of the frame. :class:`LSDBaseline` answers like ``Detector`` (``detect(gray,
polarity)``) with the fields the scoring reads. It takes no polarity: LSD finds edges of both
signs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SegmentLineResult:
    """The baseline's line, with the fields the scoring reads.

    Attributes
    ----------
    found, reliable : bool
    angle_deg : float or None
        Angle from vertical in (-90, 90], degrees; positive when the lower end lies further right.
    ends_px : ((row, col), (row, col)) or None
        The line's extent: its segments' end points projected onto it, px.
    """

    found: bool
    reliable: bool
    angle_deg: float | None
    ends_px: tuple[tuple[float, float], tuple[float, float]] | None


class LSDBaseline:
    """LSD segments, clustered into lines; the longest line wins.

    Parameters
    ----------
    min_length_frac : float
        Segments shorter than this fraction of the frame's width are dropped.
    angle_tol_deg : float
        A segment joins a line whose direction differs by at most this, degrees.
    offset_tol_frac : float
        ... and whose line passes within this fraction of the frame's width of its midpoint.
    reliable_length_frac : float
        The line is reliable when its segments add up to this fraction of the frame's height.
    """

    def __init__(self, min_length_frac: float = 0.03, angle_tol_deg: float = 5.0,
                 offset_tol_frac: float = 0.02, reliable_length_frac: float = 0.25):
        self.min_length_frac = min_length_frac
        self.angle_tol_deg = angle_tol_deg
        self.offset_tol_frac = offset_tol_frac
        self.reliable_length_frac = reliable_length_frac
        self._lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)

    def detect(self, gray: np.ndarray, polarity: str | None = None) -> SegmentLineResult:
        """The longest cluster of LSD segments in ``gray`` (``(rows, cols)`` uint8)."""
        rows, cols = gray.shape
        found = self._lsd.detect(gray)[0]
        segments = np.zeros((0, 4)) if found is None else found.reshape(-1, 4).astype(np.float64)
        lengths = np.hypot(segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1])
        keep = lengths >= self.min_length_frac * cols
        segments, lengths = segments[keep], lengths[keep]
        best = _longest_line(segments, lengths, math.radians(self.angle_tol_deg), self.offset_tol_frac * cols)
        if best is None:
            return SegmentLineResult(False, False, None, None)
        direction, ends, total = best
        # project's convention: angle from vertical, with rows pointing down
        drow, dcol = direction[1], direction[0]
        if drow < 0 or (drow == 0 and dcol < 0):
            drow, dcol = -drow, -dcol
        angle = math.degrees(math.atan2(dcol, drow))  # in (-90, 90]: drow >= 0, and dcol > 0 where it is 0
        return SegmentLineResult(True, total >= self.reliable_length_frac * rows, angle, ends)


def _longest_line(segments: np.ndarray, lengths: np.ndarray, angle_tol_rad: float, offset_tol_px: float):
    """Greedy clustering, longest segments first: ``(unit direction (x, y), ends ((row, col),
    (row, col)), total length px)`` of the line with the most segment length, or None."""
    if not len(segments):
        return None
    clusters: list[dict] = []
    for k in np.argsort(-lengths):
        x0, y0, x1, y1 = segments[k]
        d = np.array([x1 - x0, y1 - y0]) / max(lengths[k], 1e-9)
        mid = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        for c in clusters:
            cos = abs(float(d @ c["d"]))
            normal = np.array([-c["d"][1], c["d"][0]])
            if cos >= math.cos(angle_tol_rad) and abs(float((mid - c["p"]) @ normal)) <= offset_tol_px:
                c["ends"] += [(x0, y0), (x1, y1)]
                c["length"] += float(lengths[k])
                break
        else:
            clusters.append({"d": d, "p": mid, "ends": [(x0, y0), (x1, y1)], "length": float(lengths[k])})
    best = max(clusters, key=lambda c: c["length"])
    points = np.array(best["ends"])
    along = (points - best["p"]) @ best["d"]
    a, b = best["p"] + along.min() * best["d"], best["p"] + along.max() * best["d"]
    return best["d"], ((float(a[1]), float(a[0])), (float(b[1]), float(b[0]))), best["length"]
