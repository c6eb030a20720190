"""Frame sources: video files, cameras, stream URLs, image folders and the live synthetic scene.

A source spec is one string:

- ``sway_drift`` or ``sample:sway_drift``: a sample clip (with its truth), see ``samples.py``;
- ``synthetic:<scenario>``: the generator, endless, with ground truth;
- ``sim:<scenario>[?seed=N&port=P]``: the camera of a simulated vehicle that the service's
  MAVLink commands drive (``sim_source.py``);
- ``0``, ``1``, ...: a camera index;
- ``rtsp://...``, ``http(s)://...`` and other URLs: anything ``cv2.VideoCapture`` opens;
- a folder: its images in name order;
- a ``.npz`` file: a polar sonar recording (:class:`PolarSonarSource`), drawn as its fan;
- any other path: a video file.

``resolve`` turns a spec into a :class:`SourceSpec` (``SourceNotFound`` when nothing
matches; for a spec from the network, ``SourceForbidden`` for a host path outside the
allowed folders or a URL that is no network stream); ``open_source`` opens it, which may
be slow for cameras and streams, so the worker does that in its own thread.

Faults. ``read`` raises :class:`FrameUnreadable` for one frame that does not decode (the
source has already moved past it), :class:`SourceDropped` when a camera or stream stops, when
a video file vanishes, is replaced or shrinks under us, or when an image folder vanishes
(reopening is worth trying), and :class:`SourceError` when retrying at once will not help.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal
from urllib.parse import parse_qs

import cv2
import numpy as np

from cabletrack.app.samples import SampleClips
from cabletrack.detector.fan import fan_shape, polar_to_fan

SourceKind = Literal["sample", "file", "camera", "stream", "folder", "polar", "synthetic", "sim"]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
POLAR_SUFFIX = ".npz"
#: Intensities of a polar recording that is not uint8 are scaled so that this percentile of
#: the whole recording is 255: sonar returns are sparse, and a max would be one glint.
POLAR_SCALE_PERCENTILE = 99.9
_URL = re.compile(r"^[a-z][a-z0-9+.-]*://", re.IGNORECASE)
#: URL schemes a network client may open: network streams only. FFmpeg also reads local data
#: (file:, pipe:, fd:, unix:, concat:, subfile:, cache: and more), so this lists what is allowed.
NETWORK_SCHEMES = frozenset({"rtsp", "rtsps", "rtmp", "rtmps", "http", "https", "udp", "tcp", "rtp", "srt"})
FILE_CHECK_INTERVAL_S = 1.0  # how often a playing video file's path is checked for still holding it
# A stream that stops sending would otherwise hold the worker in FFmpeg for OpenCV's 30 s default.
STREAM_OPEN_TIMEOUT_MS = 5000
STREAM_READ_TIMEOUT_MS = 3000


class SourceNotFound(LookupError):
    """The spec names nothing that exists."""


class SourceForbidden(PermissionError):
    """A network client named a host path outside the allowed folders, or a URL that is no network stream."""


class SourceError(RuntimeError):
    """The source is broken (does not open, or cannot seek); retrying at once will not help."""


class SourceDropped(RuntimeError):
    """A camera or stream stopped delivering, or a file went away; worth retrying."""


class FrameUnreadable(RuntimeError):
    """One frame did not decode; the source skipped it and the next ``read`` goes on after it."""


@dataclass(frozen=True)
class SourceSpec:
    kind: SourceKind
    target: str  # path, URL, camera index or scenario
    spec: str    # as the user wrote it


@dataclass(frozen=True)
class SourceFrame:
    image: np.ndarray
    position: int               # frame number within the source
    video_time_s: float | None  # media time of the frame; None for live sources
    truth: dict[str, Any] | None = None
    # When the source captured it (time.perf_counter s), for a source that knows: one whose
    # read can wait before capturing. None: when the read started (returned, for live sources).
    captured_perf_s: float | None = None


def resolve(spec: str, allowed_dirs: Sequence[Path] | None = None,
            samples: SampleClips | None = None) -> SourceSpec:
    """The :class:`SourceSpec` of ``spec``; ``SourceNotFound`` when nothing matches.

    Parameters
    ----------
    spec : str
        As described in the module docstring.
    allowed_dirs : sequence of Path, optional
        For a spec from the network: a file or folder must lie inside one of these once ``..``
        and symlinks are resolved, and a URL must be a network stream; ``SourceForbidden``
        otherwise, raised before the path is looked up so the answer does not tell which host
        paths exist. None (the command line's ``--source``): any path or URL.
    samples : SampleClips, optional
        Where clip names are looked up; default: the bundled clips only.
    """
    spec = spec.strip()
    if not spec:
        raise SourceNotFound("empty source: give a file, folder, camera index, URL, "
                             "sample clip name, synthetic:<scenario> or sim:<scenario>")
    kind, _, rest = spec.partition(":")
    if kind == "synthetic":
        from cabletrack.detector.synthetic import VIDEO_SCENARIOS
        if rest not in VIDEO_SCENARIOS:
            raise SourceNotFound(f"unknown synthetic scenario {rest!r}; choose one of "
                                 f"{', '.join(VIDEO_SCENARIOS)}")
        return SourceSpec("synthetic", rest, spec)
    if kind == "sim":
        from cabletrack.app.sim_source import parse_options
        parse_options(rest)
        return SourceSpec("sim", rest, spec)
    samples = SampleClips.for_data_dir(None) if samples is None else samples
    clip = samples.path(rest if kind == "sample" else spec)
    if clip is not None:
        return SourceSpec("sample", str(clip), spec)
    if kind == "sample":
        raise SourceNotFound(f"no sample clip {rest!r}; available: {', '.join(samples.names()) or 'none'}")
    if spec.isdigit():
        return SourceSpec("camera", spec, spec)
    if _URL.match(spec):
        if allowed_dirs is not None:
            _check_network_url(spec)
        return SourceSpec("stream", spec, spec)
    try:
        path = Path(spec).expanduser()
    except RuntimeError:  # "~someone" with no such user
        path = Path(spec)
    if allowed_dirs is not None:
        path = _inside(path, spec, allowed_dirs)
    if path.is_dir():
        return SourceSpec("folder", str(path), spec)
    if path.is_file():
        return SourceSpec("polar" if path.suffix.lower() == POLAR_SUFFIX else "file", str(path), spec)
    raise SourceNotFound(_NOT_FOUND.format(spec))


_NOT_FOUND = "no such file, folder, camera, URL, sample clip or scenario: {!r}"


def _check_network_url(spec: str) -> None:
    scheme = spec.partition(":")[0].lower()
    if scheme not in NETWORK_SCHEMES:
        raise SourceForbidden(f"{scheme}: URLs are not network streams (FFmpeg would read data on the server): "
                              f"use {', '.join(sorted(NETWORK_SCHEMES))}, or start the server with --source")
    # FFmpeg's tcp: reads 'listen' from the query: it would bind a port and wait for a caller.
    if "listen" in parse_qs(spec.partition("?")[2], keep_blank_values=True):
        raise SourceForbidden("a URL with a 'listen' option makes the server accept connections instead of "
                              "opening a stream: give the stream's own address, or start the server with --source")


def _inside(path: Path, spec: str, allowed_dirs: Sequence[Path]) -> Path:
    """``path`` with ``..`` and symlinks resolved, when it lies in one of ``allowed_dirs``."""
    try:
        real = path.resolve()
    except (OSError, ValueError, RuntimeError):  # a NUL byte; a symlink loop (RuntimeError before 3.13)
        raise SourceNotFound(_NOT_FOUND.format(spec)) from None
    roots = [Path(d).expanduser().resolve() for d in allowed_dirs]
    if not any(real.is_relative_to(root) for root in roots):
        raise SourceForbidden(f"{spec!r} is outside the folders a network client may play from "
                              f"({', '.join(map(str, roots))}): copy it there, upload it with "
                              "POST /api/source/upload, or start the server with --source")
    return real


class FrameSource:
    """Base of every source. ``read`` returns the next frame or ``None`` at the end."""

    kind: SourceKind
    fps: float
    frame_count: int | None = None
    seekable = False
    live = False  # paced by the device, not by us

    def __init__(self, spec: SourceSpec):
        self.spec = spec

    def read(self) -> SourceFrame | None:
        raise NotImplementedError

    def seek(self, frame: int) -> None:
        raise SourceError(f"{self.kind} sources cannot seek")

    def close(self) -> None:
        pass


class VideoFileSource(FrameSource):
    """A video file. Unreadable frames are skipped (``FrameUnreadable``); a file that vanishes,
    is replaced or is truncated while it plays raises ``SourceDropped`` so the worker reopens it.

    On Linux a deleted file stays readable through the open handle, so the path itself is
    checked every ``FILE_CHECK_INTERVAL_S`` and whenever a read fails.
    """

    seekable = True

    def __init__(self, spec: SourceSpec, loop: bool):
        super().__init__(spec)
        self.kind = spec.kind
        self.loop = loop
        self._identity = _file_identity(spec.target)  # before opening: a later change is then seen
        self._checked_at = time.monotonic()
        self._cap = cv2.VideoCapture(spec.target)
        if not self._cap.isOpened():
            raise SourceError(f"cannot open {spec.target}: not a video OpenCV can read")
        self.fps = self._cap.get(cv2.CAP_PROP_FPS) or 30.0
        count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.frame_count = count if count > 0 else None
        self._position = 0
        self._truth = _sidecar_truth(Path(spec.target))
        if not self._grab_first():
            raise SourceError(f"{spec.target} opens but yields no frame: the file is empty or corrupt")

    def _grab_first(self) -> bool:
        ok, self._pending = self._cap.read()
        return ok

    def read(self) -> SourceFrame | None:
        if time.monotonic() - self._checked_at > FILE_CHECK_INTERVAL_S:
            self._check_file()
        image, self._pending = (self._pending if self._pending is not None else self._next_image()), None
        if image is None:
            return None
        position = self._position
        self._position += 1
        truth = self._truth[position] if self._truth and position < len(self._truth) else None
        return SourceFrame(image, position, position / self.fps, truth)

    def _next_image(self) -> np.ndarray | None:
        ok, image = self._cap.read()
        if ok:
            return image
        # frame_count can over-report by one, so failing on the last frame is the end too
        at_end = self.frame_count is None or self._position >= self.frame_count - 1
        if at_end:
            if not self.loop:
                return None
            self.seek(0)
            ok, image = self._cap.read()
            if ok:
                return image
        self._check_file()  # a truncated file fails here, at its new end
        frame = self._position
        self._position += 1
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, self._position)
        raise FrameUnreadable(f"{self.spec.target}: frame {frame} is unreadable; skipped")

    def _check_file(self) -> None:
        """Raise ``SourceDropped`` unless the path still holds the file that was opened, at
        least as long as it was (growth is fine: it may still be being written)."""
        self._checked_at = time.monotonic()
        target, (device, inode, size) = self.spec.target, self._identity
        try:
            now = os.stat(target)
        except OSError as exc:
            raise SourceDropped(f"{target} vanished ({exc.strerror})") from None
        if (now.st_dev, now.st_ino) != (device, inode):
            raise SourceDropped(f"{target} was replaced by another file")
        if now.st_size < size:
            raise SourceDropped(f"{target} was truncated to {now.st_size} bytes (it had {size})")

    def seek(self, frame: int) -> None:
        if frame < 0 or (self.frame_count is not None and frame >= self.frame_count):
            raise ValueError(f"frame must be in 0..{(self.frame_count or 1) - 1}, got {frame}")
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
        self._position = frame
        self._pending = None

    def close(self) -> None:
        self._cap.release()


class CaptureSource(FrameSource):
    """A camera index or a stream URL. Any failure is :class:`SourceDropped`: the worker retries."""

    live = True

    def __init__(self, spec: SourceSpec):
        super().__init__(spec)
        self.kind = spec.kind
        if spec.kind == "camera":
            self._cap = cv2.VideoCapture(int(spec.target))
        else:
            self._cap = cv2.VideoCapture(spec.target, cv2.CAP_ANY, [
                cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, STREAM_OPEN_TIMEOUT_MS,
                cv2.CAP_PROP_READ_TIMEOUT_MSEC, STREAM_READ_TIMEOUT_MS])
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceDropped(f"cannot open {spec.kind} {spec.target}")
        self.fps = self._cap.get(cv2.CAP_PROP_FPS) or 30.0
        self._position = 0

    def read(self) -> SourceFrame | None:
        ok, image = self._cap.read()
        if not ok:
            raise SourceDropped(f"{self.spec.kind} {self.spec.target} stopped delivering frames")
        self._position += 1
        return SourceFrame(image, self._position - 1, None)

    def close(self) -> None:
        self._cap.release()


class _IndexedSource(FrameSource):
    """``frame_count`` frames read by index: seekable, and looping when ``loop``."""

    seekable = True

    def __init__(self, spec: SourceSpec, fps: float, loop: bool, frame_count: int):
        super().__init__(spec)
        self.fps, self.loop, self.frame_count = fps, loop, frame_count
        self._position = 0

    def _next_position(self) -> int | None:
        """The index to read next, moving past it; None at the end when not looping."""
        if self._position >= self.frame_count:
            if not self.loop:
                return None
            self._position = 0
        position = self._position
        self._position += 1
        return position

    def seek(self, frame: int) -> None:
        if not 0 <= frame < self.frame_count:
            raise ValueError(f"frame must be in 0..{self.frame_count - 1}, got {frame}")
        self._position = frame


class ImageFolderSource(_IndexedSource):
    kind = "folder"

    def __init__(self, spec: SourceSpec, fps: float, loop: bool):
        self._paths = sorted(p for p in Path(spec.target).iterdir()
                             if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self._paths:
            raise SourceError(f"{spec.target} holds no {'/'.join(IMAGE_SUFFIXES)} images")
        super().__init__(spec, fps, loop, len(self._paths))

    def read(self) -> SourceFrame | None:
        position = self._next_position()
        if position is None:
            return None
        path = self._paths[position]
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            if not Path(self.spec.target).is_dir():
                raise SourceDropped(f"{self.spec.target} vanished")
            raise FrameUnreadable(f"{path} is not a readable image; skipped")
        return SourceFrame(image, position, position / self.fps)


class PolarSonarSource(_IndexedSource):
    """A polar sonar recording, each frame drawn as its Cartesian fan (``detector.fan``).

    The ``.npz`` file holds ``polar``, shape ``(frames, range samples, beams)`` (or one frame,
    ``(range samples, beams)``): row 0 the nearest range, column 0 the leftmost beam, both
    evenly spaced; ``fov_deg``, the total field of view in deg; and optionally
    ``range_min_frac``, the first sample's range as a fraction of the last's (0), and ``fps``
    (the folder rate otherwise). A frame is ``fan.fan_shape(range samples, fov_deg)`` px, one
    px per range sample, 0 outside the fan. Intensities other than uint8 are scaled so that the
    recording's ``POLAR_SCALE_PERCENTILE`` is 255. The recording is read into memory at open.
    """

    kind = "polar"

    def __init__(self, spec: SourceSpec, fps: float, loop: bool):
        polar, self.fov_deg, self.range_min_frac, file_fps = _read_polar(spec.target)
        if polar.dtype != np.uint8:
            top = float(np.percentile(polar, POLAR_SCALE_PERCENTILE)) or 1.0
            polar = np.clip(polar.astype(np.float32) * np.float32(255.0 / top), 0, 255).astype(np.uint8)
        self._polar = polar
        self.shape = fan_shape(polar.shape[1], self.fov_deg)
        super().__init__(spec, file_fps or fps, loop, polar.shape[0])

    def read(self) -> SourceFrame | None:
        position = self._next_position()
        if position is None:
            return None
        image = polar_to_fan(self._polar[position], self.fov_deg, self.shape, self.range_min_frac)
        return SourceFrame(image, position, position / self.fps)


def _read_polar(path: str) -> tuple[np.ndarray, float, float, float | None]:
    """``(polar (frames, range, beams), fov_deg, range_min_frac, fps or None)`` of a polar
    recording; ``SourceError`` saying what is wrong with the file."""
    what = (f"{path}: a polar sonar recording is an .npz holding 'polar' (frames x range samples x "
            "beams, numbers) and 'fov_deg', optionally 'range_min_frac' and 'fps'")
    try:
        with np.load(path, allow_pickle=False) as data:
            if "polar" not in data or "fov_deg" not in data:
                raise SourceError(f"{what}; it holds {', '.join(data.files) or 'nothing'}")
            polar = data["polar"]
            fov_deg = float(data["fov_deg"])
            range_min_frac = float(data["range_min_frac"]) if "range_min_frac" in data else 0.0
            fps = float(data["fps"]) if "fps" in data else None
    except (OSError, ValueError, TypeError, EOFError) as exc:  # not an npz, object arrays, a cut file
        raise SourceError(f"{what}: {type(exc).__name__}: {exc}") from None
    if polar.ndim == 2:
        polar = polar[None]
    if polar.ndim != 3 or polar.shape[0] < 1 or polar.shape[1] < 2 or polar.shape[2] < 2 \
            or not (np.issubdtype(polar.dtype, np.integer) or np.issubdtype(polar.dtype, np.floating)):
        raise SourceError(f"{what}; its 'polar' is {polar.dtype} of shape {polar.shape}")
    if not 0.0 < fov_deg < 180.0 or not 0.0 <= range_min_frac < 1.0 or (fps is not None and not 0.0 < fps <= 1000.0):
        raise SourceError(f"{path}: fov_deg must lie in (0, 180), range_min_frac in [0, 1) and fps in (0, 1000]; "
                          f"got {fov_deg}, {range_min_frac} and {fps}")
    if np.issubdtype(polar.dtype, np.floating) and not np.isfinite(polar).all():
        raise SourceError(f"{path}: 'polar' holds NaN or infinite values")
    return polar, fov_deg, range_min_frac, fps


class SyntheticSource(FrameSource):
    """The generator's scripted clip, continued forever: a live scene with truth."""

    kind = "synthetic"

    def __init__(self, spec: SourceSpec, fps: float = 30.0, shape: tuple[int, int] = (480, 640)):
        from cabletrack.detector.synthetic import video_frames
        super().__init__(spec)
        self.fps = fps
        self._frames = video_frames(spec.target, n_frames=2**62, shape=shape, fps=fps)
        self._position = itertools.count()

    def read(self) -> SourceFrame | None:
        gray, truth = next(self._frames)
        position = next(self._position)
        return SourceFrame(gray, position, position / self.fps, truth.to_dict())


def open_source(spec: SourceSpec, *, loop: bool = True, folder_fps: float = 10.0) -> FrameSource:
    """Open ``spec``. Raises ``SourceError`` (broken) or ``SourceDropped`` (retry later)."""
    if spec.kind in ("sample", "file"):
        return VideoFileSource(spec, loop)
    if spec.kind in ("camera", "stream"):
        return CaptureSource(spec)
    if spec.kind == "folder":
        return ImageFolderSource(spec, folder_fps, loop)
    if spec.kind == "polar":
        return PolarSonarSource(spec, folder_fps, loop)
    if spec.kind == "sim":
        try:
            from cabletrack.app.sim_source import SimSource
        except ImportError as exc:
            raise SourceError(f"the simulator needs the 'vehicle' extra (pip install 'cabletrack[vehicle]'): {exc}") from None
        return SimSource(spec)
    return SyntheticSource(spec)


def _file_identity(path: str) -> tuple[int, int, int]:
    """(device, inode, size in bytes) of ``path``; ``SourceError`` if it cannot be read."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise SourceError(f"cannot open {path}: {exc.strerror}") from None
    return st.st_dev, st.st_ino, st.st_size


def _sidecar_truth(video: Path) -> list[dict[str, Any]] | None:
    """Per-frame truth from ``<clip>.json`` next to a clip, if there is one."""
    sidecar = video.with_suffix(".json")
    try:
        frames = json.loads(sidecar.read_text())["frames"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return frames if isinstance(frames, list) else None
