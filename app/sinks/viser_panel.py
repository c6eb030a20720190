"""The viser tuning panel: a control for every detector parameter, presets, source and
recording controls, the live frame, the Hough accumulator as an image and as a 3-D height
field, and readouts.

Threads. viser runs control callbacks on its thread pool and its own event loop. The
callbacks only mark a parameter as edited and wake this sink's thread, which reads the
controls' newest values and writes them to the params store in one update: a slider drag
becomes one store change per sink wake-up, the latest value wins and nothing queues up.
Store changes from elsewhere (REST, the web page, a preset) arrive through the store's
subscription as events and move the controls in the same thread. A control moved by the
server fires its callback with no client, which is how an echo is told from an edit.

viser has no authentication, so it cannot honour the app's bearer token: off loopback the
panel does not start (see :func:`start_panel`).
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import cv2
import numpy as np
import viser
from viser import _messages as viser_messages

from cabletrack.app.params_store import ParamsError, ParamsState, ParamsStore, PresetStore
from cabletrack.app.results import FrameResult
from cabletrack.app.samples import SampleClips
from cabletrack.app.settings import Settings
from cabletrack.app.sinks.base import QueuedSink
from cabletrack.app.sinks.drawing import annotate, colormapped, hough_peak
from cabletrack.app.sources import SourceNotFound, SourceSpec, resolve
from cabletrack.detector import Detection
from cabletrack.detector.params import FIELD_NAMES, NULLABLE_FIELDS, DetectorParams, field_specs

if TYPE_CHECKING:
    from cabletrack.app.sinks.rerun_sink import RerunSink

log = logging.getLogger("cabletrack.viser")

FOLDERS: dict[str, tuple[str, ...]] = {
    "Features": ("polarity", "threshold_mode", "threshold_rows", "background_window_px", "contrast_min_gray",
                 "contrast_noise_k", "width_min_px", "width_max_px", "gap_max_px", "drop_edge_runs",
                 "noisy_row_max_points", "row_step", "processing_width_px"),
    "Hough": ("angle_max_deg", "angle_step_deg", "intercept_bin_px", "intercept_window_bins", "refine"),
    "Reliability": ("min_votes", "min_vote_fraction", "min_peak_margin", "min_line_score"),
}
# A parameter without a control could only be tuned over REST: fail at import instead.
assert sorted(n for names in FOLDERS.values() for n in names) == sorted(FIELD_NAMES), "every field needs a control"

# Where a slider ends when the field's own maximum is too far to drag to usefully; a value
# beyond it (set over REST) widens the slider.
SLIDER_MAX = {"background_window_px": 601, "contrast_min_gray": 64.0, "width_min_px": 128, "width_max_px": 256,
              "gap_max_px": 16, "noisy_row_max_points": 64, "row_step": 16, "angle_step_deg": 5.0,
              "intercept_bin_px": 64, "min_votes": 200, "processing_width_px": 1920}
FLOAT_STEP = {"contrast_min_gray": 0.5, "contrast_noise_k": 0.1, "angle_max_deg": 0.5, "angle_step_deg": 0.05,
              "min_vote_fraction": 0.01, "min_peak_margin": 0.01, "min_line_score": 0.01}
NULLABLE_OFF = 0  # slider position of a nullable field's None ("never")

IMAGE_PERIOD_S = 1 / 20       # live frame and heatmap: about 20 fps at most
HEIGHT_FIELD_PERIOD_S = 0.25  # the 3-D mesh is the heaviest message: 4 per second
READOUT_PERIOD_S = 0.25
HEATMAP_UPSCALE = 4           # accumulator cells are a few px wide; nearest-neighbour keeps them crisp
PX_PER_SCENE_UNIT = 100.0     # height field x: intercept, from the frame centre
DEG_PER_SCENE_UNIT = 5.0      # height field y: line angle
PEAK_HEIGHT_UNITS = 3.0       # height field z: votes, scaled to the frame's own peak
MESH_RGB = (25, 95, 205)


def refusal(settings: Settings) -> str | None:
    """Why the panel must not start with these settings, or None."""
    if settings.host_is_loopback:
        return None
    state = "a token is set" if settings.token is not None else "no token is set"
    return (f"host {settings.host} is not loopback and viser has no authentication, so the panel would let "
            f"anyone on the network change the detector ({state}, but viser cannot check it); "
            "bind --host 127.0.0.1 and reach it through an SSH tunnel")


class SourceControls(Protocol):
    """The source controls the panel's buttons and readout use (``Pipeline`` has them)."""

    def control(self, action: str, frame: int | None = None, wait_s: float = 3.0) -> None: ...

    def switch(self, spec: SourceSpec, wait_s: float = 3.0) -> None: ...

    def status(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class PanelParts:
    """The parts of the service the panel works with, and nothing else of it."""

    settings: Settings
    store: ParamsStore
    presets: PresetStore
    samples: SampleClips
    source: SourceControls
    rerun: RerunSink                          # recording start/stop and the active recording
    add_sink: Callable[[QueuedSink], None]    # starts the panel and feeds it frames


def start_panel(parts: PanelParts) -> ViserPanel | None:
    """Start the panel as a sink through ``parts.add_sink``; None (and a logged reason) when
    it must not run."""
    reason = refusal(parts.settings)
    if reason is not None:
        log.warning("viser panel not started: %s", reason)
        return None
    panel = ViserPanel(parts)
    parts.add_sink(panel)
    return panel


def height_field_faces(n_slopes: int, n_intercepts: int) -> np.ndarray:
    """Two triangles per accumulator cell, for vertices laid out row-major (slope, intercept)."""
    index = np.arange(n_slopes * n_intercepts).reshape(n_slopes, n_intercepts)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)


