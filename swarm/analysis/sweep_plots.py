"""The figure of a sweep: the metrics against the swept delay (or loss), theory marked.

Built on a bare :class:`matplotlib.figure.Figure` (Agg), as swarm/plots.py does.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from swarm.analysis.plots import DEFAULT_STYLE, FORMATS, PlotStyle, save

DPI = 130
PANELS = (
    ("oscillation_m", "oscillation (m): std of linked pair distances, final window"),
    ("min_robot_distance", "min robot-robot distance (m)"),
    ("formation_rmse", "formation RMSE (m)"),
    ("time_to_target_s", "time to target (s)"),
)
FAIL_MARKERS = {"oscillates": "s", "split": "D", "collides": "X"}
# Below this spread relative to its top, a metric's axis starts at 0: a 0.03966-0.03971 m
# RMSE is one value, and a zoomed axis would draw its float noise as a trend.
FLAT = 0.2


def _honest_span(ax: Axes) -> None:
    hi = ax.get_ylim()[1]
    data = [y for line in ax.get_lines() for y in np.atleast_1d(line.get_ydata())]
    values = np.array([y for y in data if np.isfinite(y)], dtype=float)
    if len(values) and values.min() >= 0 and values.max() > 0:
        top = float(values.max())
        if top - float(values.min()) < FLAT * top:
            ax.set_ylim(0.0, max(hi, top * 1.25))


def _panels(points: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """The panels with something to show: no empty time-to-target panel when no run
    reached the target."""
    return [
        (metric, title)
        for metric, title in PANELS
        if metric in ("oscillation_m", "min_robot_distance")
        or any(p[metric] is not None for p in points)
    ]


def _x(result: dict[str, Any]) -> tuple[str, str]:
    """The x-axis: the delay if more than one is swept, else the loss."""
    delays = {p["delay_s"] for p in result["points"]}
    if len(delays) > 1 or result["loss_channel"] is None:
        unit = "ticks" if result["mode"] == "lockstep" else "s"
        return ("delay_ticks" if unit == "ticks" else "delay_s",
                f"{result['delay_channel']} delay ({unit})")  # fmt: skip
    return "loss", f"Bernoulli loss on {result['loss_channel']} (%)"


Mark = tuple[float, dict[str, Any]]  # x, and the line's style and label


def _mark(x: float, color: str, ls: str, lw: float, label: str) -> Mark:
    return x, {"color": color, "ls": ls, "lw": lw, "label": label}


def critical_marks(result: dict[str, Any], key: str) -> list[Mark]:
    """The critical delays to mark, on the x axis of ``key``, each with its line style and
    label: predicted (continuous), predicted (lockstep) and measured; none against loss."""
    if key == "loss":
        return []
    to_x = 1.0 / result["dt"] if key == "delay_ticks" else 1.0
    pred, meas = result["predicted_critical_delay"], result["measured_critical_delay"]
    marks = []
    if pred["seconds"] is not None:
        text = f"predicted {pred['seconds']:.4f} s (continuous)"
        marks.append(_mark(pred["seconds"] * to_x, "k", "--", 1.0, text))
        if result["mode"] == "lockstep":
            text = (
                f"predicted {pred['sampled_ticks']:.2f} ticks (lockstep, unstable from "
                f"{pred['first_unstable_tick']})"
            )
            marks.append(_mark(pred["sampled_ticks"] * result["dt"] * to_x, "k", "-.", 1.0, text))
    if meas["seconds"] is not None:
        text = f"measured {meas['seconds']:.4f} s"
        marks.append(_mark(meas["seconds"] * to_x, "#c1121f", ":", 1.5, text))
    return marks


def zoom_window(marks: list[float], span: float) -> tuple[float, float] | None:
    """The x range of an inset that parts the marks, or None when they stand apart on the
    axis already (more than 2 % of its ``span`` between any two)."""
    if len(marks) < 2:
        return None
    ordered = sorted(marks)
    if min(b - a for a, b in itertools.pairwise(ordered)) > 0.02 * span:
        return None
    spread = ordered[-1] - ordered[0]
    half = max(2.0 * spread, 0.01 * span, 1e-9)
    centre = (ordered[0] + ordered[-1]) / 2
    return centre - half, centre + half


def _marks(ax: Axes, marks: list[Mark], zoom: bool) -> None:
    """The marks on one panel: lines when they stand apart; when they crowd, a band over
    them here and, with ``zoom``, an inset in which they stand apart."""
    xs = [x for x, _ in marks]
    if not xs:
        return
    low, high = ax.get_xlim()
    window = zoom_window(xs, high - low)
    if window is None:
        for x, look in marks:
            ax.axvline(x, **look)
        return
    ax.axvspan(min(xs), max(xs), color="0.6", alpha=0.35, lw=0, zorder=0)
    if zoom:
        _inset(ax, marks, window)


def _inset(
    ax: Axes, marks: list[tuple[float, dict[str, Any]]], window: tuple[float, float]
) -> None:
    inset = ax.inset_axes((0.04, 0.42, 0.36, 0.5))
    inset.set_yscale(
        ax.get_yscale(), **({"linthresh": 1e-2} if ax.get_yscale() == "symlog" else {})
    )
    for line in ax.get_lines():
        xs, ys = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
        drawn: dict[str, Any] = {
            "color": line.get_color(),
            "ls": line.get_linestyle(),
            "lw": line.get_linewidth(),
        }
        if line.get_transform() != ax.transData:  # an axhline (the oscillation limit)
            inset.axhline(float(ys[0]), **drawn)
            continue
        if len(xs) > 1 or (len(xs) == 1 and window[0] <= xs[0] <= window[1]):
            marker: dict[str, Any] = {
                "marker": line.get_marker(),
                "ms": 4,
                "mfc": line.get_markerfacecolor(),
            }
            inset.plot(xs, ys, **drawn, **marker)
    for x, look in marks:
        inset.axvline(x, **look)
    inset.set_xlim(*window)
    inset.tick_params(labelsize=6)
    inset.set_title("critical delays, zoomed", fontsize=7)
    inset.grid(alpha=0.3)
    ax.indicate_inset_zoom(inset, edgecolor="0.4")


def write_sweep_plots(
    result: dict[str, Any], where: str | Path, style: PlotStyle = DEFAULT_STYLE
) -> list[Path]:
    """Write the panels against the swept quantity: to ``where`` if it names a .png, .pdf or
    .svg file, else to ``where/sweep.FORMAT``."""
    where = Path(where)
    named = where.suffix.lstrip(".") in FORMATS
    path = where if named else where / f"sweep.{style.format}"
    path.parent.mkdir(parents=True, exist_ok=True)
    key, label = _x(result)
    marks = critical_marks(result, key)
    points = result["points"]
    panels = _panels(points)
    series = sorted({p["loss"] for p in points}) if key != "loss" else [None]
    colors = colormaps["viridis"](np.linspace(0.0, 0.85, max(len(series), 1)))
    rows, cols = (2, 2) if len(panels) == 4 else (1, len(panels))
    fig = Figure(figsize=(10, 7) if rows == 2 else (4.0 * cols, 4.2), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True)).ravel()
    for ax, (metric, title) in zip(axes, panels, strict=True):
        for color, loss in zip(colors, series, strict=True):
            mine = [p for p in points if loss is None or p["loss"] == loss]
            xs = sorted({p[key] for p in mine})
            scale = 100.0 if key == "loss" else 1.0
            means = []
            for x in xs:
                values = [p[metric] for p in mine if p[key] == x and p[metric] is not None]
                means.append(float(np.mean(values)) if values else np.nan)
            name = "" if loss is None or len(series) == 1 else f"loss {loss * 100:g}%"
            ax.plot(np.array(xs) * scale, means, "-", color=color, lw=1, label=name or None)
            for p in mine:
                if p[metric] is None:
                    continue
                fill = "none" if p["verdict"] == "ok" else color
                marker = FAIL_MARKERS.get(p["verdict"], "o")
                ax.plot(p[key] * scale, p[metric], marker, color=color, ms=5, mfc=fill)
        if metric == "oscillation_m" and points:
            ax.axhline(points[0]["oscillation_limit_m"], color="tab:orange", lw=1.0, ls="--",
                       label="oscillation limit")  # fmt: skip
            ax.set_yscale("symlog", linthresh=1e-2)
            ax.set_ylim(bottom=0.0)
        if metric == "min_robot_distance" and points:
            ax.axhline(points[0]["collision_radius"], color="tab:brown", lw=1.2, ls="-",
                       label="collision radius")  # fmt: skip
        if metric in ("formation_rmse", "time_to_target_s"):
            _honest_span(ax)
        _marks(ax, marks, zoom=ax is axes[0])
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[len(axes) - cols :]:
        ax.set_xlabel(label)
    handles, labels = axes[0].get_legend_handles_labels()
    for handle, text in zip(*axes[1].get_legend_handles_labels(), strict=True):
        if text == "collision radius":
            handles.append(handle)
            labels.append(text)
    for x, look in marks:  # each mark once, whether drawn as a line, a band or an inset
        if look["label"] not in labels:
            handles.append(Line2D([x], [0], color=look["color"], ls=look["ls"], lw=look["lw"]))
            labels.append(look["label"])
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(
        f"{result['scenario']} sweep ({result['mode']}, {result['duration_s']:g} s"
        f"{', compensated' if result['compensate'] else ''}); "
        "filled: failed (square oscillates, diamond split, X collides)",
        fontsize=10,
    )
    if not style.title:
        fig.suptitle("")
    return [save(fig, path, style)]
