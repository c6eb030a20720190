"""``cabletrack sim``: closed-loop cable following through the real live service.

For each scenario it starts ``cabletrack serve`` with the simulator as its source
(``sim:<scenario>``) and ``--mavlink`` pointed at the simulated vehicle's autopilot, so the
vehicle is driven by the MAVLink bytes the service sends. Meanwhile it acts as the rest of
the vehicle: it tells the service which lighting is in use (``PUT /api/lighting``, as the
paper's vehicle controller does) and logs the service's steering answers. At the end it
joins those with the simulator's own records (``GET /api/sim/records``) and scores the run
(``metrics.summarise``). The web page, Rerun and viser show the run live at the URLs the
server prints (``--show-urls``).

Usage: ``cabletrack sim [--scenario NAME | --all] [--seed N] [--preset default|paper] [--json]``,
``cabletrack sim --list``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cabletrack import served
from cabletrack.app.rerun_web import free_port
from cabletrack.sim.metrics import FrameRecord, summarise
from cabletrack.sim.vehicle import Pose
from cabletrack.sim.world import REPORT_SEEDS, SCENARIOS, scenario

POLL_INTERVAL_S = 0.01   # steering polls: faster than the 30 fps frames, so few are missed
SIM_POLL_EVERY = 10      # the lighting, every this many steering polls
READY_TIMEOUT_S = 90.0
PAGE_OPEN_TIMEOUT_S = 60.0
LIGHTING_MODES = {"natural": "natural", "spotlight": "artificial"}  # sim lighting -> PUT /api/lighting


class Client:
    """The few JSON calls the runner makes, with the standard library only."""

    def __init__(self, base_url: str):
        self.base_url = base_url

    def get(self, path: str) -> Any:
        return served.get_json(self.base_url + path)

    def put(self, path: str, body: dict[str, Any]) -> Any:
        request = urllib.request.Request(self.base_url + path, data=json.dumps(body).encode(), method="PUT",
                                         headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=10) as response:
            return json.loads(response.read())


@dataclass(frozen=True)
class RunRequest:
    scenario: str
    seed: int
    preset: str
    length_m: float | None = None     # stop after this much cable; None: the scenario's cruise length
    page: bool = False                # keep the web page open in headless Chromium meanwhile
    detector: str = "cabletrack"      # or "opencv": the OpenCV baseline drives the same guidance
    serve_args: tuple[str, ...] = ()  # more `cabletrack serve` flags


@dataclass
class SteeringLog:
    """The service's answers by source frame: tracked (state ``tracking`` and not stale)."""

    tracked: dict[int, bool]

    def at(self, frame: int, default: bool = False) -> bool:
        return self.tracked.get(frame, default)


def follow(client: Client) -> tuple[SteeringLog, dict[str, Any]]:
    """Poll steering and the simulator until the run ends, setting the lighting as it changes.

    A frame's verdict is the last poll's: a frame the service went on serving until it was
    stale (the camera hung) counts as untracked, so a freeze longer than the stale limit
    shows as a loss, and it must be reacquired like any other."""
    tracked: dict[int, bool] = {}
    lighting = None
    polls = 0
    status: dict[str, Any] = {}
    while True:
        if polls % SIM_POLL_EVERY == 0:
            status = client.get("/api/sim")
            if status["lighting"] != lighting:
                client.put("/api/lighting", {"mode": LIGHTING_MODES[status["lighting"]]})
                lighting = status["lighting"]
            if status["ended"]:
                return SteeringLog(tracked), status
        steering = client.get("/api/steering")
        if steering["source_frame"] is not None:
            tracked[steering["source_frame"]] = steering["state"] == "tracking" and not steering["stale"]
        polls += 1
        time.sleep(POLL_INTERVAL_S)


def records_with_tracking(raw: list[dict[str, Any]], log: SteeringLog) -> list[FrameRecord]:
    """The simulator's records with the service's verdict; a frame the polls missed takes
    the verdict of the newest frame before it that they saw."""
    out, last = [], False
    for r in raw:
        last = log.at(r["frame"], last)
        out.append(FrameRecord(r["time_s"], Pose(r["x_m"], r["y_m"], math.radians(r["heading_deg"])), r["s_m"],
                               r["lateral_offset_m"], r["in_view"], last, r["buried"]))
    return out


@contextmanager
def page_open(url: str) -> Iterator[list[str]]:
    """The web page at ``url`` open in headless Chromium (bench-live's, so the test extras)
    in a thread of its own while the block runs; yields the page's script errors."""
    from cabletrack.devtools.loadgen import web_page
    ready, stop, errors, failure = threading.Event(), threading.Event(), [], []

    async def hold() -> None:
        async with web_page(url) as page:
            ready.set()
            while not stop.is_set():
                await asyncio.sleep(0.2)
            errors.extend(page.errors)

    def main() -> None:
        try:
            asyncio.run(hold())
        except Exception as exc:  # re-raised in the caller's thread
            failure.append(exc)
            ready.set()

    thread = threading.Thread(target=main, name="sim-page", daemon=True)
    thread.start()
    ready.wait(PAGE_OPEN_TIMEOUT_S)
    if failure:
        raise RuntimeError(f"the web page did not open: {failure[0]}")
    try:
        yield errors
    finally:
        stop.set()
        thread.join(10)