def height_field_vertices(accumulator: np.ndarray, slopes_deg: np.ndarray, intercepts_px: np.ndarray,
                          cols: int) -> np.ndarray:
    """(slope, intercept, votes) as scene (x: intercept, y: angle, z: votes up to PEAK_HEIGHT_UNITS)."""
    x = (np.asarray(intercepts_px, np.float32) - cols / 2) / PX_PER_SCENE_UNIT
    y = np.asarray(slopes_deg, np.float32) / DEG_PER_SCENE_UNIT
    peak = max(int(accumulator.max()), 1)
    z = accumulator.astype(np.float32) * (PEAK_HEIGHT_UNITS / peak)
    xx, yy = np.meshgrid(x, y)
    return np.stack([xx, yy, z], axis=-1).reshape(-1, 3)


def peak_text(d: Detection) -> str:
    peak = hough_peak(d.accumulator)
    if peak is None:
        return "**Hough peak** -"
    i, j = peak
    return (f"**Hough peak** {int(d.accumulator[i, j])} votes at {d.slopes_deg[i]:+.1f} deg, "
            f"intercept {d.intercepts_px[j]:.0f} px (the 3-D view's mountain)")


def to_control(name: str, value: Any) -> Any:
    return NULLABLE_OFF if value is None and name in NULLABLE_FIELDS else value


def from_control(name: str, value: Any) -> Any:
    return None if value == NULLABLE_OFF and name in NULLABLE_FIELDS else value


