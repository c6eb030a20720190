"""The sample clips the service plays by name (``sway_drift`` or ``sample:sway_drift``).

A checkout bundles them in ``sample_videos/``; a wheel ships none, so the service renders the
default one with the project's own generator into ``DATA_DIR/sample_videos/`` on its first
start. Nothing is ever written into the installed package.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cabletrack.app.names import SAFE_NAME
from cabletrack.resources import bundled_clips_dir

log = logging.getLogger("cabletrack.samples")

#: Clips played by default, the first one present wins; the first is generated when none is.
DEFAULT_SAMPLES = ("sway_drift", "lighting_switch", "lost_found", "turbid", "chain_seafloor")


@dataclass(frozen=True)
class SampleClips:
    """Folders of ``NAME.mp4`` clips with their ``NAME.json`` truth, searched in order."""

    dirs: tuple[Path, ...]

    @classmethod
    def for_data_dir(cls, data_dir: Path | None) -> "SampleClips":
        """The bundled clips (when this install has them), then those generated into ``data_dir``."""
        bundled = bundled_clips_dir()
        dirs = () if bundled is None else (bundled,)
        return cls(dirs if data_dir is None else (*dirs, Path(data_dir) / "sample_videos"))

    def path(self, name: str) -> Path | None:
        """The clip called ``name``, or None."""
        if not SAFE_NAME.match(name):
            return None
        for folder in self.dirs:
            clip = folder / f"{name}.mp4"
            if clip.is_file():
                return clip
        return None

    def names(self) -> list[str]:
        """Every clip's name, once each, sorted."""
        return sorted({clip.stem for folder in self.dirs for clip in folder.glob("*.mp4")
                       if SAFE_NAME.match(clip.stem)})

    def info(self, name: str) -> dict[str, Any]:
        """The clip's sidecar (description, fps, per-frame truth), or {} without a readable one."""
        clip = self.path(name)
        try:
            return json.loads(clip.with_suffix(".json").read_text()) if clip is not None else {}
        except (OSError, ValueError):
            return {}

    def default_name(self) -> str:
        """The first default clip present; the first is generated when none is (a bare install)."""
        for name in DEFAULT_SAMPLES:
            if self.path(name) is not None:
                return name
        from cabletrack.detector.clips import write_clip

        if not self.dirs:
            raise LookupError("no sample clip installed and no data directory to render one into")
        name, out = DEFAULT_SAMPLES[0], self.dirs[-1]
        log.info("no sample clip installed: rendering %s into %s (once)", name, out)
        started = time.monotonic()
        written = write_clip(name, out)
        log.info("rendered %s: %d frames in %.1f s", written.video, written.frames,
                 time.monotonic() - started)
        return name
