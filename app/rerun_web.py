"""The Rerun web viewer, served by our own app at ``/rerun/`` so it respects ``--host``.

The SDK's ``serve_web_viewer`` always binds every interface. The viewer's files are
embedded in the ``rerun`` executable shipped with the wheel, so they are copied out once
per SDK version: a short-lived ``rerun --serve-web`` bound to loopback on a free port
serves them, we download them into the data dir, and the process ends.
"""

from __future__ import annotations

import logging
import shutil
import socket
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import rerun as rr

log = logging.getLogger("cabletrack.rerun")

ASSET_FILES = ("index.html", "re_viewer.js", "re_viewer_bg.wasm", "favicon.ico", "sw.js",
               "apple-touch-icon.png", "signed-in", "signed-out")
EXTRACT_TIMEOUT_S = 60.0


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def rerun_executable() -> str:
    import rerun_cli
    bundled = Path(rerun_cli.__file__).parent / "rerun"
    return str(bundled) if bundled.is_file() else (shutil.which("rerun") or "rerun")


class WebViewerAssets:
    """Copies the viewer files out in a background thread; ``path`` is set once they are ready."""

    def __init__(self, cache_dir: Path):
        self.directory = cache_dir / f"rerun-web-viewer-{rr.__version__}"
        self.error: str | None = None
        self._ready = threading.Event()
        if (self.directory / ".complete").is_file():
            self._ready.set()

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    def prepare_in_background(self) -> None:
        if not self.ready:
            threading.Thread(target=self._prepare, name="rerun-web-assets", daemon=True).start()

    def wait(self, timeout_s: float) -> bool:
        return self._ready.wait(timeout_s)

    def _prepare(self) -> None:
        try:
            self._extract()
            self._ready.set()
            log.info("Rerun web viewer files ready in %s", self.directory)
        except Exception as exc:
            self.error = f"could not copy the Rerun web viewer out of the wheel: {exc}"
            log.error("%s", self.error)

    def _extract(self) -> None:
        port = free_port()
        partial = self.directory.with_name(self.directory.name + ".partial")
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
        # A URL argument makes --serve-web host only the viewer files, no gRPC server.
        process = subprocess.Popen(
            [rerun_executable(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port),
             "rerun+http://127.0.0.1:1/proxy"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + EXTRACT_TIMEOUT_S
            for name in ASSET_FILES:
                (partial / name).write_bytes(_fetch(f"http://127.0.0.1:{port}/{name}", deadline, process))
        finally:
            process.terminate()
            try:
                process.wait(5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        (partial / ".complete").touch()
        shutil.rmtree(self.directory, ignore_errors=True)
        partial.rename(self.directory)


def _fetch(url: str, deadline: float, process: subprocess.Popen) -> bytes:
    while True:
        try:
            with urllib.request.urlopen(url, timeout=30) as response:
                return response.read()
        except OSError:
            if process.poll() is not None:
                raise RuntimeError(f"rerun exited with code {process.returncode}") from None
            if time.monotonic() > deadline:
                raise TimeoutError(f"no answer from {url}") from None
            time.sleep(0.1)
