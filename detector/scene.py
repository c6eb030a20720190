"""Rendering of one synthetic underwater gray frame with exact ground truth.

A scene is fully described by a :class:`SceneSpec` (plain data); :func:`render_scene`
turns it into a gray frame and a :class:`SceneTruth`, deterministically. The frame is
composed like underwater footage is formed:

1. the water background (natural light from above, or dark water in a spotlight cone),
   with an optional seafloor and wide dark patches (rocks, shadows);
2. the target (cable, chain or rope): darker than the water in natural light, brighter
   where the spotlight reaches it;
3. fish swimming in front of it;
4. the backscatter veil (haze), forward-scatter blur, marine snow, vignetting,
   sensor noise and optional JPEG artefacts.

Geometry follows the project conventions: row ``r`` counts down, column ``c`` across,
the target's straight line is ``c = slope * r + intercept_px`` with
``angle_deg = degrees(atan(slope))`` (positive: lower end further right) and
``steering_x_px = slope * rows / 2 + intercept_px``.

Choosing scenes is elsewhere: random ones in ``sampling.py``, scripted videos in
``scenarios.py``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

SEARCH_RANGE_DEG = 25.0
"""The paper's search range: targets with ``|angle_deg| <= 25`` are in range."""

TARGETS: tuple[str, ...] = ("cable", "chain", "rope", "pipe", "none")
LIGHTINGS: tuple[str, ...] = ("natural", "spotlight")
CONDITIONS: tuple[str, ...] = (
    "clean", "gradient", "vignette", "spotlight", "turbid", "snow", "distractors", "seafloor",
    "gaps", "sag", "chain", "rope", "jpeg", "tilt_in", "tilt_out", "negative",
)

_OPTICS_SIGMA_PX = 0.6        # blur of a perfect lens + sensor, always applied
_VEIL_LOSS = 0.75             # transmission through the veil is 1 - _VEIL_LOSS * backscatter
_SPOT_AMBIENT = 0.06          # light level far outside the spotlight cone, fraction of the cone centre
_EDGE_PX = 1.0                # width of the anti-aliased edge of a drawn target, px
_ROW_FADE_PX = 2.5            # softness of the target's ends and of occlusion edges, px
_MIN_VISIBLE_FRACTION = 0.05  # least fraction of rows a target must show to count as present
_COARSE = 8                   # spacing of the grid that smooth fields are computed on, px
_COARSE_ORIGIN = 4.5          # the coarse grid's first sample lies at -4.5 px (covers the border)
_M64 = (1 << 64) - 1


