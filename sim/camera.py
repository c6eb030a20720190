"""The vehicle's down-looking camera: what of the cable it sees, and its frames.

The camera looks straight down from ``altitude_m`` over a flat seabed, so the
footprint is a rectangle of uniform scale (``px_per_m``) centred under the vehicle.
Image up is the vehicle's forward axis, image right its starboard axis (see
``vehicle.py`` for the frames). Image positions follow the project's conventions
(docs: row ``r`` down, column ``c`` across, the frame centre at ``(cols / 2, rows / 2)``).

Frames are made by the project's scene generator (``cabletrack.detector.scene``) plus a
seabed texture fixed to the world:

* the cable, water, light, haze, blur, snow and noise come from ``render_scene`` at
  half resolution (320 columns), scaled up exactly about the frame centre: the
  generator computes its target over the whole frame, which costs ~17 ms at 640x480
  and ~5 ms at 320x240 on this project's 2-core machine;
* the seabed is a periodic texture tile made once per scenario by the same generator
  (its top-down ripples and patches), cropped, rotated and translated to the vehicle's
  pose with one ``cv2.warpAffine``, and multiplied into the frame as the floor's
  reflectance. ``render_scene`` can only translate its textures (``scroll_px``), not
  rotate them with yaw, which is why the seabed is not left to it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from cabletrack.detector.scene import SceneSpec, lattice_seed, render_scene, veil_transmission

from .vehicle import Pose
from .world import CablePath, Scenario, Seabed

DIAMETERS_M: dict[str, float] = {"cable": 0.05, "chain": 0.08, "rope": 0.03}
"""Apparent width of each target kind, m (a chain: the width of a face-on link)."""

_RENDER_COLS = 320            # the scene generator renders at this width, then the frame is scaled up
_MIN_VISIBLE_FRACTION = 0.05  # as the scene generator's truth: a target shows on 5 % of its extent
_TILE_PX = 1024               # seabed tile side: 6.4 m at 160 px/m, more than a 640x480 frame's diagonal
_TILE_OVERLAP_PX = 128        # width of the cross-fade that makes the tile periodic
_TILE_PX_PER_M = 160.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking straight down.

    Attributes
    ----------
    altitude_m : float
        Height above the seabed, m.
    hfov_deg : float
        Horizontal field of view, degrees.
    shape : (rows, cols)
        Frame size, px (square pixels).
    """

    altitude_m: float = 2.0
    hfov_deg: float = 90.0
    shape: tuple[int, int] = (480, 640)

    @property
    def px_per_m(self) -> float:
        """Image scale on the seabed, px per m (160 for the defaults)."""
        return self.shape[1] / (2.0 * self.altitude_m * math.tan(math.radians(self.hfov_deg) / 2))


@dataclass(frozen=True)
class CableView:
    """What of the cable one frame shows, in the project's image conventions, and the
    ground truth in metres.

    The line is the chord of the stretch of cable crossing the footprint (its points
    where it enters and leaves the frame, buried parts included); where several
    stretches cross it, the one with the most visible length.

    Attributes
    ----------
    visible : bool
        Unburied cable shows on at least 5 % of the frame's extent along the line.
    crosses : bool
        The cable's path (buried or not) crosses the footprint; the line fields below
        are None without it.
    angle_deg : float or None
        The chord's angle from vertical in (-90, 90], positive when its lower end lies
        further right.
    cross_track_px : float or None
        Signed distance from the frame centre to the chord along ``n = (cos a, -sin a)``
        in (col, row), px; positive when a near-vertical line lies right of centre.
    steering_x_px : float or None
        Column where the chord crosses row ``rows / 2``; None where it does not inside
        the frame.
    sag_px : float
        Bow of the cable from the chord, px, along +n when positive (a parabola over
        ``extent`` as ``SceneSpec.sag_px`` draws it, fitted to the cable).
    gaps : tuple of (start, end)
        Buried intervals, as fractions of the frame's extent along the line
        (``rows |cos a| + cols |sin a|``), as ``SceneSpec.gaps``.
    extent : (start, end) or None
        Where the chord lies in the frame, in the same fractions.
    width_px : float
        The target's width, px.
    kind : str
        "cable", "chain" or "rope": the kind laid nearest the frame centre.
    lighting : str
        "natural" or "spotlight", at the vehicle's position along the cable.
    turbidity : float
        0..1, at the vehicle's position along the cable.
    s_m : float
        Arc length of the cable point nearest the vehicle, m.
    lateral_offset_m : float
        Distance from the vehicle to that point, m, positive when the cable lies to
        the vehicle's right as it travels along increasing ``s_m`` (to starboard when
        it heads along the cable).
    heading_error_deg : float
        Vehicle heading minus cable heading at ``s_m``, degrees in (-180, 180]:
        positive when the vehicle is turned clockwise from the cable.
    buried : bool
        The cable is buried at ``s_m``.
    px_per_m : float
        Image scale, px per m.
    """

    visible: bool
    crosses: bool
    angle_deg: float | None
    cross_track_px: float | None
    steering_x_px: float | None
    sag_px: float
    gaps: tuple[tuple[float, float], ...]
    extent: tuple[float, float] | None
    width_px: float
    kind: str
    lighting: str
    turbidity: float
    s_m: float
    lateral_offset_m: float
    heading_error_deg: float
    buried: bool
    px_per_m: float

    def to_dict(self) -> dict:
        """The view as a JSON-safe dict (tuples become lists)."""
        def plain(value):
            return [plain(v) for v in value] if isinstance(value, tuple) else value
        return {k: plain(v) for k, v in dataclasses.asdict(self).items()}


