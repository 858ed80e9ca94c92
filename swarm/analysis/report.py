"""``swarm sweep --report DIR``: one self-contained HTML page a researcher can publish.

The page holds the question, the grid, the figures (the critical delay against the varied
parameter, predicted beside measured; a verdict map; example trajectories at the edge of
stability), the table of points with their seeds' statistics, and the exact command, version
and seeds that reproduce it. Figures are PNGs embedded as data URIs, so the one file is the
whole report.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from swarm.analysis.judge import VERDICTS
from swarm.trace.reader import RunData

DPI = 110
COLOURS = {
    "ok": "#4c9a2a",
    "oscillates": "#e0a100",
    "diverges": "#d95f02",
    "split": "#b2182b",
    "collides": "#67001f",
    "unjudged": "#9e9e9e",
}
_TRAJECTORY_SAMPLES = 400


def _png(fig: Figure) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def _series_label(result: dict[str, Any], s: dict[str, Any]) -> str:
    parts = [f"{k.rsplit('.', 1)[-1]}={v}" for k, v in s["vary"].items()]
    if result["axes"]["robots"]:
        parts.append(f"N={s['robots']}")
    if result["loss_channel"] is not None:
        parts.append(f"loss {s['loss'] * 100:g}%")
    if result["jitter_channel"] is not None:
        parts.append(f"jitter {s['jitter_s'] * 1000:g} ms")
    return ", ".join(parts) or result["scenario"]


def critical_delay_figure(result: dict[str, Any]) -> Figure:
    """Per series: the predicted continuous and lockstep critical delays, and the measured
    bracket (the largest passing delay to the first failing one)."""
    fig = Figure(figsize=(7.5, 3.8))
    ax = fig.add_subplot()
    rows = result["series"]
    x = np.arange(len(rows))
    dt = result["dt"]
    for i, s in enumerate(rows):
        pred, meas = s["predicted"], s["measured"]
        if pred["seconds"] is not None:
            ax.plot(
                i - 0.12,
                pred["seconds"],
                "o",
                color="#1f77b4",
                label="predicted (continuous)" if i == 0 else None,
            )
            ax.plot(
                i - 0.12,
                pred["first_unstable_tick"] * dt,
                "s",
                mfc="none",
                color="#1f77b4",
                label="predicted first unstable tick" if i == 0 else None,
            )
        low = meas["largest_passing_below"]
        high = meas["seconds"] if meas["seconds"] is not None else meas.get("first_failure_s")
        if low is not None and high is not None:
            ax.vlines(
                i + 0.12,
                low,
                high,
                color="#b2182b",
                lw=3,
                label="measured: last pass to first failure" if i == 0 else "_nolegend_",
            )
        elif high is not None:
            ax.plot(i + 0.12, high, "v", color="#b2182b", label=None)
    ax.set_xticks(x, [_series_label(result, s) for s in rows], rotation=20, ha="right")
    ax.set_ylabel(f"critical {result['delay_channel']} delay (s)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig


def verdict_map_figure(result: dict[str, Any]) -> Figure:
    """Rows: the series; columns: the swept delays; each cell the verdict most seeds got,
    with its share."""
    delays = sorted({p["delay_s"] for p in result["points"]})
    rows = result["series"]
    fig = Figure(figsize=(max(4.0, 0.9 * len(delays) + 2.5), 0.55 * len(rows) + 1.5))
    ax = fig.add_subplot()
    by_index = {p["index"]: p for p in result["points"]}
    for r, s in enumerate(rows):
        for c, delay in enumerate(delays):
            runs = [by_index[i] for i in s["points"] if by_index[i]["delay_s"] == delay]
            if not runs:
                continue
            counts = {v: sum(p["verdict"] == v for p in runs) for v in VERDICTS}
            top = max(counts, key=lambda v: counts[v])
            ax.add_patch(_cell(c, r, COLOURS[top]))
            text = top if counts[top] == len(runs) else f"{top}\n{counts[top]}/{len(runs)}"
            ax.text(c + 0.5, r + 0.5, text, ha="center", va="center", fontsize=7, color="white")
    ax.set_xlim(0, len(delays))
    ax.set_ylim(len(rows), 0)
    ax.set_xticks(np.arange(len(delays)) + 0.5, [f"{d:g}" for d in delays])
    ax.set_yticks(np.arange(len(rows)) + 0.5, [_series_label(result, s) for s in rows])
    ax.set_xlabel(f"{result['delay_channel']} delay (s)")
    return fig


def _cell(x: float, y: float, colour: str) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), 1, 1, facecolor=colour, edgecolor="white")


def edge_points(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The last passing and the first failing point of the first bracketed series."""
    by_index = {p["index"]: p for p in result["points"]}
    for s in result["series"]:
        meas = s["measured"]
        if meas["seconds"] is None:
            continue
        runs = [by_index[i] for i in s["points"]]
        passing = [p for p in runs if p["delay_s"] == meas["largest_passing_below"]]
        failing = [p for p in runs if p["delay_s"] == meas["seconds"]]
        return passing[:1] + [p for p in failing if p["verdict"] != "ok"][:1]
    return []


