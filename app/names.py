"""Names the service accepts from its users: file-safe names and ``HOST:PORT`` targets.

A leaf module (it imports nothing from the service), so the settings can check their
values with the very rules the parts that use them apply.
"""

from __future__ import annotations

import re

# Names that become file names (presets, recordings): nothing path-like gets through.
SAFE_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def validate_preset_name(name: str) -> str:
    """``name`` itself when it matches :data:`SAFE_NAME`; ``ValueError`` otherwise."""
    if not SAFE_NAME.match(name):
        raise ValueError(f"bad name {name!r}: use 1-64 letters, digits, '_' or '-'")
    return name


def parse_target(target: str) -> tuple[str, int]:
    """``"host:port"`` (IPv6 as ``"[::1]:port"``) as ``(host, port)``; ``ValueError`` otherwise."""
    host, sep, port = target.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"expected HOST:PORT with a port in 1..65535, got {target!r}")
    return host, int(port)
