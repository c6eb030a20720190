"""The FastAPI app: REST and WebSocket under /api, the Rerun web viewer at /rerun/, web/ at /."""

from __future__ import annotations

import asyncio
import logging
import secrets
import socket
from contextlib import asynccontextmanager

import uvicorn
from fastapi import FastAPI, HTTPException, status
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles
from pydantic import SecretStr
from starlette.concurrency import run_in_threadpool

from cabletrack.app.api import (calibrate, detect, guidance, params, presets, recordings, reviews, sim, source,
                                steering, stream, system)
from cabletrack.app.service import Service
from cabletrack.app.settings import Settings
from cabletrack.resources import web_dir

log = logging.getLogger("cabletrack")
GRACEFUL_SHUTDOWN_S = 3
SEND_BUFFER_BYTES = 128 * 1024  # per connection; Linux doubles it for its bookkeeping

FALLBACK_PAGE = """<!doctype html><meta charset="utf-8"><title>cabletrack</title>
<h1>cabletrack</h1><p>The web page is not installed (no web/index.html). Meanwhile:</p>
<ul><li><a href="/docs">API docs</a></li><li><a href="/api/steering">steering</a></li>
<li><a href="/api/stream.mjpg">annotated video (MJPEG)</a></li><li><a href="/api/ui">viewer URLs</a></li></ul>
"""


def ensure_token(settings: Settings) -> str | None:
    """Off loopback, state-changing calls must not be open to the network: make up a token
    when none is configured. Returns the generated token, if any."""
    if settings.host_is_loopback or settings.token is not None:
        return None
    token = secrets.token_urlsafe(24)
    settings.token = SecretStr(token)
    log.warning("host %s is not loopback and no CABLETRACK_TOKEN is set: generated token %s", settings.host, token)
    return token


@asynccontextmanager
async def lifespan(app: FastAPI):
    service: Service = app.state.service
    service.start(asyncio.get_running_loop())
    try:
        yield
    finally:
        await run_in_threadpool(service.stop)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    ensure_token(settings)
    app = FastAPI(title="cabletrack", lifespan=lifespan,
                  description="Real-time cable and chain following (after the 1989 EAVE-WEST paper): "
                              "steering, parameters, sources, recordings and live streams.")
    app.state.service = Service(settings)
    app.add_middleware(SteeringFastPath, steering_json=app.state.service.pipeline.steering.json)
    for module in (steering, guidance, sim, params, presets, source, recordings, reviews, detect, calibrate, system,
                   stream):
        app.include_router(module.router, prefix="/api")

    @app.get("/rerun/{path:path}", include_in_schema=False)
    def rerun_viewer(path: str):
        assets = app.state.service.web_assets
        if not settings.rerun_web_viewer:
            raise HTTPException(status.HTTP_404_NOT_FOUND, "the Rerun web viewer is off (--no-rerun-web-viewer)")
        if not assets.ready:
            raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, assets.error
                                or "the Rerun web viewer files are still being prepared; retry in a few seconds",
                                headers={"Retry-After": "5"})
        name = path or "index.html"
        target = (assets.directory / name).resolve()
        if target.parent != assets.directory.resolve() or not target.is_file():
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"no viewer file {name!r}")
        return FileResponse(target, media_type="text/html" if "." not in name else None)

    @app.api_route("/api", methods=["GET", "POST", "PUT", "PATCH", "DELETE"],
                   include_in_schema=False)
    @app.api_route("/api/{path:path}", methods=["GET", "POST", "PUT", "PATCH", "DELETE"],
                   include_in_schema=False)
    def unknown_api_path(path: str = ""):
        # Without this, an unknown /api/ path would fall through to the web page's files.
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            f"no API endpoint /api/{path}; see /docs for the endpoints")

    page_dir = web_dir()
    if page_dir is not None:
        app.mount("/", StaticFiles(directory=page_dir, html=True), name="web")
    else:
        @app.get("/", include_in_schema=False, response_class=HTMLResponse)
        def fallback_page():
            return FALLBACK_PAGE
    return app


class SteeringFastPath:
    """Answers ``GET /api/steering`` before routing and dependency injection: it is polled at
    100 Hz by the vehicle controller and must stay well under a millisecond of work. The
    FastAPI route with the same path documents it and serves it when this is bypassed."""

    def __init__(self, app, steering_json):
        self.app = app
        self.steering_json = steering_json

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["path"] == "/api/steering" and scope["method"] == "GET":
            body = self.steering_json().encode()
            await send({"type": "http.response.start", "status": 200, "headers": [
                (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
            await send({"type": "http.response.body", "body": body})
            return
        await self.app(scope, receive, send)


class Server(uvicorn.Server):
    """uvicorn waits for open responses before the app's shutdown; MJPEG and WebSocket
    streams never end by themselves, so end them first."""

    def __init__(self, config: uvicorn.Config, service: Service, on_started=None):
        super().__init__(config)
        self.service = service
        self.on_started = on_started

    async def startup(self, sockets=None):
        await super().startup(sockets)
        # Accepted connections inherit the listening socket's send buffer. Left to autotuning,
        # it grows to megabytes for a client that reads slowly or not at all: seconds of stale
        # MJPEG and WebSocket frames queued in the kernel. A fixed one fills within a few
        # frames, after which the stream skips to the newest frame for that client.
        for server in self.servers:
            for sock in server.sockets:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        if self.started and self.on_started is not None:
            self.on_started(self.service)

    async def shutdown(self, sockets=None):
        self.service.begin_shutdown()
        await super().shutdown(sockets)


class StateChangesAndErrors(logging.Filter):
    """uvicorn's access log for what an operator reads it for: calls that change state and
    calls that failed. The page polls ``GET /api/source`` every second and controllers poll
    steering many times a second; 174 such lines in 14 minutes buried the real events."""

    QUIET_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if not isinstance(args, tuple) or len(args) != 5:
            return True  # not uvicorn's access line: keep it
        _client, method, _path, _http, status_code = args
        return method not in self.QUIET_METHODS or int(status_code) >= 400


def make_server(settings: Settings, log_level: str = "info", on_started=None) -> Server:
    """A uvicorn server for the app; ``on_started(service)`` runs once the port is bound."""
    app = create_app(settings)
    # No permessage-deflate: it compresses every frame's message again for each WebSocket
    # client (38 % of the event loop's time with 50 clients), to save a kilobyte per message.
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level=log_level,
                            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S, lifespan="on",
                            ws_per_message_deflate=False)
    # After the Config, which sets uvicorn's logging up afresh.
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, StateChangesAndErrors) for f in access.filters):
        access.addFilter(StateChangesAndErrors())
    return Server(config, app.state.service, on_started)