# --- geometry ---------------------------------------------------------------------------

def world_to_image(pose: Pose, camera: Camera, points_m: np.ndarray) -> np.ndarray:
    """Image positions of seabed points.

    Parameters
    ----------
    pose : the vehicle's pose.
    camera : Camera
    points_m : (..., 2) float, world ``(x, y)`` m.

    Returns
    -------
    (..., 2) float64, ``(col, row)`` px of the frame.
    """
    rows, cols = camera.shape
    d = np.asarray(points_m, np.float64) - (pose.x_m, pose.y_m)
    sin_h, cos_h = math.sin(pose.heading_rad), math.cos(pose.heading_rad)
    starboard = d[..., 0] * cos_h - d[..., 1] * sin_h
    forward = d[..., 0] * sin_h + d[..., 1] * cos_h
    k = camera.px_per_m
    return np.stack([cols / 2 + k * starboard, rows / 2 - k * forward], axis=-1)


def _clip_segment(p: np.ndarray, q: np.ndarray, width: float, height: float) -> tuple[float, float] | None:
    """Liang-Barsky: the parameters ``0 <= t0 <= t1 <= 1`` of the part of segment
    ``p -> q`` ((col, row) px) inside ``[0, width] x [0, height]``, or None."""
    t0, t1 = 0.0, 1.0
    d = q - p
    for step, low, high in ((d[0], -p[0], width - p[0]), (d[1], -p[1], height - p[1])):
        if step == 0.0:
            if low > 0 or high < 0:
                return None
            continue
        a, b = sorted((low / step, high / step))
        t0, t1 = max(t0, a), min(t1, b)
    return (t0, t1) if t0 <= t1 else None


@dataclass(frozen=True)
class _Crossing:
    """A stretch of the cable inside the frame: arc lengths ``s0_m < s1_m`` where it
    enters and leaves, its vertex indices ``first..last`` inside, and its visible length."""

    s0_m: float
    s1_m: float
    first: int
    last: int
    visible_m: float


def _buried_overlap(scenario: Scenario, s0_m: float, s1_m: float) -> list[tuple[float, float]]:
    """Buried intervals clipped to ``[s0_m, s1_m]`` (arc length, m)."""
    clipped = [(max(b.start_m, s0_m), min(b.end_m, s1_m)) for b in scenario.buried_intervals()]
    return [(a, b) for a, b in clipped if b > a]


