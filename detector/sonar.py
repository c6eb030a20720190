"""Sonar frames made fit for the run detector: speckle smoothed, range fall-off taken out.

A forward-looking sonar's fan image has multiplicative speckle, an intensity that falls with
range and across the beams, and black outside the fan. :func:`range_normalised` turns it into
a frame whose gray level says how far each pixel stands out from its surroundings, in units
of the frame's own noise, with the outside flat so that the fan's edges are no step:

1. the fan is the non-zero area less a thin border (``fan_area``);
2. log intensity, so that speckle and range fall-off become additive;
3. smoothed with a Gaussian, averaging inside the fan only (normalised convolution);
4. minus a local background, a wider Gaussian average inside the fan;
5. divided by the residual's robust sigma (MAD) and mapped to ``NEUTRAL_GRAY`` plus
   ``GRAY_PER_SIGMA`` levels per sigma; outside the fan, ``NEUTRAL_GRAY``.

Sizes are fractions of the frame's width, so the same settings serve every resolution.
``DetectorParams.sonar_normalise`` applies it to the processing frame. Pure: numpy and cv2.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Gray level of "like its surroundings" (and of everything outside the fan).
NEUTRAL_GRAY = 128.0
#: Gray levels per robust sigma of the residual: +-4 sigma fit in 0..255.
GRAY_PER_SIGMA = 32.0
DESPECKLE_FRACTION = 0.01   # Gaussian sigma of the smoothing, of the width: 3 px at 320 px
BACKGROUND_FRACTION = 0.06  # Gaussian sigma of the local background, of the width
ERODE_FRACTION = 0.02       # the fan's border dropped, of the width: its first samples are ramped
MIN_FAN_PX = 64             # fewer non-zero pixels: no fan to speak of, the frame is left as it is
COARSE_SIGMA_PX = 4.0       # wider averages are taken on a shrunk frame (see _inside_mean)
MAD_SAMPLE_STEP = 7         # the noise sigma from every 7th pixel of the fan: thousands still
_LOG1P = np.log1p(np.arange(256, dtype=np.float32))  # a table: np.log1p per pixel took 1.1 ms at 320x480


def fan_area(frame: np.ndarray) -> np.ndarray:
    """The fan: ``frame``'s non-zero pixels at least ``ERODE_FRACTION`` of the width inside
    its border (all of them where that leaves fewer than ``MIN_FAN_PX``).

    Parameters
    ----------
    frame : np.ndarray
        ``(rows, cols)`` uint8.

    Returns
    -------
    np.ndarray
        ``(rows, cols)`` uint8, 1 inside the fan.
    """
    nonzero = (frame > 0).astype(np.uint8)
    # closed first, so that black speckle inside the fan does not grow holes in the erosion;
    # and-ed with the non-zero pixels after, so that no black pixel counts as seabed
    closed = cv2.morphologyEx(nonzero, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    radius = max(1, int(round(ERODE_FRACTION * frame.shape[1])))
    eroded = cv2.erode(closed, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)))
    fan = eroded & nonzero
    return fan if int(fan.sum()) >= MIN_FAN_PX else nonzero


def _inside_mean(values: np.ndarray, weight: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian average of ``values`` over the pixels where ``weight`` is 1, float32.

    A wide average is taken on a frame shrunk so that its sigma is ``COARSE_SIGMA_PX`` and
    scaled back up: it is smooth at that scale anyway, and a 38 px Gaussian at full size cost
    more than the whole detection."""
    step = max(1, int(sigma_px // COARSE_SIGMA_PX))
    if step > 1:
        rows, cols = values.shape
        small = (max(1, cols // step), max(1, rows // step))
        num = cv2.resize(values * weight, small, interpolation=cv2.INTER_AREA)
        den = cv2.resize(weight, small, interpolation=cv2.INTER_AREA)
        mean = cv2.GaussianBlur(num, (0, 0), sigma_px / step) / np.maximum(
            cv2.GaussianBlur(den, (0, 0), sigma_px / step), np.float32(1e-3))
        return cv2.resize(mean, (cols, rows), interpolation=cv2.INTER_LINEAR)
    num = cv2.GaussianBlur(values * weight, (0, 0), sigma_px)
    den = cv2.GaussianBlur(weight, (0, 0), sigma_px)
    return num / np.maximum(den, np.float32(1e-3))


def range_normalised(frame: np.ndarray) -> np.ndarray:
    """``frame`` as stand-out from its surroundings (see the module docstring).

    Parameters
    ----------
    frame : np.ndarray
        ``(rows, cols)`` uint8, black (0) outside the fan.

    Returns
    -------
    np.ndarray
        ``(rows, cols)`` uint8: ``NEUTRAL_GRAY`` where a pixel is like its surroundings and
        outside the fan, ``GRAY_PER_SIGMA`` more per robust sigma it stands out. A frame with
        fewer than ``MIN_FAN_PX`` non-zero pixels is returned as it is.
    """
    fan = fan_area(frame)
    inside = fan.astype(bool)
    if int(inside.sum()) < MIN_FAN_PX:
        return frame
    weight = fan.astype(np.float32)
    cols = frame.shape[1]
    log = _LOG1P[frame]
    smooth = _inside_mean(log, weight, max(DESPECKLE_FRACTION * cols, 0.5))
    residual = (smooth - _inside_mean(smooth, weight, max(BACKGROUND_FRACTION * cols, 1.0))) * weight
    values = residual[inside][::MAD_SAMPLE_STEP]
    sigma = 1.4826 * float(np.median(np.abs(values - np.median(values))))
    if sigma <= 0.0:  # flat inside: nothing stands out
        return np.full(frame.shape, np.uint8(NEUTRAL_GRAY))
    scaled = NEUTRAL_GRAY + (GRAY_PER_SIGMA / sigma) * residual
    return np.clip(scaled, 0.0, 255.0).astype(np.uint8)
