"""Sample clips on disk: an ``NAME.mp4`` of a generated scenario beside its ``NAME.json`` truth.

This module and the command line (``__main__.py``) are the only parts of the detector that
touch files.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2

from .synthetic import VIDEO_SCENARIOS, video_frames

#: Frame rate and length of the bundled clips (6 s keeps the five near 5 MB in all).
CLIP_FPS = 30.0
CLIP_SECONDS = 6.0


@dataclass(frozen=True)
class WrittenClip:
    """A clip ``write_clip`` made: the video, its truth sidecar and its length in frames."""

    video: Path
    sidecar: Path
    frames: int


def write_clip(name: str, out_dir: Path, seconds: float = CLIP_SECONDS,
               fps: float = CLIP_FPS) -> WrittenClip:
    """Render scenario ``name`` to ``out_dir/NAME.mp4`` and its truth to ``out_dir/NAME.json``.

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
    shape = None
    try:
        for frame, truth in video_frames(name, n_frames=round(seconds * fps), fps=fps):
            if writer is None:
                shape = frame.shape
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
