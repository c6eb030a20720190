"""Load-generation parts shared by ``cabletrack bench-live`` and ``cabletrack stress``.

A real ``cabletrack serve`` (``cabletrack.served``) with its process for RSS and CPU, and asyncio clients that
are cheap enough to run by the dozen on the same two cores as the server: WebSocket readers,
an MJPEG reader on raw streams, clients that never read, an open-loop steering load (in a
process of its own), RSS sampling, a probe of the client's own event-loop lag, and the web
page itself in headless Chromium.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import socket
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil
import websockets

from cabletrack import served
from cabletrack.app.api.stream import BOUNDARY

HOST = "127.0.0.1"
MJPEG_BOUNDARY = f"--{BOUNDARY}\r\n".encode()
SLOW_CLIENT_RCVBUF_BYTES = 4096  # a never-reading client's socket fills after a frame or two


def percentiles_ms(samples_ms: list[float]) -> dict[str, float | None]:
    """p50, p95, p99 and max, or all None without samples."""
    if not samples_ms:
        return {"p50": None, "p95": None, "p99": None, "max": None}
    p50, p95, p99 = np.percentile(samples_ms, [50, 95, 99])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99), "max": float(max(samples_ms))}


@dataclass
class Served:
    """A running server: where it listens and its process, for RSS and CPU."""

    base_url: str
    port: int
    process: psutil.Process
    source: dict  # GET /api/source once it played

    @property
    def ws_url(self) -> str:
        return self.base_url.replace("http", "ws", 1) + "/api/ws"


@contextmanager
def serve(source: str, *extra_args: str, env: dict[str, str] | None = None,
          start_timeout_s: float = 60.0) -> Iterator[Served]:
    """``cabletrack.served.serve`` with the server's process for RSS and CPU."""
    with served.serve(source, *extra_args, env=env, start_timeout_s=start_timeout_s) as running:
        yield Served(running.base_url, running.port, psutil.Process(running.process.pid), running.source)


@dataclass
class ClientStats:
    """What one streaming client saw since the last ``reset``."""

    name: str
    messages: int = 0
    max_gap_s: float = 0.0   # longest wait between two messages: a stall shows here
    error: str | None = None  # set when the connection failed or ended before the stop
    _last_at: float | None = field(default=None, repr=False)

    def received(self, count: int = 1) -> None:
        now = time.monotonic()
        if self._last_at is not None:
            self.max_gap_s = max(self.max_gap_s, now - self._last_at)
        self._last_at = now
        self.messages += count

    def reset(self) -> None:
        self.messages, self.max_gap_s, self._last_at = 0, 0.0, None


async def ws_reader(url: str, stats: ClientStats, stop: asyncio.Event) -> None:
    """Read every message as it comes (the library's defaults, as a browser would connect)."""
    try:
        async with websockets.connect(url, max_size=2**24) as ws:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 1.0)
                except TimeoutError:
                    continue
                stats.received()
    except (OSError, websockets.WebSocketException) as exc:
        if not stop.is_set():
            stats.error = f"{type(exc).__name__}: {exc}"


