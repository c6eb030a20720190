"""Detector parameters: one frozen, validated dataclass with the paper's and our presets.

Every field is plain data (numbers, strings, booleans, ``None``) so that a
``DetectorParams`` round-trips through JSON unchanged: ``DetectorParams(**p.to_dict()) == p``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field, fields
from typing import Any, Literal

Polarity = Literal["dark", "bright", "auto"]
ThresholdMode = Literal["mean", "background"]
ThresholdRows = Literal["all", "processed"]

POLARITIES: tuple[str, ...] = ("dark", "bright", "auto")
THRESHOLD_MODES: tuple[str, ...] = ("mean", "background")
THRESHOLD_ROWS: tuple[str, ...] = ("all", "processed")


def _doc(text: str, **limits: Any) -> dict[str, Any]:
    """Field metadata: a one-line description plus optional ``min``/``max`` bounds for UIs."""
    return {"doc": text, **limits}


@dataclass(frozen=True)
class DetectorParams:
    """All knobs of the cable-line detector.

    Raises ``ValueError`` at construction when any field is out of range; the
    message names every bad field, one per line, as ``field: problem``.
    """

    # --- feature points -------------------------------------------------------------
    polarity: Polarity = field(default="dark", metadata=_doc(
        "Target side of the threshold: dark (natural light), bright (spotlight) or auto"))
    threshold_mode: ThresholdMode = field(default="background", metadata=_doc(
        "mean: one global threshold at the histogram mean (paper); "
        "background: compare each pixel with a running mean along its row"))
    threshold_rows: ThresholdRows = field(default="processed", metadata=_doc(
        "Rows the histogram is taken from: all rows (paper) or only the processed rows"))
    background_window_px: int = field(default=121, metadata=_doc(
        "Width of the running background along a row, px; must exceed width_max_px", min=3, max=4095))
    contrast_min_gray: float = field(default=6.0, metadata=_doc(
        "Least difference from the background for a target pixel, gray levels (background mode)",
        min=0.0, max=255.0))
    contrast_noise_k: float = field(default=2.5, metadata=_doc(
        "Extra margin in multiples of the frame's estimated pixel noise sigma (background mode)",
        min=0.0, max=20.0))
    width_min_px: int = field(default=2, metadata=_doc(
        "Shortest run kept, px; at least 2 to drop single-pixel noise", min=2, max=1024))
    width_max_px: int = field(default=80, metadata=_doc(
        "Longest run kept, px; allows for range and forward-scatter spreading (with bars_only, "
        "runs over half of it need a sharp outline at both ends)", min=2, max=1024))
    gap_max_px: int = field(default=2, metadata=_doc(
        "Longest gap bridged inside one run, px (0 = none, as in the paper)", min=0, max=64))
    bars_only: bool = field(default=True, metadata=_doc(
        "Keep a run only where the background resumes a little beyond both its ends: a bar, "
        "not the dark (bright) side of a step edge such as a horizon; a run over half of "
        "width_max_px only where both its ends are sharp outlines; and runs split by a short "
        "gap (a pipe's specular stripe) joined where together they make such a bar "
        "(background mode)"))
    wide_targets: bool = field(default=True, metadata=_doc(
        "Put a wide target's line on its centre when its runs cover only one half (a pipe "
        "shaded from one side): the far outline is found in the line's mean cross-section"))
    contrast_retry: bool = field(default=True, metadata=_doc(
        "Scan an unreliable frame again with the contrast offset raised to half the depth of "
        "its deepest runs, and keep the new line where it is the same line, now reliable, and "
        "its points stood out from the rest: faint texture (ripples) no longer hides a target "
        "(background mode)"))
    drop_edge_runs: bool = field(default=True, metadata=_doc(
        "Ignore runs that touch the left or right frame edge (cut off, so off-centre)"))
    noisy_row_max_points: int | None = field(default=12, metadata=_doc(
        "Rows with more feature points than this are bypassed (None = never)", min=1, max=4096))
    row_step: int = field(default=1, metadata=_doc(
        "Process one row in row_step (and one column in row_step for steep angles)",
        min=1, max=256))
    sonar_normalise: bool = field(default=False, metadata=_doc(
        "Sonar fans: detect on each pixel's stand-out from its surroundings (log intensity, "
        "despeckled, minus a local background inside the fan, in units of the frame's noise; "
        "the black outside made flat), not on its gray level (detector/sonar.py)"))
    processing_width_px: int | None = field(default=640, metadata=_doc(
        "Frames wider than this are averaged down to this width before detection, and every "
        "px size above and the intercept bin are px of that frame (None = native)",
        min=32, max=8192))

    # --- Hough linking --------------------------------------------------------------
    angle_max_deg: float = field(default=90.0, metadata=_doc(
        "Largest line angle from vertical searched, degrees; past 45 columns are scanned too, "
        "and 90 is any orientation", min=0.5, max=90.0))
    angle_step_deg: float = field(default=1.0, metadata=_doc(
        "Slope step of the accumulator, degrees", min=0.05, max=45.0))
    intercept_bin_px: int = field(default=8, metadata=_doc(
        "Intercept bin of the accumulator, px", min=1, max=256))
    intercept_window_bins: int = field(default=2, metadata=_doc(
        "Adjacent intercept bins summed when picking the peak, so a line on a bin border "
        "is not split (1 = single cell, as in the paper)", min=1, max=8))
    refine: bool = field(default=True, metadata=_doc(
        "Least-squares refinement of the line on the peak's voters"))

    # --- reliability ----------------------------------------------------------------
    min_votes: int = field(default=12, metadata=_doc(
        "Fewest voters for a reliable line", min=2, max=100000))
    min_vote_fraction: float = field(default=0.3, metadata=_doc(
        "Fewest voters per processed row for a reliable line", min=0.0, max=1.0))
    min_peak_margin: float = field(default=0.3, metadata=_doc(
        "Least relative margin of the peak over the best line among the other points",
        min=0.0, max=1.0))
    min_line_score: float = field(default=0.2, metadata=_doc(
        "Least vote_fraction x peak_margin for a reliable line: clutter that lines up by "
        "chance covers few rows and has close rivals", min=0.0, max=1.0))

    def __post_init__(self) -> None:
        problems = _problems(self)
        if problems:
            raise ValueError("invalid DetectorParams:\n" + "\n".join(
                f"  {name}: {text}" for name, text in problems))

    # --- presets --------------------------------------------------------------------
    @classmethod
    def paper(cls, **overrides: Any) -> "DetectorParams":
        """The paper's method as published: global histogram-mean threshold over the
        whole frame, plain runs, single-cell Hough peak, no refinement.

        ``reliable`` only asks for ``min_votes`` voters: the paper hands votes and
        total points to the vehicle controller and lets it judge.
        """
        base = dict(
            polarity="dark", threshold_mode="mean", threshold_rows="all",
            gap_max_px=0, bars_only=False, wide_targets=False, contrast_retry=False, drop_edge_runs=False, noisy_row_max_points=6, row_step=1,
            processing_width_px=None, angle_max_deg=25.0, angle_step_deg=1.0, intercept_bin_px=8,
            intercept_window_bins=1, refine=False,
            min_votes=12, min_vote_fraction=0.0, min_peak_margin=0.0, min_line_score=0.0,
        )
        return cls(**{**base, **overrides})

    @classmethod
    def default(cls, **overrides: Any) -> "DetectorParams":
        """Our best measured settings (see the README's evaluation table)."""
        return cls(**overrides)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "DetectorParams":
        """``DetectorParams.preset("paper" | "default", **overrides)``."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
        return getattr(cls, name)(**overrides)

    # --- conversion -----------------------------------------------------------------
    def replace(self, **changes: Any) -> "DetectorParams":
        """A validated copy with ``changes`` applied; unknown names raise ``ValueError``."""
        unknown = sorted(set(changes) - set(FIELD_NAMES))
        if unknown:
            raise ValueError("invalid DetectorParams:\n" + "\n".join(
                f"  {name}: unknown parameter" for name in unknown))
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-safe dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "DetectorParams":
        """Inverse of ``to_dict``; unknown keys raise ``ValueError``."""
        return cls.default().replace(**data)

    @functools.cached_property
    def angles_deg(self) -> tuple[float, ...]:
        """Slope axis of the accumulator, degrees from vertical, symmetric about 0."""
        n = int(math.floor(self.angle_max_deg / self.angle_step_deg + 1e-9))
        return tuple(k * self.angle_step_deg for k in range(-n, n + 1))


PRESETS: tuple[str, ...] = ("paper", "default")
#: Fields that may be None, and what None means there.
NULLABLE_FIELDS: frozenset[str] = frozenset({"noisy_row_max_points", "processing_width_px"})
FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in fields(DetectorParams))
_FLOAT_FIELDS = frozenset(f.name for f in fields(DetectorParams) if isinstance(f.default, float))


def field_specs() -> list[dict[str, Any]]:
    """Describe every field for UIs: name, type, default, doc, bounds and choices."""
    choices = {"polarity": POLARITIES, "threshold_mode": THRESHOLD_MODES,
               "threshold_rows": THRESHOLD_ROWS}
    default = DetectorParams.default()
    specs = []
    for f in fields(DetectorParams):
        value = getattr(default, f.name)
        kind = ("choice" if f.name in choices else "bool" if isinstance(value, bool)
                else "float" if isinstance(value, float) else "int")
        spec = {"name": f.name, "type": kind, "default": value, "doc": f.metadata["doc"],
                "nullable": f.name in NULLABLE_FIELDS}
        for key in ("min", "max"):
            if key in f.metadata:
                spec[key] = f.metadata[key]
        if f.name in choices:
            spec["choices"] = list(choices[f.name])
        specs.append(spec)
    return specs


def from_json_numbers(changes: dict[str, Any]) -> dict[str, Any]:
    """``changes`` with whole numbers in float fields made floats.

    JSON has one number type: ``20`` for a float field must not leave an int in the params. An
    int too large for a float stays an int, so validation names it as not finite.
    """
    return {name: float(value) if name in _FLOAT_FIELDS and type(value) is int
            and abs(value) < 2**1023 else value for name, value in changes.items()}


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"NAME=VALUE"`` (a command line's ``--param``) as ``(name, value)`` of the field's type.

    VALUE is read as the field's type: an integer, a number, ``true``/``false`` for a switch,
    a choice's name, or ``none``/``null`` where the field allows None. Range checks are left
    to ``DetectorParams`` itself. Raises ``ValueError`` naming what to write instead.
    """
    name, sep, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    if not sep or not name:
        raise ValueError(f"expected NAME=VALUE, got {text!r}")
    specs = {spec["name"]: spec for spec in field_specs()}
    if name not in specs:
        raise ValueError(f"unknown parameter {name!r}; known: {', '.join(FIELD_NAMES)}")
    spec = specs[name]
    if spec["nullable"] and raw.lower() in ("none", "null"):
        return name, None
    kind = spec["type"]
    try:
        if kind == "int":
            return name, int(raw)
        if kind == "float":
            value = float(raw)
            if not math.isfinite(value):
                raise ValueError
            return name, value
    except ValueError:
        wanted = "an integer" if kind == "int" else "a finite number"
        raise ValueError(f"{name}: expected {wanted}"
                         f"{' or none' if spec['nullable'] else ''}, got {raw!r}") from None
    if kind == "bool":
        if raw.lower() in ("true", "1", "yes", "on"):
            return name, True
        if raw.lower() in ("false", "0", "no", "off"):
            return name, False
        raise ValueError(f"{name}: expected true or false, got {raw!r}")
    return name, raw  # a choice: DetectorParams names the allowed values


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    try:
        return (_is_int(value) or isinstance(value, float)) and math.isfinite(value)
    except OverflowError:  # an int too large for a float, e.g. 10**400
        return False


def _problems(p: DetectorParams) -> list[tuple[str, str]]:
    """Every field that is out of range, as ``(field, problem)`` pairs."""
    out: list[tuple[str, str]] = []
    choices = {"polarity": POLARITIES, "threshold_mode": THRESHOLD_MODES,
               "threshold_rows": THRESHOLD_ROWS}
    for name, allowed in choices.items():
        if getattr(p, name) not in allowed:
            out.append((name, f"must be one of {', '.join(allowed)}, got {getattr(p, name)!r}"))
    for f in fields(p):
        value = getattr(p, f.name)
        if f.name in choices:
            continue
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                out.append((f.name, f"must be true or false, got {value!r}"))
            continue
        if value is None and f.name in NULLABLE_FIELDS:
            continue
        wants_int = _is_int(f.default)
        if wants_int and not _is_int(value):
            out.append((f.name, f"must be an integer, got {value!r}"))
            continue
        if not wants_int and not _is_number(value):
            out.append((f.name, f"must be a finite number, got {value!r}"))
            continue
        low, high = f.metadata.get("min"), f.metadata.get("max")
        if low is not None and value < low:
            out.append((f.name, f"must be >= {low}, got {value!r}"))
        elif high is not None and value > high:
            out.append((f.name, f"must be <= {high}, got {value!r}"))
    bad = {name for name, _ in out}
    if not bad & {"width_min_px", "width_max_px"} and p.width_min_px > p.width_max_px:
        out.append(("width_min_px", f"must be <= width_max_px ({p.width_max_px}), "
                                    f"got {p.width_min_px}"))
    if not bad & {"background_window_px", "width_max_px"} \
            and p.background_window_px <= p.width_max_px:
        out.append(("background_window_px", f"must exceed width_max_px ({p.width_max_px}), "
                                             f"got {p.background_window_px}"))
    if not bad & {"angle_step_deg", "angle_max_deg"} and p.angle_step_deg > p.angle_max_deg:
        out.append(("angle_step_deg", f"must be <= angle_max_deg ({p.angle_max_deg}), "
                                      f"got {p.angle_step_deg}"))
    return out
