"""The simulated world: a cable laid on a flat seabed, and the scenarios built on it.

Coordinates are world metres, ``x`` east and ``y`` north. Headings (of the cable and
of the vehicle, see ``vehicle.py``) are compass headings: radians clockwise from north,
so a heading ``h`` points along ``(sin h, cos h)`` and its right-hand side (starboard
when travelling that way) is ``(cos h, -sin h)``.

A cable path is a polyline sampled every few centimetres from straight runs and
circular arcs, parametrised by its arc length ``s_m`` from the start. Everything else
about the cable is given per stretch of arc length: what is laid there (cable, chain,
rope), where it is buried (invisible), the lighting and the water's turbidity.

Seeds
-----
``scenario(name, seed)`` varies the layout with ``seed``: texture seeds, curve radii,
lengths and offsets. Seeds 0-9 (``TUNING_SEEDS``) are for tuning a controller or the
detector; seeds 100-109 (``REPORT_SEEDS``) are kept for reporting, so that reported
figures are not measured on the layouts they were tuned on.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .vehicle import Pose

TUNING_SEEDS: range = range(0, 10)
REPORT_SEEDS: range = range(100, 110)

KINDS: tuple[str, ...] = ("cable", "chain", "rope")
LIGHTINGS: tuple[str, ...] = ("natural", "spotlight")

_SAMPLE_STEP_M = 0.05   # polyline spacing: at a 4 m radius the chord strays 0.08 mm from the arc


# --- the path -------------------------------------------------------------------------

@dataclass(frozen=True)
class Straight:
    """A straight run of the path, ``length_m`` long."""

    length_m: float


@dataclass(frozen=True)
class Arc:
    """A circular arc of the path.

    Attributes
    ----------
    radius_m : float
        Radius, m (> 0).
    turn_deg : float
        How far the heading turns, degrees: positive clockwise seen from above (a turn
        to starboard), negative anticlockwise.
    """

    radius_m: float
    turn_deg: float


@dataclass(frozen=True, eq=False)
class CablePath:
    """A cable's centreline as a densely sampled polyline with arc-length parametrisation.

    Attributes
    ----------
    points_m : (N, 2) float64
        Vertices ``(x, y)``, m.
    s_m : (N,) float64
        Arc length at each vertex, m, from 0 (increasing).
    headings_rad : (N,) float64
        Exact compass heading of the path at each vertex (unwrapped, so it
        interpolates across north).
    """

    points_m: np.ndarray
    s_m: np.ndarray
    headings_rad: np.ndarray

    @property
    def length_m(self) -> float:
        """Total arc length, m."""
        return float(self.s_m[-1])

    def point_at(self, s_m: float | np.ndarray) -> np.ndarray:
        """Point(s) on the path at arc length ``s_m`` (clipped to the path).

        Parameters
        ----------
        s_m : float or (K,) array, m.

        Returns
        -------
        (2,) or (K, 2) float64, ``(x, y)`` m.
        """
        s = np.clip(s_m, 0.0, self.length_m)
        x = np.interp(s, self.s_m, self.points_m[:, 0])
        y = np.interp(s, self.s_m, self.points_m[:, 1])
        return np.stack([x, y], axis=-1)

    def heading_at(self, s_m: float | np.ndarray) -> float | np.ndarray:
        """Compass heading of the path at arc length ``s_m`` (clipped), radians, unwrapped."""
        heading = np.interp(np.clip(s_m, 0.0, self.length_m), self.s_m, self.headings_rad)
        return float(heading) if np.ndim(heading) == 0 else heading

    def closest(self, point_m: tuple[float, float] | np.ndarray) -> tuple[float, float]:
        """The path's point nearest to ``point_m``.

        Parameters
        ----------
        point_m : (x, y), m.

        Returns
        -------
        s_m : float
            Arc length of the nearest point, m.
        lateral_m : float
            Signed distance from the path to ``point_m``, m: positive when the point
            lies to the right of the path's direction of increasing ``s_m``.
        """
        p = np.asarray(point_m, np.float64)
        a, b = self.points_m[:-1], self.points_m[1:]
        ab = b - a
        seg_len2 = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / seg_len2, 0.0, 1.0)
        foot = a + t[:, None] * ab
        i = int(np.argmin(np.einsum("ij,ij->i", p - foot, p - foot)))
        s = float(self.s_m[i] + t[i] * (self.s_m[i + 1] - self.s_m[i]))
        direction = ab[i] / math.sqrt(seg_len2[i])
        right = np.array([direction[1], -direction[0]])
        return s, float((p - foot[i]) @ right)


def build_path(pieces: tuple[Straight | Arc, ...], start_m: tuple[float, float] = (0.0, 0.0),
               start_heading_rad: float = 0.0) -> CablePath:
    """A :class:`CablePath` from straight runs and arcs laid end to end.

    Parameters
    ----------
    pieces : the runs and arcs, in order.
    start_m : (x, y) of the start, m.
    start_heading_rad : compass heading at the start, radians.

    Returns
    -------
    CablePath
        Sampled at most ``_SAMPLE_STEP_M`` apart, each piece's ends included.
    """
    points = [np.array(start_m, np.float64)]
    s = [0.0]
    headings = [start_heading_rad]
    for piece in pieces:
        x0, y0 = points[-1]
        h0, s0 = headings[-1], s[-1]
        length = piece.length_m if isinstance(piece, Straight) else (
            piece.radius_m * math.radians(abs(piece.turn_deg)))
        n = max(1, math.ceil(length / _SAMPLE_STEP_M))
        u = np.linspace(0.0, length, n + 1)[1:]
        if isinstance(piece, Straight):
            h = np.full_like(u, h0)
            xy = np.stack([x0 + u * math.sin(h0), y0 + u * math.cos(h0)], axis=1)
        else:
            curvature = math.copysign(1.0 / piece.radius_m, piece.turn_deg)
            h = h0 + curvature * u
            # d(x, y)/ds = (sin h, cos h) integrated along a constant curvature
            xy = np.stack([x0 + (math.cos(h0) - np.cos(h)) / curvature,
                           y0 + (np.sin(h) - math.sin(h0)) / curvature], axis=1)
        points.extend(xy)
        s.extend(s0 + u)
        headings.extend(h)
    return CablePath(np.array(points), np.array(s), np.array(headings))


# --- stretches along the path -----------------------------------------------------------

@dataclass(frozen=True)
class Stretch:
    """A stretch of the path, ``start_m <= s < end_m`` (arc length, m), and what holds there.

    ``value`` is a target kind (``KINDS``), a lighting (``LIGHTINGS``) or a turbidity
    level (0..1), depending on the list it is in; a buried stretch has none.
    """

    start_m: float
    end_m: float
    value: str | float = ""


@dataclass(frozen=True)
class CameraFreeze:
    """The camera stops delivering frames for ``duration_s`` once the vehicle's nearest cable
    point reaches arc length ``at_m`` (a camera or its link hanging; the vehicle moves on)."""

    at_m: float
    duration_s: float


def _value_at(stretches: tuple[Stretch, ...], s_m: float, default: str | float) -> str | float:
    """The value of the last stretch containing ``s_m``, or ``default``."""
    value = default
    for stretch in stretches:
        if stretch.start_m <= s_m < stretch.end_m:
            value = stretch.value
    return value


@dataclass(frozen=True)
class Seabed:
    """The seabed's look, as amplitudes of the scene generator's top-down floor.

    Attributes
    ----------
    ripples : float
        Gray-level amplitude of sand ripples (at a water level of 128).
    ripple_period_m : float
        Ripple crest spacing, m.
    ripple_angle_deg : float
        Crest direction, degrees clockwise from north.
    patches : float
        Gray-level amplitude of low-frequency patches.
    patch_size_m : float
        Typical patch size, m.
    """

    ripples: float = 5.0
    ripple_period_m: float = 0.25
    ripple_angle_deg: float = 30.0
    patches: float = 8.0
    patch_size_m: float = 1.2


@dataclass(frozen=True, eq=False)
class Scenario:
    """One simulated run: the cable, what lies along it, and where the vehicle starts.

    Attributes
    ----------
    name, description : str
    seed : int
        The layout seed it was built with (see the module docstring).
    path : CablePath
    kinds : stretches where the target is not a "cable" (values "chain" or "rope").
    buried : stretches where the cable is buried, hence invisible (short gaps).
    lost : the stretch buried long enough for the vehicle to lose the cable, or None;
        it is buried too (``buried_at`` includes it).
    lighting : stretches lit by the vehicle's spotlight in dark water ("spotlight");
        natural light elsewhere.
    turbidity : stretches of turbid water (values 0..1); ``base_turbidity`` elsewhere.
    base_turbidity : float, 0..1.
    start : Pose
        The vehicle's start pose (may be offset from the cable).
    start_s_m : float
        Arc length of the cable point the start is taken from, m.
    cruise_length_m : float
        Length of cable to follow from ``start_s_m``, m.
    seabed : Seabed
    layout_seed : int
        Seeds the scene generator's layout (textures, snow) for the whole run.
    camera_freezes : when the camera delivers no frames (in order of ``at_m``).
    """

    name: str
    description: str
    seed: int
    path: CablePath
    start: Pose
    start_s_m: float
    cruise_length_m: float
    layout_seed: int
    kinds: tuple[Stretch, ...] = ()
    buried: tuple[Stretch, ...] = ()
    lost: Stretch | None = None
    lighting: tuple[Stretch, ...] = ()
    turbidity: tuple[Stretch, ...] = ()
    base_turbidity: float = 0.1
    seabed: Seabed = field(default_factory=Seabed)
    camera_freezes: tuple[CameraFreeze, ...] = ()

    def kind_at(self, s_m: float) -> str:
        """The target kind at arc length ``s_m`` ("cable", "chain" or "rope")."""
        return str(_value_at(self.kinds, s_m, "cable"))

    def lighting_at(self, s_m: float) -> str:
        """The lighting at arc length ``s_m`` ("natural" or "spotlight")."""
        return str(_value_at(self.lighting, s_m, "natural"))

    def turbidity_at(self, s_m: float) -> float:
        """The turbidity level at arc length ``s_m``, 0..1."""
        return float(_value_at(self.turbidity, s_m, self.base_turbidity))

    def buried_intervals(self) -> tuple[Stretch, ...]:
        """Every buried stretch, the lost one included, in order of ``start_m``."""
        every = self.buried + ((self.lost,) if self.lost is not None else ())
        return tuple(sorted(every, key=lambda b: b.start_m))

    def buried_at(self, s_m: float | np.ndarray) -> bool | np.ndarray:
        """Whether the cable is buried at arc length(s) ``s_m``: bool, or a bool array of its shape."""
        s = np.asarray(s_m, np.float64)
        mask = np.zeros(s.shape, bool)
        for b in self.buried_intervals():
            mask |= (s >= b.start_m) & (s < b.end_m)
        return bool(mask) if mask.ndim == 0 else mask

    def polyline(self, step_m: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
        """The cable sampled every ``step_m`` for a map.

        Returns
        -------
        points_m : (N, 2) float64 array of (x, y), m (east, north)
        buried : (N,) bool array, the cable buried at each point
        """
        s = np.arange(0.0, self.path.length_m, step_m)
        return np.asarray(self.path.point_at(s), np.float64), np.asarray(self.buried_at(s), bool)


# --- the scenarios ------------------------------------------------------------------------

_START_S_M = 1.0
_END_MARGIN_M = 2.0


def _rng(name: str, seed: int) -> np.random.Generator:
    """The layout generator of scenario ``name`` with ``seed`` (stable across runs and platforms)."""
    return np.random.default_rng([zlib.crc32(name.encode()), seed])


def _start_pose(path: CablePath, rng: np.random.Generator, lateral_m: float, heading_error_deg: float) -> Pose:
    """A start ``lateral_m`` to one side of the cable at ``_START_S_M``, turned by
    ``heading_error_deg`` towards it or away (side and sign drawn from ``rng``)."""
    side, turn = rng.choice([-1.0, 1.0], size=2)
    q = path.point_at(_START_S_M)
    h = path.heading_at(_START_S_M)
    right = np.array([math.cos(h), -math.sin(h)])
    x, y = q + side * lateral_m * right
    return Pose(float(x), float(y), float(h + turn * math.radians(heading_error_deg)))


def _assemble(name: str, description: str, seed: int, rng: np.random.Generator,
              pieces: tuple[Straight | Arc, ...], backdrop: Seabed | None = None, **zones) -> Scenario:
    """A scenario on the path of ``pieces`` (random start bearing) with the usual start
    (0.3 m off the cable, 10 deg of heading error), a random seabed unless ``backdrop`` is
    given, and ``zones`` (Scenario fields)."""
    path = build_path(pieces, start_heading_rad=rng.uniform(0, 2 * math.pi))
    seabed = Seabed(ripples=rng.uniform(3.0, 7.0), ripple_period_m=rng.uniform(0.18, 0.35),
                    ripple_angle_deg=rng.uniform(0, 180), patches=rng.uniform(5.0, 10.0),
                    patch_size_m=rng.uniform(0.8, 1.8))
    seabed = backdrop or seabed  # drawn anyway: the rest of the layout stays the seed's
    return Scenario(
        name=name, description=description, seed=seed, path=path,
        start=_start_pose(path, rng, 0.3, 10.0), start_s_m=_START_S_M,
        cruise_length_m=path.length_m - _START_S_M - _END_MARGIN_M,
        layout_seed=int(rng.integers(0, 2 ** 31)), seabed=seabed, **zones)


def _vary(rng: np.random.Generator, value: float, spread: float) -> float:
    """``value`` scaled by a random factor in ``1 +- spread``."""
    return value * rng.uniform(1.0 - spread, 1.0 + spread)


# One builder per scenario: each lays it out for a seed, its description says what it exercises.

def _straight(seed: int) -> Scenario:
    rng = _rng("straight", seed)
    return _assemble("straight", "A straight cable, 50 m, clear water, natural light.", seed, rng,
                     (Straight(_vary(rng, 50.0, 0.1)),))


def _curves(seed: int) -> Scenario:
    rng = _rng("curves", seed)
    sign = rng.choice([-1.0, 1.0])
    pieces = (Straight(_vary(rng, 7.0, 0.2)), Arc(_vary(rng, 12.0, 0.15), sign * 60.0),
              Straight(_vary(rng, 5.0, 0.2)), Arc(_vary(rng, 6.0, 0.15), -sign * 90.0),
              Straight(_vary(rng, 5.0, 0.2)), Arc(4.0 + rng.uniform(0.0, 1.0), sign * 90.0),
              Straight(_vary(rng, 6.0, 0.2)), Arc(_vary(rng, 8.0, 0.15), -sign * 45.0),
              Straight(_vary(rng, 8.0, 0.2)))
    return _assemble("curves", "Bends of radius 12, 6, 4-5 and 8 m between straight runs.", seed, rng, pieces)


def _gaps(seed: int) -> Scenario:
    rng = _rng("gaps", seed)
    pieces = (Straight(_vary(rng, 20.0, 0.1)), Arc(_vary(rng, 15.0, 0.2), rng.choice([-20.0, 20.0])),
              Straight(_vary(rng, 25.0, 0.1)))
    starts = np.arange(6.0, 44.0, 6.0) + rng.uniform(-1.5, 1.5, 7)
    buried = tuple(Stretch(float(a), float(a + rng.uniform(0.3, 1.0))) for a in starts)
    return _assemble("gaps", "Short buried stretches (0.3-1 m) every 6 m or so, a gentle bend.",
                     seed, rng, pieces, buried=buried)


def _lighting(seed: int) -> Scenario:
    rng = _rng("lighting", seed)
    pieces = (Straight(_vary(rng, 25.0, 0.1)), Arc(_vary(rng, 10.0, 0.2), rng.choice([-30.0, 30.0])),
              Straight(_vary(rng, 20.0, 0.1)))
    cuts = np.array([10.0, 20.0, 30.0, 42.0]) + rng.uniform(-2.0, 2.0, 4)
    lighting = (Stretch(float(cuts[0]), float(cuts[1]), "spotlight"),
                Stretch(float(cuts[2]), float(cuts[3]), "spotlight"))
    return _assemble("lighting", "Natural light and the vehicle's spotlight in dark water, switching "
                     "back and forth.", seed, rng, pieces, lighting=lighting)


def _lost_and_found(seed: int) -> Scenario:
    rng = _rng("lost_and_found", seed)
    before = _vary(rng, 20.0, 0.1)
    bend = Arc(_vary(rng, 15.0, 0.2), rng.choice([-1.0, 1.0]) * rng.uniform(8.0, 14.0))
    bend_m = bend.radius_m * math.radians(abs(bend.turn_deg))
    pieces = (Straight(before), bend, Straight(_vary(rng, 25.0, 0.1)))
    length = rng.uniform(3.0, 4.0)
    start = before + bend_m / 2 - length / 2          # the bend lies inside the buried stretch
    return _assemble("lost_and_found", "A 3-4 m buried stretch with a slight bend inside it: the "
                     "vehicle loses the cable and must find it again.", seed, rng, pieces,
                     lost=Stretch(start, start + length))


def _turbid(seed: int) -> Scenario:
    rng = _rng("turbid", seed)
    pieces = (Straight(_vary(rng, 18.0, 0.1)), Arc(_vary(rng, 10.0, 0.2), rng.choice([-40.0, 40.0])),
              Straight(_vary(rng, 25.0, 0.1)))
    turbidity = (Stretch(8.0, 18.0, 0.4), Stretch(18.0, 30.0, 0.7), Stretch(30.0, 38.0, 0.95),
                 Stretch(38.0, 1e9, 0.5))
    return _assemble("turbid", "Turbidity rising from clear to thick (haze, blur, marine snow), then "
                     "easing.", seed, rng, pieces, turbidity=turbidity)


def _chain_rope(seed: int) -> Scenario:
    rng = _rng("chain_rope", seed)
    pieces = (Straight(_vary(rng, 20.0, 0.1)), Arc(_vary(rng, 12.0, 0.2), rng.choice([-30.0, 30.0])),
              Straight(_vary(rng, 30.0, 0.1)))
    cuts = np.array([12.0, 26.0, 28.0, 42.0]) + rng.uniform(-1.0, 1.0, 4)
    kinds = (Stretch(float(cuts[0]), float(cuts[1]), "chain"), Stretch(float(cuts[2]), float(cuts[3]), "rope"))
    return _assemble("chain_rope", "A cable joined to a chain section, then a rope section.",
                     seed, rng, pieces, kinds=kinds)


def _camera_freeze(seed: int) -> Scenario:
    rng = _rng("camera_freeze", seed)
    before = _vary(rng, 14.0, 0.1)
    pieces = (Straight(before), Arc(_vary(rng, 10.0, 0.2), rng.choice([-40.0, 40.0])),
              Straight(_vary(rng, 20.0, 0.1)))
    # The first freeze comes early (a short test run reaches it), the long one as the bend
    # starts: a vehicle that ran on with its last command would leave the cable there.
    freezes = (CameraFreeze(_START_S_M + _vary(rng, 2.5, 0.1), 2.0),
               CameraFreeze(_START_S_M + before - 0.5, _vary(rng, 5.0, 0.2)))
    return _assemble("camera_freeze", "The camera hangs for 2 s early on and for about 5 s as a bend "
                     "starts: the commands must go neutral within the stale limit, and the vehicle "
                     "find the cable again once frames come back.", seed, rng, pieces, camera_freezes=freezes)


def _mooring_line(seed: int) -> Scenario:
    # A forward camera 2 m from a vertical mooring line sees what the down-looking camera sees
    # of a cable on the seabed, with open water behind it: the vehicle heaves along the line
    # where it surges along a cable, and sways and yaws the same. The line is a chain that
    # sways gently (long bends), lit by the spotlight in its lower half, in slightly turbid water.
    rng = _rng("mooring_line", seed)
    sign = rng.choice([-1.0, 1.0])
    pieces = (Straight(_vary(rng, 12.0, 0.1)), Arc(_vary(rng, 40.0, 0.2), sign * 12.0),
              Straight(_vary(rng, 10.0, 0.1)), Arc(_vary(rng, 40.0, 0.2), -sign * 12.0),
              Straight(_vary(rng, 12.0, 0.1)))
    water = Seabed(ripples=0.0, ripple_period_m=1.0, ripple_angle_deg=0.0, patches=_vary(rng, 3.0, 0.3),
                   patch_size_m=_vary(rng, 3.0, 0.2))
    return _assemble("mooring_line", "A forward camera along a vertical mooring chain that sways gently, "
                     "open water behind it, the spotlight in its lower half.", seed, rng, pieces, backdrop=water,
                     kinds=(Stretch(0.0, 1e9, "chain"),), lighting=(Stretch(30.0, 1e9, "spotlight"),),
                     base_turbidity=0.3)


SCENARIOS: Mapping[str, Callable[[int], Scenario]] = MappingProxyType({
    "straight": _straight,
    "curves": _curves,
    "gaps": _gaps,
    "lighting": _lighting,
    "lost_and_found": _lost_and_found,
    "turbid": _turbid,
    "chain_rope": _chain_rope,
    "camera_freeze": _camera_freeze,
    "mooring_line": _mooring_line,
})
"""Scenario builders by name: each takes a seed and returns a :class:`Scenario`."""


def scenario(name: str, seed: int = 0) -> Scenario:
    """The scenario ``name`` laid out with ``seed`` (see the module docstring for seeds).

    Raises
    ------
    KeyError
        For an unknown name (the message lists the known ones).
    """
    if name not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name](seed)
