"""Load and slow clients on the live service: ``cabletrack stress [--duration-s 60] [--json]``.

Runs ``cabletrack serve`` on a sample clip in real time (30 fps) over loopback, in three phases:

1. unloaded (``--baseline-s``): no client; the detector's fps to compare with;
2. control (``--duration-s``): 50 WebSocket readers (``/api/ws``), 10 MJPEG readers and an
   open-loop steering load of 200 req/s (latency from each request's scheduled time, so a
   stall is not hidden by the requests it held back);
3. loaded (``--duration-s``): the same plus, per kind, one WebSocket client (``?arrays=1``, the
   largest messages, as the web page asks) and one MJPEG client that never read. The RSS
   growth from the control's end (just before they connect) to this phase's end bounds what
   they cost from above: it also holds the server's own slow drift, which the control's
   growth shows, and the control has already absorbed the readers' warm-up.

The fps comes from the server's own frame index and capture times, the RSS from its process.
Targets: loaded fps within 10 % of unloaded; every reader keeps receiving frames; the
never-reading clients grow the server's RSS by at most a few MB; the steering load is
delivered at its rate; no errors. The steering p99 is reported.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import time
from dataclasses import asdict, dataclass, replace

import httpx
import psutil
import websockets

from cabletrack.devtools.loadgen import (ClientStats, Served, SteeringProcess, loop_lag, mjpeg_never_reads, mjpeg_reader,
                         percentiles_ms, sample_rss, serve, ws_never_reads, ws_reader)

FPS_RATIO_MIN = 0.90
MAX_GAP_S = 1.0           # a reader that waits longer than this between frames has stalled
RSS_GROWTH_MAX_MB = 5.0   # "a few MB"
STEERING_RATE_MIN = 0.95  # of the scheduled rate, or the load was not applied
SETTLE_S = 3.0            # after clients connect or leave, before a phase's clock starts
# Rerun keeps a live buffer for late viewers that grows RSS until full (by design); a small
# one fills within seconds, before the loaded phase.
RERUN_MEMORY_LIMIT = "2MB"


@dataclass(frozen=True)
class Load:
    ws_clients: int = 50
    mjpeg_clients: int = 10
    steering_rate_hz: float = 200.0
    slow_clients: int = 1  # never-reading clients of each kind (WebSocket, MJPEG)


async def snapshot(api: httpx.AsyncClient, server: psutil.Process) -> dict:
    """The server's newest frame (index and capture time), its metrics, and the CPU time of the
    server, of this process and of the whole machine (the cores are shared with anything else running)."""
    steering = (await api.get("/api/steering")).json()
    machine = psutil.cpu_times()
    return {"frame_index": steering["frame_index"], "captured_at": steering["captured_at"],
            "metrics": (await api.get("/api/metrics")).json(), "at": time.monotonic(),
            "server_cpu_s": sum(server.cpu_times()[:2]), "client_cpu_s": sum(psutil.Process().cpu_times()[:2]),
            "machine_cpu_s": sum(machine) - machine.idle - machine.iowait}


async def measure(served: Served, load: Load, baseline_s: float, duration_s: float) -> dict:
    """The three phases; each is a ``[start, end]`` pair of snapshots. Raw samples for :func:`figures`."""
    stop = asyncio.Event()
    ws = [ClientStats(f"ws{i}") for i in range(load.ws_clients)]
    mjpeg = [ClientStats(f"mjpeg{i}") for i in range(load.mjpeg_clients)]
    steering = SteeringProcess(served.port, load.steering_rate_hz)
    rss: list[tuple[float, float]] = []
    lag_ms: list[float] = []
    async with httpx.AsyncClient(base_url=served.base_url, timeout=10.0) as api:
        async def phase(seconds: float) -> list[dict]:
            start = await snapshot(api, served.process)
            await asyncio.sleep(seconds)
            return [start, await snapshot(api, served.process)]

        rss_task = asyncio.create_task(sample_rss(served.process, rss, stop))
        unloaded = await phase(baseline_s)
        clients = [ws_reader(served.ws_url, s, stop) for s in ws]
        clients += [mjpeg_reader(served.port, s, stop) for s in mjpeg]
        tasks = [asyncio.create_task(c) for c in (*clients, loop_lag(lag_ms, stop))]
        await steering.start()
        await asyncio.sleep(SETTLE_S)
        for stats in (*ws, *mjpeg):
            stats.reset()
        control = await phase(duration_s)
        slow = [asyncio.create_task(c) for _ in range(load.slow_clients)
                for c in (ws_never_reads(served.ws_url + "?arrays=1", served.port, stop),
                          mjpeg_never_reads(served.port, stop))]
        await asyncio.sleep(SETTLE_S)
        del lag_ms[:]
        loaded = await phase(duration_s)
        received = [replace(s) for s in (*ws, *mjpeg)]  # as of the last snapshot, for frames_served
        stop.set()
        outcomes = await asyncio.gather(*tasks, rss_task, return_exceptions=True)
        slow_outcomes = await asyncio.gather(*slow, return_exceptions=True)
        steering_stats = await steering.stop()
    # A reader's failure is in its stats; the other tasks must end quietly. The server may
    # close a never-reading WebSocket (it answers no ping), which is fine.
    crashed = [f"{type(o).__name__}: {o}" for o in outcomes if isinstance(o, BaseException)]
    crashed += [f"{type(o).__name__}: {o}" for o in slow_outcomes
                if isinstance(o, BaseException) and not isinstance(o, websockets.ConnectionClosed)]
    return {"unloaded": unloaded, "loaded": loaded, "control": control,
            "ws": received[:load.ws_clients], "mjpeg": received[load.ws_clients:],
            "steering": steering_stats, "rss": rss, "lag_ms": lag_ms, "crashed": crashed}


def _fps(phase: list[dict]) -> float:
    start, end = phase
    return (end["frame_index"] - start["frame_index"]) / (end["captured_at"] - start["captured_at"])


def _cpu_percent(phase: list[dict], key: str) -> float:
    start, end = phase
    return 100.0 * (end[key] - start[key]) / (end["at"] - start["at"])


def _readers(stats: list[ClientStats]) -> dict:
    counts = [s.messages for s in stats]
    return {"clients": len(stats), "min": min(counts, default=0), "median": statistics.median(counts or [0]),
            "max_gap_s": max((s.max_gap_s for s in stats), default=0.0)}


def _rss_at(rss: list[tuple[float, float]], phase: list[dict]) -> list[float]:
    """RSS MB nearest to the start, each quarter and the end of a phase."""
    start, end = phase[0]["at"], phase[1]["at"]
    marks = [start + (end - start) * k / 4 for k in range(5)]
    return [min(rss, key=lambda sample: abs(sample[0] - at))[1] for at in marks]


def figures(result: dict, load: Load) -> dict:
    unloaded, loaded, control = result["unloaded"], result["loaded"], result["control"]
    fps_unloaded, fps_loaded = _fps(unloaded), _fps(loaded)
    rss_loaded, rss_control = _rss_at(result["rss"], loaded), _rss_at(result["rss"], control)
    growth_loaded, growth_control = rss_loaded[-1] - rss_loaded[0], rss_control[-1] - rss_control[0]
    # From just before the never-reading clients connected to the end: their connections, the
    # settling time and the whole phase. Not detrended: the drift is too uneven to extrapolate.
    growth_slow = rss_loaded[-1] - rss_control[-1]
    steering = {"rate_hz": load.steering_rate_hz, **result["steering"].window(loaded[0]["at"], loaded[1]["at"])}
    stream_end = loaded[1]["metrics"]["sinks"]["stream"]
    ws, mjpeg = _readers(result["ws"]), _readers(result["mjpeg"])
    errors = ([f"steering: {e}" for e in steering.pop("errors")]
              + [f"{s.name}: {s.error}" for s in result["ws"] + result["mjpeg"] if s.error]
              + [f"client task: {c}" for c in result["crashed"]])
    out = {
        "load": asdict(load), "source_fps": loaded[1]["metrics"]["source_fps"],
        "unloaded_s": unloaded[1]["at"] - unloaded[0]["at"], "loaded_s": loaded[1]["at"] - loaded[0]["at"],
        "fps": {"unloaded": fps_unloaded, "loaded": fps_loaded, "ratio": fps_loaded / fps_unloaded},
        # The server keeps these over its last 2000 frames (about 67 s at 30 fps).
        "detect_ms": {"unloaded": unloaded[1]["metrics"]["detect_ms"], "loaded": loaded[1]["metrics"]["detect_ms"]},
        "capture_to_steering_ms": {"unloaded": unloaded[1]["metrics"]["latency_ms"],
                                   "loaded": loaded[1]["metrics"]["latency_ms"]},
        "steering": steering,
        # Readers count over the control and the loaded phase, against the frames served meanwhile.
        "frames_served": loaded[1]["frame_index"] - control[0]["frame_index"],
        "ws_messages": ws, "mjpeg_frames": mjpeg,
        "slow_clients_attached_at_end": {"ws": stream_end["ws_clients"] - load.ws_clients,
                                         "mjpeg": stream_end["mjpeg_clients"] - load.mjpeg_clients,
                                         "of": load.slow_clients},
        "rss_mb": {"unloaded_start_end": _rss_at(result["rss"], unloaded)[::4],
                   "loaded_start_quarters_end": rss_loaded, "loaded_growth": growth_loaded,
                   "control_start_end": rss_control[::4], "control_growth": growth_control,
                   "slow_clients_growth": growth_slow},
        "cpu_percent_of_one_core": {"server": _cpu_percent(loaded, "server_cpu_s"),
                                    "readers": _cpu_percent(loaded, "client_cpu_s"),
                                    "steering_load": result["steering"].cpu_percent,
                                    "machine": _cpu_percent(loaded, "machine_cpu_s")},
        "readers_loop_lag_ms": percentiles_ms(result["lag_ms"]),
        "sink_drops": {name: sink["dropped"] - loaded[0]["metrics"]["sinks"].get(name, {"dropped": 0})["dropped"]
                       for name, sink in loaded[1]["metrics"]["sinks"].items()},
        "errors": errors,
    }
    out["targets"] = {
        f"loaded fps within {100 - FPS_RATIO_MIN * 100:.0f} % of unloaded": out["fps"]["ratio"] >= FPS_RATIO_MIN,
        f"every reader kept receiving (no gap over {MAX_GAP_S:.0f} s)":
            all(r["min"] > 0 and r["max_gap_s"] <= MAX_GAP_S for r in (ws, mjpeg) if r["clients"]),
        f"never-reading clients grow RSS by <= {RSS_GROWTH_MAX_MB:.0f} MB":
            out["rss_mb"]["slow_clients_growth"] <= RSS_GROWTH_MAX_MB,
        f"steering delivered at >= {STEERING_RATE_MIN * 100:.0f} % of its rate":
            steering["achieved_hz"] >= STEERING_RATE_MIN * load.steering_rate_hz,
        "no errors": not errors,
    }
    return out


def run_stress(load: Load = Load(), duration_s: float = 60.0, baseline_s: float = 15.0,
               warmup_s: float = 5.0, source: str = "sway_drift") -> dict:
    """Start a server, measure its three phases, stop it; the figures with their targets."""
    with serve(source, "--rerun-memory-limit", RERUN_MEMORY_LIMIT) as served:
        time.sleep(warmup_s)  # the first frames compile and allocate
        result = asyncio.run(measure(served, load, baseline_s, duration_s))
    return {"source": source, **figures(result, load)}


def _ms(p: dict | None, keys: tuple[str, ...] = ("p50", "p99")) -> str:
    return "n/a" if not p or p[keys[0]] is None else " / ".join(f"{p[k]:.2f}" for k in keys)


def format_figures(f: dict) -> str:
    load, s, r, cpu = f["load"], f["steering"], f["rss_mb"], f["cpu_percent_of_one_core"]
    attached, rss = f["slow_clients_attached_at_end"], r["loaded_start_quarters_end"]
    lines = [
        f"cabletrack under load: {f['source']} at {f['source_fps']:.0f} fps over loopback; "
        f"{f['unloaded_s']:.0f} s unloaded, {f['loaded_s']:.0f} s loaded ({load['ws_clients']} WebSocket "
        f"+ {load['mjpeg_clients']} MJPEG readers, GET /api/steering at {load['steering_rate_hz']:.0f} req/s, "
        f"{load['slow_clients']} WebSocket + {load['slow_clients']} MJPEG never reading) after "
        f"{f['loaded_s']:.0f} s of control (the same without the never-reading clients)",
        f"  detector fps              unloaded {f['fps']['unloaded']:.2f}  loaded {f['fps']['loaded']:.2f}"
        f"  ratio {f['fps']['ratio']:.3f}",
        f"  detect ms p50 / p99       unloaded {_ms(f['detect_ms']['unloaded'])}  loaded {_ms(f['detect_ms']['loaded'])}",
        f"  capture->steering ms      unloaded {_ms(f['capture_to_steering_ms']['unloaded'])}"
        f"  loaded {_ms(f['capture_to_steering_ms']['loaded'])}  (p50 / p99)",
        f"  GET /api/steering ms      p50 / p95 / p99 / max {_ms(s['latency_ms'], ('p50', 'p95', 'p99', 'max'))}"
        f"  from the scheduled time; {s['answered']} of {s['scheduled']} answered, "
        f"{s['achieved_hz']:.1f} of {s['rate_hz']:.0f} req/s",
        *(f"  {label:<25} {g['clients']} clients: min {g['min']}  median {g['median']:.0f}  of "
          f"{f['frames_served']} frames served (control + loaded); longest gap {g['max_gap_s']:.2f} s"
          for label, g in (("WebSocket messages", f["ws_messages"]), ("MJPEG frames", f["mjpeg_frames"]))),
        f"  never-reading clients     still attached at the loaded phase's end: WebSocket {attached['ws']}"
        f"/{attached['of']}, MJPEG {attached['mjpeg']}/{attached['of']}",
        f"  server RSS MB             loaded: start {rss[0]:.1f}, quarters " + " / ".join(f"{mb:.1f}" for mb in rss[1:4])
        + f", end {rss[4]:.1f} ({r['loaded_growth']:+.1f}); control {r['control_start_end'][0]:.1f} -> "
        f"{r['control_start_end'][1]:.1f} ({r['control_growth']:+.1f}); unloaded {r['unloaded_start_end'][0]:.1f} -> "
        f"{r['unloaded_start_end'][1]:.1f}",
        f"  growth from never-readers {r['slow_clients_growth']:+.1f} MB at most (from the control's end, "
        f"before they connected, to the loaded end; the server's own drift included)",
        f"  CPU, % of one core        server {cpu['server']:.0f}, readers {cpu['readers']:.0f}, steering load "
        f"{cpu['steering_load']:.0f}; the whole machine {cpu['machine']:.0f} of {100 * psutil.cpu_count()}",
        f"  readers' loop lag ms      p50 / p99 / max {_ms(f['readers_loop_lag_ms'], ('p50', 'p99', 'max'))}",
        f"  sink drops (loaded)       {f['sink_drops']}",
        f"  errors                    {len(f['errors'])}" + "".join(f"\n    {e}" for e in f["errors"][:10]),
    ]
    lines += [f"  [{'PASS' if ok else 'MISS'}] {name}" for name, ok in f["targets"].items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cabletrack stress", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration-s", type=float, default=60.0,
                        help="length of the loaded phase, and of the control phase, s (default: %(default)s)")
    parser.add_argument("--baseline-s", type=float, default=15.0,
                        help="length of the unloaded phase before them, s (default: %(default)s)")
    parser.add_argument("--ws-clients", type=int, default=Load.ws_clients,
                        help="WebSocket readers of /api/ws (default: %(default)s)")
    parser.add_argument("--mjpeg-clients", type=int, default=Load.mjpeg_clients,
                        help="MJPEG readers of /api/stream.mjpg (default: %(default)s)")
    parser.add_argument("--steering-rate-hz", type=float, default=Load.steering_rate_hz,
                        help="open-loop GET /api/steering rate, requests/s (default: %(default)s)")
    parser.add_argument("--slow-clients", type=int, default=Load.slow_clients,
                        help="never-reading clients of each kind")
    parser.add_argument("--source", default="sway_drift",
                        help="sample clip or any source spec of cabletrack serve (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args(argv)
    load = Load(args.ws_clients, args.mjpeg_clients, args.steering_rate_hz, args.slow_clients)
    figures_ = run_stress(load, args.duration_s, args.baseline_s, source=args.source)
    print(json.dumps(figures_) if args.json else format_figures(figures_))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