@dataclass(frozen=True)
class SceneSpec:
    """Every knob of one synthetic frame, as plain data (JSON-safe via ``dataclasses.asdict``).

    Lengths are in pixels of the frame, gray levels on the 0..255 scale, row fractions
    in 0..1 of ``shape[0]``. Lists are accepted wherever tuples are (a JSON round trip).

    Attributes
    ----------
    shape : (rows, cols) of the frame.
    target : "cable" | "chain" | "rope" | "none".
    lighting : "natural" (target darker than the scattered daylight of the water) or
        "spotlight" (dark water, target brighter where the cone of light reaches it).
    angle_deg, steering_x_px : the target's straight line, see the module docstring;
        ``angle_deg`` in (-90, 90]. ``steering_x_px`` places the line unless
        ``cross_track_px`` does (a horizontal line needs ``cross_track_px``).
    cross_track_px : signed distance from the frame centre ``(cols / 2, rows / 2)`` to the
        line along ``n = (cos a, -sin a)`` in (col, row), px; None: use ``steering_x_px``.
    width_px : apparent target width across its axis where the line meets the middle
        row (for a horizontal line: anywhere), px (a chain: the width of a face-on link;
        a pipe: its diameter).
    taper : perspective narrowing of a target receding from the camera: the width at
        the line's point on row ``r`` is ``width_px * (1 + taper * (r - rows / 2) / rows)``
        (at least 0.15 of it), so a positive taper narrows the target towards the top.
    contrast : gray-level difference between the target and its local background after
        the veil, before blur and noise. In spotlight it holds at full light; the target
        fades with the light towards ``contrast * 0.06`` far outside the cone.
    sag_px : largest bow of a slight catenary sag from the chord between the ends of
        ``extent``, px, perpendicular to the line, towards +n (+c when near vertical)
        when positive. The truth line is the chord.
    gaps : intervals where the target is hidden (occluded, out of light), as fractions
        of the frame's extent along the line (its projection on the line's direction,
        ``rows |cos a| + cols |sin a|`` long; row fractions for a vertical line).
    extent : the span where the target exists (a cable ending mid-frame), in the same
        fractions.
    pipe_shading : a pipe's lit half: 0 a flat tone, 1 its lit side as far beyond the
        background as its shadowed side is short of it (natural light; in spotlight
        the shadowed side sinks towards the dark water instead).
    pipe_lit_side : +1 or -1, the side of the pipe (along +n or -n) that is lit.
    pipe_growth : 0..1, fraction of a pipe's surface under marine growth (pale,
        textured patches that roughen its outline and hide the specular stripe).
    pipe_specular : gray-level height of the specular stripe along the lit side.
    gradient : background brightness change across the whole frame, gray levels, rising
        in the direction ``gradient_angle_deg`` (0: to the right, 90: downwards).
    vignette : 0..1, darkening of the corners (the corner keeps ``1 - vignette``).
    backscatter : 0..1, haze veil: compresses the scene towards a bright haze (a glow
        around the cone in spotlight), washing out background structure and distractors.
    blur_px : forward-scatter gaussian blur sigma, px (on top of a 0.6 px lens blur).
    marine_snow : number of small specks (1-3 px, mostly bright, some dark).
    noise_sigma : gaussian sensor noise, gray levels (plus row-correlated noise of a
        third of it).
    noise_grain_px : the noise's grain: sigma of the blur that correlates it, px (0:
        independent pixels); its standard deviation stays ``noise_sigma``.
    jpeg_quality : 1..100 for JPEG artefacts, None for none.
    dark_patches : number of wide dark blobs (rocks, shadows), 60-200 px wide at 640 cols.
    seafloor : draw a textured seafloor (sand ripples, low-frequency texture) from row
        fraction ``seafloor_top`` down; a top near 0 is a top-down view of the floor.
    ripples : gray-level amplitude of a field of sand ripples over the whole frame
        (a top-down view): periodic, sinuous, asymmetric bands; 0 for none.
    ripple_period_px, ripple_angle_deg : their crest spacing, px, and the crests' angle
        from vertical (the target's convention, so equal angles are parallel).
    patches : gray-level amplitude of a patchy, low-frequency seafloor over the whole
        frame (sand, gravel, weed in soft-edged patches); 0 for none.
    patch_size_px : the patches' typical size, px.
    fish : number of small elongated blobs (20-60 px long at 640 cols), any orientation.
    seed : seeds the per-frame randomness (sensor noise) and, unless ``layout_seed`` is
        set, the layout too.
    condition : the condition the spec was drawn for (a ``CONDITIONS`` entry), or None.
    brightness : mean water gray level before the veil. Natural: at the middle row
        (the top is brighter). Spotlight: the lit water at the cone centre; the dark
        water outside is ``clip(0.28 * brightness, 15, 40)``.
    spot_center : (row, col) fractions of the frame where the spotlight cone is centred.
    spot_size : horizontal semi-axis of the cone as a fraction of cols (rows: 0.8 of it).
    seafloor_top : row fraction where the seafloor starts.
    scroll_px : (rows, cols) shift of the world under the camera (vehicle motion): moves
        the water texture, seafloor, dark patches and the chain links / rope strands
        along the target.
    time_s : scene time, s: fish swim and marine snow drifts with it.
    layout_seed : seeds the layout (patches, fish, snow, textures); None uses ``seed``.
        A video keeps it fixed while ``seed`` changes per frame.
    line_distractor_x_px : steering column (at the middle row) of a second, straight,
        near-vertical line that is not the target (another rope, the edge of a fish
        school), px; None for none. It is not in the truth.
    line_distractor_angle_deg, line_distractor_width_px : its angle from vertical,
        degrees, and width, px.
    line_distractor_contrast : its gray-level change after the veil: negative darker
        than the water, positive brighter (a pale rope).
    line_distractor_extent : row-fraction span where it shows.
    """

    shape: tuple[int, int] = (480, 640)
    target: str = "cable"
    lighting: str = "natural"
    angle_deg: float = 0.0
    steering_x_px: float = 320.0
    cross_track_px: float | None = None
    width_px: float = 8.0
    taper: float = 0.0
    contrast: float = 50.0
    sag_px: float = 0.0
    gaps: tuple[tuple[float, float], ...] = ()
    extent: tuple[float, float] = (0.0, 1.0)
    pipe_shading: float = 0.5
    pipe_lit_side: int = 1
    pipe_growth: float = 0.0
    pipe_specular: float = 0.0
    gradient: float = 0.0
    gradient_angle_deg: float = 0.0
    vignette: float = 0.0
    backscatter: float = 0.0
    blur_px: float = 0.0
    marine_snow: int = 0
    noise_sigma: float = 2.0
    noise_grain_px: float = 0.0
    jpeg_quality: int | None = None
    dark_patches: int = 0
    seafloor: bool = False
    ripples: float = 0.0
    ripple_period_px: float = 30.0
    ripple_angle_deg: float = 90.0
    patches: float = 0.0
    patch_size_px: float = 150.0
    fish: int = 0
    seed: int = 0
    condition: str | None = None
    brightness: float = 130.0
    spot_center: tuple[float, float] = (0.45, 0.5)
    spot_size: float = 0.32
    seafloor_top: float = 0.55
    scroll_px: tuple[float, float] = (0.0, 0.0)
    time_s: float = 0.0
    layout_seed: int | None = None
    line_distractor_x_px: float | None = None
    line_distractor_angle_deg: float = 0.0
    line_distractor_width_px: float = 12.0
    line_distractor_contrast: float = -40.0
    line_distractor_extent: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        """Normalise sequences to tuples and reject out-of-range values (ValueError)."""
        set_ = functools.partial(object.__setattr__, self)
        set_("shape", tuple(int(v) for v in self.shape))
        set_("gaps", tuple((float(a), float(b)) for a, b in self.gaps))
        set_("extent", tuple(float(v) for v in self.extent))
        set_("spot_center", tuple(float(v) for v in self.spot_center))
        set_("scroll_px", tuple(float(v) for v in self.scroll_px))
        set_("line_distractor_extent", tuple(float(v) for v in self.line_distractor_extent))
        problems = []
        if len(self.shape) != 2 or min(self.shape) < 16:
            problems.append("shape: must be (rows, cols), both >= 16")
        if self.target not in TARGETS:
            problems.append(f"target: must be one of {TARGETS}")
        if self.lighting not in LIGHTINGS:
            problems.append(f"lighting: must be one of {LIGHTINGS}")
        if self.condition is not None and self.condition not in CONDITIONS:
            problems.append(f"condition: must be None or one of {CONDITIONS}")
        if not -90.0 < self.angle_deg <= 90.0:
            problems.append("angle_deg: must lie in (-90, 90]")
        elif self.cross_track_px is None and abs(self.angle_deg) > 89.0:
            problems.append("angle_deg: beyond +-89 the line needs cross_track_px, not steering_x_px")
        if self.cross_track_px is not None and not math.isfinite(self.cross_track_px):
            problems.append("cross_track_px: must be None or finite")
        if not (-1.5 < self.taper < 1.5 and 0 <= self.pipe_shading <= 1 and 0 <= self.pipe_growth <= 1
                and self.pipe_lit_side in (-1, 1) and self.pipe_specular >= 0):
            problems.append("taper: must lie in (-1.5, 1.5); pipe_shading, pipe_growth in [0, 1]; "
                            "pipe_lit_side -1 or 1; pipe_specular >= 0")
        if not (self.ripples >= 0 and self.ripple_period_px >= 2 and self.patches >= 0
                and self.patch_size_px >= 4 and self.noise_grain_px >= 0):
            problems.append("ripples, patches, noise_grain_px: must be >= 0; ripple_period_px >= 2, "
                            "patch_size_px >= 4")
        if not (abs(self.line_distractor_angle_deg) < 89.0 and self.line_distractor_width_px > 0):
            problems.append("line_distractor_angle_deg: must lie in (-89, 89); "
                            "line_distractor_width_px: must be > 0")
        if len(self.line_distractor_extent) != 2 \
                or not 0 <= self.line_distractor_extent[0] < self.line_distractor_extent[1] <= 1:
            problems.append("line_distractor_extent: must be (start, end) with 0 <= start < end <= 1")
        if not self.width_px > 0 or self.contrast < 0 or self.noise_sigma < 0 or self.blur_px < 0:
            problems.append("width_px must be > 0; contrast, noise_sigma, blur_px >= 0")
        if not (0 <= self.vignette <= 1 and 0 <= self.backscatter <= 1):
            problems.append("vignette, backscatter: must lie in [0, 1]")
        if len(self.extent) != 2 or not 0 <= self.extent[0] < self.extent[1] <= 1:
            problems.append("extent: must be (start, end) with 0 <= start < end <= 1")
        if any(not 0 <= a < b <= 1 for a, b in self.gaps):
            problems.append("gaps: each must be (start, end) with 0 <= start < end <= 1")
        if min(self.marine_snow, self.dark_patches, self.fish) < 0:
            problems.append("marine_snow, dark_patches, fish: must be >= 0")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            problems.append("jpeg_quality: must be None or in [1, 100]")
        if self.seed < 0 or (self.layout_seed is not None and self.layout_seed < 0):
            problems.append("seed, layout_seed: must be >= 0")
        if not (self.spot_size > 0 and 0 <= self.seafloor_top < 1 and self.brightness > 0):
            problems.append("spot_size, brightness: must be > 0; seafloor_top in [0, 1)")
        if problems:
            raise ValueError("\n".join(problems))


