"""The Cartesian fan of a forward-looking imaging sonar, and the polar-to-fan conversion.

A sonar gives a polar image: range samples by beams. Its Cartesian picture is a fan with
the apex at the bottom centre and range increasing upwards. For an image of ``(rows, cols)``
pixels, pixel ``(row, col)`` has its centre at ``(row, col)``. The apex sits at
``(rows - 1, (cols - 1) / 2)``, the bottom centre pixel; the maximum range is
``R = rows - 0.5`` px, so the fan's centre line reaches the top edge. A pixel's range is its
distance from the apex, its bearing ``atan2(col - apex_col, apex_row - row)`` (0 straight up,
positive to the right). The fan holds the pixels with ``range_min_frac * R <= range <= R`` and
``|bearing| <= h``, the half angle ``h = min(fov_deg / 2, asin(((cols - 1) / 2) / R))``: a field
of view wider than the image allows is narrowed so that the fan's top corners touch its sides
(``fan_shape`` gives the shape that holds a whole fan). ``pixel_polar`` is the one place this
geometry is computed; ``fan_mask`` and ``polar_to_fan`` both use it. Pure: numpy and cv2.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Fan:
    """A fan in an image: its size, apex (px), ranges (px) and half angle (rad)."""

    rows: int
    cols: int
    apex_row: float
    apex_col: float
    r_max: float
    r_min: float
    half: float          # half angle, rad


@functools.lru_cache(maxsize=64)
def fan_geometry(shape: tuple[int, int], fov_deg: float, range_min_frac: float) -> Fan:
    """The fan of a ``(rows, cols)`` image (see the module docstring); ValueError for a shape
    under 2 x 2, a field of view outside (0, 180) deg or a near-range fraction outside [0, 1)."""
    rows, cols = int(shape[0]), int(shape[1])
    if rows < 2 or cols < 2:
        raise ValueError(f"shape must be at least (2, 2), not {shape!r}")
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"fov_deg must lie in (0, 180), not {fov_deg!r}")
    if not 0.0 <= range_min_frac < 1.0:
        raise ValueError(f"range_min_frac must lie in [0, 1), not {range_min_frac!r}")
    r_max = rows - 0.5
    apex_col = (cols - 1) / 2.0
    half = min(math.radians(fov_deg) / 2.0, math.asin(min(1.0, apex_col / r_max)))
    return Fan(rows, cols, float(rows - 1), apex_col, r_max, range_min_frac * r_max, half)


@functools.lru_cache(maxsize=16)
def pixel_polar(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Each pixel's range (px) and bearing (rad) from the apex, float32, read-only.

    The one place where the Cartesian fan geometry is computed: ``fan_mask`` and
    ``polar_to_fan`` both use it.
    """
    rows, cols = int(shape[0]), int(shape[1])
    dr = (rows - 1) - np.arange(rows, dtype=np.float64)[:, None]
    dc = np.arange(cols, dtype=np.float64)[None, :] - (cols - 1) / 2.0
    rng = np.hypot(dr, dc).astype(np.float32)
    bearing = np.arctan2(dc, dr).astype(np.float32)
    rng.flags.writeable = False
    bearing.flags.writeable = False
    return rng, bearing


def fan_pixels(fan: Fan) -> np.ndarray:
    rng, bearing = pixel_polar((fan.rows, fan.cols))
    return (rng >= np.float32(fan.r_min)) & (rng <= np.float32(fan.r_max)) & \
        (np.abs(bearing) <= np.float32(fan.half))


def fan_mask(shape: tuple[int, int], fov_deg: float, range_min_frac: float) -> np.ndarray:
    """Pixels inside the sonar fan.

    Parameters
    ----------
    shape : (int, int)
        ``(rows, cols)`` of the Cartesian image.
    fov_deg : float
        Total field of view, deg in (0, 180); narrowed to what fits the image.
    range_min_frac : float
        Near-range cut as a fraction of the maximum range, in [0, 1).

    Returns
    -------
    ndarray of bool, shape (rows, cols)
        True where :func:`polar_to_fan` puts data (see the module docstring).
    """
    return fan_pixels(fan_geometry(tuple(shape), float(fov_deg), float(range_min_frac)))


@functools.lru_cache(maxsize=16)
def _fan_maps(shape: tuple[int, int], fov_deg: float, range_min_frac: float,
              n_range: int, n_beams: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cv2.remap maps from the Cartesian image into a polar array, and the fan mask."""
    fan = fan_geometry(shape, fov_deg, range_min_frac)
    rng, bearing = pixel_polar(shape)
    mask = fan_pixels(fan)
    span = max(fan.r_max - fan.r_min, 1e-9)
    map_y = ((rng - fan.r_min) * ((n_range - 1) / span)).astype(np.float32)
    map_x = ((bearing + fan.half) * ((n_beams - 1) / (2.0 * fan.half))).astype(np.float32)
    map_x[~mask] = -10.0
    map_y[~mask] = -10.0
    for a in (map_x, map_y, mask):
        a.flags.writeable = False
    return map_x, map_y, mask


def polar_to_fan(polar: np.ndarray, fov_deg: float, shape: tuple[int, int],
                 range_min_frac: float = 0.0) -> np.ndarray:
    """Map a polar sonar image (range x beam) to the Cartesian fan image.

    Parameters
    ----------
    polar : ndarray, shape (n_range_samples, n_beams), float or uint8
        Row 0 is the nearest range (``range_min_frac * R``), the last row the maximum
        range ``R``; column 0 the leftmost beam (bearing ``-h``), the last column the
        rightmost (``+h``); samples are evenly spaced in range and in bearing.
        At least 2 x 2.
    fov_deg : float
        Total field of view, deg; narrowed to what fits the image.
    shape : (int, int)
        ``(rows, cols)`` of the output.
    range_min_frac : float, optional
        Range of the first polar row as a fraction of the maximum range.

    Returns
    -------
    ndarray, shape (rows, cols), dtype of ``polar``
        Bilinear interpolation (cv2.remap) inside the fan, apex at the bottom centre,
        maximum range at the top row; exactly 0 outside :func:`fan_mask`.
    """
    polar = np.asarray(polar)
    if polar.ndim != 2 or polar.shape[0] < 2 or polar.shape[1] < 2:
        raise ValueError(f"polar must be a 2-D array of at least 2 x 2, not {polar.shape}")
    shape = (int(shape[0]), int(shape[1]))
    map_x, map_y, mask = _fan_maps(shape, float(fov_deg), float(range_min_frac),
                                   polar.shape[0], polar.shape[1])
    src = polar
    if src.dtype == np.bool_:
        src = src.astype(np.uint8)
    elif src.dtype not in (np.uint8, np.uint16, np.int16, np.float32):
        src = src.astype(np.float32)
    out = cv2.remap(np.ascontiguousarray(src), map_x, map_y, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    out[~mask] = 0
    return out.astype(polar.dtype, copy=False)




def fan_shape(n_range: int, fov_deg: float) -> tuple[int, int]:
    """``(rows, cols)`` of the smallest image that holds a whole fan of ``n_range`` range samples
    (one px each) and ``fov_deg``: ``rows = n_range``, and as wide as the fan's widest chord."""
    if n_range < 2 or not 0.0 < fov_deg < 180.0:
        raise ValueError(f"need at least 2 range samples and a field of view in (0, 180) deg, "
                         f"got {n_range} and {fov_deg!r}")
    widest = (n_range - 0.5) * math.sin(math.radians(fov_deg) / 2.0)  # at the far range's corners
    return int(n_range), 2 * int(math.ceil(widest + 1e-6)) + 1
