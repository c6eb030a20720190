"""The words the Python views share for why a frame is reliable or not: each test of
``Detection.reliability_checks`` against its limit, and ``unreliable_reason``.

The web page says the same in ``web/app.js`` (``checkText``).
"""

from __future__ import annotations

from typing import Any

from cabletrack.detector import Detection


def check_text(check: dict[str, Any]) -> str:
    """One test as ``"✓ votes 480 ≥ 12"`` or ``"✗ peak_margin 0.03 < 0.30"``."""
    mark = "✓" if check["passed"] else "✗"
    if check["name"] == "angle_deg":
        where = "inside" if check["passed"] else "outside"
        return f"{mark} angle {check['value']:+.1f}° {where} ±{check['limit']:.0f}°"
    digits = 0 if check["name"] == "votes" else 2
    relation = "≥" if check["passed"] else "<"
    return f"{mark} {check['name']} {check['value']:.{digits}f} {relation} {check['limit']:.{digits}f}"


def reliability_markdown(d: Detection) -> str:
    """The verdict, the reason when unreliable, and every test: a short Markdown text."""
    verdict = "**RELIABLE**" if d.reliable else ("**UNRELIABLE**" if d.found else "**NO LINE**")
    lines = [verdict]
    if d.unreliable_reason:
        lines.append(d.unreliable_reason)
    if d.reliability_checks:
        lines.append(" · ".join(check_text(c) for c in d.reliability_checks))
    return "\n\n".join(lines)