@dataclass(frozen=True)
class SceneTruth:
    """Ground truth of one rendered frame.

    Attributes
    ----------
    has_target : a target is visible on at least 5 % of the rows.
    in_range : ``has_target`` and ``|angle_deg| <= 25`` (the paper's search range).
    target, lighting : copied from the spec.
    polarity : "dark" (natural) or "bright" (spotlight); None without a target.
    angle_deg, slope, intercept_px, steering_x_px : the straight line, degrees / px per
        row / px / px; None without a target.
    width_px : apparent width across the axis at the middle row, px; None without a target.
    angle_deg : in (-90, 90], from vertical, positive when the lower end lies further right.
    slope, intercept_px : the line ``c = slope * r + intercept_px``; None when it is horizontal.
    steering_x_px : the column where the line crosses row ``rows / 2``; None when it
        does not cross inside the frame (or without a target).
    ends_px : ((r0, c0), (r1, c1)), the ends of the visible segment of the line, px, in
        the order of ``u = (sin a, cos a)`` (top first when near vertical).
    conditions : tags of what the frame shows: the lighting, the condition drawn for,
        then every effect present (e.g. "gradient", "turbid"); "negative" without a target.
    cross_track_px : signed distance from the frame centre ``(cols / 2, rows / 2)`` to the
        line along ``n = (cos a, -sin a)`` in (col, row), px (positive: a near-vertical
        line right of centre); None without a target, and in sidecars older than it.
    """

    has_target: bool
    in_range: bool
    target: str
    lighting: str
    polarity: str | None
    angle_deg: float | None
    slope: float | None
    intercept_px: float | None
    steering_x_px: float | None
    width_px: float | None
    ends_px: tuple[tuple[float, float], tuple[float, float]] | None
    conditions: tuple[str, ...]
    cross_track_px: float | None = None

    def to_dict(self) -> dict:
        """The truth as a JSON-safe dict (tuples become lists)."""
        def plain(value):
            return [plain(v) for v in value] if isinstance(value, tuple) else value
        return {k: plain(v) for k, v in dataclasses.asdict(self).items()}


# --- small numeric helpers ------------------------------------------------------------

