"""Wires the parts of one server run together; the app's lifespan starts and stops it."""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote

import psutil

from cabletrack.app.calibration import LatestFrame, calibrate
from cabletrack.app.guidance import Controller
from cabletrack.app.guidance_loop import GuidanceLoop
from cabletrack.app.limits import FALLBACK_FRAME_SHAPE, accumulator_errors, open_bounded
from cabletrack.app.mavlink_out import MavlinkLink, MavlinkUnavailable
from cabletrack.app.params_store import ParamsStore, PresetStore
from cabletrack.app.pipeline import Pipeline
from cabletrack.app.rerun_web import WebViewerAssets
from cabletrack.app.reviews import ReviewLibrary
from cabletrack.app.settings import Settings
from cabletrack.app.sim_source import SimSource
from cabletrack.app.sinks.base import QueuedSink
from cabletrack.app.sinks.rerun_sink import RerunSink
from cabletrack.app.sinks.stream import StreamHub
from cabletrack.app.sinks.udp import UdpSink
from cabletrack.app.sinks.viser_panel import PanelParts, start_panel
from cabletrack.app.samples import SampleClips
from cabletrack.app.sources import resolve
from cabletrack.detector import Detector, DetectorParams
from cabletrack.detector.baseline import BaselineDetector

log = logging.getLogger("cabletrack")
GIL_SWITCH_INTERVAL_S = 0.0005


