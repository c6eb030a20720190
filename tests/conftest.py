"""Shared fixtures: a real ``cabletrack serve`` in a subprocess on free loopback ports."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parent.parent
SAMPLE_CLIP = "sway_drift"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def sample_truth(name: str = SAMPLE_CLIP) -> list[dict]:
    return json.loads((ROOT / "sample_videos" / f"{name}.json").read_text())["frames"]


def frames_after(server: "ServerProcess", version: int, n: int, timeout_s: float = 10.0) -> list[dict]:
    """The next ``n`` distinct frames (from /api/steering) made with params ``version`` or later."""
    seen: dict[int, dict] = {}

    def enough():
        s = server.steering()
        if s["params_version"] is not None and s["params_version"] >= version:
            seen[s["frame_index"]] = s
        return len(seen) >= n
    server.wait_for(enough, timeout_s=timeout_s, what=f"{n} frames with params version {version}")
    return list(seen.values())


def on_the_cable(frames: list[dict], tolerance_px: float = 8.0) -> int:
    """How many of the sample clip's steering answers are reliable and within ``tolerance_px``
    of the truth's steering column."""
    truths = sample_truth()
    return sum(s["reliable"] and abs(s["steering_x_px"] - truths[s["source_frame"]]["steering_x_px"])
               < tolerance_px for s in frames)


class MjpegCamera:
    """An HTTP MJPEG camera (multipart/x-mixed-replace, as IP cameras serve) on a fixed port.

    ``stop`` closes the listening socket and every connection, like a camera losing power;
    ``stall`` keeps the connections open but sends nothing, like a hung encoder.
    """

    def __init__(self, port: int, jpegs: list[bytes], fps: float = 30.0):
        self.port, self.jpegs, self.period_s = port, jpegs, 1.0 / fps
        self.stalled = threading.Event()
        self._server: ThreadingHTTPServer | None = None

    def start(self) -> None:
        camera = self
        self._stopping = threading.Event()

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                i = 0
                try:
                    while not camera._stopping.is_set():
                        if camera.stalled.is_set():
                            time.sleep(0.05)
                            continue
                        jpeg = camera.jpegs[i % len(camera.jpegs)]
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\n"
                                         + f"Content-Length: {len(jpeg)}\r\n\r\n".encode() + jpeg + b"\r\n")
                        i += 1
                        time.sleep(camera.period_s)
                except OSError:
                    pass  # the client went away

        ThreadingHTTPServer.allow_reuse_address = True
        self._server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self._server.daemon_threads = True
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def stop(self) -> None:
        self._stopping.set()
        self._server.shutdown()
        self._server.server_close()
        time.sleep(2 * self.period_s)  # handlers leave their loop and close their connections


class ServerProcess:
    """``cabletrack serve`` with its own data dir; ``stop`` ends it with SIGTERM (as Ctrl-C would)."""

    def __init__(self, data_dir: Path, *args: str, env: dict[str, str] | None = None, preexec_fn=None,
                 program: tuple[str, ...] = (sys.executable, "-m", "cabletrack"), cwd: Path = ROOT,
                 ready_timeout_s: float = 60.0):
        self.port, self.grpc_port, self.viser_port = free_port(), free_port(), free_port()
        self.data_dir = data_dir
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = data_dir / "server.log"
        data_dir.mkdir(parents=True, exist_ok=True)
        command = [*program, "serve", "--host", "127.0.0.1", "--port", str(self.port),
                   "--rerun-grpc-port", str(self.grpc_port), "--data-dir", str(data_dir), *args]
        if "--viser-port" not in args:
            command += ["--viser-port", str(self.viser_port)]
        if "--rerun-web-viewer" in args:
            command.remove("--rerun-web-viewer")
        else:
            command.append("--no-rerun-web-viewer")
        self._log = open(self.log_path, "wb")
        self.process = subprocess.Popen(command, cwd=cwd, stdout=self._log, stderr=subprocess.STDOUT,
                                        env={**os.environ, **(env or {})}, preexec_fn=preexec_fn)
        self.client = httpx.Client(base_url=self.url, timeout=10.0)
        self._wait_ready(ready_timeout_s)

    def _wait_ready(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                if self.client.get("/api/health").status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        self.kill()
        raise RuntimeError(f"server did not come up in {timeout_s} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for(self, predicate, timeout_s: float = 10.0, interval_s: float = 0.05, what: str = "condition"):
        """Poll ``predicate()`` until it returns something truthy; returns that value."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(interval_s)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    def steering(self) -> dict:
        response = self.client.get("/api/steering")
        response.raise_for_status()
        return response.json()

    def stop(self, timeout_s: float = 15.0) -> float:
        """SIGTERM and wait; returns how long the shutdown took, s."""
        self.client.close()
        if self.process.poll() is not None:
            return 0.0
        start = time.monotonic()
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"server did not stop within {timeout_s} s:\n{self.log()[-3000:]}")
        finally:
            self._log.close()
        return time.monotonic() - start

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        self._log.close()


@pytest.fixture
def start_server(tmp_path):
    """Factory: ``start_server(*cli_args, env=...)``; every server started is stopped at the end."""
    servers: list[ServerProcess] = []

    def start(*args: str, env: dict[str, str] | None = None, data_dir: Path | None = None, **kwargs):
        server = ServerProcess(data_dir or tmp_path / f"server{len(servers)}", *args, env=env, **kwargs)
        servers.append(server)
        return server
    yield start
    for server in servers:
        server.kill()


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    """One server per test module, playing the sample clip in real time with default params."""
    server = ServerProcess(tmp_path_factory.mktemp("live"), "--source", SAMPLE_CLIP)
    yield server
    server.kill()