class ViserPanel(QueuedSink):
    tick_interval_s = IMAGE_PERIOD_S

    def __init__(self, parts: PanelParts):
        # One pending frame: when the panel falls behind it shows the newest, never a backlog.
        super().__init__("viser", max_frames=1)
        self.parts = parts
        self.server: viser.ViserServer | None = None
        self.controls: dict[str, viser.GuiInputHandle] = {}
        self._edited: set[str] = set()
        self._edited_lock = threading.Lock()
        self._latest: FrameResult | None = None
        self._shown_frame_index: int | None = None
        self._last_fps_sample: tuple[int, float] | None = None  # (frame_index, captured_at s)
        self._due_s: dict[str, float] = {}
        self._mesh_shape: tuple[int, int] | None = None
        self.mesh: viser.MeshHandle | None = None
        self._unsubscribe: Callable[[], None] | None = None

    @property
    def url(self) -> str:
        """The URL as bound: viser moves to the next free port when its own is taken."""
        return f"http://{self.parts.settings.url_host}:{self.server.get_port()}/"

    # --- lifecycle (service thread) --------------------------------------------------------------
    def start(self) -> None:
        settings = self.parts.settings
        self.server = viser.ViserServer(host=settings.host, port=settings.viser_port, label="cabletrack",
                                        verbose=False)
        # A share URL is a public tunnel around the loopback bind: no client may ask for one.
        self.server._websock_server.unregister_handler(viser_messages.ShareUrlRequest)
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self._build_gui()
        self._build_scene()
        self._unsubscribe = self.parts.store.subscribe(self._on_store_change)
        super().start()
        log.info("viser panel at %s", self.url)

    def on_stop(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
        self.server.stop()

    # --- building the panel ------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        self.status = gui.add_markdown("")
        self.readout = gui.add_markdown("waiting for the first frame")
        with gui.add_folder("View"):
            self.frame_image = gui.add_image(np.zeros((48, 64, 3), np.uint8), label="annotated frame",
                                             jpeg_quality=self.parts.settings.jpeg_quality)
            self.heatmap_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png",
                                               label="Hough votes (down: angle, across: intercept)")
        params = self.parts.store.state.params
        specs = {spec["name"]: spec for spec in field_specs()}
        for folder, names in FOLDERS.items():
            with gui.add_folder(folder):
                for name in names:
                    self.controls[name] = self._add_control(specs[name], to_control(name, getattr(params, name)))
        with gui.add_folder("Presets"):
            self._build_presets()
        with gui.add_folder("Source"):
            self._build_source()
        with gui.add_folder("Recording"):
            gui.add_button("start recording", icon=viser.Icon.PLAYER_RECORD).on_click(
                lambda event: self._run_action(self._start_recording, event))
            gui.add_button("stop recording", icon=viser.Icon.PLAYER_STOP).on_click(
                lambda event: self._run_action(self._stop_recording, event))

    def _add_control(self, spec: dict[str, Any], value: Any) -> viser.GuiInputHandle:
        gui, name, hint = self.server.gui, spec["name"], spec["doc"]
        if spec["type"] == "choice":
            handle = gui.add_dropdown(name, spec["choices"], initial_value=value, hint=hint)
        elif spec["type"] == "bool":
            handle = gui.add_checkbox(name, value, hint=hint)
        else:
            low = NULLABLE_OFF if spec["nullable"] else spec["min"]
            label = f"{name} (0 = off)" if spec["nullable"] else name
            high = max(SLIDER_MAX.get(name, spec["max"]), value)
            step = FLOAT_STEP.get(name, 1.0) if spec["type"] == "float" else 1
            handle = gui.add_slider(label, min=low, max=high, step=step, initial_value=value, hint=hint)
        handle.on_update(functools.partial(self._on_control, name))
        return handle

    def _build_presets(self) -> None:
        gui, presets = self.server.gui, self.parts.presets
        self.preset_choice = gui.add_dropdown("preset", presets.names(), initial_value=self.parts.settings.preset)
        gui.add_button("load preset").on_click(
            lambda event: self._run_action(lambda: self._load_preset(self.preset_choice.value), event))
        self.preset_name = gui.add_text("save as", "my-preset", hint="1-64 letters, digits, '_' or '-'")
        gui.add_button("save current params").on_click(lambda event: self._run_action(self._save_preset, event))
        gui.add_button("reset to paper").on_click(lambda event: self._run_action(
            lambda: self._load_preset("paper"), event))
        gui.add_button("reset to default").on_click(lambda event: self._run_action(
            lambda: self._load_preset("default"), event))

    def _build_source(self) -> None:
        gui = self.server.gui
        for action, icon in (("pause", viser.Icon.PLAYER_PAUSE), ("resume", viser.Icon.PLAYER_PLAY),
                             ("step", viser.Icon.PLAYER_TRACK_NEXT)):
            gui.add_button(action, icon=icon).on_click(functools.partial(self._on_source_button, action))
        clips = self.parts.samples.names()
        self.clip_choice = gui.add_dropdown("sample clip", clips or ["(none)"], disabled=not clips,
                                            initial_value=self._current_clip() or (clips or ["(none)"])[0])
        self.clip_choice.on_update(self._on_clip_choice)

    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.add_grid("/hough/floor", width=12.0, height=12.0, cell_size=1.0)
        # Looking at a point right of the mesh's centre keeps the mesh clear of the control panel.
        self.server.initial_camera.position = (2.0, -8.5, 5.5)
        self.server.initial_camera.look_at = (2.0, 0.0, 0.5)

    # --- control edits (viser's threads) -----------------------------------------------------------
    def _on_control(self, name: str, event: viser.GuiEvent) -> None:
        if event.client is None:  # the server moved it to show a store value: not an edit
            return
        with self._edited_lock:
            wake = not self._edited  # otherwise an apply is already queued and will see this field
            self._edited.add(name)
        if wake:
            self.notify(self._apply_edits)

    def _run_action(self, action: Callable[[], str], event: viser.GuiEvent) -> None:
        """Preset and recording buttons: run in this sink's thread, report in the status line."""
        if event.client is not None:
            self.notify(lambda: self._report(action))

    def _on_source_button(self, action: str, event: viser.GuiEvent) -> None:
        try:
            self.parts.source.control(action)
            self._set_status(f"source: {action}")
        except (RuntimeError, ValueError) as exc:
            self._set_status(f"source: {exc}", error=True)

    def _on_clip_choice(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        try:
            self.parts.source.switch(resolve(f"sample:{self.clip_choice.value}", samples=self.parts.samples))
            self._set_status(f"source: sample clip {self.clip_choice.value}")
        except SourceNotFound as exc:
            self._set_status(f"source: {exc}", error=True)

    def _on_store_change(self, state: ParamsState) -> None:
        """Store subscriber, in the writer's thread: hand over, never block the writer."""
        if state.source != "viser":  # our own changes are already on the controls
            self.notify(lambda: self._show_params(state.params))

    # --- the sink's thread -------------------------------------------------------------------------
    def handle_event(self, event: Callable[[], None]) -> None:
        event()

    def _apply_edits(self) -> None:
        with self._edited_lock:
            names, self._edited = self._edited, set()
        changes = {name: from_control(name, self.controls[name].value) for name in names}
        try:
            self.parts.store.update(changes, "viser")
        except ParamsError as exc:
            self._set_status("; ".join(f"{name}: {problem}" for name, problem in exc.errors), error=True)
            self._show_params(self.parts.store.state.params)  # back to what is in force
        else:
            self._set_status("")

    def _show_params(self, params: DetectorParams) -> None:
        for name, handle in self.controls.items():
            value = to_control(name, getattr(params, name))
            if isinstance(handle, viser.GuiSliderHandle) and value > handle.max:
                handle.max = value
            handle.value = value  # no-op when equal; its callback sees no client

    def _report(self, action: Callable[[], str]) -> None:
        try:
            self._set_status(action())
        except (ValueError, KeyError, PermissionError, RuntimeError, LookupError, OSError) as exc:
            self._set_status(f"{type(exc).__name__}: {exc}", error=True)

    def _load_preset(self, name: str) -> str:
        params = self.parts.presets.load(name)
        self.parts.store.replace(params, "viser")
        self._show_params(params)
        return f"loaded preset {name}"

    def _save_preset(self) -> str:
        name = self.preset_name.value.strip()
        self.parts.presets.save(name, self.parts.store.state.params)
        self.preset_choice.options = self.parts.presets.names()
        self.preset_choice.value = name
        return f"saved preset {name}"

    def _start_recording(self) -> str:
        rerun = self.parts.rerun
        name = time.strftime("rec-%Y%m%d-%H%M%S")
        if rerun.recording_path(name) is not None:
            raise RuntimeError(f"recording {name!r} exists; wait a second")
        info = rerun.start_recording(self.parts.settings.recordings_dir / f"{name}.rrd")
        return f"recording to {info.get('path', name)}"

    def _stop_recording(self) -> str:
        info = self.parts.rerun.stop_recording()
        return f"recording stopped: {info.get('path', '')}"

    def _set_status(self, text: str, error: bool = False) -> None:
        self.status.content = f"**{'error' if error else 'ok'}:** {text}" if text else ""

    # --- frames ----------------------------------------------------------------------------------------
    def handle_frame(self, result: FrameResult) -> None:
        self._latest = result  # rendered at the panel's own rate in tick()

    def tick(self) -> None:
        result = self._latest
        if result is None or result.frame_index == self._shown_frame_index or not self.server.get_clients():
            return  # nothing new, or nobody watching: spend no CPU next to the detector
        self._shown_frame_index = result.frame_index
        self._show_images(result)
        if self._due("height_field", HEIGHT_FIELD_PERIOD_S):
            self._show_height_field(result)
        if self._due("readout", READOUT_PERIOD_S):
            self._show_readout(result)

    def _due(self, what: str, period_s: float) -> bool:
        now = time.monotonic()
        if now < self._due_s.get(what, 0.0):
            return False
        self._due_s[what] = now + period_s
        return True

    def _show_images(self, r: FrameResult) -> None:
        self.frame_image.image = cv2.cvtColor(annotate(r.gray, r.detection), cv2.COLOR_BGR2RGB)
        accumulator = r.detection.accumulator
        if accumulator is not None:
            self.heatmap_image.image = cv2.resize(colormapped(accumulator), None, fx=HEATMAP_UPSCALE,
                                                  fy=HEATMAP_UPSCALE, interpolation=cv2.INTER_NEAREST)

    def _show_height_field(self, r: FrameResult) -> None:
        d = r.detection
        if d.accumulator is None or not d.accumulator.size:
            return
        vertices = height_field_vertices(d.accumulator, d.slopes_deg, d.intercepts_px, r.gray.shape[1])
        if d.accumulator.shape != self._mesh_shape:  # new axes (params changed): new topology
            self._mesh_shape = d.accumulator.shape
            self.mesh = self.server.scene.add_mesh_simple("/hough/votes", vertices, height_field_faces(
                *d.accumulator.shape), color=MESH_RGB, side="double")
        else:
            self.mesh.vertices = vertices

    def _show_readout(self, r: FrameResult) -> None:
        d, state = r.detection, self.parts.store.state
        fps = self._fps(r)
        if d.found:
            steering = (f"**steering** {d.steering_offset:+.3f} (x {d.steering_x_px:.0f} px, "
                        f"angle {d.angle_deg:+.1f} deg)")
        else:
            steering = "**steering** no line"
        timings = " · ".join(f"{k} {v:.1f}" for k, v in d.timings_ms.items())
        source = self.parts.source.status()
        recording = self.parts.rerun.active_recording
        self.readout.content = "\n\n".join([
            f"{steering} · **reliable** {'yes' if d.reliable else 'NO'}",
            f"**votes / total** {d.votes} / {d.total_points} · **fps** {fps:.1f}" if fps is not None
            else f"**votes / total** {d.votes} / {d.total_points}",
            peak_text(d),
            f"**detector ms** {timings} · **frame ms** read to steering {r.stage_ms.get('total', 0.0):.1f}",
            f"**source** {source['spec']} {source['state']}, frame {r.source_frame}"
            f" · **params** v{state.version} ({state.source})"
            + (f" · **recording** {Path(recording['path']).name}" if recording and recording.get("path") else ""),
        ])
        clip = self._current_clip()
        if clip is not None and clip in self.clip_choice.options:
            self.clip_choice.value = clip  # follows switches made elsewhere; no client, so no switch back

    def _fps(self, r: FrameResult) -> float | None:
        """Detector frames per second between two readouts (the panel itself skips frames)."""
        previous, self._last_fps_sample = self._last_fps_sample, (r.frame_index, r.captured_at)
        if previous is None or r.captured_at <= previous[1] or r.frame_index <= previous[0]:
            return None
        return (r.frame_index - previous[0]) / (r.captured_at - previous[1])

    def _current_clip(self) -> str | None:
        status = self.parts.source.status()
        if status["kind"] != "sample":
            return None
        return Path(resolve(status["spec"], samples=self.parts.samples).target).stem
