"""Throughput of ``cabletrack review``: ``cabletrack bench-review [--resolution 1920x1080] [--copies N]``.

Reviews the bundled clips (at another ``--resolution``, the same scenarios rendered at that
size first, as ``bench-live`` does), each ``--copies`` times, with one local worker (the named
baseline), with ``--workers`` local workers, and with ``--ray`` also on a local Ray with as many
workers, one after the other in this run. For each it prints the video seconds over the wall
seconds ("x real time"), and the ratios: the speed-up of N workers over one, and Ray's wall time
over the local pool's (its overhead). Wall time counts everything ``cabletrack review`` does:
starting the workers (and Ray), decoding, detecting, tracking, the ``.rrd`` and the report.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import time
from contextlib import redirect_stdout
from pathlib import Path

from cabletrack.detector.synthetic import SAMPLE_SCENARIOS
from cabletrack.review.run import main as review_main

BUNDLED = Path(__file__).resolve().parents[2] / "sample_videos"


def clips(resolution: str, clip_dir: Path) -> list[Path]:
    if resolution == "640x480":
        return sorted(BUNDLED.glob("*.mp4"))
    from cabletrack.devtools.bench_live import render_clip
    return [render_clip(name, resolution, 6.0, clip_dir) for name in SAMPLE_SCENARIOS]


def timed_review(videos: list[str], args: list[str], out: Path) -> dict:
    """One review; its wall time, the video seconds it covered and its frames."""
    started = time.perf_counter()
    with redirect_stdout(io.StringIO()):
        status = review_main([*videos, "--out", str(out), *args])
    wall_s = time.perf_counter() - started
    summaries = [json.loads(p.read_text()) for p in out.glob("*.json")]
    video_s = sum(s["duration_s"] for s in summaries if s.get("complete"))
    return {"status": status, "wall_s": wall_s, "video_s": video_s,
            "frames": sum(s["frames"] for s in summaries if s.get("complete")),
            "x_real_time": video_s / wall_s}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cabletrack bench-review", description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolution", default="640x480", metavar="COLSxROWS",
                        help="640x480: the bundled clips; another size renders their scenarios at it")
    parser.add_argument("--copies", type=int, default=4, help="review each clip this many times (default 4)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="the parallel runs' workers")
    parser.add_argument("--rrd-every", type=int, help="passed on to cabletrack review (default: its own)")
    parser.add_argument("--ray", action="store_true", help="also run on a local Ray ('cluster' extra)")
    parser.add_argument("--clip-dir", type=Path, default=Path(tempfile.gettempdir()) / "cabletrack-bench-clips",
                        help="where clips rendered at --resolution are kept for the next run (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args(argv)
    videos = [str(p) for p in clips(args.resolution, args.clip_dir)] * args.copies
    extra = [] if args.rrd_every is None else ["--rrd-every", str(args.rrd_every)]
    runs = {"local, 1 worker (baseline)": ["--workers", "1"], f"local, {args.workers} workers": ["--workers", str(args.workers)]}
    if args.ray:
        runs[f"ray auto, {args.workers} workers"] = ["--ray", "auto", "--workers", str(args.workers)]
    results = {}
    with tempfile.TemporaryDirectory(prefix="cabletrack-bench-review-") as work:
        for k, (name, run_args) in enumerate(runs.items()):
            results[name] = timed_review(videos, [*run_args, *extra], Path(work) / str(k))
            print(f"{name:28} {results[name]['video_s']:7.1f} s of video in {results[name]['wall_s']:6.2f} s: "
                  f"{results[name]['x_real_time']:5.1f}x real time", file=sys.stderr, flush=True)
    names = list(results)
    baseline, parallel = results[names[0]], results[names[1]]
    summary = {"resolution": args.resolution, "videos": len(videos), "rrd_every": args.rrd_every, "runs": results,
               "speedup_workers_over_1": baseline["wall_s"] / parallel["wall_s"]}
    if args.ray:
        summary["ray_wall_over_local"] = results[names[2]]["wall_s"] / parallel["wall_s"]
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{len(videos)} videos at {args.resolution}: {args.workers} workers are "
              f"{summary['speedup_workers_over_1']:.2f}x as fast as 1"
              + (f"; Ray took {summary['ray_wall_over_local']:.2f}x the local pool's wall time" if args.ray else ""))
    return 0 if all(r["status"] == 0 for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