class Service:
    def __init__(self, settings: Settings):
        self.settings = settings
        self.presets = PresetStore(settings.presets_dir)
        self.samples = SampleClips.for_data_dir(settings.data_dir)
        try:
            initial = self.presets.load(settings.preset)
        except KeyError:
            raise ValueError(f"unknown preset {settings.preset!r}; known: {', '.join(self.presets.names())}") from None
        self.store = ParamsStore(initial, check=self._check_params, preset=settings.preset)
        self.pipeline = Pipeline(self.store, stale_after_ms=settings.stale_after_ms,
                                 as_fast_as_possible=settings.as_fast_as_possible,
                                 loop=settings.loop, folder_fps=settings.folder_fps,
                                 open_source_fn=functools.partial(open_bounded,
                                                                  max_pixels=settings.max_image_pixels),
                                 track_priors=settings.track_priors,
                                 detector_factory=BaselineDetector if settings.detector == "opencv" else Detector)
        self.stream = StreamHub(settings.jpeg_quality, settings.preview_width_px)
        self.latest_frame = LatestFrame()  # the frame a calibration click lands on
        self.rerun: RerunSink | None = None
        self.reviews = ReviewLibrary(settings.reviews_dir)
        self.web_assets = WebViewerAssets(settings.data_dir / "cache")
        self.extra_urls: dict[str, str] = {}  # e.g. {"viser_url": ...}, set by UIs that start later
        try:
            link = None if settings.mavlink_target is None else MavlinkLink(settings.mavlink_target)
        except (MavlinkUnavailable, OSError) as exc:
            raise ValueError(f"--mavlink {settings.mavlink}: {exc}") from None
        self.guidance = GuidanceLoop(self._steering_answer, Controller(settings.guidance_config()), link,
                                     settings.guidance_rate_hz, settings.stale_after_ms)
        self.started_at = time.time()
        self._process = psutil.Process(os.getpid())
        self._unsubscribe = None

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        s = self.settings
        # The event loop answers the steering polls while sink threads run Python code; with
        # the default 5 ms GIL switch interval one of them can hold a poll for a whole slice.
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self.stream.bind_loop(loop)
        self.rerun = RerunSink(bind_host=s.host, grpc_port=s.rerun_grpc_port, memory_limit=s.rerun_memory_limit,
                               recordings_dir=s.recordings_dir, min_free_mb=s.record_min_free_mb,
                               jpeg_quality=s.jpeg_quality, cors_origins=self._cors_origins(),
                               max_frames=s.sink_queue_frames, live_fps_max=s.rerun_live_fps)
        for sink in (self.stream, self.rerun, self.latest_frame):
            self.add_sink(sink)
        if s.udp_target is not None:
            self.add_sink(UdpSink(s.udp_target, max_frames=s.sink_queue_frames))
        self._unsubscribe = self.store.subscribe(self.rerun.notify)
        self.rerun.notify(self.store.state)
        panel = start_panel(PanelParts(settings=s, store=self.store, presets=self.presets, samples=self.samples,
                                       source=self.pipeline, rerun=self.rerun, add_sink=self.add_sink,
                                       params_errors=self.params_errors))
        if panel is not None:  # None (logged) on a host it cannot protect
            self.extra_urls["viser_url"] = panel.url
        self.guidance.start()
        if s.record is not None:
            try:
                self.rerun.start_recording(Path(s.record))
            except OSError as exc:
                log.error("--record: %s", exc)
        if s.rerun_web_viewer:
            self.web_assets.prepare_in_background()
        try:
            spec = s.source or f"sample:{self.samples.default_name()}"
            self.pipeline.start(resolve(spec, samples=self.samples))
        except (LookupError, OSError) as exc:  # SourceNotFound is a LookupError; OSError: no clip rendered
            # Stay up, so a client can read the error and switch source.
            self.pipeline.start(None, error=str(exc))

    def add_sink(self, sink: QueuedSink) -> None:
        """Attach a sink (the viser panel uses this too); it starts receiving the next frame."""
        sink.start()
        self.pipeline.add_sink(sink)

    def begin_shutdown(self) -> None:
        """End streaming responses first, so the HTTP server is not kept waiting on them."""
        self.stream.shutdown_clients()

    def stop(self) -> None:
        self.begin_shutdown()
        if self._unsubscribe is not None:
            self._unsubscribe()
        self.guidance.close()  # the vehicle gets neutral commands before anything else stops
        self.pipeline.stop()
        for sink in self.pipeline.sinks:
            sink.close()

    def _steering_answer(self) -> dict[str, Any]:
        """The steering answer exactly as ``/api/steering`` serves it, ``stale`` included."""
        return json.loads(self.pipeline.steering.json())

    def guidance_status(self) -> dict[str, Any]:
        return self.guidance.status()

    def simulation(self) -> SimSource:
        """The playing simulator source; LookupError when the source is no simulation."""
        source = self.pipeline.source
        if not isinstance(source, SimSource):
            raise LookupError("the source is not a simulation: play sim:<scenario> (PUT /api/source)")
        return source

    # --- params against the frames they will see ---------------------------------------------------
    def frame_shape(self) -> tuple[tuple[int, int], str]:
        """``((rows, cols), whose)``: the newest frame's shape, as /api/steering reports it, or
        ``FALLBACK_FRAME_SHAPE`` before the first frame; ``whose`` words it for messages."""
        shape = json.loads(self.pipeline.steering.json())["frame_shape"]
        if shape is None:
            return FALLBACK_FRAME_SHAPE, "the largest expected (no frame seen yet)"
        return (shape[0], shape[1]), "the current source's"

    def params_errors(self, params: DetectorParams) -> list[tuple[str, str]]:
        """Why ``params`` cannot run on the current source's frames, one ``(field, problem)`` each."""
        (rows, cols), whose = self.frame_shape()
        return accumulator_errors(params, rows, cols, whose)

    def calibrate(self, x_px: float, y_px: float) -> dict[str, Any]:
        """Params proposed from the target at ``(x_px, y_px)`` of the newest frame, with a preview,
        as JSON (see ``app/calibration.py``); raises ``CalibrationError``."""
        return calibrate(self.latest_frame.result, x_px, y_px, self.store.state, self.params_errors).to_dict()

    def _check_params(self, current: DetectorParams, proposed: DetectorParams) -> list[tuple[str, str]]:
        # A change that leaves the accumulator as it is (a lighting call, say) must go through
        # even if the live params are already too large for a bigger new source.
        if (proposed.angles_deg, proposed.intercept_bin_px) == (current.angles_deg, current.intercept_bin_px):
            return []
        return self.params_errors(proposed)

    # --- what clients need to know -------------------------------------------------------------
    def _cors_origins(self) -> list[str]:
        # The web viewer page is served by this app, so its origin must reach the gRPC server.
        origins = [self.settings.base_url]
        if not self.settings.host_is_loopback:
            origins.append(f"http://*:{self.settings.port}")
        return origins

    @property
    def rerun_web_url(self) -> str | None:
        if not self.settings.rerun_web_viewer or self.rerun is None:
            return None
        return f"{self.settings.base_url}/rerun/?url={quote(self.rerun.grpc_url, safe='')}"

    def urls(self) -> dict[str, Any]:
        base = self.settings.base_url
        return {"web_url": f"{base}/", "docs_url": f"{base}/docs", "viser_url": self.extra_urls.get("viser_url"),
                "rerun_web_url": self.rerun_web_url, "rerun_grpc_url": self.rerun.grpc_url if self.rerun else "",
                "stale_after_ms": self.settings.stale_after_ms}

    def metrics(self) -> dict[str, Any]:
        source = self.pipeline.status()
        return {**self.pipeline.metrics(), "source_fps": source["fps"],
                "rss_mb": self._process.memory_info().rss / 1e6}
