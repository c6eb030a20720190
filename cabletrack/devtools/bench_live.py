"""Load benchmark of the live service: ``cabletrack bench-live [--resolution 1920x1080] [--duration-s 60]``.

Runs ``cabletrack serve`` on a clip in real time (30 fps) with every sink busy: a Rerun
recording, the live gRPC server, 3 WebSocket readers, 1 WebSocket client that never reads,
1 MJPEG reader, a 100 Hz steering poller and, unless ``--no-page``, the web page open in
headless Chromium. The clip is a sample clip (640x480), any source spec, or with
``--resolution`` the scenario rendered at that size into an MPEG-4 file first, so that the
server decodes a real video at that size. Reports the sustained fps, capture-to-steering
latency (from the start of the frame's read, so its decode counts) and the decode on its own,
the client-side /api/steering latency, the server's RSS over time, the detector's share of the
frame time and the CPU of the server and of the page, against the issue's targets.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

from cabletrack.detector.clips import write_clip
from cabletrack.devtools.loadgen import (ClientStats, OpenPage, Served, mjpeg_reader, sample_rss, serve, web_page,
                                         ws_never_reads, ws_reader)

CAPTURE_TO_STEERING_P95_MAX_MS = 10.0
STEERING_CLIENT_P99_MAX_MS = 5.0


def steering_poller(port: int, latencies_ms: list, stop: threading.Event, rate_hz: float = 100.0) -> None:
    """A vehicle controller's loop in its own thread: one keep-alive HTTP/1.1 connection and
    a bare request, so the figure is the server's latency rather than a client library's."""
    request = f"GET /api/steering HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode()
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        reader = sock.makefile("rb")
        period = 1.0 / rate_hz
        next_at = time.perf_counter()
        while not stop.is_set():
            start = time.perf_counter()
            sock.sendall(request)
            status = reader.readline()
            length = 0
            while (line := reader.readline()) not in (b"\r\n", b""):
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":")[1])
            json.loads(reader.read(length))
            latencies_ms.append((time.perf_counter() - start) * 1e3)
            if not status.startswith(b"HTTP/1.1 200"):
                raise RuntimeError(f"/api/steering answered {status!r}")
            next_at += period
            time.sleep(max(0.0, next_at - time.perf_counter()))


def render_clip(scenario: str, resolution: str, seconds: float, out_dir: Path) -> Path:
    """``scenario`` rendered at ``resolution`` ("COLSxROWS") into ``out_dir``, or the clip a
    previous run left there; its path."""
    cols, rows = map(int, resolution.lower().split("x"))
    clip_dir = out_dir / f"{scenario}-{cols}x{rows}-{seconds:g}s"
    video = clip_dir / f"{scenario}.mp4"
    if not video.is_file():
        print(f"rendering {scenario} at {cols}x{rows}, {seconds:g} s, into {clip_dir} ...", file=sys.stderr)
        video = write_clip(scenario, clip_dir, seconds=seconds, shape=(rows, cols)).video
    return video


async def run_load(base: str, port: int, duration_s: float, warmup_s: float, process: psutil.Process,
                   page: OpenPage | None) -> dict:
    ws_url = base.replace("http", "ws", 1) + "/api/ws"
    stop, stop_poller = asyncio.Event(), threading.Event()
    ws = [ClientStats(f"ws{i}") for i in range(3)]
    mjpeg = ClientStats("mjpeg")
    latencies: list[float] = []
    rss: list[tuple[float, float]] = []
    tasks = [asyncio.create_task(ws_reader(ws_url, stats, stop)) for stats in ws]
    tasks += [asyncio.create_task(ws_never_reads(ws_url, port, stop)),
              asyncio.create_task(mjpeg_reader(port, mjpeg, stop)),
              asyncio.create_task(sample_rss(process, rss, stop))]
    poller = threading.Thread(target=steering_poller, args=(port, latencies, stop_poller), daemon=True)
    poller.start()

    async def snapshot(client: httpx.AsyncClient) -> dict:
        machine = psutil.cpu_times()
        return {"metrics": (await client.get("/api/metrics")).json(), "at": time.monotonic(),
                "page_frame": await page.frame_index() if page else None,
                "server_cpu_s": sum(process.cpu_times()[:2]), "page_cpu_s": page.cpu_s() if page else None,
                "machine_cpu_s": sum(machine) - machine.idle - machine.iowait}

    async with httpx.AsyncClient(base_url=base) as client:
        await asyncio.sleep(warmup_s)
        start = await snapshot(client)
        del latencies[:]
        for stats in (*ws, mjpeg):
            stats.reset()
        await asyncio.sleep(duration_s)
        end = await snapshot(client)
    stop.set()
    stop_poller.set()
    poller.join(5)
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"start": start, "end": end, "counts": {s.name: s.messages for s in (*ws, mjpeg)},
            "steering_ms": latencies, "rss": rss, "page_errors": page.errors if page else None}


async def run_bench(served: Served, duration_s: float, warmup_s: float, with_page: bool) -> dict:
    """:func:`run_load`, with the web page open throughout when ``with_page``."""
    if not with_page:
        return await run_load(served.base_url, served.port, duration_s, warmup_s, served.process, None)
    async with web_page(served.base_url + "/") as page:
        return await run_load(served.base_url, served.port, duration_s, warmup_s, served.process, page)


def _cpu_percent(result: dict, key: str) -> float | None:
    """CPU over the measured window, % of one core."""
    start, end = result["start"], result["end"]
    if start[key] is None:
        return None
    return 100.0 * (end[key] - start[key]) / (end["at"] - start["at"])


def report(result: dict, source_fps: float, frame_shape: list[int] | None) -> dict:
    elapsed_s = result["end"]["at"] - result["start"]["at"]
    end, start = result["end"]["metrics"], result["start"]["metrics"]
    fps = (end["frames"] - start["frames"]) / elapsed_s
    steering = np.array(result["steering_ms"])
    rss = np.array([mb for _, mb in result["rss"]])
    quarters = [float(q.mean()) for q in np.array_split(rss, 4)]
    latency = end["latency_ms"]
    figures = {
        "sustained_fps": fps, "source_fps": source_fps, "frame_shape": frame_shape,
        "capture_to_steering_ms": {k: latency[k] for k in ("p50", "p95", "p99")},
        "decode_ms": end["decode_ms"],
        "steering_client_ms": {f"p{q}": float(np.percentile(steering, q)) for q in (50, 95, 99)},
        "steering_requests": len(steering),
        "rss_mb": {"peak": float(rss.max()), "quarter_means": quarters, "last": float(rss[-1])},
        "detector_share": end["detector_share"], "detect_ms": end["detect_ms"],
        "sink_drops": {name: s["dropped"] - start["sinks"][name]["dropped"] for name, s in end["sinks"].items()},
        "ws_messages": {k: v for k, v in result["counts"].items() if k.startswith("ws")},
        "mjpeg_frames": result["counts"]["mjpeg"],
        "page": None if result["page_errors"] is None else {
            "fps": (result["end"]["page_frame"] - result["start"]["page_frame"]) / elapsed_s,
            "errors": result["page_errors"]},
        "cpu_percent": {"server": _cpu_percent(result, "server_cpu_s"), "page": _cpu_percent(result, "page_cpu_s"),
                        "machine": _cpu_percent(result, "machine_cpu_s"), "cores": psutil.cpu_count()},
    }
    # CPU per frame served hardly depends on how many cores other work leaves free, where fps does.
    frames = end["frames"] - start["frames"]
    figures["cpu_ms_per_frame"] = {
        name: None if pct is None or not frames else pct * 10.0 * elapsed_s / frames
        for name, pct in (("server", figures["cpu_percent"]["server"]), ("page", figures["cpu_percent"]["page"]))}
    targets = {
        "sustains the source fps": fps >= 0.97 * source_fps,
        f"p95 capture->steering <= {CAPTURE_TO_STEERING_P95_MAX_MS:g} ms":
            latency["p95"] <= CAPTURE_TO_STEERING_P95_MAX_MS,
        f"/api/steering p99 <= {STEERING_CLIENT_P99_MAX_MS:g} ms":
            figures["steering_client_ms"]["p99"] <= STEERING_CLIENT_P99_MAX_MS,
        # The first half includes Rerun's live buffer filling up to its limit, by design.
        "RSS flat (last quarter within 3% of the third)": quarters[3] <= 1.03 * quarters[2],
    }
    figures["targets"] = targets
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cabletrack bench-live", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", default="sway_drift",
                        help="sample clip or any source spec of cabletrack serve; with --resolution, the "
                             "scenario to render (default: %(default)s)")
    parser.add_argument("--resolution", metavar="COLSxROWS",
                        help="render --source's scenario at this size (1920x1080, 3840x2160) into an MPEG-4 "
                             "clip and serve that")
    parser.add_argument("--clip-seconds", type=float, default=3.0,
                        help="length of the rendered clip, which loops, s (default: %(default)s)")
    parser.add_argument("--clip-dir", type=Path,
                        help="keep rendered clips here and reuse them (default: a temporary folder)")
    parser.add_argument("--page", action=argparse.BooleanOptionalAction, default=True,
                        help="keep the web page open in headless Chromium for the run (default: on)")
    parser.add_argument("--duration-s", type=float, default=60.0,
                        help="measured time, s (default: %(default)s; 300 for the RSS target)")
    parser.add_argument("--warmup-s", type=float, default=5.0,
                        help="time with the load on before measuring, s (default: %(default)s)")
    parser.add_argument("--rerun-memory-limit", default="16MB",
                        help="Rerun's live gRPC buffer: RSS grows until it is full (by design), so keep it "
                             "small to see the plateau within the run")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="cabletrack-bench-") as scratch:
        source_spec = args.source
        if args.resolution:
            source_spec = str(render_clip(args.source, args.resolution, args.clip_seconds,
                                          args.clip_dir or Path(scratch)))
        with serve(source_spec, "--record", str(Path(scratch) / "bench.rrd"),
                   "--rerun-memory-limit", args.rerun_memory_limit) as served:
            source = served.source
            result = asyncio.run(run_bench(served, args.duration_s, args.warmup_s, args.page))
            frame_shape = httpx.get(served.base_url + "/api/steering").json()["frame_shape"]
    figures = report(result, source["fps"], frame_shape)
    if args.json:
        print(json.dumps(figures))
        return 0
    c, s, r = figures["capture_to_steering_ms"], figures["steering_client_ms"], figures["rss_mb"]
    d, cpu, page = figures["decode_ms"], figures["cpu_percent"], figures["page"]
    size = f"{frame_shape[1]}x{frame_shape[0]}" if frame_shape else "?"
    print(f"cabletrack live service, {args.resolution and Path(source_spec).name or args.source} ({size}) at "
          f"{source['fps']:.0f} fps, {args.duration_s:.0f} s, all sinks on, "
          + ("the web page open" if page else "no web page"))
    print(f"  sustained fps             {figures['sustained_fps']:.2f} of {figures['source_fps']:.2f}")
    print(f"  capture -> steering ms    p50 {c['p50']:.2f}  p95 {c['p95']:.2f}  p99 {c['p99']:.2f}  (decode counted)")
    print(f"  decode ms                 p50 {d['p50']:.2f}  p95 {d['p95']:.2f}  p99 {d['p99']:.2f}")
    print(f"  GET /api/steering ms      p50 {s['p50']:.2f}  p95 {s['p95']:.2f}  p99 {s['p99']:.2f}"
          f"  ({figures['steering_requests']} requests at 100 Hz, keep-alive)")
    print(f"  server RSS MB             peak {r['peak']:.0f}  mean per quarter of the run "
          + " / ".join(f"{q:.0f}" for q in r["quarter_means"]))
    share = figures["detector_share"]
    print(f"  detector share of frame   {share * 100:.1f} %  (detect p50 {figures['detect_ms']['p50']:.2f} ms)"
          if share is not None else "  detector share of frame   n/a")
    print(f"  sink drops                {figures['sink_drops']}")
    print(f"  WebSocket messages        {figures['ws_messages']}  MJPEG frames {figures['mjpeg_frames']}")
    if page:
        print(f"  web page                  {page['fps']:.2f} frames shown per s, {len(page['errors'])} script errors")
    per_frame = figures["cpu_ms_per_frame"]
    print(f"  CPU, % of one core        server {cpu['server']:.0f}"
          + (f", page {cpu['page']:.0f}" if cpu["page"] is not None else "")
          + f"; the whole machine {cpu['machine']:.0f} of {100 * cpu['cores']}")
    print(f"  CPU ms per frame          server {per_frame['server']:.1f}"
          + (f", page {per_frame['page']:.1f}" if per_frame["page"] is not None else ""))
    for name, ok in figures["targets"].items():
        print(f"  [{'ok' if ok else 'MISSED'}] {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
