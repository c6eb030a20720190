"""The one source of truth for detector parameters, and the presets kept on disk.

Every writer (REST, the web page, viser, the vehicle's lighting call, a preset load)
goes through :class:`ParamsStore`, which validates with ``DetectorParams`` (and the
service's check of the accumulator against the frame size), bumps a version and tells
every subscriber. The worker picks the new version up between frames.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from cabletrack.app.names import SAFE_NAME, validate_preset_name
from cabletrack.detector import DetectorParams
from cabletrack.detector.params import FIELD_NAMES, PRESETS, from_json_numbers

log = logging.getLogger("cabletrack.params")

ChangeSource = Literal["startup", "rest", "ui", "viser", "lighting", "preset"]


class ParamsError(ValueError):
    """Invalid parameters, with one ``(field, problem)`` pair per bad field."""

    def __init__(self, errors: list[tuple[str, str]]):
        self.errors = errors
        super().__init__("; ".join(f"{name}: {problem}" for name, problem in errors))


def field_errors(exc: ValueError) -> list[tuple[str, str]]:
    """``DetectorParams``' message lists ``  field: problem`` one per line; split it up."""
    errors = []
    for line in str(exc).splitlines()[1:]:
        name, _, problem = line.strip().partition(": ")
        if problem:
            errors.append((name, problem))
    return errors or [("params", str(exc))]


def build_params(base: DetectorParams, changes: dict[str, Any]) -> DetectorParams:
    """``base`` with ``changes``, validated; raises :class:`ParamsError` listing every bad field."""
    coerced = from_json_numbers({name: value for name, value in changes.items() if name in FIELD_NAMES})
    errors = [(name, f"unknown parameter; known: {', '.join(FIELD_NAMES)}")
              for name in changes if name not in FIELD_NAMES]
    try:
        params = base.replace(**coerced)
    except ValueError as exc:
        errors += field_errors(exc)
    except TypeError as exc:  # an unhashable value such as a list for a choice field
        errors.append(("params", str(exc)))
    if errors:
        raise ParamsError(errors)
    return params


@dataclass(frozen=True)
class ParamsState:
    """One version of the params and how it came about."""

    version: int
    params: DetectorParams
    source: str
    changed: dict[str, Any]
    changed_at: float  # unix s
    preset: str | None = None               # the preset last loaded (or started with)
    preset_params: DetectorParams | None = None  # ... and its params, to tell edits from it

    @property
    def preset_modified(self) -> bool:
        """The live params differ from the last loaded preset's."""
        return self.preset_params is not None and self.params != self.preset_params

    def to_dict(self) -> dict[str, Any]:
        return {"version": self.version, "params": self.params.to_dict(), "source": self.source,
                "changed": self.changed, "changed_at": self.changed_at, "preset": self.preset,
                "preset_modified": self.preset_modified}


class ParamsStore:
    """Versioned, thread-safe params. Reading the current state takes no lock."""

    def __init__(self, initial: DetectorParams, source: str = "startup",
                 check: Callable[[DetectorParams, DetectorParams], list[tuple[str, str]]] | None = None,
                 preset: str | None = None):
        """``check(current, proposed)``, when given, returns ``(field, problem)`` pairs that refuse a
        change for reasons ``DetectorParams`` cannot see (the accumulator for the frame size).
        ``preset`` names the preset ``initial`` was loaded from, if any."""
        self._lock = threading.Lock()
        self._check = check
        self._state = ParamsState(1, initial, source, initial.to_dict(), time.time(), preset,
                                  initial if preset is not None else None)
        self._subscribers: list[Callable[[ParamsState], None]] = []

    @property
    def state(self) -> ParamsState:
        return self._state

    def update(self, changes: dict[str, Any], source: str) -> ParamsState:
        """Apply a partial update; the store is unchanged when any field is bad or the check refuses."""
        with self._lock:
            params = build_params(self._state.params, changes)
            return self._commit(params, source, self._state.preset, self._state.preset_params)

    def replace(self, params: DetectorParams, source: str, preset: str | None = None) -> ParamsState:
        """Make ``params`` live (``preset``: the name of the preset they are); raises
        :class:`ParamsError` (and keeps the state) when the check refuses them."""
        with self._lock:
            if preset is None:
                preset, preset_params = self._state.preset, self._state.preset_params
            else:
                preset_params = params
            return self._commit(params, source, preset, preset_params)

    def subscribe(self, callback: Callable[[ParamsState], None]) -> Callable[[], None]:
        """Call ``callback(state)`` after every change (in the writer's thread: keep it quick).
        Returns the function that unsubscribes."""
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def _commit(self, params: DetectorParams, source: str, preset: str | None,
                preset_params: DetectorParams | None) -> ParamsState:
        errors = self._check(self._state.params, params) if self._check is not None else []
        if errors:
            raise ParamsError(errors)
        old = self._state.params.to_dict()
        changed = {k: v for k, v in params.to_dict().items() if old[k] != v}
        state = ParamsState(self._state.version + 1, params, source, changed, time.time(), preset,
                            preset_params)
        self._state = state
        log.info("params v%d from %s: %s", state.version, source,
                 ", ".join(f"{k}={v!r}" for k, v in changed.items()) or "no change")
        for callback in list(self._subscribers):
            try:
                callback(state)
            except Exception:  # a broken subscriber must not undo or block the change
                log.exception("params subscriber %r failed", callback)
        return state


class PresetStore:
    """Named params as JSON files in one folder; ``paper`` and ``default`` are built in."""

    def __init__(self, directory: Path):
        self.directory = directory

    def names(self) -> list[str]:
        saved = sorted(p.stem for p in self.directory.glob("*.json") if SAFE_NAME.match(p.stem))
        return list(PRESETS) + [n for n in saved if n not in PRESETS]

    def is_builtin(self, name: str) -> bool:
        return name in PRESETS

    def load(self, name: str) -> DetectorParams:
        """Raises ``KeyError`` for an unknown preset and ``ParamsError`` for a bad file."""
        validate_preset_name(name)
        if name in PRESETS:
            return DetectorParams.preset(name)
        path = self._path(name)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise KeyError(name) from None
        except (OSError, ValueError) as exc:
            raise ParamsError([("preset", f"{path.name} is unreadable: {exc}")]) from None
        if not isinstance(data, dict):
            raise ParamsError([("preset", f"{path.name} does not hold a JSON object")])
        return build_params(DetectorParams.default(), {k: v for k, v in data.items() if k in FIELD_NAMES})

    def save(self, name: str, params: DetectorParams) -> None:
        validate_preset_name(name)
        if name in PRESETS:
            raise PermissionError(f"{name!r} is a built-in preset; save under another name")
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self._path(name)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(params.to_dict(), indent=2) + "\n")
        os.replace(tmp, path)  # a reader never sees half a file

    def delete(self, name: str) -> None:
        validate_preset_name(name)
        if name in PRESETS:
            raise PermissionError(f"{name!r} is a built-in preset and cannot be deleted")
        try:
            self._path(name).unlink()
        except FileNotFoundError:
            raise KeyError(name) from None

    def _path(self, name: str) -> Path:
        return self.directory / f"{name}.json"
