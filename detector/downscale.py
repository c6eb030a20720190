"""The processing frame: an input frame averaged down to ``processing_width_px``.

Area averaging (OpenCV's ``INTER_AREA``) keeps thin targets: every input pixel counts,
where sampling would skip part of a 2-px cable. For the common integer factors
(1920 -> 640 is 3, 3840 -> 640 is 6) a compiled box mean gives the same pixels several
times faster than ``cv2.resize``, whose fast path covers a factor of 2 only.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def box_mean_down(src, factor, out):
    """Mean of each ``factor`` x ``factor`` block of ``src``, rounded to the nearest level.

    Parameters
    ----------
    src : (rows, cols) C-contiguous uint8 array
    factor : int
        Block side, px; ``out`` covers the first ``out.shape * factor`` px of ``src``.
    out : (rows // factor, cols // factor) uint8 array
        Receives the means rounded half up: ``cv2.resize(..., interpolation=cv2.INTER_AREA)``
        gives the same at a factor of 3, and within one level at 6 (its own fixed point).
    """
    rows, cols = out.shape
    block_sums = np.empty(cols * factor, np.uint32)
    half = np.uint32(factor * factor // 2)
    # floor((s + half) / factor**2) as a fixed-point product: its error is below
    # s / 2**22 < 0.003 for blocks up to 36 x 36 px, less than the 1 / factor**2 by which
    # the quotient's fraction stays away from a whole level, so it is exact.
    scale = np.uint32(-(-(1 << 22) // (factor * factor)))
    bits = np.uint32(22)
    for r in range(rows):
        # The block rows' sums first, one SIMD pass per row; then each block's columns.
        first = src[r * factor]
        for c in range(cols * factor):
            block_sums[c] = np.uint32(first[c])
        for j in range(1, factor):
            line = src[r * factor + j]
            for c in range(cols * factor):
                block_sums[c] += np.uint32(line[c])
        row = out[r]
        if factor == 3:  # 1920 -> 640, the common case, unrolled
            for c in range(cols):
                total = block_sums[3 * c] + block_sums[3 * c + 1] + block_sums[3 * c + 2] + half
                row[c] = np.uint8((total * scale) >> bits)
        else:
            for c in range(cols):
                total = half
                for j in range(factor):
                    total += block_sums[c * factor + j]
                row[c] = np.uint8((total * scale) >> bits)


def processing_frame(gray: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``gray`` averaged down to ``shape`` (rows, cols); ``gray`` itself at its own shape.

    Parameters
    ----------
    gray : (rows, cols) C-contiguous uint8 array
    shape : (rows, cols)
        At most ``gray``'s shape.

    Returns
    -------
    (shape) uint8 array
    """
    rows, cols = gray.shape
    if (rows, cols) == shape:
        return gray
    factor = cols // shape[1]
    if factor > 2 and cols == factor * shape[1] and rows == factor * shape[0]:
        out = np.empty(shape, np.uint8)
        box_mean_down(gray, factor, out)
        return out
    return cv2.resize(gray, shape[::-1], interpolation=cv2.INTER_AREA)
