"""Command line: ``python -m detector {detect,evaluate,bench,make-videos}``.

This is the only module of ``detector`` that touches files.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

import cv2

from .detect import Detector
from .params import POLARITIES, PRESETS, DetectorParams

#: Bundled clips live beside the package, at the project's top level.
SAMPLE_VIDEOS_DIR = Path(__file__).resolve().parent.parent / "sample_videos"

#: Sub-commands implemented by their own module's ``main(argv)``.
DELEGATED = {"evaluate": "accuracy on generated scenes and the bundled clips",
             "bench": "speed against the OpenCV baseline"}


def _detect(args: argparse.Namespace) -> int:
    detector = Detector(DetectorParams.preset(args.preset))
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


def _make_videos(args: argparse.Namespace) -> int:
    from .synthetic import SAMPLE_SCENARIOS, VIDEO_SCENARIOS, video_frames

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.names or list(SAMPLE_SCENARIOS)
    for name in names:
        if name not in VIDEO_SCENARIOS:
            print(f"error: unknown scenario {name!r}; expected one of "
                  f"{', '.join(VIDEO_SCENARIOS)}", file=sys.stderr)
            return 2
        clip, sidecar = out / f"{name}.mp4", out / f"{name}.json"
        writer = None
        truths = []
        for frame, truth in video_frames(name, n_frames=round(args.seconds * args.fps),
                                         fps=args.fps):
            if writer is None:
                rows, cols = frame.shape
                writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), args.fps,
                                         (cols, rows), isColor=False)
                if not writer.isOpened():
                    print(f"error: OpenCV cannot write {clip}", file=sys.stderr)
                    return 1
            writer.write(frame)
            truths.append(truth.to_dict())
        writer.release()
        sidecar.write_text(json.dumps({
            "name": name, "description": VIDEO_SCENARIOS[name], "fps": args.fps,
            "shape": [rows, cols], "frames": truths}, indent=None) + "\n")
        size_kb = clip.stat().st_size / 1024
        print(f"{clip} ({len(truths)} frames, {size_kb:.0f} KB) and {sidecar.name}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m detector", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    detect = commands.add_parser("detect", help="detect the line in image files")
    detect.add_argument("images", nargs="+", metavar="IMAGE")
    detect.add_argument("--preset", choices=PRESETS, default="default")
    detect.add_argument("--polarity", choices=POLARITIES, default=None,
                        help="target side of the threshold (default: the preset's)")
    detect.add_argument("--json", action="store_true", help="one JSON object per line")
    detect.set_defaults(run=_detect)

    for name, text in DELEGATED.items():
        commands.add_parser(name, help=f"{text} (see: python -m detector {name} --help)")

    videos = commands.add_parser("make-videos", help="write the bundled sample clips")
    videos.add_argument("--out", default=str(SAMPLE_VIDEOS_DIR))
    videos.add_argument("--fps", type=float, default=30.0)
    videos.add_argument("--seconds", type=float, default=6.0,
                        help="clip length; 6 s keeps the bundled clips near 5 MB in all")
    videos.add_argument("names", nargs="*", metavar="SCENARIO")
    videos.set_defaults(run=_make_videos)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in DELEGATED:
        # These modules own their options; argparse cannot forward a tail of flags.
        return importlib.import_module(f"detector.{argv[0]}").main(argv[1:])
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
