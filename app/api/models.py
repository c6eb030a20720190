"""Request and response bodies of the REST API (they are also its OpenAPI schema)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from cabletrack.app.sources import SourceKind
from cabletrack.detector.params import field_specs

_SPEC_TYPES: dict[str, Any] = {"int": int, "float": float, "bool": bool}


def _field_type(spec: dict[str, Any]) -> Any:
    kind = Literal[tuple(spec["choices"])] if spec["type"] == "choice" else _SPEC_TYPES[spec["type"]]
    return kind | None if spec["nullable"] else kind


DetectorParamsModel = create_model(
    "DetectorParamsModel",
    __doc__="Every detector parameter (see GET /api/params/fields for bounds and meaning).",
    **{s["name"]: (_field_type(s), Field(s["default"], description=s["doc"])) for s in field_specs()},
)

_JSON_TYPES = {"int": "integer", "float": "number", "bool": "boolean", "choice": "string"}


def _patch_schema(spec: dict[str, Any]) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": [_JSON_TYPES[spec["type"]], "null"] if spec["nullable"]
                              else _JSON_TYPES[spec["type"]]}
    schema.update({k: spec[k] for k in ("min", "max") if k in spec})
    if "choices" in spec:
        schema["enum"] = spec["choices"]
    return {{"min": "minimum", "max": "maximum"}.get(k, k): v for k, v in schema.items()}


# Fields are typed for the docs only: DetectorParams validates, so a bad type and a bad
# range in one request both come back, one entry per field.
ParamsPatch = create_model(
    "ParamsPatch",
    __doc__="Any subset of the detector parameters; omitted fields keep their value.",
    __config__=ConfigDict(extra="allow"),
    **{s["name"]: (Any, Field(None, description=s["doc"], json_schema_extra=_patch_schema(s)))
       for s in field_specs()},
)


class ParamsResponse(BaseModel):
    version: int = Field(description="Bumped by every change; each frame carries the version it used")
    source: str = Field(description="Who made the last change: startup, rest, ui, viser, lighting or preset")
    changed: dict[str, Any] = Field(description="Fields the last change altered, with their new values")
    changed_at: float = Field(description="Unix time of the last change, s")
    preset: str | None = Field(None, description="The preset last loaded, or the one the server started with")
    preset_modified: bool = Field(False, description="The live params differ from that preset's")
    params: DetectorParamsModel  # type: ignore[valid-type]


class FieldSpec(BaseModel):
    name: str
    type: Literal["int", "float", "bool", "choice"]
    default: Any
    doc: str
    nullable: bool
    min: float | None = None
    max: float | None = None
    choices: list[str] | None = None


class LightingRequest(BaseModel):
    mode: Literal["natural", "artificial"] = Field(
        description="natural: the target is darker than the water; artificial (spotlight): brighter")


class LightingResponse(BaseModel):
    mode: Literal["natural", "artificial"] | None = Field(description="None while polarity is auto")
    polarity: Literal["dark", "bright", "auto"]
    version: int


class DetectionFields(BaseModel):
    """The detection JSON (DESIGN.md); position fields are null when no line is found."""

    found: bool
    reliable: bool
    steering_x_px: float | None = Field(None, description="Column where the line crosses the middle row; "
                                                          "null also when it does not cross it inside the frame")
    steering_offset: float | None = Field(None, description="(steering_x_px - cols/2) / (cols/2) in [-1, 1]; "
                                                            "null when steering_x_px is")
    angle_deg: float | None = Field(None, description="From vertical, in (-90, 90]; 90 = horizontal")
    slope: float | None = Field(None, description="c = slope * r + intercept_px; null when horizontal")
    intercept_px: float | None = None
    cross_track_px: float | None = Field(None, description="Signed distance from the frame centre to the line "
                                                           "along n = (cos a, -sin a) in (col, row)")
    ends_px: list[list[float]] | None = Field(None, description="[[r0, c0], [r1, c1]]: first and last voter")
    votes: int | None = None
    total_points: int | None = None
    threshold: float | None = None
    contrast_offset: float | None = None
    polarity_used: Literal["dark", "bright"] | None = None
    rows_used: int | None = None
    rows_bypassed: int | None = None
    vote_fraction: float | None = None
    peak_margin: float | None = None
    reliability_checks: list[dict[str, Any]] | None = Field(
        None, description='One {"name", "value", "limit", "passed"} per test that decides reliable')
    unreliable_reason: str | None = Field(None, description="The first failed test; null when reliable")
    frame_shape: list[int] | None = None
    processing_shape: list[int] | None = Field(None, description="[rows, cols] the detector ran on")
    timings_ms: dict[str, float] | None = None


class TrackFields(BaseModel):
    """The tracker's view of the frame (detector/track.py), next to the frame's own detection."""

    state: Literal["searching", "tracking", "coasting", "lost"] = Field(
        description="The tracker's state; act on the steering only while tracking (and not stale)")
    confidence: float = Field(ge=0.0, le=1.0, description="High only while tracking, decays while coasting")
    raw_steering_x_px: float | None = Field(None, description="This frame's detection (= steering_x_px)")
    raw_steering_offset: float | None = Field(None, description="This frame's detection (= steering_offset)")
    tracked_steering_x_px: float | None = Field(None, description="The tracker's smoothed steering column, px")
    tracked_steering_offset: float | None = Field(None, description="The tracker's smoothed offset in [-1, 1]")
    tracked_angle_deg: float | None = Field(None, description="The tracker's smoothed angle from vertical")
    tracked_cross_track_px: float | None = Field(
        None, description="The tracker's smoothed cross-track offset, px; with it the steering at any "
                          "orientation (tracked_steering_* are null where the line misses the middle row)")


class SteeringResponse(TrackFields, DetectionFields):
    frame_index: int | None = Field(description="Frames processed this run before this one; null before the first")
    source_frame: int | None = Field(description="Position of the frame within its source")
    captured_at: float | None = Field(description="Unix time the frame was captured: its read started (a camera's or stream's: the read returned), s")
    video_time_s: float | None = Field(description="Media time of the frame; null for live sources")
    source_fps: float | None
    params_version: int | None
    age_ms: float | None = Field(description="Time since the frame was read, ms")
    stale: bool = Field(description="True when age_ms exceeds --stale-after-ms or no frame arrived yet; "
                                    "state then stays as it was for the last frame")


class DetectResponse(DetectionFields):
    image_shape: list[int] = Field(description="[rows, cols] of the uploaded image")
    params_version: int | None = Field(description="Version of the live params used; null with query overrides")
    overrides: dict[str, Any] = Field(description="Params overridden by the query")
    annotated_jpeg_base64: str | None = Field(
        None, description="With ?annotated=true: the image with the live stream's overlays (voters, "
                          "other points, the line, its ends, the steering marker), a base64 JPEG")


class PresetInfo(BaseModel):
    name: str
    builtin: bool


class PresetList(BaseModel):
    presets: list[PresetInfo]


class Preset(PresetInfo):
    params: DetectorParamsModel  # type: ignore[valid-type]


class PresetSaveRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    params: dict[str, Any] | None = Field(
        None, description="Params to store, applied over the defaults; omit to store the live params")


class SourceStatus(BaseModel):
    spec: str | None = Field(description="The source as given")
    kind: SourceKind | None
    state: Literal["idle", "opening", "playing", "paused", "reconnecting", "ended", "error"]
    message: str | None = Field(description="Why the source is in error or reconnecting; while playing, "
                                            "the last frame skipped as unreadable, if any")
    fps: float | None
    frame_count: int | None
    position: int | None = Field(description="Source position of the last processed frame")
    seekable: bool
    live: bool
    paced: bool = Field(description="False with --as-fast-as-possible")
    reconnect_attempts: int = Field(description="Failed reopen attempts since the source last played; "
                                                "retries back off from 0.5 s to 10 s")
    corrupt_frames: int = Field(description="Frames of this source that did not decode and were skipped")


class SampleSource(BaseModel):
    source: str = Field(description="What to PUT to /api/source to play it")
    description: str
    frames: int | None = Field(description="Frames in the clip; None for a live generated scene")
    fps: float


class SampleList(BaseModel):
    samples: list[SampleSource]


class SourceRequest(BaseModel):
    source: str = Field(description="File, folder, camera index, URL, sample clip name or synthetic:<scenario>",
                        examples=["sway_drift", "synthetic:turbid", "0", "rtsp://camera/stream"])


class SourceControl(BaseModel):
    action: Literal["pause", "resume", "step", "seek"]
    frame: int | None = Field(None, ge=0, description="Target frame of a seek")


class RecordingInfo(BaseModel):
    id: str
    path: str
    active: bool
    started_at: float
    stopped_at: float | None
    frames: int = Field(description="Frames written during this run")
    bytes: int | None
    error: str | None
    review: str | None = Field(None, description="The review run (data dir's reviews/<run>) it comes from; "
                                                 "null for a recording of the live stream")


class RecordingList(BaseModel):
    active: RecordingInfo | None
    last_error: str | None = Field(description="Why the last recording stopped or failed to start, if it did")
    recordings: list[RecordingInfo]


class RecordingRequest(BaseModel):
    action: Literal["start", "stop"]
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9_-]{1,64}$",
                             description="File name without .rrd; default: rec-<date>-<time>")


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(description="degraded when the worker thread is not running")
    source_state: str
    uptime_s: float
    frames: int


class Percentiles(BaseModel):
    p50: float
    p95: float
    p99: float
    max: float


class SinkMetrics(BaseModel):
    model_config = ConfigDict(extra="allow")
    queued: int
    delivered: int
    dropped: int
    errors: int
    last_error: str | None
    alive: bool


class Metrics(BaseModel):
    frames: int = Field(description="Frames processed this run")
    fps: float = Field(description="Processed frames per second, over the last ~120 frames")
    source_fps: float | None
    detector_errors: int
    latency_ms: Percentiles | None = Field(description="Capture to steering available: from the start of the "
                                           "frame's read (its decode counted), or for a camera or stream "
                                           "from the read's return")
    detect_ms: Percentiles | None
    decode_ms: Percentiles | None = Field(description="The source's read of a frame: demux, decode and colour "
                                          "conversion (for a camera or stream also the wait for the next frame)")
    detector_share: float | None = Field(description="Detector time as a fraction of the frame period")
    sinks: dict[str, SinkMetrics]
    rss_mb: float


class MotionCommandModel(BaseModel):
    surge: float = Field(description="Forward command, -1..1 of full scale (+ forward)")
    sway: float = Field(description="Sideways command, -1..1 (+ to starboard)")
    yaw_rate: float = Field(description="Yaw rate command, -1..1 (+ clockwise seen from above)")
    mode: Literal["following", "holding", "stopped", "searching", "stale"] = Field(
        description="following a tracked line; holding heading, slowed, just after losing it; stopped; "
                    "searching (turning on the spot, if configured); stale: no fresh frame, neutral")
    reason: str
    frame_index: int | None = Field(description="The frame whose steering the command came from")


class MavlinkInfo(BaseModel):
    url: str
    target_system: int
    source_system: int
    source_component: int


class GuidanceStatus(BaseModel):
    command: MotionCommandModel = Field(description="The newest command, sent or not")
    rate_hz: float = Field(description="Commands per second")
    sent: int = Field(description="MANUAL_CONTROL messages sent")
    errors: int = Field(description="Ticks whose controller or send failed (their command was neutral)")
    last_error: str | None
    alive: bool
    mavlink: MavlinkInfo | None = Field(description="The MAVLink link, or null when the output is off")


class SimFreeze(BaseModel):
    start_s: float = Field(description="Simulated time of the last frame before the camera hung, s")
    duration_s: float = Field(description="How long no frame came, s")
    neutral_after_s: float | None = Field(description="Real time from the last frame's capture to the first "
                                                      "neutral MANUAL_CONTROL the vehicle received, s; null if none")
    travelled_m: float = Field(description="How far the vehicle moved while the camera hung, m")


class SimStatus(BaseModel):
    scenario: str
    seed: int
    description: str
    fps: float
    frame_shape: list[int] = Field(description="(rows, cols) of the simulated camera")
    mavlink_port: int = Field(description="UDP port its autopilot listens on for MANUAL_CONTROL")
    frames: int
    time_s: float = Field(description="Simulated time, s")
    ended: bool = Field(description="The run is over: see end_reason")
    end_reason: str | None = Field(description="The cruise length travelled, the time out, or no progress "
                                               "along the cable for a minute; null while it runs")
    cruise_length_m: float
    travelled_m: float = Field(description="Cable length travelled along, m")
    lateral_offset_m: float | None = Field(description="Vehicle to cable, m, + when the cable is to starboard")
    lighting: Literal["natural", "spotlight"] = Field(description="The light at the vehicle: its controller "
                                                                  "tells the vision side (PUT /api/lighting)")
    commands_received: int
    last_command: dict[str, int] | None = Field(description="The newest MANUAL_CONTROL's x, y, z, r")
    freezes: list[SimFreeze] = Field(description="Each camera freeze so far, and what the vehicle was told")


class SimRecord(BaseModel):
    frame: int
    time_s: float
    x_m: float
    y_m: float
    heading_deg: float = Field(description="Compass heading, degrees clockwise from north")
    s_m: float = Field(description="Arc length of the nearest cable point, m")
    lateral_offset_m: float
    in_view: bool = Field(description="Unburied cable in the camera's footprint")
    buried: bool


class SimMap(BaseModel):
    step_m: float = Field(description="Spacing of the points along the cable, m")
    points_m: list[list[float]] = Field(description="(x east, y north) of the cable, m")
    buried: list[bool] = Field(description="The cable buried at each point")


class ReviewRun(BaseModel):
    id: str = Field(description="Its folder in the data dir's reviews/")
    written_at: float = Field(description="When its report was written, unix s")
    videos: int
    failed: int = Field(description="Videos that could not be reviewed")
    report_url: str = Field(description="Its report.html, served by this app")


class ReviewList(BaseModel):
    folder: str = Field(description="Where reviews are listed from: cabletrack review --out <folder>/NAME")
    reviews: list[ReviewRun]


class UiUrls(BaseModel):
    web_url: str
    docs_url: str
    viser_url: str | None = Field(description="Null until a viser panel runs")
    rerun_web_url: str | None = Field(description="Null when the web viewer is off")
    rerun_grpc_url: str
    stale_after_ms: float = Field(description="The server's --stale-after-ms: steering older than this is "
                                              "stale; the web page uses the same limit")


class RerunInfo(BaseModel):
    grpc_url: str
    web_viewer_url: str | None
    web_viewer_ready: bool
    web_viewer_error: str | None
    memory_limit: str
    recording_id: str
    active_recording: RecordingInfo | None


class ErrorBody(BaseModel):
    detail: Any


class CalibrateRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x: float = Field(description="Column of the click on the current live frame, input-frame px", allow_inf_nan=False)
    y: float = Field(description="Row of the click on the current live frame, input-frame px", allow_inf_nan=False)


class CalibrationMeasured(BaseModel):
    polarity: Literal["dark", "bright", "auto"] = Field(description="auto: darker on one side of the axis, "
                                                                    "brighter on the other (a half-lit pipe)")
    angle_deg: float = Field(description="Local direction of the target through the click, from vertical")
    centre_px: list[float] = Field(description="[row, col] of the target's centre nearest the click, input px")
    width_input_px: list[float] = Field(description="[narrowest, widest] width across the axis, input px")
    width_processing_px: list[float] = Field(description="The same in processing px (the units of the params)")
    run_processing_px: list[float] = Field(description="[shortest, longest] run along the scan lines, processing px")
    contrast_gray: float
    background_gray: float
    noise_gray: float
    processing_scale: float = Field(description="Processing px per input px")


class CalibrationPreview(DetectionFields):
    """The detection JSON; fields beyond the common ones pass through."""

    model_config = ConfigDict(extra="allow")


class CalibrateResponse(BaseModel):
    frame_index: int = Field(description="The frame the click was measured on")
    source_frame: int
    frame_shape: list[int] = Field(description="[rows, cols] of that frame")
    x: float
    y: float
    base_version: int = Field(description="Params version the proposal changes")
    changes: dict[str, Any] = Field(description="The proposal: fields to change and their values")
    params: DetectorParamsModel  # type: ignore[valid-type]
    explanation: str
    measured: CalibrationMeasured
    preview: CalibrationPreview = Field(description="Detection on the same frame with the proposed params")
    current: CalibrationPreview = Field(description="Detection on the same frame with the live params")
    confirm: dict[str, Any] = Field(description="How to apply it: PATCH /api/params with `changes` as the body")