@functools.lru_cache(maxsize=8)
def _coarse_grids(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Read-only float32 (row, col) pixel coordinates of the coarse grid that smooth
    fields are computed on: every ``_COARSE`` px from ``-_COARSE_ORIGIN``, covering the frame."""
    n_r = math.ceil(shape[0] / _COARSE) + 2
    n_c = math.ceil(shape[1] / _COARSE) + 2
    rr, cc = np.mgrid[0:n_r, 0:n_c].astype(np.float32) * _COARSE - _COARSE_ORIGIN
    rr.flags.writeable = False
    cc.flags.writeable = False
    return rr, cc


def _upsample(coarse: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A smooth field from the coarse grid to full resolution (float32, ``shape``), bilinear."""
    to_coarse = np.array([[1 / _COARSE, 0, _COARSE_ORIGIN / _COARSE],
                          [0, 1 / _COARSE, _COARSE_ORIGIN / _COARSE]])
    return cv2.warpAffine(np.asarray(coarse, np.float32), to_coarse, (shape[1], shape[0]),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def _stream(seed: int, salt: int) -> np.random.Generator:
    """An independent random generator for one component (``salt``) of a scene."""
    return np.random.default_rng([seed, salt])


def _lattice(seed: int, i0: int, j0: int, n_i: int, n_j: int) -> np.ndarray:
    """Hash-based uniform values in [0, 1) on integer lattice points.

    Returns a float64 array (n_i, n_j) for points ``(i0 + i, j0 + j)``; the value of a
    point depends only on ``seed`` and its coordinates, so windows anywhere agree.
    """
    i = (np.arange(n_i, dtype=np.int64) + i0).astype(np.uint64)[:, None]
    j = (np.arange(n_j, dtype=np.int64) + j0).astype(np.uint64)[None, :]
    z = (i * np.uint64(0xD1B54A32D192ED03) + j * np.uint64(0xABC98388FB8FAC03)
         + np.uint64((seed * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) & _M64))
    z ^= z >> np.uint64(30)
    z *= np.uint64(0xBF58476D1CE4E5B9)
    z ^= z >> np.uint64(27)
    z *= np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    return (z >> np.uint64(11)).astype(np.float64) * 2.0 ** -53


def lattice_seed(seed: int, i: int, j: int) -> int:
    """A seed hashed from ``(seed, i, j)``, for a generator that must not share numpy's streams.

    Parameters
    ----------
    seed, i, j : int
        ``seed`` picks the hash, ``(i, j)`` the lattice point in it.

    Returns
    -------
    int
        In ``[0, 2**31)``; the same for the same arguments on every platform.
    """
    return int(_lattice(seed, i, j, 1, 1)[0, 0] * 2 ** 31)


def _value_noise(seed: int, origin: tuple[float, float], shape: tuple[int, int], cell: float) -> np.ndarray:
    """Smooth noise of about unit standard deviation on an endless plane.

    Parameters
    ----------
    seed : which plane.
    origin : (row, col) world position of the window's top-left sample, in samples.
    shape : (rows, cols) of the window, samples.
    cell : feature size (lattice spacing), samples.

    Returns
    -------
    float32 array of ``shape``, roughly zero-mean: the lattice is interpolated
    bicubically to 4 points per cell, then bilinearly to the samples (cells under 6
    samples, i.e. grain: bilinearly only).
    """
    rows, cols = shape
    i0, j0 = math.floor(origin[0] / cell) - 2, math.floor(origin[1] / cell) - 2
    n_i, n_j = math.ceil(rows / cell) + 6, math.ceil(cols / cell) + 6
    lattice = (_lattice(seed, i0, j0, n_i, n_j).astype(np.float32) - 0.5) * 4.2
    f = 4 if cell >= 6 else 1
    fine = cv2.resize(lattice, (f * n_j, f * n_i), interpolation=cv2.INTER_CUBIC)
    # fine point u holds lattice coordinate (u + 0.5) / f - 0.5, i.e. u = f * lattice + (f - 1) / 2
    to_fine = np.array([[f / cell, 0, f * (origin[1] / cell - j0) + (f - 1) / 2],
                        [0, f / cell, f * (origin[0] / cell - i0) + (f - 1) / 2]])
    return cv2.warpAffine(fine, to_fine, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _coarse_noise(spec: SceneSpec, salt: int, cell_px: float) -> np.ndarray:
    """:func:`_value_noise` of feature size ``cell_px`` on the coarse grid, fixed to the
    world (it moves with ``scroll_px``); float32 of the coarse grid's shape."""
    shape = _coarse_grids(spec.shape)[0].shape
    origin = tuple((s - _COARSE_ORIGIN) / _COARSE for s in spec.scroll_px)
    return _value_noise(_layout_seed(spec) * 16 + salt, origin, shape, cell_px / _COARSE)


def _noise_1d(seed: int, start: float, n: int, cell: float) -> np.ndarray:
    """Smooth 1-D noise in [-1, 1]: float64 (n,) samples at ``start + arange(n)``, feature size ``cell``."""
    x = (start + np.arange(n)) / cell
    k0 = math.floor(x[0])
    knots = _lattice(seed, k0, 0, math.floor(x[-1]) - k0 + 2, 1)[:, 0] * 2 - 1
    i = np.floor(x).astype(np.int64) - k0
    f = x - np.floor(x)
    f = f * f * (3 - 2 * f)
    return knots[i] * (1 - f) + knots[i + 1] * f


def _layout_seed(spec: SceneSpec) -> int:
    """The seed of the scene layout."""
    return spec.seed if spec.layout_seed is None else spec.layout_seed


def veil_transmission(backscatter: float) -> float:
    """Fraction of the scene's own light that passes a backscatter veil of ``backscatter`` (0..1)."""
    return 1.0 - _VEIL_LOSS * backscatter


def _dark_water(spec: SceneSpec) -> float:
    """Gray level of unlit water in spotlight scenes."""
    return float(np.clip(0.28 * spec.brightness, 15.0, 40.0))


# --- lighting, water and background -------------------------------------------------------

def _spot_rho2(spec: SceneSpec, r: np.ndarray, c: np.ndarray, grow: float, lift: float) -> np.ndarray:
    """Squared elliptical radius from the spotlight axis, 1 at the cone's nominal edge.

    ``grow`` scales both semi-axes; ``lift`` moves the centre up by that fraction of the
    cone's row semi-axis. ``r`` and ``c`` (px) broadcast; the result has their shape.
    """
    rows, cols = spec.shape
    a_c = spec.spot_size * cols
    a_r = 0.8 * a_c
    centre_r = spec.spot_center[0] * rows - lift * a_r
    return ((c - spec.spot_center[1] * cols) / (a_c * grow)) ** 2 + ((r - centre_r) / (a_r * grow)) ** 2


def _spot_light(spec: SceneSpec, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Spotlight illumination at (r, c) px: 1 on the cone axis, a flat-topped fall-off to
    ``_SPOT_AMBIENT`` far outside. Shape and float type of the broadcast inputs."""
    rho2 = _spot_rho2(spec, r, c, 1.0, 0.0)
    return _SPOT_AMBIENT + (1 - _SPOT_AMBIENT) * np.exp(-0.5 * rho2 * (1 + rho2))


def _spot_glow(spec: SceneSpec, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Backscatter glow of the lamp's beam in the water at (r, c) px, 0..1: broader than
    the cone and lifted towards the lamp above the camera."""
    return np.exp(-_spot_rho2(spec, r, c, 1.8, 0.5))


def _illumination(spec: SceneSpec) -> np.ndarray | float:
    """Light falling on scene objects: 1.0 in natural light; in spotlight the cone
    (float32 ``spec.shape``, see :func:`_spot_light`)."""
    if spec.lighting == "natural":
        return 1.0
    rr, cc = _coarse_grids(spec.shape)
    return _upsample(_spot_light(spec, rr, cc), spec.shape)


def _corner_radius2(shape: tuple[int, int]) -> np.ndarray:
    """Squared distance from the frame centre on the coarse grid (float32), 1 at the corners."""
    rr, cc = _coarse_grids(shape)
    half_r, half_c = (shape[0] - 1) / 2, (shape[1] - 1) / 2
    return (((rr - half_r) / half_r) ** 2 + ((cc - half_c) / half_c) ** 2) / 2


def _background(spec: SceneSpec) -> np.ndarray:
    """Open-water gray levels on the coarse grid (float32), before the veil.

    Natural: ``brightness`` at the middle row, 10 % brighter towards the top, the
    ``gradient`` and a faint low-frequency texture. Spotlight: dark water, the lit cone
    (with the texture), the beam's glow and the ``gradient``.
    """
    rows, cols = spec.shape
    rr, cc = _coarse_grids(spec.shape)
    k = cols / 640                                # sizes are those of a 640-column view
    texture = 4.0 * _coarse_noise(spec, 1, 110 * k) + 1.5 * _coarse_noise(spec, 2, 36 * k)
    phi = math.radians(spec.gradient_angle_deg)
    half_extent = abs(math.cos(phi)) * cols / 2 + abs(math.sin(phi)) * rows / 2
    gradient = (spec.gradient / 2) * ((cc - cols / 2) * math.cos(phi) + (rr - rows / 2) * math.sin(phi)) / half_extent
    if spec.lighting == "natural":
        return spec.brightness + (0.1 * spec.brightness) * (0.5 - rr / rows) + gradient + texture
    dark = _dark_water(spec)
    lit = spec.brightness - dark
    return dark + gradient + (lit + texture) * _spot_light(spec, rr, cc) + (0.25 * lit) * _spot_glow(spec, rr, cc)


def _seafloor(spec: SceneSpec) -> np.ndarray:
    """The seafloor's gray-level offset from open water (float32, ``spec.shape``).

    Sand ripples and low-frequency texture below a slightly wavy horizon at
    ``seafloor_top``, with perspective (ripples shrink towards the horizon) that fades
    to a top-down view as ``seafloor_top`` goes to 0, and haze near the horizon.
    """
    rows, cols = spec.shape
    rng = _stream(_layout_seed(spec), 3)
    rr, cc = _coarse_grids(spec.shape)
    top = spec.seafloor_top * rows
    weight = 1.0
    if top > 0:                                    # a soft, slightly wavy horizon
        horizon = top + 0.02 * rows * _noise_1d(_layout_seed(spec) * 16 + 3, spec.scroll_px[1] / _COARSE,
                                                cc.shape[1], 0.3 * cols / _COARSE)
        weight = np.clip((rr - horizon[None, :]) / (0.05 * rows), 0.0, 1.0)
    near = 0.35 + 0.65 * np.clip((rr - top) / (rows - top), 0.0, 1.0)   # haze near the horizon
    # in natural light the floor is a little darker or brighter than the water; a lamp lights it up
    level = rng.uniform(-0.22, 0.08) if spec.lighting == "natural" else rng.uniform(0.15, 0.5)
    level *= spec.brightness
    k = cols / 640                                # sizes are those of a 640-column view
    smooth = _upsample(weight * (level + near * 9.0 * _coarse_noise(spec, 6, 70 * k)), spec.shape)
    ripple_amp = _upsample(weight * near * np.maximum(5.0 + 6.0 * _coarse_noise(spec, 5, 120 * k), 0.0),
                           spec.shape)
    warp = _upsample(4.0 * _coarse_noise(spec, 4, 90 * k), spec.shape)    # sinuous, forking crests
    # ground coordinates: perspective compresses rows and cols towards the horizon
    depth = np.clip((np.arange(rows, dtype=np.float32) - top) / (rows - top), 0.0, 1.0)
    scale = 1.0 - 0.65 * min(1.0, spec.seafloor_top / 0.3) * (1.0 - depth)
    ground_r = np.cumsum(1.0 / scale) + np.float32(spec.scroll_px[0])
    wavelength = rng.uniform(22.0, 45.0) * cols / 640
    # seen obliquely, crests across the view dominate; from above, any direction
    tilt = min(1.0, spec.seafloor_top / 0.15)
    direction = math.pi / 2 + rng.uniform(-1.0, 1.0) * (math.pi / 2 - tilt * (math.pi / 2 - 0.5))
    k = np.float32(2 * math.pi / wavelength)
    across = np.arange(cols, dtype=np.float32) - np.float32(cols / 2 - spec.scroll_px[1])
    phase = np.multiply.outer(k * math.cos(direction) / scale, across)
    phase += (k * math.sin(direction) * ground_r)[:, None]
    phase += warp
    ripples = np.sin(phase) + 0.3 * np.sin(2 * phase)          # steeper on one side, like sand ripples
    return smooth + ripple_amp * ripples + _upsample(weight * near, spec.shape) * _sand_grain(spec)


def _sand_grain(spec: SceneSpec) -> np.ndarray:
    """Fine sand texture (float32, ``spec.shape``), gray levels: grains of 12 and 2.5 px
    at 640 columns, fixed to the world."""
    k = spec.shape[1] / 640
    return (3.0 * _value_noise(_layout_seed(spec) * 16 + 7, spec.scroll_px, spec.shape, 12 * k)
            + 3.0 * _value_noise(_layout_seed(spec) * 16 + 10, spec.scroll_px, spec.shape, 2.5 * k))


def _textured_floor(spec: SceneSpec) -> np.ndarray:
    """Gray-level offsets (float32, ``spec.shape``) of a seafloor seen from above over
    the whole frame: a field of sand ripples (``ripples``) and soft-edged, low-frequency
    patches (``patches``), with sand grain on either.

    Ripples: crests at ``ripple_angle_deg`` every ``ripple_period_px``, steeper on one
    side, sinuous (the phase wanders by about a third of a period over a few periods)
    and of uneven height, so that crests fade, fork and restart. Patches: smooth noise
    of feature size ``patch_size_px`` pushed towards two levels (sand and gravel or
    weed), edges a tenth of a patch wide.
    """
    rows, cols = spec.shape
    k = cols / 640
    out = _sand_grain(spec)
    if spec.ripples:
        a = math.radians(spec.ripple_angle_deg)
        dc = np.arange(cols, dtype=np.float32) - np.float32(cols / 2 - spec.scroll_px[1])
        dr = np.arange(rows, dtype=np.float32) - np.float32(rows / 2 - spec.scroll_px[0])
        across = dc[None, :] * np.float32(math.cos(a)) - dr[:, None] * np.float32(math.sin(a))
        period = spec.ripple_period_px
        warp = _upsample(2.2 * _coarse_noise(spec, 13, 2.5 * period), spec.shape)
        phase = across * np.float32(2 * math.pi / period) + warp
        height = _upsample(np.clip(0.75 + 0.45 * _coarse_noise(spec, 14, 4.0 * period), 0.1, 1.3), spec.shape)
        out += spec.ripples * height * (np.sin(phase) + 0.3 * np.sin(2 * phase)) / 1.2
    if spec.patches:
        field = _upsample(_coarse_noise(spec, 15, spec.patch_size_px)
                          + 0.35 * _coarse_noise(spec, 16, 0.3 * spec.patch_size_px), spec.shape)
        out += spec.patches * np.tanh(2.5 * field) + 2.0 * _value_noise(
            _layout_seed(spec) * 16 + 17, spec.scroll_px, spec.shape, 6 * k) * (field > 0)
    return out


def _dark_patches(spec: SceneSpec) -> np.ndarray:
    """Negative gray-level offsets (float32, ``spec.shape``) of wide soft dark blobs.

    Irregular rock / shadow outlines 60-200 px wide (at 640 cols), drawn at quarter
    resolution, blurred and scaled up; they move with ``scroll_px``.
    """
    rows, cols = spec.shape
    rng = _stream(_layout_seed(spec), 4)
    small = np.zeros((math.ceil(rows / 4), math.ceil(cols / 4)), np.float32)
    scale = cols / 640
    for _ in range(spec.dark_patches):
        width = rng.uniform(60.0, 200.0) * scale
        x0 = rng.uniform(0, cols) - spec.scroll_px[1]
        y0 = rng.uniform(0, rows) - spec.scroll_px[0]
        theta = np.sort(rng.uniform(0, 2 * np.pi, 14))
        radius = (width / 2) * rng.uniform(0.7, 1.15, theta.size)
        squash = rng.uniform(0.45, 1.0)
        tilt = rng.uniform(0, np.pi)
        x, y = radius * np.cos(theta), radius * np.sin(theta) * squash
        pts = np.stack([x0 + x * math.cos(tilt) - y * math.sin(tilt),
                        y0 + x * math.sin(tilt) + y * math.cos(tilt)], axis=1)
        cv2.fillPoly(small, [np.round(pts * 4).astype(np.int32)], rng.uniform(20.0, 55.0),
                     lineType=cv2.LINE_8, shift=4)   # 4 fractional bits: quarter resolution
    small = cv2.GaussianBlur(small, (0, 0), 3.0 * scale)
    return -cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)


# --- the target -------------------------------------------------------------------------

_MIN_TAPER_FACTOR = 0.15      # the far end of a tapering target keeps at least this much width


@dataclass(frozen=True)
class _Line:
    """A straight line of the frame in the contract's terms.

    ``u = (sin a, cos a)`` and ``n = (cos a, -sin a)`` in (col, row) are its direction
    (downwards for a near-vertical line, rightwards at 90 deg) and normal; every point
    is ``C + cross_track_px * n + s * u`` with ``C = (cols / 2, rows / 2)`` and ``s``
    its position along the line, px. ``extent_px`` is the length of the frame's
    projection on ``u``, the unit of the spec's ``extent`` and ``gaps`` fractions.
    """

    cos_a: float
    sin_a: float
    cross_track_px: float
    extent_px: float


def _line(spec: SceneSpec) -> _Line:
    """The target's straight line (the truth line)."""
    rows, cols = spec.shape
    a = math.radians(spec.angle_deg)
    cos_a, sin_a = math.cos(a), math.sin(a)
    cross = (spec.cross_track_px if spec.cross_track_px is not None
             else (spec.steering_x_px - cols / 2) * cos_a)
    return _Line(cos_a, sin_a, float(cross), rows * abs(cos_a) + cols * abs(sin_a))


def _along_fraction(line: _Line, s: np.ndarray) -> np.ndarray:
    """Position ``s`` along the line (px) as a fraction of the frame's extent along it, 0..1."""
    return s / line.extent_px + 0.5


def _visibility(spec: SceneSpec, line: _Line, t: np.ndarray) -> np.ndarray:
    """How much of the target shows at along-fractions ``t``, 0..1 (float32, shape of
    ``t``): the extent minus the gaps, with soft edges except at the frame borders."""
    fade = _ROW_FADE_PX / line.extent_px

    def inside(a: float, b: float) -> np.ndarray:
        lo = np.clip((t - a) / fade + 0.5, 0, 1) if a > 0 else 1.0
        hi = np.clip((b - t) / fade + 0.5, 0, 1) if b < 1 else 1.0
        return lo * hi * np.ones_like(t)

    vis = inside(*spec.extent)
    for gap in spec.gaps:
        vis = vis * (1 - inside(*gap))
    return np.asarray(vis, np.float32)


def _bow(spec: SceneSpec, line: _Line, s: np.ndarray) -> np.ndarray:
    """The sag's perpendicular bow (px, along +n) at positions ``s`` along the line."""
    start, end = spec.extent
    u = np.clip((_along_fraction(line, s) - start) / (end - start), 0.0, 1.0)
    return spec.sag_px * 4 * u * (1 - u)


def _width_factor(spec: SceneSpec, line: _Line, s: np.ndarray) -> np.ndarray:
    """Perspective taper: the target's width at positions ``s`` along the line over
    ``width_px`` (see ``SceneSpec.taper``)."""
    row_offset = -line.cross_track_px * line.sin_a + s * line.cos_a      # row - rows / 2
    return np.maximum(1.0 + spec.taper * row_offset / spec.shape[0], _MIN_TAPER_FACTOR)


@dataclass(frozen=True)
class _TargetAxes:
    """Every pixel in the target's own coordinates (float32 arrays of ``spec.shape``).

    across : signed distance from the drawn centreline (sag included) along +n, px.
    along : position along the line, px (``s`` of :class:`_Line`).
    half : the target's half width there (taper included), px.
    visible : the visibility of that position, 0..1.
    """

    across: np.ndarray
    along: np.ndarray
    half: np.ndarray
    visible: np.ndarray


def _target_axes(spec: SceneSpec, line: _Line) -> _TargetAxes:
    """The target coordinates of every pixel (see :class:`_TargetAxes`)."""
    rows, cols = spec.shape
    dc = np.arange(cols, dtype=np.float32) - np.float32(cols / 2)
    dr = np.arange(rows, dtype=np.float32) - np.float32(rows / 2)
    cos_a, sin_a = np.float32(line.cos_a), np.float32(line.sin_a)
    along = dc[None, :] * sin_a + dr[:, None] * cos_a
    across = dc[None, :] * cos_a - dr[:, None] * sin_a - np.float32(line.cross_track_px)
    if spec.sag_px:
        across -= _bow(spec, line, along).astype(np.float32)
    half = (np.float32(spec.width_px / 2) * _width_factor(spec, line, along)).astype(np.float32)
    visible = _visibility(spec, line, _along_fraction(line, along))
    return _TargetAxes(across, along, half, visible)


def _scroll_along(spec: SceneSpec, line: _Line) -> float:
    """How far the world has moved along the line under the camera, px."""
    return spec.scroll_px[0] * line.cos_a + spec.scroll_px[1] * line.sin_a


def _bar(across: np.ndarray, half_width: np.ndarray | float) -> np.ndarray:
    """Anti-aliased solid bar: 1 inside ``|across| < half_width``, 0 outside (float32)."""
    return np.clip((half_width - np.abs(across)) / _EDGE_PX + 0.5, 0.0, 1.0)


def _noise_along(seed: int, s: np.ndarray, cell: float) -> np.ndarray:
    """Smooth 1-D noise in [-1, 1] at positions ``s`` (any shape, px), feature size ``cell`` px."""
    lo, hi = math.floor(float(s.min())) - 1, math.ceil(float(s.max())) + 1
    samples = _noise_1d(seed, lo, hi - lo + 1, cell)
    return np.interp(s, np.arange(lo, hi + 1, dtype=np.float64), samples).astype(np.float32)


def _cable(spec: SceneSpec, line: _Line, axes: _TargetAxes) -> np.ndarray:
    """Cable coverage x shading (float32 0..1, ``spec.shape``): a solid bar with rounder
    shading in spotlight and slow darkness changes along it (fouling)."""
    x2 = np.minimum((axes.across / axes.half) ** 2, 1.0)
    shade = 0.55 + 0.45 * np.sqrt(1 - x2) if spec.lighting == "spotlight" else 1 - 0.2 * x2
    k = spec.shape[1] / 640
    fouling = 0.9 + 0.1 * _noise_along(_layout_seed(spec) * 16 + 8, axes.along + _scroll_along(spec, line),
                                       60.0 * k)
    return _bar(axes.across, axes.half) * shade * fouling


def _rope(spec: SceneSpec, line: _Line, axes: _TargetAxes) -> np.ndarray:
    """Rope coverage x shading (float32 0..1, ``spec.shape``): three twisted strands, i.e.
    diagonal grooves every 1.15 widths along the rope, each strand bulging slightly."""
    along = axes.along + np.float32(_scroll_along(spec, line))
    width = 2 * axes.half
    strand = 0.5 + 0.5 * np.cos((2 * math.pi / 1.15) * (along - 0.9 * axes.across) / width)
    x2 = np.minimum((axes.across / axes.half) ** 2, 1.0)
    shade = (0.6 + 0.4 * np.sqrt(strand)) * (0.8 + 0.2 * np.sqrt(1 - x2))
    return _bar(axes.across, axes.half * (1 + 0.06 * strand)) * shade


def _chain(spec: SceneSpec, line: _Line) -> np.ndarray:
    """Chain coverage (float32 0..1, ``spec.shape``): oval links alternately face-on (a
    ring with a hole) and edge-on (a narrow bar), proportioned like a studless chain
    whose links are ``width_px`` wide (tapering with the perspective); the links move
    along the line with ``scroll_px``."""
    w = spec.width_px
    step = 1.11 * w                                     # link pitch along the line
    shift = _scroll_along(spec, line)
    reach = line.extent_px / 2 + w
    first, last = math.floor((-reach + shift) / step), math.ceil((reach + shift) / step)
    ks = np.arange(first, last + 1)
    s = ks * step - shift
    scale = _width_factor(spec, line, s)
    offset = line.cross_track_px + _bow(spec, line, s)
    link_c = spec.shape[1] / 2 + offset * line.cos_a + s * line.sin_a
    link_r = spec.shape[0] / 2 - offset * line.sin_a + s * line.cos_a
    slope_bow = _bow(spec, line, s + 0.5) - _bow(spec, line, s - 0.5)   # the bow turns the links
    link_deg = np.degrees(np.arctan2(line.cos_a - slope_bow * line.sin_a, line.sin_a + slope_bow * line.cos_a))
    tone = 255 * (0.82 + 0.18 * _lattice(_layout_seed(spec) * 16 + 9, first, 0, ks.size, 1)[:, 0])
    mask = np.zeros(spec.shape, np.uint8)

    def oval(i: int, half_l: float, half_w: float, value: float) -> None:
        cv2.ellipse(mask, (round(link_c[i] * 16), round(link_r[i] * 16)),
                    (max(1, round(half_l * 16)), max(1, round(half_w * 16))), float(link_deg[i]),
                    0, 360, value, -1, cv2.LINE_AA, 4)   # 4 fractional bits

    for parity, face_on in ((0, True), (1, False)):  # face-on rings first, edge-on links through them
        for i in np.flatnonzero(ks % 2 == parity):
            wi = w * scale[i]
            wire, half_len = wi / 3.6, 1.67 * wi / 2
            if face_on:
                oval(i, half_len, wi / 2, tone[i])
                oval(i, half_len - wire, wi / 2 - wire, 0)
            else:
                oval(i, half_len, 0.6 * wire, tone[i])
    return mask.astype(np.float32) * np.float32(1 / 255)


def _pipe(spec: SceneSpec, axes: _TargetAxes) -> np.ndarray:
    """Pipe shading (float32, ``spec.shape``), in units of ``contrast`` towards the
    target's polarity; it may be negative where the lit side passes the background.

    A cylinder lit from one side at 45 deg (``pipe_lit_side``): natural light leaves
    the shadowed half at full contrast and lifts the lit half by up to
    ``2 * pipe_shading``; in spotlight the lit half is at full contrast and the
    shadowed one sinks. Pale growth patches (``pipe_growth``) roughen the outline,
    and a specular stripe runs along the lit side where there is no growth.
    """
    k = spec.shape[1] / 640
    seed = _layout_seed(spec) * 16
    growth = np.zeros(spec.shape, np.float32)
    if spec.pipe_growth > 0:
        cell = max(4.0, 0.5 * float(np.median(axes.half)))
        field = _value_noise(seed + 11, spec.scroll_px, spec.shape, cell)
        level = float(np.quantile(field[::4, ::4], 1 - spec.pipe_growth))   # covers about that fraction
        growth = np.clip((field - level) * 2.5 + 0.5, 0.0, 1.0)
    half = axes.half * (1 + 0.12 * growth)                          # growth sticks out a little
    x = np.clip(axes.across / half, -1.0, 1.0) * np.float32(spec.pipe_lit_side)
    lambert = np.maximum(0.0, 0.7071 * (x + np.sqrt(1 - x * x)))   # 1 at x = 0.71 on the lit side
    if spec.lighting == "natural":
        body = 1 - 2 * spec.pipe_shading * lambert
    else:
        body = 1 - spec.pipe_shading * (1 - lambert)
    texture = 0.12 * _value_noise(seed + 12, spec.scroll_px, spec.shape, 3.0 * k)
    value = body * (1 - growth) + growth * (0.35 + texture)
    if spec.pipe_specular > 0:
        sign = -1.0 if spec.lighting == "natural" else 1.0
        stripe = np.exp(-0.5 * ((x - 0.45) / 0.08) ** 2)
        value += (sign * spec.pipe_specular / max(spec.contrast, 1e-6)) * stripe * (1 - growth)
    return _bar(axes.across, half) * value


def _target(spec: SceneSpec, line: _Line) -> np.ndarray:
    """Target coverage x shading (float32, ``spec.shape``; 0..1 except a pipe's, see
    :func:`_pipe`), hidden outside the visible part."""
    axes = _target_axes(spec, line)
    if spec.target == "chain":
        cover = _chain(spec, line)
    elif spec.target == "pipe":
        cover = _pipe(spec, axes)
    else:
        cover = (_cable if spec.target == "cable" else _rope)(spec, line, axes)
    return cover * axes.visible


# --- distractors and water effects ------------------------------------------------------

def _fish(spec: SceneSpec) -> tuple[np.ndarray, np.ndarray]:
    """Fish: bodies with a tail, 20-60 px long at 640 cols, swimming along their heading
    with ``time_s`` and wrapping around the frame. Dark silhouettes in natural light
    (70 %), bright when lit by a spotlight.

    Returns
    -------
    offset : float32 ``spec.shape``, gray-level change the fish make.
    cover : float32 ``spec.shape``, 0..1, how much they hide what lies behind them.
    """
    rows, cols = spec.shape
    rng = _stream(_layout_seed(spec), 5)
    scale = cols / 640
    margin = 80 * scale
    canvas = np.zeros((*spec.shape, 2), np.float32)          # (offset, cover)
    for _ in range(spec.fish):
        length = rng.uniform(20.0, 60.0) * scale
        width = rng.uniform(5.0, 15.0) * scale * min(1.0, length / (40 * scale))
        heading = rng.uniform(0, 2 * math.pi)
        speed = rng.uniform(15.0, 60.0) * scale
        ux, uy = math.cos(heading), math.sin(heading)
        x = (rng.uniform(0, cols) + speed * ux * spec.time_s - spec.scroll_px[1]) % (cols + 2 * margin) - margin
        y = (rng.uniform(0, rows) + speed * uy * spec.time_s - spec.scroll_px[0]) % (rows + 2 * margin) - margin
        bright = spec.lighting == "spotlight" or rng.random() < 0.3
        amount = rng.uniform(20.0, 50.0) * (1 if bright else -1)
        cv2.ellipse(canvas, (round(x * 16), round(y * 16)), (round(length * 8), round(width * 8)),
                    math.degrees(heading), 0, 360, (amount, 1.0), -1, cv2.LINE_8, 4)
        base = np.array([x - ux * length * 0.4, y - uy * length * 0.4])
        tip = np.array([x - ux * length * 0.68, y - uy * length * 0.68])
        side = np.array([-uy, ux]) * width * 0.55
        cv2.fillConvexPoly(canvas, np.round(np.stack([base, tip + side, tip - side]) * 16).astype(np.int32),
                           (amount, 1.0), cv2.LINE_8, 4)
    canvas = cv2.GaussianBlur(canvas, (0, 0), scale)
    return canvas[..., 0], canvas[..., 1]


def _line_distractor(spec: SceneSpec) -> np.ndarray:
    """Gray-level offset (float32, ``spec.shape``) of the second line: a plain solid
    bar (like a cable, with the target's fouling), drawn before the veil at
    ``line_distractor_contrast / transmission`` so it shows that contrast after it."""
    other = dataclasses.replace(
        spec, target="cable", steering_x_px=spec.line_distractor_x_px,
        angle_deg=spec.line_distractor_angle_deg, width_px=spec.line_distractor_width_px,
        cross_track_px=None, taper=0.0, sag_px=0.0, gaps=(), extent=spec.line_distractor_extent,
        line_distractor_x_px=None)
    contrast = spec.line_distractor_contrast / veil_transmission(spec.backscatter)
    return _target(other, _line(other)) * np.float32(contrast)


def _haze(spec: SceneSpec) -> np.ndarray:
    """Gray level of the backscatter veil on the coarse grid (float32): a bright haze,
    brighter towards the top, in natural light; the lamp's glow in spotlight."""
    rr, cc = _coarse_grids(spec.shape)
    if spec.lighting == "natural":
        return min(1.25 * spec.brightness + 20.0, 215.0) + 20.0 * (0.5 - rr / spec.shape[0])
    dark = _dark_water(spec)
    return dark + 0.9 * (spec.brightness - dark) * _spot_glow(spec, rr, cc)


def _marine_snow(spec: SceneSpec) -> np.ndarray:
    """Gray-level offsets (float32, ``spec.shape``) of marine snow: soft specks of 1-3 px,
    85 % bright, drifting slowly with ``time_s``; lit by the lamp in spotlight."""
    rows, cols = spec.shape
    rng = _stream(_layout_seed(spec), 6)
    n = spec.marine_snow
    k = cols / 640
    y = (rng.uniform(0, rows, n) + k * rng.uniform(-4, 14, n) * spec.time_s) % (rows - 1)
    x = (rng.uniform(0, cols, n) + k * rng.uniform(-8, 8, n) * spec.time_s) % (cols - 1)
    sigma = 0.7 * k                                # specks are 1-3 px at 640 columns
    amount = rng.uniform(12.0, 55.0, n) * np.where(rng.random(n) < 0.85, 1.0, -0.6) * (2 * math.pi * sigma ** 2)
    if spec.lighting == "spotlight":
        amount *= 0.3 + 1.5 * _spot_light(spec, y, x)
    big = rng.random(n) < 0.3                      # larger specks: four splats 1.2 px apart (at 640)
    spread = 0.6 * k * np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]])
    y = np.concatenate([y[~big]] + [np.clip(y[big] + dy, 0, rows - 1.001) for dy, _ in spread])
    x = np.concatenate([x[~big]] + [np.clip(x[big] + dx, 0, cols - 1.001) for _, dx in spread])
    amount = np.concatenate([amount[~big]] + [amount[big] / 2.2] * 4)
    r0, c0 = np.floor(y).astype(np.int64), np.floor(x).astype(np.int64)
    fr, fc = y - r0, x - c0
    canvas = np.zeros(spec.shape, np.float32)
    for dr, dc, share in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc),
                          (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        np.add.at(canvas, (r0 + dr, c0 + dc), amount * share)
    return cv2.GaussianBlur(canvas, (0, 0), sigma)


def _sensor_noise(spec: SceneSpec) -> np.ndarray:
    """Gaussian sensor noise (of grain ``noise_grain_px``) plus row-correlated noise of a
    third of it (float32, ``spec.shape``).

    Drawn with OpenCV's generator for speed, which reseeds the calling thread's
    ``cv2.theRNG()`` from ``spec.seed``.
    """
    cv2.setRNGSeed(lattice_seed(spec.seed, 7, 0))
    noise = np.empty(spec.shape, np.float32)
    cv2.randn(noise, 0.0, float(spec.noise_sigma))
    if spec.noise_grain_px > 0:
        noise = cv2.GaussianBlur(noise, (0, 0), spec.noise_grain_px)
        noise *= np.float32(spec.noise_sigma / max(float(noise.std()), 1e-6))   # the blur lowered it
    row = _stream(spec.seed, 7).standard_normal((spec.shape[0], 1), dtype=np.float32)
    return noise + row * np.float32(spec.noise_sigma / 3)


def _jpeg(gray: np.ndarray, quality: int) -> np.ndarray:
    """Round-trip a uint8 gray frame through JPEG at ``quality``, in memory."""
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


# --- truth --------------------------------------------------------------------------------

_TRUTH_STEP_PX = 0.5          # spacing of the points along the line that the truth is taken on


def _conditions(spec: SceneSpec, has_target: bool) -> tuple[str, ...]:
    """Tags of what the frame shows: lighting, the drawn-for condition, present effects."""
    area = spec.shape[0] * spec.shape[1] / (480 * 640)
    present = {
        "gradient": spec.gradient >= 30,
        "vignette": spec.vignette >= 0.3,
        "turbid": spec.backscatter >= 0.4 or spec.blur_px >= 2.0 * spec.shape[1] / 640,
        "snow": spec.marine_snow >= 100 * area,
        "distractors": spec.dark_patches > 0 or spec.fish > 0 or spec.line_distractor_x_px is not None,
        "seafloor": spec.seafloor,
        "ripples": spec.ripples > 0,
        "patchy": spec.patches > 0,
        "jpeg": spec.jpeg_quality is not None,
        "gaps": has_target and (bool(spec.gaps) or spec.extent != (0.0, 1.0)),
        "sag": has_target and abs(spec.sag_px) >= 2.0,
        "chain": has_target and spec.target == "chain",
        "rope": has_target and spec.target == "rope",
        "pipe": has_target and spec.target == "pipe",
        "taper": has_target and abs(spec.taper) >= 0.1,
        "tilt_in": has_target and 10.0 <= abs(spec.angle_deg) <= SEARCH_RANGE_DEG,
        "tilt_out": has_target and abs(spec.angle_deg) > SEARCH_RANGE_DEG,
        "negative": not has_target,
    }
    tags = [spec.lighting, spec.condition] + [name for name, on in present.items() if on]
    return tuple(dict.fromkeys(t for t in tags if t is not None))


def _truth(spec: SceneSpec, line: _Line) -> SceneTruth:
    """Ground truth, taken on points every 0.5 px along the straight line. A point shows
    the target when it is visible there and lies inside the frame; the target is present
    when at least 5 % of the frame's extent along the line shows it."""
    rows, cols = spec.shape
    s = np.arange(-line.extent_px / 2, line.extent_px / 2 + _TRUTH_STEP_PX, _TRUTH_STEP_PX)
    r = rows / 2 - line.cross_track_px * line.sin_a + s * line.cos_a
    c = cols / 2 + line.cross_track_px * line.cos_a + s * line.sin_a
    visible = np.zeros(s.size, bool)
    if spec.target != "none":
        visible = ((_visibility(spec, line, _along_fraction(line, s)) >= 0.5)
                   & (r >= 0) & (r <= rows - 1) & (c >= 0) & (c <= cols - 1))
    has_target = bool(visible.sum() * _TRUTH_STEP_PX >= _MIN_VISIBLE_FRACTION * line.extent_px)
    conditions = _conditions(spec, has_target)
    if not has_target:
        return SceneTruth(False, False, spec.target, spec.lighting, None, None, None, None, None,
                          None, None, conditions)
    horizontal = abs(line.cos_a) < 1e-9
    slope = intercept = steering = None
    if not horizontal:
        slope = line.sin_a / line.cos_a
        middle = (spec.steering_x_px if spec.cross_track_px is None
                  else cols / 2 + line.cross_track_px / line.cos_a)
        intercept = middle - slope * rows / 2
        steering = float(middle) if 0 <= middle <= cols - 1 else None
    first, last = np.flatnonzero(visible)[[0, -1]]
    return SceneTruth(
        has_target=True,
        in_range=abs(spec.angle_deg) <= SEARCH_RANGE_DEG,
        target=spec.target,
        lighting=spec.lighting,
        polarity="dark" if spec.lighting == "natural" else "bright",
        angle_deg=float(spec.angle_deg),
        slope=slope,
        intercept_px=intercept,
        steering_x_px=steering,
        width_px=float(spec.width_px),
        ends_px=((float(r[first]), float(c[first])), (float(r[last]), float(c[last]))),
        conditions=conditions,
        cross_track_px=line.cross_track_px,
    )


# --- rendering --------------------------------------------------------------------------

def render_scene(spec: SceneSpec) -> tuple[np.ndarray, SceneTruth]:
    """Render one synthetic underwater frame and its ground truth.

    Parameters
    ----------
    spec : the scene; rendering is deterministic given it (including its seeds).

    Returns
    -------
    gray : uint8 array of shape ``spec.shape`` (rows, cols).
    truth : the :class:`SceneTruth` of the frame.
    """
    illum = _illumination(spec)
    image = _upsample(_background(spec), spec.shape)
    if spec.seafloor:
        image += _seafloor(spec) * illum
    if spec.ripples or spec.patches:
        image += _textured_floor(spec) * illum
    if spec.dark_patches:
        image += _dark_patches(spec) * illum
    if spec.line_distractor_x_px is not None:
        image += _line_distractor(spec) * illum
    fish, fish_cover = _fish(spec) if spec.fish else (0.0, 0.0)
    line = _line(spec)
    t = veil_transmission(spec.backscatter)
    if spec.target != "none":                 # drawn at contrast / t so that it is `contrast` after the veil
        sign = -1.0 if spec.lighting == "natural" else 1.0
        image += _target(spec, line) * (1.0 - fish_cover) * (illum * (sign * spec.contrast / t))
    image += fish * illum
    if t < 1.0:
        image = t * image + _upsample((1 - t) * _haze(spec), spec.shape)
    image = cv2.GaussianBlur(image, (0, 0), math.hypot(_OPTICS_SIGMA_PX, spec.blur_px))
    if spec.marine_snow:
        image += _marine_snow(spec)
    if spec.vignette:
        image *= _upsample(1.0 - spec.vignette * _corner_radius2(spec.shape), spec.shape)
    image += _sensor_noise(spec)
    gray = cv2.convertScaleAbs(np.maximum(image, 0.0, out=image))   # rounds and saturates to uint8
    if spec.jpeg_quality is not None:
        gray = _jpeg(gray, spec.jpeg_quality)
    return gray, _truth(spec, line)


def peak_contrast(spec: SceneSpec) -> float:
    """Roughly how far the target's middle stands out after blur.

    The contrast of a bar of ``width_px`` under the total blur, less for a chain's open
    links, a rope's grooves and a pipe's lit half, times the light there in spotlight.

    Parameters
    ----------
    spec : SceneSpec

    Returns
    -------
    float
        Gray levels; 0.0 without a target.
    """
    sigma = math.hypot(_OPTICS_SIGMA_PX, spec.blur_px)
    peak = spec.contrast * math.erf(spec.width_px / (2 * math.sqrt(2) * sigma))
    peak *= {"cable": 1.0, "chain": 0.7, "rope": 0.85, "pipe": 0.9, "none": 0.0}[spec.target]
    if spec.lighting == "spotlight":
        line = _line(spec)
        r = spec.shape[0] / 2 - line.cross_track_px * line.sin_a
        c = spec.shape[1] / 2 + line.cross_track_px * line.cos_a
        peak *= float(_spot_light(spec, np.float64(r), np.float64(c)))
    return peak
