"""Files that ship with the package, found through ``importlib.resources`` so that an editable
checkout and an installed wheel read them alike. Nothing here ever writes."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def web_dir() -> Path | None:
    """The folder of the web page (``index.html`` and its scripts), or None if it is missing."""
    return _package_dir("cabletrack.web", "index.html")


def bundled_clips_dir() -> Path | None:
    """The folder of the bundled sample clips, or None when this install has none (a wheel)."""
    folder = _package_dir("cabletrack.sample_videos")
    return folder if folder is not None and any(folder.glob("*.mp4")) else None


def _package_dir(package: str, must_hold: str | None = None) -> Path | None:
    try:
        root = resources.files(package)
    except ModuleNotFoundError:
        return None
    # Installed packages are plain folders (wheels are unpacked); a zipped import has no Path.
    folder = Path(str(root))
    if not folder.is_dir() or (must_hold is not None and not (folder / must_hold).is_file()):
        return None
    return folder
