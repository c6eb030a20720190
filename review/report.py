"""``report.html``: one self-contained page over a review batch.

A table of every video (frames, duration, tracked fraction, losses, links to its ``.rrd`` and
``.parquet``, or its error), then per video three plots along the dive: the tracked steering
offset, the tracked line's angle and the tracker's state, with the losses shaded. Plots are
inline SVG drawn from the Parquet tables, so the page needs no script, no network and no
server: it opens from disk, from the live app, or attached to a survey report.
"""

from __future__ import annotations

import html
import io
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from . import storage

PLOT_WIDTH, PLOT_HEIGHT, STATE_HEIGHT = 960, 150, 26
MARGIN_LEFT, MARGIN_RIGHT, MARGIN_Y = 48, 10, 14
MAX_POINTS = 2000   # points per plotted line; longer series are thinned to min/max pairs
STATE_COLORS = {"tracking": "#2a9d4b", "coasting": "#e9a820", "searching": "#8a8f98", "lost": "#d23c3c"}
LOSS_FILL = "rgba(210, 60, 60, 0.16)"


def _x(t: np.ndarray | float, duration_s: float) -> np.ndarray | float:
    return MARGIN_LEFT + (PLOT_WIDTH - MARGIN_LEFT - MARGIN_RIGHT) * (np.asarray(t) / max(duration_s, 1e-9))


def _thinned(times: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most ``MAX_POINTS`` points: each bin of a long series keeps its lowest and highest
    value (in time order), so spikes stay visible; gaps (NaN) stay gaps."""
    if len(times) <= MAX_POINTS:
        return times, values
    bins = np.array_split(np.arange(len(times)), MAX_POINTS // 2)
    keep: list[int] = []
    for b in bins:
        v = values[b]
        if np.all(np.isnan(v)):
            keep.append(int(b[0]))
            continue
        lo, hi = int(b[np.nanargmin(v)]), int(b[np.nanargmax(v)])
        keep.extend(sorted({lo, hi}))
    idx = np.array(keep)
    return times[idx], values[idx]


def _series_svg(kind: str, label: str, times: np.ndarray, values: np.ndarray, y_range: tuple[float, float],
                duration_s: float, losses: Sequence[dict[str, Any]]) -> str:
    """One line plot of ``values`` (NaN: no value) over ``times``, with the losses shaded."""
    lo, hi = y_range
    t, v = _thinned(times, values)
    y = MARGIN_Y + (PLOT_HEIGHT - 2 * MARGIN_Y) * (hi - np.clip(v, lo, hi)) / (hi - lo)
    x = _x(t, duration_s)
    lines, current = [], []
    for xi, yi in zip(x, y):
        if math.isnan(yi):
            if len(current) > 1:
                lines.append(current)
            current = []
        else:
            current.append(f"{xi:.1f},{yi:.1f}")
    if len(current) > 1:
        lines.append(current)
    zero = MARGIN_Y + (PLOT_HEIGHT - 2 * MARGIN_Y) * hi / (hi - lo)
    parts = [f'<svg class="plot" data-kind="{kind}" data-points="{int(np.sum(~np.isnan(values)))}" '
             f'viewBox="0 0 {PLOT_WIDTH} {PLOT_HEIGHT}" width="{PLOT_WIDTH}" height="{PLOT_HEIGHT}" role="img" '
             f'aria-label="{html.escape(label)}">',
             _loss_bands(losses, duration_s, PLOT_HEIGHT),
             f'<line x1="{MARGIN_LEFT}" x2="{PLOT_WIDTH - MARGIN_RIGHT}" y1="{zero:.1f}" y2="{zero:.1f}" class="axis"/>',
             f'<text x="4" y="{MARGIN_Y + 4}" class="tick">{hi:+g}</text>',
             f'<text x="4" y="{PLOT_HEIGHT - MARGIN_Y + 4}" class="tick">{lo:+g}</text>',
             f'<text x="{MARGIN_LEFT + 4}" y="11" class="label">{html.escape(label)}</text>']
    parts.extend(f'<polyline class="series" points="{" ".join(line)}"/>' for line in lines)
    parts.append("</svg>")
    return "".join(parts)


def _loss_bands(losses: Sequence[dict[str, Any]], duration_s: float, height: float) -> str:
    out = []
    for loss in losses:
        x0, x1 = _x(loss["start_s"], duration_s), _x(loss["end_s"], duration_s)
        out.append(f'<rect class="loss" x="{x0:.1f}" y="0" width="{max(x1 - x0, 1.0):.1f}" height="{height}" '
                   f'fill="{LOSS_FILL}"><title>lost {loss["start_s"]:.1f}-{loss["end_s"]:.1f} s '
                   f'({loss["duration_s"]:.1f} s)</title></rect>')
    return "".join(out)


def _state_svg(times: np.ndarray, states: np.ndarray, fps: float, duration_s: float) -> str:
    """The tracker's state along the video as coloured runs."""
    parts = [f'<svg class="plot" data-kind="state" data-points="{len(states)}" viewBox="0 0 {PLOT_WIDTH} {STATE_HEIGHT}" '
             f'width="{PLOT_WIDTH}" height="{STATE_HEIGHT}" role="img" aria-label="tracker state">']
    if len(states):
        change = np.flatnonzero(states[1:] != states[:-1]) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [len(states)]])
        for a, b in zip(starts, ends):
            x0 = _x(times[a], duration_s)
            x1 = _x(times[b - 1] + 1.0 / fps, duration_s)
            state = str(states[a])
            parts.append(f'<rect class="state" data-state="{state}" x="{x0:.1f}" y="2" width="{max(x1 - x0, 0.5):.1f}" '
                         f'height="{STATE_HEIGHT - 4}" fill="{STATE_COLORS.get(state, "#444")}">'
                         f'<title>{state} {times[a]:.1f}-{times[b - 1]:.1f} s</title></rect>')
    parts.append("</svg>")
    return "".join(parts)