def run(request: RunRequest, work_dir: Path, on_started=None) -> dict[str, Any]:
    """One closed-loop run; returns its figures as a JSON-safe dict. ``on_started(urls)``
    is called once the server plays, with its web page and log."""
    mavlink_port = free_port()
    source = f"sim:{request.scenario}?seed={request.seed}&port={mavlink_port}"
    if request.length_m is not None:
        source += f"&length={request.length_m}"
    data_dir = work_dir / f"{request.scenario}-{request.seed}-{request.preset}-{request.detector}"
    with served.serve(source, "--mavlink", f"udpout:127.0.0.1:{mavlink_port}", "--preset", request.preset,
                      "--detector", request.detector, *request.serve_args, data_dir=data_dir, start_timeout_s=READY_TIMEOUT_S,
                      log_level="info") as server:
        client = Client(server.base_url)
        if on_started is not None:
            on_started({"web_url": server.base_url + "/", "log": str(server.log_path)})
        with page_open(server.base_url + "/") if request.page else nullcontext([]) as page_errors:
            frames_before = client.get("/api/sim")["frames"]  # the page took time to open
            started = time.monotonic()
            log, status = follow(client)
            wall_s = time.monotonic() - started
        raw = client.get("/api/sim/records")
        guidance = client.get("/api/guidance")
    records = records_with_tracking(raw, log)
    summary = summarise(records).to_dict()
    losses = {"count": summary.pop("losses"), "longest_s": summary.pop("longest_loss_s")}
    return {"scenario": request.scenario, "seed": request.seed, "preset": request.preset, "detector": request.detector,
            "controller": "guidance (app/guidance.py) over MAVLink, defaults", **summary, "losses": losses,
            "frames_polled": len(log.tracked), "sim_time_s": status["time_s"], "wall_s": wall_s,
            "loop_fps": (status["frames"] - frames_before) / wall_s if wall_s > 0 else None,
            "end_reason": status["end_reason"], "freezes": status["freezes"],
            "commands_received": status["commands_received"], "guidance_errors": guidance["errors"],
            "page": request.page, "page_errors": list(page_errors)}


def summary_line(result: dict[str, Any]) -> str:
    def figure(value: float | None, digits: int = 3) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}"
    losses = result["losses"]
    return (f"{result['scenario']:16} seed {result['seed']:3}  followed {figure(result['followed_fraction'])}  "
            f"cross-track rms {figure(result['cross_track_rms_m'])} m  max {figure(result['cross_track_max_m'])} m  "
            f"losses {losses['count']} (longest {losses['longest_s']:.1f} s, reacquired {result['reacquired']})  "
            f"{figure(result['loop_fps'], 1)} fps"
            + "".join(f"  freeze {f['duration_s']:.1f} s: neutral after {figure(f['neutral_after_s'], 2)} s, "
                      f"moved {f['travelled_m']:.2f} m" for f in result["freezes"]))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cabletrack sim", description=(
        "Closed-loop cable following: a simulated vehicle's camera is the live service's source and "
        "the service's MAVLink commands drive it. Prints each run's figures."))
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--scenario", choices=list(SCENARIOS), default="straight", help="the scenario (default: straight)")
    which.add_argument("--all", action="store_true", help="every scenario, one after the other")
    which.add_argument("--list", action="store_true", help="print the scenarios and exit")
    parser.add_argument("--seed", type=int, action="append",
                        help=f"layout seed; repeat for several (default {REPORT_SEEDS[0]}; seeds 0-9 are for "
                             "tuning, 100-109 for reporting)")
    parser.add_argument("--length-m", type=float, help="stop after this much cable, m (default: the scenario's "
                                                      "cruise length, 45-70 m)")
    parser.add_argument("--preset", default="default", help="detector preset of the service (default, paper, ...)")
    parser.add_argument("--detector", choices=["cabletrack", "opencv"], default="cabletrack",
                        help="the service's line detector; opencv: the OpenCV baseline drives the same guidance")
    parser.add_argument("--page", action="store_true", help="keep the web page open in headless Chromium "
                                                            "during each run (needs the test extras)")
    parser.add_argument("--json", action="store_true", help="one JSON object per run")
    parser.add_argument("--show-urls", action="store_true", help="print each run's web page URL to stderr")
    parser.add_argument("--work-dir", type=Path, help="keep each run's data dir and server log here")
    parser.add_argument("serve_args", nargs="*", metavar="-- SERVE_FLAG",
                        help="more `cabletrack serve` flags after --, e.g. -- --guidance-search")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.list:
        for name in SCENARIOS:
            s = scenario(name, REPORT_SEEDS[0])
            print(f"{name:16} {s.cruise_length_m:5.1f} m  {s.description}")
        return 0
    names = list(SCENARIOS) if args.all else [args.scenario]
    seeds = args.seed or [REPORT_SEEDS[0]]
    work = args.work_dir or Path(tempfile.mkdtemp(prefix="cabletrack-sim-"))
    show = (lambda urls: print(f"{urls['web_url']}  (log {urls['log']})", file=sys.stderr, flush=True)) \
        if args.show_urls else None
    status = 0
    for name in names:
        for seed in seeds:
            try:
                request = RunRequest(name, seed, args.preset, args.length_m, args.page, args.detector,
                                     tuple(args.serve_args))
                result = run(request, work, show)
            except RuntimeError as exc:
                print(f"cabletrack sim: {name} seed {seed}: {exc}", file=sys.stderr)
                status = 1
                continue
            if args.json:
                print(json.dumps(result), flush=True)
            else:
                print(summary_line(result), flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
