"""Black bars around the picture (letterbox, pillarbox): found in each frame and cut off.

A recording padded to 16:9 carries rows or columns of pure black. Left in, they are
a step as sharp as any target's outline at the picture's border: a hazy band along
that border becomes a run with a sharp end, the running background is pulled down
beside them, and the paper's mean threshold counts them. The detector scans the
picture inside the bars, where its border is the frame's edge (``drop_edge_runs``
and the backgrounds' reflection at the edge then hold there too), and reports every
position in the input frame's px.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

#: A border row or column is a bar when none of its pixels is brighter than this, gray
#: levels: video codecs leave black bars at 0-3, while a dark picture's noise and its
#: faintest light rise above it somewhere along a whole line.
BAR_MAX_GRAY = 16
#: Bars are at least this many px deep: a lone black border line is a capture artifact
#: rather than padding, and cutting it would gain nothing.
MIN_BAR_PX = 4
#: The picture inside the bars is at least this many px each way; a frame with less is
#: taken whole (a black frame has no picture to cut out).
MIN_PICTURE_PX = 16


class PictureBox(NamedTuple):
    """The picture inside the bars, as half-open input-px ranges ``[top, bottom)``, ``[left, right)``."""

    top: int
    bottom: int
    left: int
    right: int

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the picture."""
        return self.bottom - self.top, self.right - self.left


@njit(cache=True, nogil=True)
def _picture_bounds(gray, max_gray):
    rows, cols = gray.shape
    top, bottom, left, right = 0, rows, 0, cols
    while top < bottom and gray[top].max() <= max_gray:
        top += 1
    while bottom > top and gray[bottom - 1].max() <= max_gray:
        bottom -= 1
    if top == bottom:
        return 0, rows, 0, cols  # all black: no picture to cut out
    while left < right and gray[top:bottom, left].max() <= max_gray:
        left += 1
    while right > left and gray[top:bottom, right - 1].max() <= max_gray:
        right -= 1
    return top, bottom, left, right


def picture_box(gray: np.ndarray) -> PictureBox:
    """The picture of ``gray`` inside its black bars; the whole frame when it has none.

    Parameters
    ----------
    gray : (rows, cols) uint8 array

    Returns
    -------
    PictureBox
        Bars are at least ``MIN_BAR_PX`` whole border rows (then columns) with no pixel
        above ``BAR_MAX_GRAY``. The whole frame when the picture left would be under
        ``MIN_PICTURE_PX`` either way.
    """
    rows, cols = gray.shape
    top, bottom, left, right = _picture_bounds(gray, BAR_MAX_GRAY)
    if bottom - top < MIN_PICTURE_PX or right - left < MIN_PICTURE_PX:
        return PictureBox(0, rows, 0, cols)
    return PictureBox(top if top >= MIN_BAR_PX else 0,
                      bottom if rows - bottom >= MIN_BAR_PX else rows,
                      left if left >= MIN_BAR_PX else 0,
                      right if cols - right >= MIN_BAR_PX else cols)


def picture(gray: np.ndarray, box: PictureBox) -> np.ndarray:
    """The C-contiguous ``box`` of ``gray``: ``gray`` itself when the box is the whole frame,
    a view when only rows are cut, else a copy (the kernels take C-contiguous frames)."""
    if box.shape == gray.shape:
        return gray
    inside = gray[box.top:box.bottom, box.left:box.right]
    return inside if inside.flags.c_contiguous else np.ascontiguousarray(inside)