def _column(table, name: str) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in table.column(name).to_pylist()], np.float64)


def _video_section(out: str, summary: dict[str, Any]) -> str:
    name = summary["name"]
    table = pq.read_table(io.BytesIO(storage.read_bytes(storage.join(out, summary["parquet"]))))
    times = _column(table, "time_s")
    states = np.array(table.column("state").to_pylist(), dtype=object)
    duration, losses = summary["duration_s"], summary["losses"]
    links = [f'<a href="{html.escape(summary["parquet"])}">{html.escape(summary["parquet"])}</a>']
    if summary.get("rrd"):
        links.insert(0, f'<a href="{html.escape(summary["rrd"])}">{html.escape(summary["rrd"])}</a> (open with '
                        f'<code>rerun {html.escape(summary["rrd"])}</code>)')
    loss_items = "".join(f"<li>{loss['start_s']:.1f}-{loss['end_s']:.1f} s ({loss['duration_s']:.1f} s)"
                         f"{'' if loss['reacquired'] else ', not reacquired'}</li>" for loss in losses)
    return (f'<section class="video" id="{html.escape(name)}"><h2>{html.escape(name)}</h2>'
            f'<p class="meta">{html.escape(summary["video"])} · {summary["frames"]} frames · {duration:.1f} s · '
            f'tracked {_fraction(summary["tracked_fraction"])} · {" · ".join(links)}</p>'
            + "".join(f'<p class="warning">{html.escape(w)}</p>' for w in summary.get("warnings", []))
            + _series_svg("steering", "tracked steering offset (-1 left edge, +1 right edge)", times,
                          _column(table, "tracked_steering_offset"), (-1.0, 1.0), duration, losses)
            + _series_svg("angle", "tracked line angle from vertical, degrees", times,
                          _column(table, "tracked_angle_deg"), (-90.0, 90.0), duration, losses)
            + _state_svg(times, states, summary["fps"], duration)
            + f'<p class="axis-note">0 s to {duration:.1f} s</p>'
            + (f"<details><summary>{len(losses)} losses</summary><ul>{loss_items}</ul></details>" if losses else "")
            + "</section>")


def _fraction(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _table_row(job) -> str:
    name = html.escape(job.name)
    if job.error is not None:
        return (f'<tr class="failed"><td>{name}</td><td colspan="5">failed: {html.escape(job.error)}</td></tr>')
    s = job.summary
    lost_s = sum(loss["duration_s"] for loss in s["losses"])
    rrd = f'<a href="{html.escape(s["rrd"])}">.rrd</a>' if s.get("rrd") else "–"
    return (f'<tr><td><a href="#{name}">{name}</a></td><td>{s["frames"]}</td><td>{s["duration_s"]:.1f}</td>'
            f'<td>{_fraction(s["tracked_fraction"])}</td><td>{len(s["losses"])} ({lost_s:.1f} s)</td><td>{rrd}</td></tr>')


STYLE = """
body { font: 14px system-ui, sans-serif; margin: 24px; color: #1d232b; }
table { border-collapse: collapse; margin-bottom: 24px; }
td, th { border: 1px solid #d5d9de; padding: 4px 10px; text-align: right; }
td:first-child, th:first-child { text-align: left; }
tr.failed td { color: #b02a2a; text-align: left; }
svg.plot { display: block; background: #fafbfc; border: 1px solid #e3e6ea; margin: 4px 0; }
polyline.series { fill: none; stroke: #1f6fd1; stroke-width: 1.2; }
line.axis { stroke: #b8bec6; stroke-dasharray: 3 3; }
text.tick, text.label { font-size: 11px; fill: #58616c; }
.meta, .axis-note { color: #58616c; } .warning { color: #9a5b00; }
.legend span { display: inline-block; padding: 0 8px; margin-right: 6px; color: white; border-radius: 3px; }
"""


def render_report(out: str, jobs: Sequence) -> str:
    """The page's HTML for the batch's jobs (``run.VideoJob``: each has a summary or an error)."""
    legend = "".join(f'<span style="background:{c}">{s}</span>' for s, c in STATE_COLORS.items())
    sections = "".join(_video_section(out, j.summary) for j in jobs if j.error is None and j.summary is not None)
    rows = "".join(_table_row(j) for j in jobs if j.error is not None or j.summary is not None)
    failed = sum(1 for j in jobs if j.error is not None)
    return ("<!doctype html><html lang='en'><head><meta charset='utf-8'><title>cabletrack review</title>"
            f"<style>{STYLE}</style></head><body><h1>cabletrack review</h1>"
            f"<p>{len(jobs)} videos, {failed} failed · made {time.strftime('%Y-%m-%d %H:%M:%S %Z')}</p>"
            "<table id='videos'><thead><tr><th>video</th><th>frames</th><th>duration, s</th><th>tracked</th>"
            f"<th>losses</th><th>recording</th></tr></thead><tbody>{rows}</tbody></table>"
            f"<p class='legend'>state: {legend} · shaded: losses (untracked for more than 0.5 s)</p>"
            f"{sections}</body></html>")


def write_report(out: str, jobs: Sequence) -> str:
    """Write ``report.html`` into ``out`` (a path or URL); returns where it went."""
    target = storage.join(out, "report.html")
    storage.write_bytes(target, render_report(out, jobs).encode())
    return target
