"""Sample clips on disk: an ``NAME.mp4`` of a generated scenario beside its ``NAME.json`` truth.

:func:`write_clip` makes one; :func:`clip_sources` and :func:`clip_frames` give the
evaluation a clip's frames with their truth, from the bundled files where this install has
them (:data:`SAMPLE_VIDEOS_DIR`) and regenerated in memory otherwise. This module and the
command line (``__main__.py``) are the only parts of the detector that touch files.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cabletrack.resources import bundled_clips_dir

from .scenarios import SAMPLE_SCENARIOS, VIDEO_SCENARIOS, video_frames
from .scene import SceneTruth

#: Frame rate and length of the bundled clips (6 s keeps the five near 5 MB in all).
CLIP_FPS = 30.0
CLIP_SECONDS = 6.0


# --- writing --------------------------------------------------------------------------------

@dataclass(frozen=True)
class WrittenClip:
    """A clip ``write_clip`` made: the video, its truth sidecar and its length in frames."""

    video: Path
    sidecar: Path
    frames: int


def write_clip(name: str, out_dir: Path, seconds: float = CLIP_SECONDS,
               fps: float = CLIP_FPS, shape: tuple[int, int] = (480, 640)) -> WrittenClip:
    """Render scenario ``name`` to ``out_dir/NAME.mp4`` and its truth to ``out_dir/NAME.json``,
    ``shape`` (rows, cols) px a frame.

    Both files are written under temporary names and renamed into place, so a reader (or a
    second server generating the same clip) never sees half a clip. Raises ``KeyError`` for
    an unknown scenario and ``OSError`` when OpenCV cannot write the video.
    """
    if name not in VIDEO_SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; expected one of {', '.join(VIDEO_SCENARIOS)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    video, sidecar = out_dir / f"{name}.mp4", out_dir / f"{name}.json"
    tmp_video = out_dir / f".{name}.{os.getpid()}.tmp.mp4"
    writer = None
    truths = []
    try:
        for frame, truth in video_frames(name, n_frames=round(seconds * fps), shape=shape, fps=fps):
            if writer is None:
                writer = cv2.VideoWriter(str(tmp_video), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (shape[1], shape[0]), isColor=False)
                if not writer.isOpened():
                    raise OSError(f"OpenCV cannot write {video}")
            writer.write(frame)
            truths.append(truth.to_dict())
    except BaseException:
        tmp_video.unlink(missing_ok=True)
        raise
    finally:
        if writer is not None:
            writer.release()
    tmp_sidecar = sidecar.with_name(f".{name}.{os.getpid()}.tmp.json")
    tmp_sidecar.write_text(json.dumps({
        "name": name, "description": VIDEO_SCENARIOS[name], "fps": fps,
        "shape": list(shape), "frames": truths}) + "\n")
    # The sidecar first: a clip is listed by its video, which must never lack its truth.
    os.replace(tmp_sidecar, sidecar)
    os.replace(tmp_video, video)
    return WrittenClip(video, sidecar, len(truths))


# --- reading --------------------------------------------------------------------------------

#: The bundled clips of a checkout, or None: an install without them scores regenerated clips.
SAMPLE_VIDEOS_DIR: Path | None = bundled_clips_dir()

#: Every this-many-th clip frame is scored: neighbouring frames are nearly equal,
#: so this keeps the run short without losing the clips' variety.
CLIP_FRAME_STEP = 3

#: ``ClipSource.origin`` of a clip without bundled files, rendered in memory instead.
GENERATED_ORIGIN = "generated in memory"


@dataclass(frozen=True)
class ClipSource:
    """Where one clip's frames came from.

    Attributes
    ----------
    name : str
        The ``SAMPLE_SCENARIOS`` key.
    origin : str
        ``"sample_videos/<name>.mp4"`` or ``GENERATED_ORIGIN``.
    frame_step : int
        Every ``frame_step``-th frame is scored.
    """

    name: str
    origin: str
    frame_step: int


def truth_from_dict(data: dict[str, Any]) -> SceneTruth:
    """Inverse of ``SceneTruth.to_dict``.

    Parameters
    ----------
    data : dict
        A sidecar's per-frame entry (lists where the truth has tuples).

    Returns
    -------
    SceneTruth
    """
    ends = data.get("ends_px")
    return SceneTruth(**{**data, "conditions": tuple(data["conditions"]),
                         "ends_px": None if ends is None else (tuple(ends[0]), tuple(ends[1]))})


def read_sample_clip(name: str, frame_step: int,
                     directory: Path | None = SAMPLE_VIDEOS_DIR) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """Every ``frame_step``-th frame of a bundled clip with its sidecar truth.

    Reads ``<directory>/<name>.mp4`` and ``<name>.json``; stops at the shorter
    of the two.

    Parameters
    ----------
    name : str
        A ``SAMPLE_SCENARIOS`` key.
    frame_step : int
        Every ``frame_step``-th frame is decoded and yielded (the first is frame 0).
    directory : Path
        The folder of the clips.

    Yields
    ------
    gray : (rows, cols) uint8 array
    truth : SceneTruth
    """
    sidecar = json.loads((directory / f"{name}.json").read_text())
    capture = cv2.VideoCapture(str(directory / f"{name}.mp4"))
    try:
        for index, truth in enumerate(sidecar["frames"]):
            if index % frame_step:
                if not capture.grab():
                    return
                continue
            ok, frame = capture.read()
            if not ok:
                return
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame, \
                truth_from_dict(truth)
    finally:
        capture.release()


def clip_sources(frame_step: int = CLIP_FRAME_STEP,
                 directory: Path | None = SAMPLE_VIDEOS_DIR) -> list[ClipSource]:
    """One ``ClipSource`` per sample scenario: the bundled file when it exists.

    Parameters
    ----------
    frame_step : int
        Every ``frame_step``-th frame is scored.
    directory : Path or None
        The folder of the clips; None (an install without them) regenerates every clip.

    Returns
    -------
    list of ClipSource
        In ``SAMPLE_SCENARIOS`` order.
    """
    sources = []
    for name in SAMPLE_SCENARIOS:
        bundled = directory is not None and (directory / f"{name}.mp4").is_file() \
            and (directory / f"{name}.json").is_file()
        origin = f"{directory.name}/{name}.mp4" if bundled else GENERATED_ORIGIN
        sources.append(ClipSource(name, origin, frame_step))
    return sources


def clip_frames(source: ClipSource,
                directory: Path | None = SAMPLE_VIDEOS_DIR) -> Iterator[tuple[np.ndarray, SceneTruth]]:
    """The scored frames of one clip, from its file or regenerated.

    Parameters
    ----------
    source : ClipSource
    directory : Path or None
        The folder of the bundled clip; unused for a regenerated one.

    Yields
    ------
    gray : (rows, cols) uint8 array
    truth : SceneTruth
    """
    if source.origin == GENERATED_ORIGIN:
        return islice(video_frames(source.name), 0, None, source.frame_step)
    return read_sample_clip(source.name, source.frame_step, directory)


def clip_fps(name: str, directory: Path, default: float) -> float:
    """The frame rate a bundled clip's sidecar gives.

    Parameters
    ----------
    name : str
        The clip, ``<directory>/<name>.json``.
    directory : Path
        The folder of the clips.
    default : float
        Frames per second for a sidecar that gives none.

    Returns
    -------
    float
        Frames per second.
    """
    return float(json.loads((directory / f"{name}.json").read_text()).get("fps", default))
