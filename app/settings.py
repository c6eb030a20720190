"""Service settings: command-line flags override ``CABLETRACK_*`` environment variables."""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from cabletrack.app.guidance import GuidanceConfig
from cabletrack.app.mavlink_out import GCS_COMPONENT, MavlinkTarget, validate_url
from cabletrack.app.names import parse_target, validate_preset_name
from cabletrack.resources import bundled_clips_dir


_GUIDANCE = GuidanceConfig()


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CABLETRACK_", extra="ignore")

    host: str = Field("127.0.0.1", description="Interface every server binds (HTTP, Rerun gRPC, viser)")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port of the API, the web page and the Rerun web viewer")
    viser_port: int = Field(8080, ge=1, le=65535, description="Port of the viser panel")
    rerun_grpc_port: int = Field(9876, ge=1, le=65535, description="Port of the live Rerun gRPC server")
    rerun_web_viewer: bool = Field(True, description="Serve the Rerun web viewer at /rerun/")
    rerun_memory_limit: str = Field("8MB", description="Live gRPC buffer for late viewers, oldest data dropped first. "
                                    "Kept short: a viewer that joins must take all of it before it is current, and "
                                    "the history belongs to the .rrd recordings")
    rerun_live_fps: float = Field(10.0, gt=0, le=240, description="Most frames per second sent to live Rerun "
                                  "viewers (recordings get every frame): a web viewer falls behind a stream "
                                  "faster than it can draw")
    source: str | None = Field(None, description="Video file, camera index, stream URL, image folder, "
                                                 "sample clip name or synthetic:<scenario>; default: a sample clip")
    loop: bool = Field(True, description="Restart files and folders at their end")
    folder_fps: float = Field(10.0, gt=0, le=1000, description="Frame rate of an image-folder source")
    as_fast_as_possible: bool = Field(False, description="Do not pace files at their own fps")
    record: Path | None = Field(None, description="Write a .rrd recording of the whole run to this path")
    record_min_free_mb: float = Field(64.0, ge=0, description="Stop recording when the disk has less free space")
    data_dir: Path = Field(Path("data"), description="Presets, recordings and cached viewer assets")
    preset: str = Field("default", description="Initial params: paper, default or a saved preset")
    stale_after_ms: float = Field(500.0, gt=0, description="Steering older than this is reported stale")
    detector: Literal["cabletrack", "opencv"] = Field("cabletrack", description=(
        "The line detector: cabletrack's, or the OpenCV baseline (blur, Canny, HoughLines) for "
        "comparisons, e.g. driving the same guidance in cabletrack sim"))
    track_priors: bool = Field(True, description="Feed the tracker's prediction (band, polarity, contrast) "
                                                 "into the next detection; off: every frame on its own")
    max_upload_mb: float = Field(25.0, gt=0, description="Largest image accepted by POST /api/detect")
    max_video_upload_mb: float = Field(500.0, gt=0,
                                       description="Largest video accepted by POST /api/source/upload")
    max_image_pixels: int = Field(40_000_000, ge=4, description=(
        "Largest frame, width x height px (default 40 MP), accepted by POST /api/detect and "
        "POST /api/source/upload and opened by the worker from a file or folder. It is read from "
        "the image header, or from what OpenCV reports for a video, before decoding, so a "
        "decompression bomb is refused (413, or the source's error state) without being decoded"))
    token: SecretStr | None = Field(None, description="Bearer token required by every state-changing call")
    sink_queue_frames: int = Field(4, ge=1, le=1000, description="Pending frames per sink before the oldest is dropped")
    jpeg_quality: int = Field(80, ge=10, le=100, description="JPEG quality of Rerun images and MJPEG frames")
    preview_width_px: int | None = Field(960, ge=64, description=(
        "Width of the annotated MJPEG frames, px: wider frames are scaled down (aspect kept) before the "
        "overlays are drawn and encoded, as the page shows them no wider; positions in the JSON stay in "
        "input px. None: full size"))
    udp_target: str | None = Field(None, description="HOST:PORT to push one JSON datagram per frame to "
                                                     "(app/sinks/udp.py has the schema); None: off")
    mavlink: str | None = Field(None, description=(
        "MAVLink link to the vehicle, e.g. udpout:192.168.2.1:14550 (BlueOS) or udpout:127.0.0.1:14550: "
        "HEARTBEAT as a ground station and MANUAL_CONTROL at guidance_rate_hz. None: off. Needs the "
        "'vehicle' extra (pymavlink)"))
    mavlink_target_system: int = Field(1, ge=1, le=255, description="System id of the vehicle (ArduSub: 1)")
    mavlink_source_system: int = Field(255, ge=1, le=255, description=(
        "System id this service sends as; ArduSub obeys MANUAL_CONTROL only from its SYSID_MYGCS (255)"))
    mavlink_source_component: int = Field(GCS_COMPONENT, ge=0, le=255,
                                          description="Component id this service sends as")
    guidance_rate_hz: float = Field(20.0, ge=1.0, le=50.0, description=(
        "Fixed rate of guidance commands (and MAVLink MANUAL_CONTROL), Hz: at most 50"))
    guidance_cruise_surge: float = Field(_GUIDANCE.cruise_surge, ge=0, le=1,
                                         description="Forward command while following, of full scale")
    guidance_turn_in_place_deg: float = Field(_GUIDANCE.turn_in_place_deg, gt=0, le=90, description=(
        "Heading error, degrees, at which the forward command has fallen to 0"))
    guidance_sway_gain: float = Field(_GUIDANCE.sway_gain, ge=0, le=20,
                                      description="Sway per cross-track offset (fraction of half the frame width)")
    guidance_yaw_gain: float = Field(_GUIDANCE.yaw_gain, ge=0, le=20, description="Yaw rate per radian of heading error")
    guidance_surge_max: float = Field(_GUIDANCE.surge_max, ge=0, le=1, description="Largest surge command")
    guidance_sway_max: float = Field(_GUIDANCE.sway_max, ge=0, le=1, description="Largest sway command")
    guidance_yaw_rate_max: float = Field(_GUIDANCE.yaw_rate_max, ge=0, le=1, description="Largest yaw rate command")
    guidance_hold_s: float = Field(_GUIDANCE.hold_s, ge=0, le=60, description=(
        "After the line is lost: seconds of holding heading at guidance_hold_surge before stopping"))
    guidance_hold_surge: float = Field(_GUIDANCE.hold_surge, ge=0, le=1, description="Forward command while holding")
    guidance_search: bool = Field(_GUIDANCE.search, description="After guidance_search_after_s without the "
                                                               "line, turn slowly on the spot to find it")
    guidance_search_after_s: float = Field(_GUIDANCE.search_after_s, ge=0, le=600,
                                           description="Seconds without the line before searching")
    guidance_search_yaw_rate: float = Field(_GUIDANCE.search_yaw_rate, ge=-1, le=1,
                                            description="Yaw rate while searching; the sign is the direction")

    @field_validator("mavlink")
    @classmethod
    def _mavlink(cls, value: str | None) -> str | None:
        return None if value is None else validate_url(value)

    @model_validator(mode="after")
    def _guidance_consistent(self) -> "Settings":
        try:
            self.guidance_config()
        except ValueError as exc:
            raise ValueError(f"guidance settings (guidance_*, CABLETRACK_GUIDANCE_*) do not fit together: {exc}") from None
        return self

    def guidance_config(self) -> GuidanceConfig:
        return GuidanceConfig(**{name: getattr(self, f"guidance_{name}")
                                 for name in GuidanceConfig.__dataclass_fields__})

    @property
    def mavlink_target(self) -> MavlinkTarget | None:
        if self.mavlink is None:
            return None
        return MavlinkTarget(self.mavlink, self.mavlink_target_system, self.mavlink_source_system,
                             self.mavlink_source_component)

    @field_validator("udp_target")
    @classmethod
    def _udp_target(cls, value: str | None) -> str | None:
        if value is not None:
            parse_target(value)
        return value

    @field_validator("preset")
    @classmethod
    def _preset_name(cls, value: str) -> str:
        validate_preset_name(value)
        return value

    @property
    def host_is_loopback(self) -> bool:
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False

    @property
    def url_host(self) -> str:
        """The host as it goes into a URL (a wildcard bind is reached through loopback here)."""
        host = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(self.host, self.host)
        return f"[{host}]" if ":" in host else host

    @property
    def base_url(self) -> str:
        return f"http://{self.url_host}:{self.port}"

    @property
    def source_dirs(self) -> tuple[Path, ...]:
        """Folders a network client (PUT /api/source) may play files and folders from: the data
        directory and the bundled clips; the command line's --source may name any path."""
        bundled = bundled_clips_dir()
        return (self.data_dir,) if bundled is None else (self.data_dir, bundled)

    @property
    def presets_dir(self) -> Path:
        return self.data_dir / "presets"

    @property
    def recordings_dir(self) -> Path:
        return self.data_dir / "recordings"

    @property
    def reviews_dir(self) -> Path:
        """Where ``cabletrack review --out`` folders are listed from (the page, /api/reviews)."""
        return self.data_dir / "reviews"