def _crossings(scenario: Scenario, image_px: np.ndarray, camera: Camera) -> list[_Crossing]:
    """Every stretch of the path whose vertices (``image_px``, (N, 2) (col, row)) lie in
    the frame, with the exact arc lengths where it crosses the frame's border."""
    rows, cols = camera.shape
    width, height = cols - 1.0, rows - 1.0     # pixel centres, as the scene generator's truth
    inside = ((image_px[:, 0] >= 0) & (image_px[:, 0] <= width)
              & (image_px[:, 1] >= 0) & (image_px[:, 1] <= height))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(np.int8), [0]])))
    s = scenario.path.s_m
    found = []
    for first, end in zip(edges[::2], edges[1::2]):
        last = end - 1
        s0, s1 = s[first], s[last]
        if first > 0:       # a segment from outside to a vertex inside always meets the border
            t0, _ = _clip_segment(image_px[first - 1], image_px[first], width, height)
            s0 = s[first - 1] + t0 * (s[first] - s[first - 1])
        if last < len(s) - 1:
            _, t1 = _clip_segment(image_px[last], image_px[last + 1], width, height)
            s1 = s[last] + t1 * (s[last + 1] - s[last])
        if s1 > s0:
            buried_m = sum(b - a for a, b in _buried_overlap(scenario, s0, s1))
            found.append(_Crossing(float(s0), float(s1), int(first), int(last), float(s1 - s0 - buried_m)))
    return found


@dataclass(frozen=True, eq=False)
class _Chord:
    """A chord in the contract's terms: angle, cross-track offset, and the frame's extent
    along it, with ``u = (sin a, cos a)`` and ``n = (cos a, -sin a)`` in (col, row) and
    the frame centre ``centre`` (px)."""

    angle_deg: float
    cross_track_px: float
    u: np.ndarray
    n: np.ndarray
    centre: np.ndarray
    extent_px: float

    def fraction(self, image_px: np.ndarray) -> np.ndarray:
        """Position of image points ((..., 2) (col, row)) along the chord as a fraction of
        the frame's extent along it (0.5 at the centre's projection)."""
        return (image_px - self.centre) @ self.u / self.extent_px + 0.5


def _chord(p0: np.ndarray, p1: np.ndarray, camera: Camera) -> _Chord:
    """The chord from ``p0`` to ``p1`` ((col, row) px) in the contract's terms."""
    rows, cols = camera.shape
    d = p1 - p0
    if d[1] < 0 or (d[1] == 0 and d[0] < 0):   # the convention's direction points down (right if level)
        d = -d
    a = math.atan2(d[0], d[1])                  # in (-pi/2, pi/2] for such a direction
    u = np.array([math.sin(a), math.cos(a)])
    n = np.array([math.cos(a), -math.sin(a)])
    centre = np.array([cols / 2, rows / 2])
    extent = rows * abs(u[1]) + cols * abs(u[0])
    return _Chord(math.degrees(a), float((p0 - centre) @ n), u, n, centre, extent)


def _interval(chord: _Chord, ends_px: np.ndarray) -> tuple[float, float]:
    """Two image points ((2, 2) (col, row) px) as an ordered interval of fractions along
    the chord, clipped to 0..1."""
    lo, hi = sorted(np.clip(chord.fraction(ends_px), 0.0, 1.0))
    return float(lo), float(hi)


def _gap_fractions(scenario: Scenario, pose: Pose, camera: Camera, chord: _Chord,
                   crossing: _Crossing) -> tuple[tuple[float, float], ...]:
    """The buried intervals of ``crossing`` as fractions along ``chord`` (``SceneSpec.gaps``)."""
    gaps = []
    for a, b in _buried_overlap(scenario, crossing.s0_m, crossing.s1_m):
        lo, hi = _interval(chord, world_to_image(pose, camera, scenario.path.point_at(np.array([a, b]))))
        if hi > lo:
            gaps.append((lo, hi))
    return tuple(gaps)


def _steering_x(chord: _Chord, camera: Camera) -> float | None:
    """Column where the chord crosses the middle row, None outside the frame or when level."""
    rows, cols = camera.shape
    if abs(chord.n[0]) < 1e-9:
        return None
    middle = cols / 2 + chord.cross_track_px / chord.n[0]
    return float(middle) if 0 <= middle <= cols - 1 else None


def _fit_sag(deviation_px: np.ndarray, along: np.ndarray) -> float:
    """Least-squares height of the bow ``sag * 4 u (1 - u)`` through deviations from the
    chord (px) at positions ``along`` (0..1 between its ends)."""
    bow = 4 * along * (1 - along)
    weight = float(bow @ bow)
    return float(deviation_px @ bow / weight) if weight > 1e-9 else 0.0


