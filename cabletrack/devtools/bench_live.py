"""Load benchmark of the live service: ``cabletrack bench-live [--duration-s 60]``.

Runs ``cabletrack serve`` on a sample clip in real time (30 fps) with every sink busy:
a Rerun recording, the live gRPC server, 3 WebSocket readers, 1 WebSocket client that
never reads, 1 MJPEG reader and a 100 Hz steering poller. Reports the sustained fps,
capture-to-steering latency, the client-side /api/steering latency, the server's RSS over
time and the detector's share of the frame time, against the issue's targets.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

from cabletrack.devtools.loadgen import ClientStats, mjpeg_reader, sample_rss, serve, ws_never_reads, ws_reader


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


async def run_load(base: str, port: int, duration_s: float, warmup_s: float, process: psutil.Process) -> dict:
    ws_url = base.replace("http", "ws", 1) + "/api/ws"
    stop, stop_poller = asyncio.Event(), threading.Event()
    ws = [ClientStats(f"ws{i}") for i in range(3)]
    latencies: list[float] = []
    rss: list[tuple[float, float]] = []
    tasks = [asyncio.create_task(ws_reader(ws_url, stats, stop)) for stats in ws]
    tasks += [asyncio.create_task(ws_never_reads(ws_url, port, stop)),
              asyncio.create_task(mjpeg_reader(port, ClientStats("mjpeg"), stop)),
              asyncio.create_task(sample_rss(process, rss, stop))]
    poller = threading.Thread(target=steering_poller, args=(port, latencies, stop_poller), daemon=True)
    poller.start()
    async with httpx.AsyncClient(base_url=base) as client:
        await asyncio.sleep(warmup_s)
        start = (await client.get("/api/metrics")).json()
        del latencies[:]
        for stats in ws:
            stats.reset()
        t0 = time.monotonic()
        await asyncio.sleep(duration_s)
        end = (await client.get("/api/metrics")).json()
        elapsed = time.monotonic() - t0
    stop.set()
    stop_poller.set()
    poller.join(5)
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"start": start, "end": end, "elapsed_s": elapsed, "counts": {s.name: s.messages for s in ws},
            "steering_ms": latencies, "rss": rss}


def report(result: dict, source_fps: float) -> dict:
    end, start = result["end"], result["start"]
    fps = (end["frames"] - start["frames"]) / result["elapsed_s"]
    steering = np.array(result["steering_ms"])
    rss = np.array([mb for _, mb in result["rss"]])
    quarters = [float(q.mean()) for q in np.array_split(rss, 4)]
    latency = end["latency_ms"]
    figures = {
        "sustained_fps": fps, "source_fps": source_fps,
        "capture_to_steering_ms": {k: latency[k] for k in ("p50", "p95", "p99")},
        "steering_client_ms": {f"p{q}": float(np.percentile(steering, q)) for q in (50, 95, 99)},
        "steering_requests": len(steering),
        "rss_mb": {"peak": float(rss.max()), "quarter_means": quarters, "last": float(rss[-1])},
        "detector_share": end["detector_share"], "detect_ms": end["detect_ms"],
        "sink_drops": {name: s["dropped"] - start["sinks"][name]["dropped"] for name, s in end["sinks"].items()},
        "ws_messages": {k: v for k, v in result["counts"].items() if k.startswith("ws")},
    }
    targets = {
        "sustains the source fps": fps >= 0.97 * source_fps,
        "p95 capture->steering <= 15 ms": latency["p95"] <= 15.0,
        "/api/steering p99 <= 5 ms": figures["steering_client_ms"]["p99"] <= 5.0,
        # The first half includes Rerun's live buffer filling up to its limit, by design.
        "RSS flat (last quarter within 3% of the third)": quarters[3] <= 1.03 * quarters[2],
    }
    figures["targets"] = targets
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cabletrack bench-live", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", default="sway_drift",
                        help="sample clip or any source spec of cabletrack serve (default: %(default)s)")
    parser.add_argument("--duration-s", type=float, default=60.0,
                        help="measured time, s (default: %(default)s; 300 for the RSS target)")
    parser.add_argument("--warmup-s", type=float, default=5.0,
                        help="time with the load on before measuring, s (default: %(default)s)")
    parser.add_argument("--rerun-memory-limit", default="16MB",
                        help="Rerun's live gRPC buffer: RSS grows until it is full (by design), so keep it "
                             "small to see the plateau within the run")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="cabletrack-bench-") as recordings, \
            serve(args.source, "--record", str(Path(recordings) / "bench.rrd"),
                  "--rerun-memory-limit", args.rerun_memory_limit) as served:
        source = served.source
        result = asyncio.run(run_load(served.base_url, served.port, args.duration_s, args.warmup_s, served.process))
    figures = report(result, source["fps"])
    if args.json:
        print(json.dumps(figures))
        return 0
    c, s, r = figures["capture_to_steering_ms"], figures["steering_client_ms"], figures["rss_mb"]
    print(f"cabletrack live service, {args.source} at {source['fps']:.0f} fps, {args.duration_s:.0f} s, all sinks on")
    print(f"  sustained fps             {figures['sustained_fps']:.2f} of {figures['source_fps']:.2f}")
    print(f"  capture -> steering ms    p50 {c['p50']:.2f}  p95 {c['p95']:.2f}  p99 {c['p99']:.2f}")
    print(f"  GET /api/steering ms      p50 {s['p50']:.2f}  p95 {s['p95']:.2f}  p99 {s['p99']:.2f}"
          f"  ({figures['steering_requests']} requests at 100 Hz, keep-alive)")
    print(f"  server RSS MB             peak {r['peak']:.0f}  mean per quarter of the run "
          + " / ".join(f"{q:.0f}" for q in r["quarter_means"]))
    share = figures["detector_share"]
    print(f"  detector share of frame   {share * 100:.1f} %  (detect p50 {figures['detect_ms']['p50']:.2f} ms)"
          if share is not None else "  detector share of frame   n/a")
    print(f"  sink drops                {figures['sink_drops']}")
    print(f"  WebSocket messages        {figures['ws_messages']}")
    for name, ok in figures["targets"].items():
        print(f"  [{'ok' if ok else 'MISSED'}] {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
