"""Synthetic forward-looking imaging sonar (FLS) frames with exact ground truth.

The frames imitate the Cartesian fan images of multibeam imaging sonars (ARIS,
Oculus, BlueView) looking obliquely down at a seabed: a dark, heavily speckled fan
with the apex at the bottom centre and range increasing upwards. They exist to
evaluate a line detector that must find chains, ropes, cables and pipes on the
seabed and must not take a long straight bright wall for a target.

A frame is fully described by a :class:`SonarSpec` (plain data). :func:`render_sonar`
turns it into a gray ``uint8`` image and a :class:`SonarTruth`, deterministically:
the same spec always gives the same image. The module is pure (numpy and cv2 only,
no I/O).

The fan's geometry is ``fan``'s (apex at the bottom centre, range upwards); a field of
view wider than the image allows (about 39 deg for the 2:3 shapes of ``SONAR_SHAPES``) is
narrowed so that the fan's top corners touch the image sides.

Rendering happens in polar space (rows = range samples, nearest first; columns =
beams, leftmost first), so acoustic shadows fall along the range axis, and the
result is mapped to the Cartesian fan with :func:`polar_to_fan`:

1. seabed backscatter (``flat``, patchy ``texture`` or periodic ``ripples``);
2. targets, walls and debris (stones, lumps, short straight fixtures: clutter that
   is neither), drawn in Cartesian image coordinates, resampled into polar space, each
   with an acoustic shadow on its far-range side;
3. range fall-off (partly compensated, like a time-varied gain) and beam pattern;
4. multiplicative, slightly correlated Gamma speckle;
5. a gain to gray levels (seabed about 30-70, targets 150-255), 0 outside the fan
   and at least 1 inside it.

Angles follow the project convention: for a line through ``(row, col)`` points,
``angle_deg = degrees(atan2(dcol, drow))`` with ``drow > 0`` (rows pointing down),
folded into ``(-90, 90]``: 0 is vertical, positive when the lower end lies to the right.

Seeds of :func:`sonar_specs`: case ``i`` of split ``s`` (``tuning`` has salt 0,
``report`` salt 1) draws a 31-bit number from
``np.random.SeedSequence([SPEC_STREAM, salt, i])`` and its seed is
``2 * that + salt``, so tuning seeds are even and report seeds odd: the two sets can
never overlap.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from .fan import Fan, fan_geometry, fan_mask, fan_pixels, polar_to_fan

__all__ = ["SONAR_BACKGROUNDS", "SONAR_KINDS", "SONAR_NEGATIVES", "SONAR_SHAPES", "SONAR_SPLITS",
           "SonarSpec", "SonarTruth", "fan_mask", "polar_to_fan", "random_sonar_spec",
           "render_sonar", "sonar_specs"]

SONAR_KINDS: tuple[str, ...] = ("chain", "rope", "cable", "pipe")
SONAR_NEGATIVES: tuple[str, ...] = ("none", "wall")
SONAR_BACKGROUNDS: tuple[str, ...] = ("flat", "texture", "ripples")
SONAR_SHAPES: dict[str, tuple[int, int]] = {"320x480": (480, 320), "480x720": (720, 480),
                                            "640x960": (960, 640)}
SONAR_SPLITS: tuple[str, ...] = ("tuning", "report")

SPEC_STREAM = 0x50_4E_41_52      # first word of every sonar_specs seed sequence
_SPLIT_SALT = {"tuning": 0, "report": 1}
_RENDER_STREAM = 0x52_45_4E_44   # the renderer's noise stream, apart from the spec draws
_REF_COLS = 320                  # widths and lengths in random specs are given at this width


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class SonarSpec:
    """Every knob of one synthetic sonar frame, as plain data.

    Lengths are in pixels of the Cartesian image at its own resolution (random specs
    scale them by ``cols / 320``); intensities are relative to the mean seabed
    return (1.0) before range fall-off, beam pattern and speckle.

    Attributes
    ----------
    shape : (int, int)
        ``(rows, cols)`` of the Cartesian image.
    fov_deg : float
        Total horizontal field of view of the fan, deg; narrowed to what fits the
        image (see the module docstring).
    range_min_frac : float
        Near-range cut as a fraction of the maximum range (0 <= value < 1).
    kind : str
        One of ``SONAR_KINDS`` (a target) or ``SONAR_NEGATIVES`` (``"none"``: bare
        seabed; ``"wall"``: a long straight bright band, no target).
    background : str
        One of ``SONAR_BACKGROUNDS``.
    seed : int
        Seed of the rendering noise (speckle, seabed patches, bead jitter).
    axis_px : tuple of (float, float)
        ``(row, col)`` vertices of the target's (or the wall's) straight centre
        line: two points (straight) or three (one bend at the middle vertex).
        Empty for ``"none"``. A wall's line is extended across the whole image.
    width_px : float
        Width across the axis, px: a chain link's width, a rope's or cable's
        thickness, a pipe's diameter, a wall's thickness.
    wave_amp_px, wave_len_px, wave_phase : float
        Sinusoidal lateral offset of the centre line: amplitude (px), wavelength
        (px, along the axis) and phase (rad). The offset tapers to 0 at each end of
        each straight stretch, so the axis' vertices lie on the target.
    bow_px : float
        Gentle curvature: lateral sag of each stretch at its middle, px (parabolic).
    bead_period_px : float
        Chain only: spacing of the bright link pairs along the line, px (about the
        width). 0 for continuous targets.
    return_strength : float
        Target (or wall) return relative to the mean seabed return.
    leading_edge : float
        Pipe only: extra return of the pipe's near-range edge, relative to
        ``return_strength`` (0: uniform pipe).
    shadow_strength : float
        Depth of the acoustic shadow behind the target or wall, 0 (none) to 0.9+
        (seabed return reduced by this fraction).
    shadow_len_px : float
        Length of that shadow along the range axis, px.
    looks : int
        Speckle looks ``L`` (1-4): the speckle is the mean of ``L`` independent
        exponential intensities, i.e. Gamma(L, 1/L) per sample (mean 1, variance 1/L).
    speckle_corr_px : float
        Grain of the speckle: Gaussian blur sigma of the underlying complex Gaussian
        field, px along range (1.5 times that across beams).
    range_exponent : float
        Intensity fall-off ``~ r^-k`` with range, before compensation.
    tvg_frac : float
        Fraction of that fall-off compensated by a time-varied gain (0..1+);
        the net profile is ``(r / (R / 2)) ** (-k * (1 - tvg_frac))``.
    beam_falloff : float
        Beam-pattern loss at the fan's edges: gain ``1 - beam_falloff * (b / h)^2``
        for bearing ``b`` and half angle ``h``.
    seabed_variation : float
        Amplitude of the slow (``flat``) or patchy (``texture``) seabed variation,
        as a log-gain (0.1 = about +/-10 %).
    texture_scale_px : float
        Size of the ``texture`` patches, px.
    ripple_period_px, ripple_dir_deg, ripple_contrast : float
        ``ripples`` only: period (px), direction of the wave vector (deg from the
        image's column axis) and relative amplitude of the sand-ripple bands.
    gain : float
        Gray level of a mean seabed return of 1.0 at mid range.
    debris : tuple of (row, col, length_px, width_px, angle_deg)
        Bright clutter that is neither target nor wall, drawn as filled ellipses: stones,
        lumps of debris, and short straight bars such as a tank's or a quay's fixtures
        (the real frames' "straight bright bars at the top of the fan"). Each has a shadow.
    debris_strength : float
        Return of the debris, relative to the seabed's (like ``return_strength``).
    """

    shape: tuple[int, int]
    fov_deg: float
    range_min_frac: float
    kind: str
    background: str
    seed: int
    axis_px: tuple[tuple[float, float], ...] = ()
    width_px: float = 10.0
    wave_amp_px: float = 0.0
    wave_len_px: float = 60.0
    wave_phase: float = 0.0
    bow_px: float = 0.0
    bead_period_px: float = 0.0
    return_strength: float = 4.0
    leading_edge: float = 0.0
    shadow_strength: float = 0.5
    shadow_len_px: float = 15.0
    looks: int = 2
    speckle_corr_px: float = 1.0
    range_exponent: float = 1.0
    tvg_frac: float = 0.7
    beam_falloff: float = 0.3
    seabed_variation: float = 0.15
    texture_scale_px: float = 60.0
    ripple_period_px: float = 20.0
    ripple_dir_deg: float = 0.0
    ripple_contrast: float = 0.25
    gain: float = 45.0
    debris: tuple[tuple[float, float, float, float, float], ...] = ()
    debris_strength: float = 0.0


@dataclass(frozen=True)
class SonarTruth:
    """Ground truth of one rendered frame.

    Attributes
    ----------
    has_target : bool
        True for the kinds of ``SONAR_KINDS``.
    kind, background : str
        As in the spec.
    resolution : str
        The ``SONAR_SHAPES`` key of the image shape (``"{cols}x{rows}"`` otherwise).
    fan_mask : ndarray of bool, shape (rows, cols)
        True inside the fan.
    target_mask : ndarray of bool, shape (rows, cols)
        The target's return pixels (before speckle), within the fan; all False
        without a target.
    wall_mask : ndarray of bool, shape (rows, cols)
        The wall's return pixels, within the fan; all False without a wall.
    segment_px : ((float, float), (float, float)) or None
        ``(row, col)`` ends of the target's main straight axis (the longer stretch of
        a bent target), px; None without a target.
    angle_deg : float or None
        That axis' angle in the project convention (module docstring), deg in
        ``(-90, 90]``; None without a target.
    """

    has_target: bool
    kind: str
    background: str
    resolution: str
    fan_mask: np.ndarray
    target_mask: np.ndarray
    wall_mask: np.ndarray
    segment_px: tuple[tuple[float, float], tuple[float, float]] | None
    angle_deg: float | None


@functools.lru_cache(maxsize=16)
def _polar_grid(shape: tuple[int, int], fov_deg: float, range_min_frac: float):
    """The renderer's polar grid: sizes, sample ranges/bearings and Cartesian positions."""
    fan = fan_geometry(shape, fov_deg, range_min_frac)
    n_range = fan.rows
    n_beams = max(32, int(math.ceil(2.0 * fan.half * fan.r_max)) + 1)
    r = np.linspace(fan.r_min, fan.r_max, n_range, dtype=np.float32)[:, None]
    b = np.linspace(-fan.half, fan.half, n_beams, dtype=np.float32)[None, :]
    row = (fan.apex_row - r * np.cos(b)).astype(np.float32)   # Cartesian position of each sample
    col = (fan.apex_col + r * np.sin(b)).astype(np.float32)
    for a in (r, b, row, col):
        a.flags.writeable = False
    return fan, n_range, n_beams, r, b, row, col


def _to_polar(img: np.ndarray, grid) -> np.ndarray:
    """Resample a Cartesian float32 image onto the polar grid (bilinear)."""
    _, _, _, _, _, row, col = grid
    return cv2.remap(img, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _inside_each(fan: Fan, pts: np.ndarray, margin: float) -> np.ndarray:
    """Per (row, col) point of ``pts`` (n, 2): inside the fan shrunk by ``margin`` px."""
    dr = fan.apex_row - pts[:, 0]
    dc = pts[:, 1] - fan.apex_col
    r = np.hypot(dr, dc)
    b = np.arctan2(dc, dr)
    ok = (r >= fan.r_min + margin) & (r <= fan.r_max - margin)
    ok &= np.abs(b) * r <= fan.half * r - margin  # arc distance to the side edge
    return ok


def _inside(fan: Fan, pts: np.ndarray, margin: float) -> bool:
    """All (row, col) points of ``pts`` (n, 2) inside the fan shrunk by ``margin`` px."""
    return bool(np.all(_inside_each(fan, np.asarray(pts, float), margin)))


def _angle_deg(p0, p1) -> float:
    a = math.degrees(math.atan2(p1[1] - p0[1], p1[0] - p0[0]))
    if a <= -90.0:
        a += 180.0
    elif a > 90.0:
        a -= 180.0
    return 90.0 if a == -90.0 else a


# ---------------------------------------------------------------------- rendering


def _centre_line(spec: SonarSpec, step: float) -> list[np.ndarray]:
    """The target's centre line (wave and bow applied) per straight stretch, (n, 2) (row, col)."""
    verts = np.asarray(spec.axis_px, dtype=np.float64)
    lines, s_global = [], 0.0
    for a, b in zip(verts[:-1], verts[1:]):
        d = b - a
        length = float(np.hypot(*d))
        if length < 1e-6:
            continue
        u = d / length
        n = np.array([-u[1], u[0]])
        s = np.linspace(0.0, length, max(2, int(length / step) + 1))
        offset = np.zeros_like(s)
        if spec.wave_amp_px > 0 and spec.wave_len_px > 0:
            taper = max(min(spec.wave_len_px / 2.0, length / 4.0), 1e-6)
            env = np.clip(np.minimum(s, length - s) / taper, 0.0, 1.0)
            env = env * env * (3 - 2 * env)
            offset += spec.wave_amp_px * env * np.sin(2 * np.pi * (s + s_global) / spec.wave_len_px
                                                      + spec.wave_phase)
        if spec.bow_px:
            t = s / length
            offset += 4.0 * spec.bow_px * t * (1.0 - t)
        lines.append(a[None, :] + s[:, None] * u[None, :] + offset[:, None] * n[None, :])
        s_global += length
    return lines


_SHIFT = 4
_SCALE = float(1 << _SHIFT)


def _pts(xy_rc: np.ndarray) -> np.ndarray:
    """(row, col) float points -> cv2 fixed-point (x, y) int32 points."""
    return np.round(xy_rc[:, ::-1] * _SCALE).astype(np.int32)


def _draw_target(spec: SonarSpec, rng: np.random.Generator, fan: Fan) -> np.ndarray:
    """Cartesian float32 amplitude of the target or wall (relative return, 0 elsewhere)."""
    rows, cols = spec.shape
    canvas = np.zeros((rows, cols), np.float32)
    w = max(float(spec.width_px), 1.0)
    kind = spec.kind
    if kind == "wall":
        a, b = (np.asarray(p, float) for p in spec.axis_px[:2])
        d = (b - a) / max(np.hypot(*(b - a)), 1e-9)
        ext = 2.0 * (rows + cols)
        p = np.stack([a - ext * d, b + ext * d])
        cv2.polylines(canvas, [_pts(p)], False, 1.0, max(1, int(round(w))), cv2.LINE_8, _SHIFT)
        return canvas
    lines = _centre_line(spec, step=max(1.0, w / 4.0))
    if kind == "chain":
        period = spec.bead_period_px if spec.bead_period_px > 0 else w
        for line in lines:
            seg = np.diff(line, axis=0)
            s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
            n_links = max(1, int(s[-1] / (period / 2.0)) + 1)
            at = np.linspace(0.0, s[-1], n_links)
            rr = np.interp(at, s, line[:, 0])
            cc = np.interp(at, s, line[:, 1])
            tr = np.gradient(rr) if n_links > 1 else np.zeros(1)
            tc = np.gradient(cc) if n_links > 1 else np.ones(1)
            jitter = rng.uniform(0.6, 1.0, n_links)
            for k in range(n_links):
                ang = math.degrees(math.atan2(tr[k], tc[k]))   # cv2 angle: from x towards y
                face_on = k % 2 == 0
                ax_along = 0.42 * period
                ax_across = 0.5 * w if face_on else 0.2 * w
                level = float(jitter[k] * (1.0 if face_on else 0.8))
                cv2.ellipse(canvas, (int(round(cc[k] * _SCALE)), int(round(rr[k] * _SCALE))),
                            (max(1, int(round(ax_along * _SCALE))), max(1, int(round(ax_across * _SCALE)))),
                            ang, 0, 360, level, -1, cv2.LINE_8, _SHIFT)
    elif kind == "rope":
        thick = max(1, int(round(w)))
        twist = max(2.0, 1.5 * w)
        for line in lines:
            seg = np.diff(line, axis=0)
            s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
            levels = 0.85 + 0.15 * np.cos(2 * np.pi * s / twist)
            for k in range(len(line) - 1):
                cv2.line(canvas, tuple(_pts(line[k:k + 1])[0]), tuple(_pts(line[k + 1:k + 2])[0]),
                         float(levels[k]), thick, cv2.LINE_8, _SHIFT)
    elif kind == "cable":
        thick = max(1, int(round(w)))
        for line in lines:
            cv2.polylines(canvas, [_pts(line)], False, 1.0, thick, cv2.LINE_8, _SHIFT)
    elif kind == "pipe":
        thick = max(1, int(round(w)))
        base = 1.0 / (1.0 + max(spec.leading_edge, 0.0))
        for line in lines:
            cv2.polylines(canvas, [_pts(line)], False, base, thick, cv2.LINE_8, _SHIFT)
            if spec.leading_edge > 0:
                # the edge facing the apex (nearer range) returns more
                mid = line[len(line) // 2]
                d = line[-1] - line[0]
                n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
                to_apex = np.array([fan.apex_row, fan.apex_col]) - mid
                if np.dot(n, to_apex) < 0:
                    n = -n
                edge = line + n[None, :] * (0.32 * w)
                cv2.polylines(canvas, [_pts(edge)], False, 1.0, max(1, int(round(0.3 * w))),
                              cv2.LINE_8, _SHIFT)
    else:
        raise ValueError(f"kind must be one of {SONAR_KINDS + SONAR_NEGATIVES}, not {kind!r}")
    return canvas


def _draw_debris(debris: tuple[tuple[float, float, float, float, float], ...],
                 shape: tuple[int, int]) -> np.ndarray:
    """Cartesian float32 amplitude of the debris ellipses (1 inside, 0 elsewhere), ``shape``."""
    canvas = np.zeros(shape, np.float32)
    for row, col, length, width, angle in debris:
        cv2.ellipse(canvas, (int(round(col * _SCALE)), int(round(row * _SCALE))),
                    (max(1, int(round(0.5 * length * _SCALE))), max(1, int(round(0.5 * width * _SCALE)))),
                    float(angle), 0, 360, 1.0, -1, cv2.LINE_8, _SHIFT)
    return canvas


def _smooth_field(rng: np.random.Generator, size: tuple[int, int], grid: tuple[int, int]) -> np.ndarray:
    """Zero-mean, unit-std-ish smooth random field of ``size`` (rows, cols) from a coarse grid."""
    g = rng.standard_normal((max(2, grid[0]), max(2, grid[1]))).astype(np.float32)
    f = cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    return f


def _seabed(spec: SonarSpec, rng: np.random.Generator, grid) -> np.ndarray:
    fan, n_range, n_beams, r, b, row, col = grid
    rows, cols = spec.shape
    if spec.background == "flat":
        log_g = spec.seabed_variation * _smooth_field(rng, (n_range, n_beams), (3, 3))
        bed = np.exp(log_g)
    elif spec.background == "texture":
        scale = max(spec.texture_scale_px, 4.0)
        coarse = (int(math.ceil(rows / scale)) + 1, int(math.ceil(cols / scale)) + 1)
        f = _smooth_field(rng, (rows, cols), coarse)            # blobs in Cartesian space
        f = _to_polar(f, grid)
        bed = np.exp(spec.seabed_variation * 2.0 * f
                     + 0.05 * _smooth_field(rng, (n_range, n_beams), (3, 3)))
    elif spec.background == "ripples":
        phi = math.radians(spec.ripple_dir_deg)
        k = 2 * np.pi / max(spec.ripple_period_px, 2.0)
        wobble = 1.5 * _smooth_field(rng, (n_range, n_beams), (4, 4))
        phase = k * (col * math.cos(phi) + row * math.sin(phi)) + wobble
        wave = np.cos(phase) + 0.35 * np.cos(2 * phase + 0.8)
        patch = 0.5 + 0.5 * np.clip(1.0 + 0.6 * _smooth_field(rng, (n_range, n_beams), (4, 4)), 0, 2)
        bed = np.clip(1.0 + spec.ripple_contrast * 0.75 * wave * patch, 0.05, None)
        bed = bed * np.exp(0.5 * spec.seabed_variation * _smooth_field(rng, (n_range, n_beams), (3, 3)))
    else:
        raise ValueError(f"background must be one of {SONAR_BACKGROUNDS}, not {spec.background!r}")
    return bed.astype(np.float32)


def _shadow(cover: np.ndarray, length_samples: float) -> np.ndarray:
    """Fraction of shadow per polar sample (0..1), float32, same shape as ``cover``.

    A sample lies in shadow when the target covers a sample of its beam at most
    ``length_samples`` nearer; the shadow fades out linearly over its last 20 %.
    """
    n = float(length_samples)
    if n < 1.0:
        return np.zeros_like(cover)
    idx = np.arange(cover.shape[0], dtype=np.float32)[:, None]
    last = np.where(cover > 0.05, idx, np.float32(-1e9))
    last = np.maximum.accumulate(last, axis=0)          # nearest-range index of the last hit
    behind = idx - last
    fade = max(0.2 * n, 1.0)
    return np.clip((n - behind) / fade, 0.0, 1.0).astype(np.float32)


def render_sonar(spec: SonarSpec) -> tuple[np.ndarray, SonarTruth]:
    """Render one synthetic FLS frame and its ground truth.

    Parameters
    ----------
    spec : SonarSpec
        The frame's description; rendering is deterministic in it.

    Returns
    -------
    image : ndarray of uint8, shape (rows, cols)
        Gray Cartesian fan image; 0 outside the fan, 1..255 inside.
    truth : SonarTruth
    """
    if spec.kind not in SONAR_KINDS + SONAR_NEGATIVES:
        raise ValueError(f"kind must be one of {SONAR_KINDS + SONAR_NEGATIVES}, not {spec.kind!r}")
    shape = (int(spec.shape[0]), int(spec.shape[1]))
    rows, cols = shape
    grid = _polar_grid(shape, float(spec.fov_deg), float(spec.range_min_frac))
    fan, n_range, n_beams, r, b, _, _ = grid
    mask = fan_pixels(fan)
    rng = np.random.default_rng([_RENDER_STREAM, int(spec.seed) & 0xFFFFFFFF])
    px_scale = cols / _REF_COLS

    bed = _seabed(spec, rng, grid)

    target_mask = np.zeros(shape, bool)
    wall_mask = np.zeros(shape, bool)
    segment = angle = None
    intensity = bed
    has_axis = spec.kind != "none" and len(spec.axis_px) >= 2
    if has_axis or spec.debris:
        blur_px = 0.6 * max(px_scale, 1.0)
        amp_cart = _draw_target(spec, rng, fan) if has_axis else np.zeros(shape, np.float32)
        hit = amp_cart > 0
        # debris returns as strongly as asked, relative to the target's own scale
        debris = _draw_debris(spec.debris, shape) * np.float32(
            spec.debris_strength / spec.return_strength if has_axis and spec.return_strength > 0 else 1.0)
        scale = spec.return_strength if has_axis else spec.debris_strength
        amp_cart = cv2.GaussianBlur(np.maximum(amp_cart, debris), (0, 0), blur_px)
        drawn = cv2.dilate(hit.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & mask
        amp = _to_polar(amp_cart, grid)
        cover = np.clip(amp * 2.5, 0.0, 1.0)
        dr = (fan.r_max - fan.r_min) / max(n_range - 1, 1)
        shade = spec.shadow_strength * _shadow(cover, spec.shadow_len_px / max(dr, 1e-9))
        intensity = bed * np.clip(1.0 - shade, 0.0, 1.0) * (1.0 - cover) + scale * amp
    if has_axis:
        if spec.kind == "wall":
            wall_mask = drawn
        else:
            target_mask = drawn
            verts = [tuple(map(float, p)) for p in spec.axis_px]
            lens = [math.dist(p, q) for p, q in zip(verts[:-1], verts[1:])]
            k = int(np.argmax(lens))
            segment = (verts[k], verts[k + 1])
            angle = _angle_deg(*segment)

    # range fall-off (partly compensated) and beam pattern
    net_k = spec.range_exponent * (1.0 - spec.tvg_frac)
    rn = np.maximum(r, 1.0) / (0.5 * fan.r_max)
    falloff = rn ** np.float32(-net_k)
    beam = np.clip(1.0 - spec.beam_falloff * (b / fan.half) ** 2, 0.05, None)
    intensity = intensity * falloff * beam

    # speckle: the mean of L correlated exponential intensities |blurred complex Gaussian|^2,
    # i.e. Gamma(L, 1/L) per sample, drawn on a grid coarsened with the resolution
    cs = max(1.0, px_scale)
    nr, nb = max(2, int(round(n_range / cs))), max(2, int(round(n_beams / cs)))
    looks = max(1, int(round(spec.looks)))
    sig = max(spec.speckle_corr_px / cs, 0.3)
    speck = np.zeros((nr, nb), np.float32)
    for _ in range(looks):
        field = rng.standard_normal((2, nr, nb), dtype=np.float32)
        for k in range(2):
            field[k] = cv2.GaussianBlur(field[k], (0, 0), sigmaX=1.5 * sig, sigmaY=sig,
                                        borderType=cv2.BORDER_REFLECT)
        speck += field[0] * field[0] + field[1] * field[1]
    speck *= np.float32(1.0 / max(float(speck.mean()), 1e-12))
    speck = cv2.resize(speck, (n_beams, n_range), interpolation=cv2.INTER_LINEAR)
    intensity = intensity * speck

    cart = polar_to_fan(intensity.astype(np.float32), spec.fov_deg, shape, spec.range_min_frac)
    img = np.clip(cart * np.float32(spec.gain) + 0.5, 1.0, 255.0).astype(np.uint8)
    img[~mask] = 0

    name = next((k for k, v in SONAR_SHAPES.items() if v == shape), f"{cols}x{rows}")
    truth = SonarTruth(has_target=spec.kind in SONAR_KINDS, kind=spec.kind, background=spec.background,
                       resolution=name, fan_mask=mask.copy(), target_mask=target_mask,
                       wall_mask=wall_mask, segment_px=segment, angle_deg=angle)
    return img, truth


# ---------------------------------------------------------------------- sampling


def _fan_point(rng: np.random.Generator, fan: Fan, range_frac: tuple[float, float]) -> tuple[float, float]:
    """A random (row, col) inside the fan, between these fractions of its range span."""
    rr = fan.r_min + (fan.r_max - fan.r_min) * rng.uniform(*range_frac)
    bb = fan.half * rng.uniform(-0.85, 0.85)
    return float(fan.apex_row - rr * math.cos(bb)), float(fan.apex_col + rr * math.sin(bb))


def _random_debris(rng: np.random.Generator, fan: Fan, s: float) -> tuple[tuple[float, ...], ...]:
    """``SonarSpec.debris`` for one frame: in 60 % of frames 1-4 stones or lumps anywhere,
    in 35 % 1-2 short straight fixtures towards the far range (``s``: px scale of the frame)."""
    items: list[tuple[float, ...]] = []
    if rng.random() < 0.6:
        for _ in range(int(rng.integers(1, 5))):
            w = float(rng.uniform(4.0, 12.0) * s)
            items.append((*_fan_point(rng, fan, (0.1, 0.95)), w * float(rng.uniform(1.0, 3.0)), w,
                          float(rng.uniform(0.0, 180.0))))
    if rng.random() < 0.35:
        for _ in range(int(rng.integers(1, 3))):
            angle = float(rng.uniform(-30.0, 30.0)) if rng.random() < 0.5 else float(rng.uniform(0.0, 180.0))
            items.append((*_fan_point(rng, fan, (0.7, 0.97)), float(rng.uniform(0.08, 0.2) * fan.r_max),
                          float(rng.uniform(3.0, 7.0) * s), angle))
    return tuple(items)


def _random_chord(rng: np.random.Generator, fan: Fan, margin: float, frac: tuple[float, float],
                  min_len: float):
    """A random straight segment inside the fan (shrunk by ``margin``), any orientation.

    Its length is ``frac`` of the fan's chord through its centre in its direction.
    Returns ((row, col), (row, col)) or None.
    """
    for _ in range(200):
        rr = fan.r_min + (fan.r_max - fan.r_min) * rng.uniform(0.15, 0.85)
        bb = fan.half * rng.uniform(-0.7, 0.7)
        c = np.array([fan.apex_row - rr * math.cos(bb), fan.apex_col + rr * math.sin(bb)])
        th = rng.uniform(0.0, math.pi)
        d = np.array([math.cos(th), math.sin(th)])
        t = np.linspace(-2.0 * fan.r_max, 2.0 * fan.r_max, 801)
        pts = c[None, :] + t[:, None] * d[None, :]
        ok = _inside_each(fan, pts, margin)
        # the contiguous run containing the centre (t = 0)
        centre = 400
        if not ok[centre]:
            continue
        lo = centre
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        hi = centre
        while hi < len(ok) - 1 and ok[hi + 1]:
            hi += 1
        t0, t1 = t[lo], t[hi]
        chord = t1 - t0
        length = chord * rng.uniform(*frac)
        if length < min_len:
            continue
        start = rng.uniform(t0, t1 - length)
        return tuple(map(float, c + start * d)), tuple(map(float, c + (start + length) * d))
    return None


def random_sonar_spec(rng: np.random.Generator, shape: tuple[int, int], kind: str,
                      background: str) -> SonarSpec:
    """A plausible random frame of one kind and background.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of every draw (and of the spec's render seed).
    shape : (int, int)
        ``(rows, cols)``; lengths are drawn at 320 px wide and scaled by ``cols / 320``.
    kind : str
        One of ``SONAR_KINDS`` or ``SONAR_NEGATIVES``.
    background : str
        One of ``SONAR_BACKGROUNDS``.

    Returns
    -------
    SonarSpec
        Targets lie wholly inside the fan, span 40-90 % of the fan's chord in their
        direction and take any orientation. Ropes and cables bow by at most 1 % of the
        range: their truth is one straight segment (``segment_px``), and a stronger bow
        would take that segment's middle off a thin target, beyond what the scoring
        (``sonar_eval``) tolerates.
    """
    if kind not in SONAR_KINDS + SONAR_NEGATIVES:
        raise ValueError(f"kind must be one of {SONAR_KINDS + SONAR_NEGATIVES}, not {kind!r}")
    if background not in SONAR_BACKGROUNDS:
        raise ValueError(f"background must be one of {SONAR_BACKGROUNDS}, not {background!r}")
    shape = (int(shape[0]), int(shape[1]))
    s = shape[1] / _REF_COLS
    max_fov = 2.0 * math.degrees(math.asin(min(1.0, ((shape[1] - 1) / 2.0) / (shape[0] - 1))))
    fov = float(rng.uniform(min(26.0, max_fov), min(130.0, max_fov)))
    rmin = float(rng.uniform(0.05, 0.15))
    fan = fan_geometry(shape, fov, rmin)
    gain = float(rng.uniform(30.0, 70.0))
    common = dict(
        shape=shape, fov_deg=fov, range_min_frac=rmin, kind=kind, background=background,
        seed=int(rng.integers(0, 2**31 - 1)),
        looks=int(rng.choice([1, 2, 3, 4], p=[0.1, 0.3, 0.3, 0.3])),
        speckle_corr_px=float(rng.uniform(0.5, 1.2) * s),
        range_exponent=float(rng.uniform(0.5, 2.0)),
        tvg_frac=float(rng.uniform(0.4, 1.1)),
        beam_falloff=float(rng.uniform(0.0, 0.5)),
        seabed_variation=float(rng.uniform(0.05, 0.3)),
        texture_scale_px=float(rng.uniform(20.0, 80.0) * s),
        ripple_period_px=float(rng.uniform(10.0, 40.0) * s),
        ripple_dir_deg=float(rng.uniform(0.0, 180.0)),
        ripple_contrast=float(rng.uniform(0.15, 0.45)),
        gain=gain,
        shadow_strength=float(rng.uniform(0.0, 0.9)) if rng.random() < 0.8 else 0.0,
    )
    common.update(debris=_random_debris(rng, fan, s), debris_strength=float(rng.uniform(120.0, 320.0) / gain))
    if kind == "none":
        return SonarSpec(**common, axis_px=(), width_px=0.0, return_strength=0.0)

    def bright() -> float:   # return that puts the target at gray 150-300 at mid range
        return float(rng.uniform(170.0, 320.0) / gain)

    if kind == "wall":
        w = float(rng.uniform(3.0, 10.0) * s)
        if rng.random() < 0.6:   # across the fan, near the far range
            rr = fan.r_max * rng.uniform(0.6, 0.92)
            th = rng.uniform(-0.35, 0.35)
        else:                    # anywhere, any direction
            rr = fan.r_min + (fan.r_max - fan.r_min) * rng.uniform(0.3, 0.9)
            th = rng.uniform(-math.pi / 2, math.pi / 2)
        bb = fan.half * rng.uniform(-0.5, 0.5)
        c = np.array([fan.apex_row - rr * math.cos(bb), fan.apex_col + rr * math.sin(bb)])
        d = np.array([math.sin(th), math.cos(th)])   # th = 0: horizontal wall
        axis = (tuple(map(float, c - 50 * d)), tuple(map(float, c + 50 * d)))
        common.update(shadow_strength=float(rng.uniform(0.6, 0.95)),
                      shadow_len_px=float(rng.uniform(0.2, 1.0) * fan.r_max))
        return SonarSpec(**common, axis_px=axis, width_px=w, return_strength=float(rng.uniform(250, 400) / gain))

    if kind == "chain":
        w = float(rng.uniform(8.0, 20.0) * s)
        extra = dict(wave_amp_px=float(rng.uniform(0.0, 1.5) * w), wave_len_px=float(rng.uniform(4.0, 12.0) * w),
                     bead_period_px=float(rng.uniform(0.8, 1.3) * w), bow_px=0.0)
        bend_p = 0.35
        shadow_len = float(rng.uniform(0.5, 2.5) * w)
    elif kind == "rope":
        w = float(rng.uniform(4.0, 9.0) * s)
        extra = dict(wave_amp_px=float(rng.uniform(0.0, 0.6) * w), wave_len_px=float(rng.uniform(8.0, 20.0) * w),
                     bow_px=float(rng.uniform(-0.01, 0.01)) * fan.r_max)
        bend_p = 0.2
        shadow_len = float(rng.uniform(0.5, 2.5) * w)
    elif kind == "cable":
        w = float(rng.uniform(2.5, 6.0) * s)
        extra = dict(bow_px=float(rng.uniform(-0.01, 0.01)) * fan.r_max if rng.random() < 0.5 else 0.0)
        bend_p = 0.0
        shadow_len = float(rng.uniform(1.0, 4.0) * w)
    else:  # pipe
        w = float(rng.uniform(10.0, 40.0) * s)
        extra = dict(leading_edge=float(rng.uniform(0.0, 1.0)) if rng.random() < 0.7 else 0.0)
        bend_p = 0.0
        shadow_len = float(rng.uniform(1.0, 4.0) * w)
    margin = 0.5 * w + extra.get("wave_amp_px", 0.0) + abs(extra.get("bow_px", 0.0)) + 3.0
    axis = None
    for _ in range(20):
        seg = _random_chord(rng, fan, margin, (0.4, 0.9), min_len=max(6.0 * w, 0.2 * fan.r_max))
        if seg is None:
            margin *= 0.7
            continue
        p0, p1 = np.asarray(seg[0]), np.asarray(seg[1])
        axis = (seg[0], seg[1])
        if rng.random() < bend_p:
            t = rng.uniform(0.35, 0.65)
            pb = p0 + t * (p1 - p0)
            turn = math.radians(rng.uniform(15.0, 40.0) * rng.choice([-1.0, 1.0]))
            rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
            p2 = pb + rot @ (p1 - pb)
            if _inside(fan, np.stack([p0, pb, p2]), margin) and \
                    _inside(fan, pb + np.linspace(0, 1, 20)[:, None] * (p2 - pb)[None, :], margin):
                axis = (seg[0], tuple(map(float, pb)), tuple(map(float, p2)))
        break
    if axis is None:   # tiny fans: a short vertical line in the middle
        mid_r = fan.apex_row - 0.5 * (fan.r_min + fan.r_max)
        half = 0.25 * (fan.r_max - fan.r_min)
        axis = ((mid_r - half, fan.apex_col), (mid_r + half, fan.apex_col))
        extra.update(wave_amp_px=0.0, bow_px=0.0)
    common.update(shadow_len_px=shadow_len)
    return SonarSpec(**common, axis_px=axis, width_px=w, return_strength=bright(),
                     wave_phase=float(rng.uniform(0.0, 2 * math.pi)), **extra)


_CONDITION_KINDS = SONAR_KINDS + SONAR_NEGATIVES
_RES_NAMES = tuple(SONAR_SHAPES)


def _cell(i: int) -> tuple[str, str, str]:
    """Case ``i``'s (resolution, kind, background): every 18 consecutive cases (from a
    multiple of 18) hold each kind 3 times and each background and resolution 6 times;
    every 54 hold each of the 54 combinations once."""
    c = i % 54
    kind = _CONDITION_KINDS[c % 6]
    bg = SONAR_BACKGROUNDS[(c // 6) % 3]
    res = _RES_NAMES[(c // 6 + c // 18) % 3]
    return res, kind, bg


def sonar_seed(i: int, split: str) -> int:
    """The render seed of case ``i`` of a split: even for ``tuning``, odd for ``report``."""
    if split not in _SPLIT_SALT:
        raise ValueError(f"split must be one of {SONAR_SPLITS}, not {split!r}")
    salt = _SPLIT_SALT[split]
    state = int(np.random.SeedSequence([SPEC_STREAM, salt, int(i)]).generate_state(1, np.uint32)[0])
    return 2 * (state >> 1) + salt


def sonar_specs(n: int, split: str) -> list[SonarSpec]:
    """A fixed, condition-balanced set of ``n`` frame specs.

    Case ``i`` cycles through resolution x kind (targets and negatives) x background
    (see ``_cell``: any 18 consecutive cases from a multiple of 18 are balanced on
    each dimension, any 54 hold every combination once), and is drawn by
    :func:`random_sonar_spec` from ``default_rng(seed)`` with
    ``seed = sonar_seed(i, split)``, which is also the spec's render seed. Seeds are
    ``2 * k + salt`` (salt 0 for ``tuning``, 1 for ``report``), so the two splits never
    share a seed. A longer set extends a shorter one.

    Parameters
    ----------
    n : int
        Number of specs (>= 0).
    split : {"tuning", "report"}

    Returns
    -------
    list of SonarSpec
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, not {n!r}")
    out = []
    for i in range(n):
        res, kind, bg = _cell(i)
        seed = sonar_seed(i, split)
        spec = random_sonar_spec(np.random.default_rng(seed), SONAR_SHAPES[res], kind, bg)
        out.append(dataclasses.replace(spec, seed=seed))
    return out
