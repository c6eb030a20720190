"""A real ``cabletrack serve`` in a subprocess on free loopback ports, for the tools that drive
one (``bench-live``, ``stress``, ``sim``). Standard library only: ``sim`` runs where only the
core and ``vehicle`` extras are installed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

from cabletrack.app.rerun_web import free_port

HOST = "127.0.0.1"
PACKAGE_DIR = Path(__file__).resolve().parent  # the server's working directory
STOP_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class ServedProcess:
    """A running server: where it listens, its process, data dir and log."""

    base_url: str
    port: int
    process: subprocess.Popen
    data_dir: Path
    log_path: Path
    source: dict  # GET /api/source once it played


def get_json(url: str, timeout_s: float = 10.0) -> object:
    with urllib.request.urlopen(url, timeout=timeout_s) as response:
        return json.loads(response.read())


@contextmanager
def serve(source: str, *extra_args: str, data_dir: Path | None = None, env: dict[str, str] | None = None,
          start_timeout_s: float = 60.0, log_level: str = "warning") -> Iterator[ServedProcess]:
    """Run ``cabletrack serve`` on ``source`` with its own ports until the source plays;
    SIGTERM (then kill) on exit. Its output goes to ``server.log`` in ``data_dir`` (a
    temporary folder when None), which a failed start quotes."""
    port = free_port()
    base_url = f"http://{HOST}:{port}"
    with ExitStack() as stack:
        if data_dir is None:
            data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cabletrack-served-")))
        data_dir.mkdir(parents=True, exist_ok=True)
        log_path = data_dir / "server.log"
        with open(log_path, "wb") as log:
            server = subprocess.Popen(
                [sys.executable, "-m", "cabletrack", "serve", "--source", source, "--host", HOST, "--port", str(port),
                 "--rerun-grpc-port", str(free_port()), "--viser-port", str(free_port()),
                 "--data-dir", str(data_dir), "--no-rerun-web-viewer", "--log-level", log_level, *extra_args],
                cwd=PACKAGE_DIR, env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL, stderr=log)
        try:
            deadline = time.monotonic() + start_timeout_s
            while True:
                try:
                    status = get_json(base_url + "/api/source")
                    if status["state"] == "playing":
                        break
                except (urllib.error.URLError, ConnectionError):
                    pass
                if server.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"server did not start:\n{log_path.read_text(errors='replace')[-2000:]}")
                time.sleep(0.2)
            yield ServedProcess(base_url, port, server, data_dir, log_path, status)
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