def trajectory_figure(point: dict[str, Any], run: RunData) -> Figure:
    """The robots' paths over the judged window, and their pair distances in time."""
    start = run.t[-1] - point["window_s"]
    ticks = np.flatnonzero(run.t > start)
    ticks = ticks[np.linspace(0, ticks.size - 1, min(_TRAJECTORY_SAMPLES, ticks.size)).astype(int)]
    fig = Figure(figsize=(8.0, 3.4))
    paths, distances = fig.subplots(1, 2)
    p = run.p[ticks]
    centre = p.mean(axis=1, keepdims=True)
    for robot in range(run.n_robots):
        rel = p[:, robot] - centre[:, 0]
        (line,) = paths.plot(rel[:, 0], rel[:, 1], lw=0.8)
        paths.plot(rel[-1, 0], rel[-1, 1], "o", ms=4, color=line.get_color())
    half = float(np.abs(p - centre).max()) * 1.15 + 1.0  # square: a pair on a line is drawn
    paths.set_xlim(-half, half)
    paths.set_ylim(-half, half)
    paths.set_aspect("equal")
    paths.set_title("paths about the centroid, final window", fontsize=9)
    i, j = np.triu_indices(run.n_robots, k=1)
    d = np.hypot(*(p[:, i] - p[:, j]).transpose(2, 0, 1))
    distances.plot(run.t[ticks], d, lw=0.7)
    distances.ticklabel_format(useOffset=False)
    distances.set_title("pair distances (m)", fontsize=9)
    distances.set_xlabel("t (s)")
    fig.suptitle(
        f"{point['delay_s']:g} s ({point['delay_ticks']} ticks): {point['verdict']}", fontsize=10
    )
    return fig


def _table(result: dict[str, Any]) -> str:
    head = [
        "delay s",
        "group",
        "loss",
        "jitter s",
        "seeds",
        "verdicts",
        "oscillation m (mean [95 %])",
        "min robot distance m",
        "time to target s",
    ]
    rows = []
    for a in result["aggregates"]:

        def cell(name: str, a: dict[str, Any] = a) -> str:
            m = a["metrics"][name]
            if m["mean"] is None:
                return "-"
            interval = "" if m["low"] is None else f" [{m['low']:.3g}, {m['high']:.3g}]"
            return f"{m['mean']:.3g}{interval}"

        group = ", ".join(f"{k}={v}" for k, v in a["vary"].items()) or "-"
        shares = ", ".join(f"{v} {s['share']:.0%}" for v, s in a["verdicts"].items())
        rows.append(
            [
                f"{a['delay_s']:g}",
                f"{group} (N={a['robots']})",
                f"{a['loss']:.0%}",
                f"{a['jitter_s']:g}",
                str(len(a["seeds"])),
                shares,
                cell("oscillation_m"),
                cell("min_robot_distance"),
                cell("time_to_target_s"),
            ]
        )
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows
    )
    header = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    return f"<table><thead><tr>{header}</tr></thead><tbody>{body}</tbody></table>"


def _answers(result: dict[str, Any]) -> str:
    items = []
    for s in result["series"]:
        pred, meas = s["predicted"], s["measured"]
        p = f"none ({pred['note']})"
        if pred["seconds"] is not None:
            tick = pred["first_unstable_tick"]
            p = f"{pred['seconds']:.4f} s (lockstep: first unstable at {tick} ticks)"
        m = f"none ({meas['note']})"
        if meas["seconds"] is not None:
            verdicts, below = ", ".join(meas["verdicts"]), meas["largest_passing_below"]
            m = f"{meas['seconds']:g} s ({verdicts}), passing at {below:g} s"
        label = html.escape(_series_label(result, s))
        items.append(
            f"<li><b>{label}</b>: predicted {html.escape(p)}; measured {html.escape(m)}</li>"
        )
    return "<ul>" + "".join(items) + "</ul>"


STYLE = """body{font-family:sans-serif;max-width:980px;margin:2em auto;color:#222}
table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:3px 6px}
th{background:#f0f0f0}code,pre{background:#f6f6f6;padding:2px 4px}img{max-width:100%}"""


def write_report(
    result: dict[str, Any], directory: Path, runs: Callable[[dict[str, Any]], RunData | None]
) -> Path:
    """Write ``directory/index.html``; ``runs(point)``: the run of a point (its trace read
    back, or the reference run again in lockstep), None if it cannot be had."""
    directory.mkdir(parents=True, exist_ok=True)
    channel = result["delay_channel"] or "state"
    question = (
        f"Which delay on the <code>{html.escape(channel)}</code> channel breaks the"
        f" formation of <code>{html.escape(result['scenario'])}</code>, and does the"
        " linearised theory predict it?"
    )
    figures = []
    if result["series"]:
        figures.append(("Critical delay, predicted beside measured", critical_delay_figure(result)))
        figures.append(("Verdicts", verdict_map_figure(result)))
    for point in edge_points(result):
        run = runs(point)
        if run is not None:
            label = f"At the edge: {point['delay_s']:g} s, {point['verdict']}"
            figures.append((label, trajectory_figure(point, run)))
    images = "".join(
        f"<h3>{html.escape(t)}</h3><img src='{_png(fig)}' alt='{html.escape(t)}'>"
        for t, fig in figures
    )
    axes = html.escape(str(result["axes"]))
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>swarm sweep: {html.escape(result["scenario"])}</title><style>{STYLE}</style></head><body>
<h1>Latency study: {html.escape(result["scenario"])}</h1>
<h2>The question</h2><p>{question}</p>
<h2>The answer</h2>{_answers(result)}
<h2>The grid</h2><p>{result["mode"]}, {result["duration_s"]:g} s per run, dt {result["dt"]:g} s,
final window {result["window_s"]:g} s, {len(result["points"])} runs; axes: <code>{axes}</code>;
seeds {html.escape(str(result["seeds"]))}.</p>
<h2>Figures</h2>{images}
<h2>The points</h2>{_table(result)}
<h2>Reproduce</h2><pre>{html.escape(result["command"])}</pre>
<p>swarm {html.escape(result["version"])}. Verdicts and the theory: docs/latency.md.</p>
</body></html>
"""
    path = directory / "index.html"
    path.write_text(page)
    return path