def _slow_socket() -> socket.socket:
    """A socket whose small receive buffer fills quickly, so the server must hold or skip frames."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SLOW_CLIENT_RCVBUF_BYTES)
    sock.setblocking(False)
    return sock


async def ws_never_reads(url: str, port: int, stop: asyncio.Event) -> None:
    """Open a WebSocket, then never read from it (nor answer the server's pings)."""
    sock = _slow_socket()
    await asyncio.get_running_loop().sock_connect(sock, (HOST, port))
    # It cannot read the server's answer to its close either: do not wait long for it.
    async with websockets.connect(url, sock=sock, max_queue=1, close_timeout=0.5) as ws:
        ws.transport.pause_reading()
        await stop.wait()


async def _read_status(reader: asyncio.StreamReader) -> tuple[bytes, dict[bytes, bytes]]:
    """The status line and the lower-cased headers of one HTTP/1.1 response."""
    head = await reader.readuntil(b"\r\n\r\n")
    status, *lines = head[:-4].split(b"\r\n")
    headers = dict(line.split(b": ", 1) for line in lines)
    return status, {k.lower(): v for k, v in headers.items()}


async def mjpeg_reader(port: int, stats: ClientStats, stop: asyncio.Event) -> None:
    """Read ``/api/stream.mjpg`` on a raw stream and count its JPEG parts: an HTTP client library
    would cost more CPU per frame than the server spends sending it."""
    try:
        reader, writer = await asyncio.open_connection(HOST, port)
    except OSError as exc:
        stats.error = f"{type(exc).__name__}: {exc}"
        return
    try:
        writer.write(f"GET /api/stream.mjpg HTTP/1.1\r\nHost: {HOST}:{port}\r\n\r\n".encode())
        status, headers = await _read_status(reader)
        if not status.startswith(b"HTTP/1.1 200") or headers.get(b"transfer-encoding") != b"chunked":
            stats.error = f"unexpected response {status!r} {headers}"
            return
        while not stop.is_set():
            # The server writes each part as one chunk: "<size hex>\r\n<part>\r\n".
            size = int((await reader.readuntil(b"\r\n"))[:-2], 16)
            if size == 0:
                if not stop.is_set():
                    stats.error = "the server ended the stream"
                return
            stats.received((await reader.readexactly(size + 2)).count(MJPEG_BOUNDARY))
    except (OSError, asyncio.IncompleteReadError, ValueError) as exc:
        if not stop.is_set():
            stats.error = f"{type(exc).__name__}: {exc}"
    finally:
        writer.close()


async def mjpeg_never_reads(port: int, stop: asyncio.Event) -> None:
    """Ask for the MJPEG stream, then never read the answer."""
    loop = asyncio.get_running_loop()
    with _slow_socket() as sock:
        await loop.sock_connect(sock, (HOST, port))
        await loop.sock_sendall(sock, f"GET /api/stream.mjpg HTTP/1.1\r\nHost: {HOST}:{port}\r\n\r\n".encode())
        await stop.wait()


@dataclass
class SteeringStats:
    """Every ``GET /api/steering`` of a run, by due time (monotonic s, the same clock in every
    process of this machine). Latency counts from the due time: a stalled answer delays the
    requests behind it, and that shows."""

    due_s: list[float] = field(default_factory=list)
    answered: list[tuple[float, float]] = field(default_factory=list)  # (due s, latency ms)
    failed: list[tuple[float, str]] = field(default_factory=list)      # (due s, what went wrong)
    cpu_percent: float | None = None  # the steering process's own CPU over its run, % of one core

    def window(self, start_s: float, end_s: float) -> dict:
        """The requests due in ``[start_s, end_s)``: counts, achieved rate, latency, errors."""
        latency_ms = [ms for due, ms in self.answered if start_s <= due < end_s]
        return {"scheduled": sum(start_s <= due < end_s for due in self.due_s), "answered": len(latency_ms),
                "achieved_hz": len(latency_ms) / (end_s - start_s), "latency_ms": percentiles_ms(latency_ms),
                "errors": [error for due, error in self.failed if start_s <= due < end_s]}


async def steering_load(port: int, rate_hz: float, stats: SteeringStats, stop: asyncio.Event,
                        connections: int = 8) -> None:
    """Open-loop: requests are due at ``rate_hz`` whether or not earlier ones answered, over a pool
    of keep-alive connections (a request waits for a free one, and its latency counts that wait)."""
    request = f"GET /api/steering HTTP/1.1\r\nHost: {HOST}:{port}\r\n\r\n".encode()
    pool: asyncio.Queue = asyncio.Queue()
    for _ in range(connections):
        pool.put_nowait(await asyncio.open_connection(HOST, port))

    async def one(due: float) -> None:
        reader, writer = await pool.get()
        try:
            writer.write(request)
            status, headers = await _read_status(reader)
            json.loads(await reader.readexactly(int(headers[b"content-length"])))
            if status.startswith(b"HTTP/1.1 200"):
                stats.answered.append((due, (time.monotonic() - due) * 1e3))
            else:
                stats.failed.append((due, status.decode(errors="replace")))
        except (OSError, asyncio.IncompleteReadError, KeyError, ValueError) as exc:
            stats.failed.append((due, f"{type(exc).__name__}: {exc}"))
            writer.close()
            try:
                reader, writer = await asyncio.open_connection(HOST, port)
            except OSError as reconnect:
                stats.failed.append((due, f"reconnect: {type(reconnect).__name__}: {reconnect}"))
                return  # the pool shrinks; later requests wait longer, which their latency shows
        pool.put_nowait((reader, writer))

    in_flight: set[asyncio.Task] = set()
    period_s = 1.0 / rate_hz
    due = time.monotonic()
    while not stop.is_set():
        while due <= time.monotonic():  # after a late wake-up, send every overdue request at once
            task = asyncio.create_task(one(due))
            in_flight.add(task)
            task.add_done_callback(in_flight.discard)
            stats.due_s.append(due)
            due += period_s
        await asyncio.sleep(due - time.monotonic())
    if in_flight:
        await asyncio.wait(in_flight, timeout=5.0)
    while not pool.empty():
        pool.get_nowait()[1].close()


class SteeringProcess:
    """:func:`steering_load` in a process of its own, so that its timing is not held up by the
    readers in this one (their event loop lags by tens of ms under the full load)."""

    def __init__(self, port: int, rate_hz: float):
        context = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self._conn, child = context.Pipe()
        self._process = context.Process(target=_steering_main, args=(child, port, rate_hz),
                                        name="steering-load", daemon=True)

    async def start(self) -> None:
        """Start it; returns once it sends requests."""
        self._process.start()
        await asyncio.to_thread(self._conn.recv)

    async def stop(self) -> SteeringStats:
        """Stop it; every request it made."""
        self._conn.send("stop")
        stats = await asyncio.to_thread(self._conn.recv)
        await asyncio.to_thread(self._process.join, 10.0)
        return stats


def _steering_main(conn, port: int, rate_hz: float) -> None:
    async def run() -> SteeringStats:
        loop, stop, stats = asyncio.get_running_loop(), asyncio.Event(), SteeringStats()

        def on_stop() -> None:
            loop.remove_reader(conn.fileno())  # or the readable pipe calls this on every turn
            stop.set()
        loop.add_reader(conn.fileno(), on_stop)
        conn.send("ready")
        await steering_load(port, rate_hz, stats, stop)
        return stats

    cpu_s, wall_s = sum(psutil.Process().cpu_times()[:2]), time.monotonic()
    stats = asyncio.run(run())
    stats.cpu_percent = 100.0 * (sum(psutil.Process().cpu_times()[:2]) - cpu_s) / (time.monotonic() - wall_s)
    conn.send(stats)


async def sample_rss(process: psutil.Process, samples: list[tuple[float, float]], stop: asyncio.Event,
                     interval_s: float = 0.5) -> None:
    """Append ``(monotonic s, RSS MB)`` of ``process`` every ``interval_s``."""
    while not stop.is_set():
        samples.append((time.monotonic(), process.memory_info().rss / 1e6))
        await asyncio.sleep(interval_s)


async def loop_lag(lag_ms: list[float], stop: asyncio.Event, interval_s: float = 0.01) -> None:
    """How late this event loop wakes up: when it is busy, client-side latencies include its lag."""
    loop = asyncio.get_running_loop()
    while not stop.is_set():
        due = loop.time() + interval_s
        await asyncio.sleep(interval_s)
        lag_ms.append((loop.time() - due) * 1e3)


CHROMIUM = Path("/usr/bin/chromium")  # Debian's: no browser is downloaded
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic")
PAGE_VIEWPORT = {"width": 1600, "height": 1000}


@dataclass
class OpenPage:
    """The web page open in headless Chromium: the frame index it shows, and its processes' CPU."""

    page: object  # playwright.async_api.Page
    errors: list[str]

    async def frame_index(self) -> int | None:
        """The frame index the page shows now, None before its first frame."""
        text = await self.page.locator("#frame-index").inner_text()
        return int(text) if text.isdigit() else None

    @staticmethod
    def cpu_s() -> float:
        """CPU time of every Chromium process this one started (browser, renderer, GPU, utility), s."""
        total = 0.0
        for child in psutil.Process().children(recursive=True):
            try:
                if "chrom" in child.name():
                    total += sum(child.cpu_times()[:2])
            except psutil.NoSuchProcess:
                pass
        return total


@asynccontextmanager
async def web_page(url: str) -> AsyncIterator[OpenPage]:
    """The page at ``url`` in Debian's headless Chromium through Playwright (the test extras),
    once it shows a frame; closed on exit. Raises ``RuntimeError`` when either is missing."""
    try:
        from playwright.async_api import async_playwright
    except ImportError:
        raise RuntimeError("the page needs playwright: run scripts/setup.sh test") from None
    if not CHROMIUM.is_file():
        raise RuntimeError(f"the page needs {CHROMIUM}: apt-get install chromium")
    async with async_playwright() as playwright:
        browser = await playwright.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS))
        try:
            page = await browser.new_page(viewport=PAGE_VIEWPORT)
            errors: list[str] = []
            page.on("pageerror", lambda error: errors.append(str(error)))
            await page.goto(url)
            await page.wait_for_function("/^\\d+$/.test(document.getElementById('frame-index').textContent)",
                                         timeout=30_000)
            yield OpenPage(page, errors)
        finally:
            await browser.close()