def _wrap_deg(angle_deg: float) -> float:
    """An angle wrapped to (-180, 180] degrees."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    return (wrapped + 360.0 if wrapped <= 0 else wrapped) - 180.0


def cable_view(scenario: Scenario, pose: Pose, camera: Camera) -> CableView:
    """The visible part of the cable from ``pose``, and the ground truth.

    Parameters
    ----------
    scenario : Scenario
    pose : the vehicle's pose.
    camera : Camera

    Returns
    -------
    CableView
    """
    path: CablePath = scenario.path
    s_m, right_m = path.closest((pose.x_m, pose.y_m))
    truth = dict(
        lighting=scenario.lighting_at(s_m), turbidity=scenario.turbidity_at(s_m), s_m=s_m,
        lateral_offset_m=-right_m,   # the vehicle right of the cable puts the cable to its left
        heading_error_deg=_wrap_deg(math.degrees(pose.heading_rad - path.heading_at(s_m))),
        buried=bool(scenario.buried_at(s_m)), px_per_m=camera.px_per_m)
    image_px = world_to_image(pose, camera, path.points_m)
    crossings = _crossings(scenario, image_px, camera)
    if not crossings:
        kind = scenario.kind_at(s_m)
        return CableView(visible=False, crosses=False, angle_deg=None, cross_track_px=None,
                         steering_x_px=None, sag_px=0.0, gaps=(), extent=None,
                         width_px=DIAMETERS_M[kind] * camera.px_per_m, kind=kind, **truth)
    best = max(crossings, key=lambda c: (c.visible_m, c.s1_m - c.s0_m))
    ends = world_to_image(pose, camera, path.point_at(np.array([best.s0_m, best.s1_m])))
    chord = _chord(ends[0], ends[1], camera)
    e0, e1 = _interval(chord, ends)
    gaps = _gap_fractions(scenario, pose, camera, chord, best)
    inner = image_px[best.first:best.last + 1]
    sag = _fit_sag((inner - ends[0]) @ chord.n, (chord.fraction(inner) - e0) / max(e1 - e0, 1e-12))
    nearest = best.first + int(np.argmin(np.sum((inner - chord.centre) ** 2, axis=1)))
    kind = scenario.kind_at(float(path.s_m[nearest]))
    visible_fraction = (e1 - e0) - sum(b - a for a, b in gaps)
    return CableView(
        visible=bool(visible_fraction >= _MIN_VISIBLE_FRACTION), crosses=True, angle_deg=chord.angle_deg,
        cross_track_px=chord.cross_track_px, steering_x_px=_steering_x(chord, camera), sag_px=sag,
        gaps=gaps, extent=(e0, e1), width_px=DIAMETERS_M[kind] * camera.px_per_m, kind=kind, **truth)


# --- rendering ----------------------------------------------------------------------------

def _render_scale(camera: Camera) -> tuple[float, tuple[int, int]]:
    """How much smaller the scene generator renders (a factor >= 1), and its shape."""
    rows, cols = camera.shape
    factor = max(1.0, cols / _RENDER_COLS)
    return factor, (max(16, round(rows / factor)), max(16, round(cols / factor)))


def _water(turbidity: float, shape: tuple[int, int]) -> dict:
    """SceneSpec water settings for a turbidity level 0..1 in a frame of ``shape`` (px)."""
    level = min(1.0, max(0.0, turbidity))
    area = shape[0] * shape[1] / (480 * 640)
    return dict(backscatter=0.65 * level, blur_px=2.5 * level * shape[1] / 640,
                marine_snow=round(300 * level * area))


def _scene_spec(scenario: Scenario, view: CableView, camera: Camera, frame_index: int,
                time_s: float) -> SceneSpec:
    """The scene generator's spec of the frame, at its reduced render size.

    Lengths shrink by the render factor about the frame centre; the extent and gap
    fractions are re-expressed for the smaller frame's extent along the line.
    """
    factor, shape = _render_scale(camera)
    water = _water(view.turbidity, camera.shape)
    common = dict(shape=shape, lighting=view.lighting, backscatter=water["backscatter"],
                  blur_px=water["blur_px"] / factor, marine_snow=water["marine_snow"],
                  noise_sigma=2.5,   # scaling up averages the noise down to about 2 gray levels
                  time_s=time_s, layout_seed=scenario.layout_seed,
                  seed=lattice_seed(scenario.layout_seed, frame_index, 1))
    if not view.visible:
        return SceneSpec(target="none", **common)
    a = math.radians(view.angle_deg)
    rows, cols = camera.shape
    full_extent = rows * abs(math.cos(a)) + cols * abs(math.sin(a))
    small_extent = shape[0] * abs(math.cos(a)) + shape[1] * abs(math.sin(a))

    def refit(interval: tuple[float, float]) -> tuple[float, float]:
        lo, hi = ((f - 0.5) * full_extent / factor / small_extent + 0.5 for f in interval)
        return max(0.0, lo), min(1.0, hi)

    extent = refit(view.extent)
    gaps = tuple(g for g in map(refit, view.gaps) if g[1] > g[0])
    # the chain's links, the rope's strands and the cable's fouling stay on the cable: the
    # generator shifts them along u by scroll_px, so it is the arc length nearest the
    # vehicle, signed by whether u (down the image) runs with increasing arc length or against it
    with_s = math.cos(a - math.radians(view.heading_error_deg)) < 0
    shift_px = (1.0 if with_s else -1.0) * view.s_m * view.px_per_m / factor
    return SceneSpec(
        target=view.kind, angle_deg=view.angle_deg, cross_track_px=view.cross_track_px / factor,
        width_px=view.width_px / factor, sag_px=view.sag_px / factor, gaps=gaps, extent=extent,
        scroll_px=(shift_px * math.cos(a), shift_px * math.sin(a)), **common)


def _scale_up(small: np.ndarray, camera: Camera) -> np.ndarray:
    """The generator's frame scaled up to ``camera.shape`` about the frame centre (uint8)."""
    factor, (rows_s, cols_s) = _render_scale(camera)
    rows, cols = camera.shape
    to_small = np.array([[1 / factor, 0, cols_s / 2 - cols / (2 * factor)],
                         [0, 1 / factor, rows_s / 2 - rows / (2 * factor)]])
    return cv2.warpAffine(small, to_small, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _periodic(field: np.ndarray, n: int, overlap: int, axis: int) -> np.ndarray:
    """``n`` samples of a zero-mean field along ``axis`` made periodic: the first
    ``overlap`` cross-fade into the samples after ``n``, with the variance kept."""
    f = np.moveaxis(field, axis, 0)
    w = ((np.arange(overlap) + 0.5) / overlap).astype(np.float32)[:, None]
    out = f[:n].copy()
    out[:overlap] = (w * f[:overlap] + (1 - w) * f[n:n + overlap]) / np.sqrt(w * w + (1 - w) ** 2)
    return np.moveaxis(out, 0, axis)


@functools.lru_cache(maxsize=4)
def seabed_tile(seabed: Seabed, layout_seed: int) -> np.ndarray:
    """The seabed's reflectance as a periodic tile, fixed to the world.

    Rendered once by the scene generator (a top-down floor of ripples and patches in
    plain natural light), centred, and cross-faded at its borders so that it tiles
    without seams (a seam would be a straight line, i.e. a false cable).

    Parameters
    ----------
    seabed : Seabed
    layout_seed : seeds the texture.

    Returns
    -------
    uint8 (``_TILE_PX``, ``_TILE_PX``), read-only: 128 is the mean reflectance. Tile
    column ``x_m * 160``, row ``-y_m * 160`` (north up), wrapping.
    """
    side = _TILE_PX + _TILE_OVERLAP_PX
    crest_deg = -((seabed.ripple_angle_deg + 90.0) % 180.0 - 90.0)   # compass to (-90, 90] in the image
    spec = SceneSpec(shape=(side, side), target="none", brightness=128.0, noise_sigma=0.0,
                     ripples=seabed.ripples, ripple_period_px=seabed.ripple_period_m * _TILE_PX_PER_M,
                     ripple_angle_deg=crest_deg, patches=seabed.patches,
                     patch_size_px=seabed.patch_size_m * _TILE_PX_PER_M, layout_seed=layout_seed)
    gray = render_scene(spec)[0].astype(np.float32)
    # the generator's daylight brightens towards a frame's top; seen from above the floor has none
    texture = gray - gray.mean(axis=1, keepdims=True)
    texture = _periodic(_periodic(texture, _TILE_PX, _TILE_OVERLAP_PX, 0), _TILE_PX, _TILE_OVERLAP_PX, 1)
    tile = np.clip(np.rint(128.0 + texture), 0, 255).astype(np.uint8)
    tile.flags.writeable = False
    return tile


def _tile_margin_px(camera: Camera) -> int:
    """Half the frame's diagonal in tile px, rounded up with room for the interpolation."""
    rows, cols = camera.shape
    return math.ceil(0.5 * math.hypot(rows, cols) * _TILE_PX_PER_M / camera.px_per_m) + 2


@functools.lru_cache(maxsize=4)
def _padded_tile(seabed: Seabed, layout_seed: int, margin_px: int) -> np.ndarray:
    """:func:`seabed_tile` with ``margin_px`` of its own wrap-around on every side, so that
    a frame centred anywhere on the tile samples inside the array: OpenCV's per-pixel
    border handling (BORDER_WRAP) makes a warp 4-6 times slower."""
    return np.pad(seabed_tile(seabed, layout_seed), margin_px, mode="wrap")


def _frame_to_tile(pose: Pose, camera: Camera) -> np.ndarray:
    """The 2x3 affine map from frame (col, row) px to padded tile (col, row) px: the
    frame centre lands on the tile's central ``_TILE_PX`` square (positions modulo the
    tile, as OpenCV's warp holds coordinates in 16 bits)."""
    rows, cols = camera.shape
    k = _TILE_PX_PER_M / camera.px_per_m
    sin_h, cos_h = math.sin(pose.heading_rad), math.cos(pose.heading_rad)
    margin = _tile_margin_px(camera)
    centre_c = (_TILE_PX_PER_M * pose.x_m) % _TILE_PX + margin
    centre_r = (-_TILE_PX_PER_M * pose.y_m) % _TILE_PX + margin
    tx = centre_c - k * (cols / 2 * cos_h - rows / 2 * sin_h)
    ty = centre_r - k * (cols / 2 * sin_h + rows / 2 * cos_h)
    return np.array([[k * cos_h, -k * sin_h, tx], [k * sin_h, k * cos_h, ty]])


def _seabed_reflectance(scenario: Scenario, pose: Pose, camera: Camera, water: dict) -> np.ndarray:
    """The seabed under the camera as uint8 (rows, cols) reflectance, 128 = 1: the tile
    seen from ``pose``, washed out by the veil and blurred as the scene is."""
    rows, cols = camera.shape
    tile = _padded_tile(scenario.seabed, scenario.layout_seed, _tile_margin_px(camera))
    seen = cv2.warpAffine(tile, _frame_to_tile(pose, camera), (cols, rows),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    if water["blur_px"] >= 0.5:
        seen = cv2.GaussianBlur(seen, (0, 0), water["blur_px"])
    keep = veil_transmission(water["backscatter"])
    return cv2.convertScaleAbs(seen, alpha=keep, beta=128.0 * (1.0 - keep))


def render(scenario: Scenario, pose: Pose, camera: Camera, frame_index: int,
           time_s: float) -> tuple[np.ndarray, CableView]:
    """One camera frame from ``pose``, and what it shows.

    Parameters
    ----------
    scenario : Scenario
    pose : the vehicle's pose.
    camera : Camera
    frame_index : int
        Seeds the frame's sensor noise (with the scenario's layout seed).
    time_s : float
        Scene time, s: marine snow drifts with it.

    Returns
    -------
    gray : uint8 (rows, cols) of ``camera.shape``.
    view : CableView
        The cable's line and the ground truth of the frame.
    """
    view = cable_view(scenario, pose, camera)
    small, _ = render_scene(_scene_spec(scenario, view, camera, frame_index, time_s))
    frame = _scale_up(small, camera)
    # light on the floor times its reflectance: the texture follows the lamp's cone and the haze
    seabed = _seabed_reflectance(scenario, pose, camera, _water(view.turbidity, camera.shape))
    return cv2.multiply(frame, seabed, scale=1 / 128), view
