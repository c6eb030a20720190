"""``cabletrack serve``: the live app. Flags override CABLETRACK_* environment variables."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from pydantic import ValidationError

from cabletrack.app.settings import Settings


def build_parser() -> argparse.ArgumentParser:
    serve = argparse.ArgumentParser(
        prog="cabletrack serve",
        description="Stream a source through the detector to the web page, REST, WebSocket/MJPEG, "
                    "Rerun and the viser panel. Every flag overrides its CABLETRACK_* environment "
                    "variable (e.g. --stale-after-ms and CABLETRACK_STALE_AFTER_MS).")
    serve.add_argument("--source", help="video file, camera index, stream URL, image folder, sample clip name "
                                        "or synthetic:<scenario> (default: a bundled sample clip)")
    serve.add_argument("--host", help="interface to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, help="HTTP port (default 8000)")
    serve.add_argument("--rerun-grpc-port", type=int, help="Rerun gRPC port (default 9876)")
    serve.add_argument("--viser-port", type=int, help="viser panel port (default 8080)")
    serve.add_argument("--record", type=Path, metavar="PATH", help="record the whole run to this .rrd file")
    serve.add_argument("--data-dir", type=Path, help="presets, recordings and caches (default ./data)")
    serve.add_argument("--preset", help="initial params: paper, default or a saved preset")
    serve.add_argument("--as-fast-as-possible", action="store_true", default=None,
                       help="do not pace files at their own frame rate")
    serve.add_argument("--stale-after-ms", type=float, help="steering older than this is stale (default 500)")
    serve.add_argument("--detector", choices=["cabletrack", "opencv"],
                       help="the line detector; opencv: the OpenCV baseline, for comparisons (default cabletrack)")
    serve.add_argument("--no-track-priors", dest="track_priors", action="store_false", default=None,
                       help="detect every frame on its own, without the tracker's band, polarity and contrast")
    serve.add_argument("--max-upload-mb", type=float, help="largest image for POST /api/detect (default 25)")
    serve.add_argument("--max-video-upload-mb", type=float,
                       help="largest video for POST /api/source/upload (default 500)")
    serve.add_argument("--max-image-pixels", type=int,
                       help="largest frame (width x height) for uploads and file sources (default 40000000)")
    serve.add_argument("--rerun-memory-limit", help="live gRPC buffer for late viewers, e.g. 8MB (default) or 1%%")
    serve.add_argument("--rerun-live-fps", type=float,
                       help="most frames per second sent to live Rerun viewers; recordings get every frame "
                            "(default 10)")
    serve.add_argument("--no-rerun-web-viewer", dest="rerun_web_viewer", action="store_false", default=None,
                       help="do not serve the Rerun web viewer at /rerun/")
    serve.add_argument("--udp-target", metavar="HOST:PORT",
                       help="push one JSON datagram of steering per frame to this address (default off)")
    serve.add_argument("--mavlink", metavar="URL",
                       help="send guidance to a vehicle over MAVLink, e.g. udpout:192.168.2.1:14550 (BlueOS); "
                            "needs pip install 'cabletrack[vehicle]' (default off)")
    serve.add_argument("--mavlink-target-system", type=int, help="the vehicle's MAVLink system id (default 1)")
    serve.add_argument("--guidance-rate-hz", type=float, help="guidance and MANUAL_CONTROL rate (default 20)")
    serve.add_argument("--guidance-search", action="store_true", default=None,
                       help="turn slowly on the spot to find a line lost for guidance_search_after_s")
    serve.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"],
                       help="server log detail (default: %(default)s)")
    return serve


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    overrides = {k: v for k, v in vars(args).items() if v is not None and k != "log_level"}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        print(f"cabletrack: bad setting\n{exc}", file=sys.stderr)
        return 2
    from cabletrack.app.main import make_server
    try:
        server = make_server(settings, args.log_level, on_started=print_urls)
    except ValueError as exc:
        print(f"cabletrack: {exc}", file=sys.stderr)
        return 2
    server.run()
    return 0


def print_urls(service) -> None:
    urls = service.urls()
    lines = [f"  web page          {urls['web_url']}",
             f"  API docs          {urls['docs_url']}",
             f"  steering          {service.settings.base_url}/api/steering",
             f"  annotated video   {service.settings.base_url}/api/stream.mjpg",
             f"  Rerun web viewer  {urls['rerun_web_url'] or 'off'}",
             f"  Rerun gRPC        {urls['rerun_grpc_url']}   (native viewer: rerun {urls['rerun_grpc_url']})",
             f"  viser panel       {urls['viser_url'] or 'not running'}"]
    if service.settings.token is not None:
        lines.append(f"  token             {service.settings.token.get_secret_value()}  "
                     "(send 'Authorization: Bearer <token>' on every change)")
    print("cabletrack is serving:\n" + "\n".join(lines), flush=True)
