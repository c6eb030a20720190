"""The viser tuning panel: a control for every detector parameter, presets, source and
recording controls, the live frame, the Hough accumulator as an image and as a 3-D height
field, readouts, and click to calibrate.

The live frame stands in the 3-D scene, beside the height field, so that it can be clicked:
a click on the target proposes params (``app/calibration.py``), the frame then holds still
with the preview detection drawn on it, and the Calibrate folder's confirm button applies the
proposal to the params store (or discard drops it).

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
import math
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

from cabletrack.app.calibration import Proposal, calibrate
from cabletrack.app.params_store import ParamsError, ParamsState, ParamsStore, PresetStore
from cabletrack.app.results import FrameResult
from cabletrack.app.samples import SampleClips
from cabletrack.app.settings import Settings
from cabletrack.app.sinks.base import QueuedSink
from cabletrack.app.sinks.drawing import annotate, colormapped, hough_peak
from cabletrack.app.sinks.reliability_text import reliability_markdown
from cabletrack.app.sources import SourceNotFound, SourceSpec, resolve
from cabletrack.detector import Detection
from cabletrack.detector.params import FIELD_NAMES, NULLABLE_FIELDS, DetectorParams, field_specs

if TYPE_CHECKING:
    from cabletrack.app.sinks.rerun_sink import RerunSink

log = logging.getLogger("cabletrack.viser")

FOLDERS: dict[str, tuple[str, ...]] = {
    "Features": ("polarity", "sonar_normalise", "threshold_mode", "threshold_rows", "background_window_px", "contrast_min_gray",
                 "contrast_noise_k", "width_min_px", "width_max_px", "gap_max_px", "bars_only", "wide_targets", "contrast_retry",
                 "drop_edge_runs",
                 "noisy_row_max_points", "row_step", "processing_width_px"),
    "Hough": ("angle_max_deg", "angle_step_deg", "intercept_bin_px", "intercept_window_bins", "refine"),
    "Reliability": ("min_votes", "min_vote_fraction", "min_peak_margin", "min_line_score"),
}
# A parameter without a control could only be tuned over REST: fail at import instead.
assert sorted(n for names in FOLDERS.values() for n in names) == sorted(FIELD_NAMES), "every field needs a control"

FLOAT_STEP = {"contrast_min_gray": 0.5, "contrast_noise_k": 0.1, "angle_max_deg": 0.5, "angle_step_deg": 0.05,
              "min_vote_fraction": 0.01, "min_peak_margin": 0.01, "min_line_score": 0.01}
NULLABLE_OFF = 0  # slider position of a nullable field's None ("never")

IMAGE_PERIOD_S = 1 / 20       # live frame and heatmap: about 20 fps at most
HEIGHT_FIELD_PERIOD_S = 0.25  # the 3-D mesh is the heaviest message: 4 per second
READOUT_PERIOD_S = 0.25
HEATMAP_UPSCALE = 4           # accumulator cells are a few px wide; nearest-neighbour keeps them crisp
HALF_COLS_SCENE_UNITS = 3.0   # height field x: cross-track offset, half the frame's width to this
ANGLE_90_SCENE_UNITS = 5.0    # height field y: angle from vertical, 90 deg to this
PEAK_HEIGHT_UNITS = 3.0       # height field z: votes, scaled to the frame's own peak
MESH_RGB = (25, 95, 205)
# The clickable live frame: upright left of the height field, facing the initial camera. Its
# node turns image x (columns) to world +x and image y (rows, down) to world -z.
FRAME_NODE = "/calibrate/frame"
FRAME_WIDTH_UNITS = 8.0
FRAME_CENTRE = (-8.0, 0.0, 3.5)
FRAME_WXYZ = (math.cos(-math.pi / 4), math.sin(-math.pi / 4), 0.0, 0.0)
CALIBRATE_HINT = ("**Click to calibrate:** click the cable, rope or pipe in the frame (3-D view). The frame "
                  "then holds still with the preview line; confirm below to apply the proposal.")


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
    params_errors: Callable[[DetectorParams], list[tuple[str, str]]]  # why the service would refuse params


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


def height_field_faces(n_angles: int, n_offsets: int) -> np.ndarray:
    """Two triangles per accumulator cell, for vertices laid out row-major (angle, offset)."""
    index = np.arange(n_angles * n_offsets).reshape(n_angles, n_offsets)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)


def height_field_vertices(accumulator: np.ndarray, angles_deg: np.ndarray, offsets_px: np.ndarray,
                          cols: int) -> np.ndarray:
    """(angle, offset, votes) as scene points: x the cross-track offset (half the frame's width
    at HALF_COLS_SCENE_UNITS), y the angle from vertical (90 deg at ANGLE_90_SCENE_UNITS), z the
    votes up to PEAK_HEIGHT_UNITS. ``accumulator`` is ``(n_angles, n_offsets)``; returns
    ``(n_angles * n_offsets, 3)`` float32, row-major as :func:`height_field_faces` expects."""
    x = np.asarray(offsets_px, np.float32) * (HALF_COLS_SCENE_UNITS / (cols / 2))
    y = np.asarray(angles_deg, np.float32) * (ANGLE_90_SCENE_UNITS / 90.0)
    peak = max(int(accumulator.max()), 1)
    z = accumulator.astype(np.float32) * (PEAK_HEIGHT_UNITS / peak)
    xx, yy = np.meshgrid(x, y)
    return np.stack([xx, yy, z], axis=-1).reshape(-1, 3)


def peak_text(d: Detection) -> str:
    peak = hough_peak(d.accumulator)
    if peak is None:
        return "**Hough peak** -"
    i, j = peak
    return (f"**Hough peak** {int(d.accumulator[i, j])} votes at {d.angles_deg[i]:+.1f} deg, "
            f"cross-track {d.offsets_px[j]:+.0f} px (the 3-D view's mountain)")


def to_control(name: str, value: Any) -> Any:
    return NULLABLE_OFF if value is None and name in NULLABLE_FIELDS else value


def from_control(name: str, value: Any) -> Any:
    return None if value == NULLABLE_OFF and name in NULLABLE_FIELDS else value


def frame_rotation() -> np.ndarray:
    """(3, 3) rotation of the frame node: its local axes in world coordinates, as columns."""
    w, x, y, z = FRAME_WXYZ
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def frame_size_units(shape: tuple[int, int]) -> tuple[float, float]:
    """(width, height) of the frame node for a ``(rows, cols)`` frame, scene units."""
    rows, cols = shape
    return FRAME_WIDTH_UNITS, FRAME_WIDTH_UNITS * rows / cols


def frame_click_px(ray_origin: tuple[float, float, float], ray_direction: tuple[float, float, float],
                   shape: tuple[int, int]) -> tuple[float, float] | None:
    """Where a click's ray meets the frame node, as ``(x, y)`` (column, row) input px of a
    ``(rows, cols)`` frame, or None when it misses the frame.

    viser draws an image as a plane in its node's XY plane, centred on the node, with image
    columns along local +x and rows along local +y."""
    rotation = frame_rotation()
    origin = rotation.T @ (np.asarray(ray_origin, float) - np.asarray(FRAME_CENTRE))
    direction = rotation.T @ np.asarray(ray_direction, float)
    if abs(direction[2]) < 1e-9:
        return None
    t = -origin[2] / direction[2]
    if t < 0:
        return None
    local = origin + t * direction
    width, height = frame_size_units(shape)
    rows, cols = shape
    x = (local[0] / width + 0.5) * cols
    y = (local[1] / height + 0.5) * rows
    return (float(x), float(y)) if 0 <= x < cols and 0 <= y < rows else None


def frame_point_world(x_px: float, y_px: float, shape: tuple[int, int]) -> np.ndarray:
    """The world point of frame px ``(x_px, y_px)`` on the frame node (the inverse of
    :func:`frame_click_px`), ``(3,)`` float."""
    rows, cols = shape
    width, height = frame_size_units(shape)
    local = np.array([(x_px / cols - 0.5) * width, (y_px / rows - 0.5) * height, 0.0])
    return frame_rotation() @ local + np.asarray(FRAME_CENTRE)


def proposal_text(proposal: Proposal, params: DetectorParams) -> str:
    """The proposal as markdown: what was measured, then each calibrated field now and proposed,
    px fields in processing px with their input px."""
    c, p = proposal.calibration, proposal.preview
    scale = c.processing_scale

    def shown(name: str, value: Any) -> str:
        return f"{value} ({value / scale:.0f} input px)" if name.endswith("_px") and scale != 1 else f"{value}"

    lines = [f"**Proposal** from frame {proposal.result.frame_index} at ({proposal.x_px:.0f}, {proposal.y_px:.0f}): "
             f"preview {'**reliable**' if p.reliable else 'NOT reliable' if p.found else 'no line'}",
             "", "| parameter | now | proposed |", "|---|---|---|"]
    lines += [f"| {name} | {shown(name, getattr(params, name))} | **{shown(name, value)}** |"
              for name, value in c.changes.items()]
    if not c.changes:
        lines.append("| (none) | the live params already fit | |")
    lines += ["", c.explanation]
    return "\n".join(lines)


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
        self._shown: FrameResult | None = None  # the frame on the clickable frame node
        self._proposal: Proposal | None = None  # a calibration awaiting confirm or discard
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
        with gui.add_folder("Calibrate"):
            self.calibration_text = gui.add_markdown(CALIBRATE_HINT)
            self.confirm_button = gui.add_button("confirm calibration", disabled=True, icon=viser.Icon.CHECK)
            self.confirm_button.on_click(lambda event: self._run_action(self._confirm_calibration, event))
            self.discard_button = gui.add_button("discard calibration", disabled=True, icon=viser.Icon.X)
            self.discard_button.on_click(lambda event: self._run_action(self._discard_calibration, event))
        with gui.add_folder("View"):
            self.heatmap_image = gui.add_image(np.zeros((8, 8, 3), np.uint8), format="png",
                                               label="Hough votes (down: angle from vertical, across: "
                                                     "cross-track offset)")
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
            # The field's whole range (a shorter slider made values the params accept unreachable
            # from the panel: row_step stopped at 16 of 256); its box takes exact values.
            high = spec["max"]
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
        width, height = frame_size_units((48, 64))
        self.frame_node = scene.add_image(FRAME_NODE, np.zeros((48, 64, 3), np.uint8), width, height,
                                          format="jpeg", jpeg_quality=self.parts.settings.jpeg_quality,
                                          wxyz=FRAME_WXYZ, position=FRAME_CENTRE)
        self.frame_node.on_click(self._on_frame_click)
        # Looking at a point between the frame and the mesh, right of the middle, keeps both
        # clear of the control panel.
        self.server.initial_camera.position = (-2.0, -15.0, 6.5)
        self.server.initial_camera.look_at = (-2.0, 0.0, 2.5)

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

    def _on_frame_click(self, event: viser.SceneNodePointerEvent) -> None:
        """A click on the frame node (viser's thread pool): calibrate in the sink's thread."""
        shown = self._shown
        if shown is None:
            return
        position = frame_click_px(event.ray_origin, event.ray_direction, shown.gray.shape)
        if position is not None:
            self.notify(lambda: self._report(lambda: self._propose(shown, *position)))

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
        self.parts.store.replace(params, "viser", preset=name)
        self._show_params(params)
        return f"loaded preset {name}"

    def _save_preset(self) -> str:
        name = self.preset_name.value.strip()
        self.parts.presets.save(name, self.parts.store.state.params)
        self.preset_choice.options = self.parts.presets.names()
        self.preset_choice.value = name
        return f"saved preset {name}"

    def _propose(self, result: FrameResult, x_px: float, y_px: float) -> str:
        """Calibrate on the clicked frame; the frame node then holds it with the preview drawn."""
        state = self.parts.store.state
        self._proposal = calibrate(result, x_px, y_px, state, self.parts.params_errors)
        self.frame_node.image = cv2.cvtColor(annotate(result.gray, self._proposal.preview), cv2.COLOR_BGR2RGB)
        self.calibration_text.content = proposal_text(self._proposal, state.params)
        self.confirm_button.disabled = self.discard_button.disabled = False
        return "calibration proposed: confirm or discard it in the Calibrate folder"

    def _confirm_calibration(self) -> str:
        """Apply the proposal through the params store, like any other edit from this panel."""
        if self._proposal is None:
            raise ValueError("no calibration to confirm: click the target in the frame first")
        state = self.parts.store.update(self._proposal.changes, "viser")
        self._show_params(state.params)  # the store does not echo our own change back to us
        self._end_calibration(f"**Calibration applied** as params v{state.version}: "
                              + (", ".join(f"{k}={v}" for k, v in state.changed.items()) or "no change was needed"))
        return f"calibration applied as params v{state.version}"

    def _discard_calibration(self) -> str:
        self._end_calibration(CALIBRATE_HINT)
        return "calibration discarded; the params are unchanged"

    def _end_calibration(self, text: str) -> None:
        self._proposal = None
        self.calibration_text.content = text
        self.confirm_button.disabled = self.discard_button.disabled = True
        self._shown_frame_index = None  # the live frame again at the next tick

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
        if self._proposal is None:  # while a proposal waits, the frame node holds its frame and preview
            if self._shown is None or self._shown.gray.shape != r.gray.shape:
                self.frame_node.render_width, self.frame_node.render_height = frame_size_units(r.gray.shape)
            self.frame_node.image = cv2.cvtColor(annotate(r.gray, r.detection, r.track), cv2.COLOR_BGR2RGB)
            self._shown = r
        accumulator = r.detection.accumulator
        if accumulator is not None:
            self.heatmap_image.image = cv2.resize(colormapped(accumulator), None, fx=HEATMAP_UPSCALE,
                                                  fy=HEATMAP_UPSCALE, interpolation=cv2.INTER_NEAREST)

    def _show_height_field(self, r: FrameResult) -> None:
        d = r.detection
        if d.accumulator is None or not d.accumulator.size:
            return
        vertices = height_field_vertices(d.accumulator, d.angles_deg, d.offsets_px, r.gray.shape[1])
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
            crossing = (f"{d.steering_offset:+.3f} (x {d.steering_x_px:.0f} px, " if d.steering_x_px is not None
                        else "none (the line misses the middle row; ")
            steering = (f"**steering** {crossing}angle {d.angle_deg:+.1f} deg, "
                        f"cross-track {d.cross_track_px:+.0f} px)")
        else:
            steering = "**steering** no line"
        timings = " · ".join(f"{k} {v:.1f}" for k, v in d.timings_ms.items())
        source = self.parts.source.status()
        recording = self.parts.rerun.active_recording
        self.readout.content = "\n\n".join([
            f"{steering}",
            reliability_markdown(d),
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
