"""The reviews in the data dir: ``<data-dir>/reviews/<run>/``, each written by ``cabletrack
review --out <data-dir>/reviews/<run>``, for the page to list and open, and whose ``.rrd``
files join the live recordings in ``/api/recordings`` (as ``review-<run>-<video>``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cabletrack.app.names import SAFE_NAME

SERVED_SUFFIXES = (".html", ".rrd", ".parquet", ".json")
RECORDING_PREFIX = "review-"


@dataclass(frozen=True)
class ReviewLibrary:
    """Reads ``folder`` (the data dir's ``reviews``); it never writes there."""

    folder: Path

    def runs(self) -> list[dict[str, Any]]:
        """Every review run with a report, newest first: its id, when its report was written,
        its videos and how many failed."""
        out = []
        for run in self._run_folders():
            report = run / "report.html"
            if not report.is_file():
                continue
            videos, failed = 0, 0
            for summary_path in run.glob("*.json"):
                try:
                    summary = json.loads(summary_path.read_text())
                except (OSError, ValueError):
                    continue
                if isinstance(summary, dict) and "complete" in summary:
                    videos += 1
                    failed += not summary["complete"]
            out.append({"id": run.name, "written_at": report.stat().st_mtime, "videos": videos, "failed": failed,
                        "report_url": f"/api/reviews/{run.name}/files/report.html"})
        return sorted(out, key=lambda r: r["written_at"], reverse=True)

    def recordings(self) -> list[dict[str, Any]]:
        """Each review's ``.rrd`` files as ``/api/recordings`` entries."""
        out = []
        for run in self._run_folders():
            for path in sorted(run.glob("*.rrd")):
                recording_id = f"{RECORDING_PREFIX}{run.name}-{path.stem}"
                if not SAFE_NAME.match(path.stem) or not SAFE_NAME.match(recording_id):
                    continue
                stat = path.stat()
                out.append({"id": recording_id, "path": str(path), "active": False, "started_at": stat.st_mtime,
                            "stopped_at": stat.st_mtime, "frames": _frames(run / f"{path.stem}.json"),
                            "bytes": stat.st_size, "error": None, "review": run.name})
        return out

    def recording_path(self, recording_id: str) -> Path | None:
        return next((Path(r["path"]) for r in self.recordings() if r["id"] == recording_id), None)

    def file(self, run_id: str, name: str) -> Path | None:
        """A file of a run that the app serves (report, recordings, tables, summaries), or None."""
        stem, dot, suffix = name.rpartition(".")
        if not (SAFE_NAME.match(run_id) and SAFE_NAME.match(stem) and dot and f".{suffix}" in SERVED_SUFFIXES):
            return None
        path = self.folder / run_id / name
        return path if path.is_file() else None

    def _run_folders(self) -> list[Path]:
        if not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.iterdir() if p.is_dir() and SAFE_NAME.match(p.name))


def _frames(summary_path: Path) -> int:
    try:
        return int(json.loads(summary_path.read_text()).get("frames", 0))
    except (OSError, ValueError, AttributeError, TypeError):
        return 0
