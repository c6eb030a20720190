"""The detector's commands: ``cabletrack detect | make-videos | evaluate | bench``.

``python -m cabletrack.detector COMMAND ...`` runs the same ones. Apart from ``clips.py``, this
is the only module of the detector that touches files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from .detect import Detector
from .params import (FIELD_NAMES, POLARITIES, PRESETS, DetectorParams, from_json_numbers,
                     parse_assignment)


def detect_main(argv: list[str] | None = None) -> int:
    """``cabletrack detect IMAGE...``: one line (or JSON object) per image."""
    parser = argparse.ArgumentParser(
        prog="cabletrack detect",
        description="Detect the cable line in image files with the detector's params: a preset, "
                    "then a saved preset file, then single --param overrides, in that order. "
                    "Exit status 1 when any file could not be read, 2 for bad params.")
    parser.add_argument("images", nargs="+", metavar="IMAGE",
                        help="image files (PNG, JPEG, BMP or TIFF; colour is converted to gray)")
    parser.add_argument("--preset", choices=PRESETS, default="default",
                        help="built-in params to start from: paper (the 1989 method as published) "
                             "or default (our measured best); default: %(default)s")
    parser.add_argument("--preset-file", type=Path, metavar="FILE.json",
                        help="params saved by the server (data/presets/NAME.json, or GET /api/params' "
                             "'params'): every field it names replaces the preset's")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="one parameter, e.g. width_max_px=110 or polarity=bright (repeatable; "
                             f"applied last). Names: {', '.join(FIELD_NAMES)}")
    parser.add_argument("--polarity", choices=POLARITIES, default=None,
                        help="target side of the threshold for every image: dark (natural light), "
                             "bright (spotlight) or auto (both, the better line); default: the params'")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object per image (the REST /api/detect fields plus 'file'; "
                             "'error' for a file that could not be read) instead of a text line")
    args = parser.parse_args(argv)
    try:
        params = params_from_args(args.preset, args.preset_file, args.param)
    except ValueError as exc:
        parser.exit(2, f"cabletrack detect: {exc}\n")
    detector = Detector(params)
    failures = 0
    for path in args.images:
        image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if image is None:
            failures += 1
            message = f"cannot read {path!r} as an image (PNG, JPEG, BMP or TIFF expected)"
            print(f"error: {message}", file=sys.stderr)
            if args.json:
                print(json.dumps({"file": path, "error": message}))
            continue
        d = detector.detect(image, polarity=args.polarity)
        if args.json:
            print(json.dumps({"file": path, **d.to_dict()}))
        elif d.found:
            print(f"{path}: steering_x_px={d.steering_x_px:.1f} angle_deg={d.angle_deg:+.1f} "
                  f"votes={d.votes}/{d.total_points} reliable={d.reliable} "
                  f"polarity={d.polarity_used} {d.timings_ms['total']:.2f} ms")
        else:
            print(f"{path}: no line found ({d.total_points} feature points)")
    return 1 if failures else 0


def params_from_args(preset: str, preset_file: Path | None, assignments: list[str]) -> DetectorParams:
    """The preset, with a saved preset file's fields and then each ``NAME=VALUE`` applied.

    Raises ``ValueError`` with a message that names the file or field to fix.
    """
    changes = {}
    if preset_file is not None:
        try:
            saved = json.loads(preset_file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read preset file {str(preset_file)!r}: {exc}") from None
        # GET /api/params answers {"version", "params": {...}, ...}; a saved preset is the params.
        saved = saved.get("params", saved) if isinstance(saved, dict) else saved
        if not isinstance(saved, dict):
            raise ValueError(f"preset file {str(preset_file)!r} must hold a JSON object of params")
        changes.update(from_json_numbers(saved))
    for text in assignments:
        name, value = parse_assignment(text)
        changes[name] = value
    return DetectorParams.preset(preset).replace(**changes)


def make_videos_main(argv: list[str] | None = None) -> int:
    """``cabletrack make-videos``: render sample clips with their ground truth."""
    from .clips import CLIP_FPS, CLIP_SECONDS, write_clip
    from .synthetic import SAMPLE_SCENARIOS, VIDEO_SCENARIOS

    parser = argparse.ArgumentParser(
        prog="cabletrack make-videos",
        description="Render generated scenarios to NAME.mp4 clips, each with a NAME.json sidecar "
                    "holding every frame's ground truth. Run from a checkout's top level, the "
                    "default --out remakes the bundled clips.",
        epilog="scenarios: " + "; ".join(f"{k}: {v}" for k, v in VIDEO_SCENARIOS.items()))
    parser.add_argument("names", nargs="*", metavar="SCENARIO",
                        help=f"scenarios to render (default: {' '.join(SAMPLE_SCENARIOS)})")
    parser.add_argument("--out", type=Path, default=Path("sample_videos"),
                        help="folder to write into, created if missing (default: ./sample_videos)")
    parser.add_argument("--fps", type=float, default=CLIP_FPS, help="frame rate (default: %(default)s)")
    parser.add_argument("--seconds", type=float, default=CLIP_SECONDS,
                        help="clip length, s; 6 s keeps the bundled clips near 5 MB in all "
                             "(default: %(default)s)")
    args = parser.parse_args(argv)
    for name in args.names or list(SAMPLE_SCENARIOS):
        if name not in VIDEO_SCENARIOS:
            parser.exit(2, f"cabletrack make-videos: unknown scenario {name!r}; expected one of "
                           f"{', '.join(VIDEO_SCENARIOS)}\n")
        try:
            clip = write_clip(name, args.out, seconds=args.seconds, fps=args.fps)
        except OSError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(f"{clip.video} ({clip.frames} frames, {clip.video.stat().st_size / 1024:.0f} KB) "
              f"and {clip.sidecar.name}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m cabletrack.detector COMMAND ...``: the detector's commands of ``cabletrack``."""
    from cabletrack.cli import COMMANDS, dispatch
    own = {name: COMMANDS[name] for name in ("detect", "make-videos", "evaluate", "bench")}
    return dispatch(own, argv, prog="python -m cabletrack.detector")


if __name__ == "__main__":
    sys.exit(main())
