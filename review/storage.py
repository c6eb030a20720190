"""Where review inputs and outputs live: local paths, or any fsspec URL (``s3://``, ``gs://``,
``file://``, ...) that the machine running a task can read and write.

OpenCV and Rerun work on local files, so a remote video is copied to a temporary file for its
task, and a remote output is written locally and then uploaded. fsspec (and the filesystem's
own package, such as s3fs) comes with the ``cluster`` extra.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def is_url(location: str) -> bool:
    """Whether ``location`` is an fsspec URL rather than a local path."""
    return "://" in location


def _fs(location: str):
    try:
        import fsspec
    except ImportError:
        raise RuntimeError(f"{location} is a URL: reading and writing URLs needs fsspec "
                           "(pip install 'cabletrack[cluster]')") from None
    return fsspec.core.url_to_fs(location)


def join(folder: str, name: str) -> str:
    """``name`` inside ``folder`` (a path or a URL)."""
    return folder.rstrip("/") + "/" + name if is_url(folder) else str(Path(folder) / name)


def exists(location: str) -> bool:
    if not is_url(location):
        return Path(location).exists()
    fs, path = _fs(location)
    return fs.exists(path)


def read_bytes(location: str) -> bytes:
    if not is_url(location):
        return Path(location).read_bytes()
    fs, path = _fs(location)
    return fs.cat_file(path)


def make_folder(location: str) -> None:
    if not is_url(location):
        Path(location).mkdir(parents=True, exist_ok=True)
        return
    fs, path = _fs(location)
    fs.makedirs(path, exist_ok=True)


def remove(location: str) -> None:
    if not is_url(location):
        Path(location).unlink(missing_ok=True)
        return
    fs, path = _fs(location)
    if fs.exists(path):
        fs.rm(path)


@contextmanager
def local_input(location: str) -> Iterator[str]:
    """A local path holding ``location``'s bytes while the block runs."""
    if not is_url(location):
        yield location
        return
    fs, path = _fs(location)
    with tempfile.TemporaryDirectory(prefix="cabletrack-review-") as folder:
        local = os.path.join(folder, os.path.basename(path) or "input")
        fs.get(path, local)
        yield local


@contextmanager
def local_output(location: str) -> Iterator[str]:
    """A local path to write while the block runs; on success it becomes ``location``, atomically
    for a local path (written beside it and renamed), uploaded for a URL. Nothing lands on failure."""
    if not is_url(location):
        target = Path(location)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.partial")
        try:
            yield str(tmp)
            os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)
        return
    fs, path = _fs(location)
    with tempfile.TemporaryDirectory(prefix="cabletrack-review-") as folder:
        local = os.path.join(folder, os.path.basename(path))
        yield local
        fs.put(local, path)


def write_bytes(location: str, data: bytes) -> None:
    with local_output(location) as local:
        Path(local).write_bytes(data)
