"""The figures of a run, in the manner of the paper's Figs. 5-9.

Figures are built as bare :class:`matplotlib.figure.Figure` objects, never through pyplot, so
PNGs render with the Agg canvas and no global backend or window state is touched.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from matplotlib.ticker import MaxNLocator

from swarm.analysis.metrics import Analysis, TickSeries, tick_series
from swarm.trace.reader import RunData
from swarm.trace.scene import neighbour_pairs

MAX_POINTS = 4000  # per drawn line; more is invisible at this size and slow for N = 100
SNAPSHOTS = 6  # formation drawn at this many instants
DPI = 130
SHRINK_COLOR = "#f4a261"
SPLIT_COLOR = "#c1121f"  # clearly apart from the shrink colour
BROKEN_COLOR = "#6c757d"


def _stride(t: int) -> int:
    return max(1, t // MAX_POINTS)


def _snapshot_ticks(run: RunData, analysis: Analysis) -> list[int]:
    """Evenly spaced instants plus the closest approach to an obstacle, keeping only those
    whose formations do not overlap on the plot (the last instant always stays)."""
    candidates = np.linspace(0, run.n_ticks - 1, SNAPSHOTS).round().astype(int).tolist()
    when = analysis.min_obstacle_distance_time_s
    if when is not None:
        candidates.append(min(run.n_ticks - 1, int(np.searchsorted(run.t, when))))
    centre = run.p.mean(axis=1)
    reach = np.linalg.norm(run.p - centre[:, None], axis=-1).max(axis=1)

    def apart(a: int, b: int) -> bool:
        return float(np.linalg.norm(centre[a] - centre[b])) > 1.1 * (reach[a] + reach[b])

    kept: list[int] = []
    for k in sorted(set(candidates)):
        if all(apart(k, other) for other in kept):
            kept.append(k)
    last = run.n_ticks - 1
    if last not in kept:
        kept = [k for k in kept if apart(k, last)] + [last]
    return sorted(set(kept))


def _extent(run: RunData) -> tuple[float, float, float, float]:
    """Bounding box of everything drawn on the trajectory plot, r^beta circles included."""
    ctrl = run.controller
    points = [run.p.reshape(-1, 2), run.target_p]
    if run.n_obstacles:
        o = run.obstacle_p.reshape(-1, 2)
        o = o[~np.isnan(o).any(axis=1)]
        points += [o - ctrl["r_beta"], o + ctrl["r_beta"]]
    points += [run.target_p[-1:] - ctrl["r_tau"], run.target_p[-1:] + ctrl["r_tau"]]
    allp = np.concatenate(points)
    (x0, y0), (x1, y1) = allp.min(axis=0), allp.max(axis=0)
    return float(x0), float(x1), float(y0), float(y1)


# The words of docs/trace-format.md, "Vocabulary", shared by the legends and the summary.
SHRUNK_LABEL = "shrunk ($r_1^\\alpha \\leq r_k^\\alpha < r_0^\\alpha$)"
SPLIT_LABEL = "split ($r_k^\\alpha < r_1^\\alpha$: links broken by eq. 20)"
DISCONNECTED_LABEL = "disconnected ($\\alpha$-graph in > 1 component)"


def _shade(ax: Axes, analysis: Analysis) -> None:
    for spans, color, label in (
        (analysis.shrink_intervals, SHRINK_COLOR, SHRUNK_LABEL),
        (analysis.split_intervals, SPLIT_COLOR, SPLIT_LABEL),
    ):
        for n, (a, b) in enumerate(spans):
            ax.axvspan(a, b, color=color, alpha=0.3, lw=0, label=label if n == 0 else None)
    # Disconnected is not split: a robot not yet linked (paper-fig5's robot 3 until it
    # joins) disconnects the graph with r_k^alpha untouched, and after a split the groups
    # travel apart until they re-link; so it is a hatch over the other shading.
    for n, (a, b) in enumerate(analysis.disconnected_intervals):
        ax.axvspan(
            a, b, fill=False, hatch="///", edgecolor=BROKEN_COLOR, alpha=0.45, lw=0,
            label=DISCONNECTED_LABEL if n == 0 else None,
        )  # fmt: skip


def robot_colors(n: int) -> np.ndarray:
    if n <= 10:
        return colormaps["tab10"](np.arange(n) % 10)
    return colormaps["viridis"](np.linspace(0, 1, n))


def _obstacles(ax: Axes, run: RunData, ticks: list[int], s: int) -> None:
    """Stationary obstacles once; moving ones where they were at each snapshot (fainter
    the earlier), with their paths."""
    r_beta = run.controller["r_beta"]
    track = run.obstacle_p[::s]
    moving = bool(np.nanmax(np.ptp(track, axis=0)) > 1e-9) if len(track) else False
    if moving:
        for o in range(run.n_obstacles):
            ax.plot(*track[:, o].T, color="firebrick", lw=0.8, alpha=0.6,
                    label="obstacle path" if o == 0 else None)  # fmt: skip
    shown = sorted({0, *ticks}) if moving else [run.n_ticks - 1]
    for o in range(run.n_obstacles):
        drawn: list[np.ndarray] = []
        for n, k in enumerate(shown):
            centre = run.obstacle_p[k, o]
            if np.isnan(centre).any():
                continue
            if drawn and min(float(np.linalg.norm(centre - d)) for d in drawn) < 0.5:
                continue  # it has not moved since: drawn already
            drawn.append(centre)
            fade = 0.35 + 0.65 * (n + 1) / len(shown)
            ax.add_patch(Circle(centre, r_beta, color="firebrick", alpha=0.08 * fade, lw=0))
            ax.add_patch(Circle(centre, r_beta, fill=False, color="firebrick", ls="--", lw=0.8,
                                alpha=fade))  # fmt: skip
            label = "obstacle, its $r^\\beta$ circle" if o == 0 and n == 0 else None
            ax.plot(*centre, "X", color="firebrick", ms=9, alpha=fade, label=label)
    if moving:
        ax.plot([], [], " ", label="(obstacles drawn at each snapshot)")


def _trajectories(run: RunData, analysis: Analysis) -> Figure:
    ctrl = run.controller
    x0, x1, y0, y1 = _extent(run)
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    fig = Figure(figsize=(10, float(np.clip(10 * aspect, 2.4, 10)) + 1.6), layout="constrained")
    ax = fig.subplots()
    s = _stride(run.n_ticks)
    colors = robot_colors(run.n_robots)
    paths = np.transpose(run.p[::s], (1, 0, 2))  # (N, T', 2)
    # An (N, T', 2) array is a sequence of N lines, but the stub asks for a Sequence.
    ax.add_collection(
        LineCollection(paths, colors=colors, linewidths=0.9, alpha=0.8)  # type: ignore[arg-type]
    )
    if run.n_robots <= 10:  # the robot key: which colour is which robot
        for i, color in enumerate(colors):
            ax.plot([], [], "-o", color=color, ms=4, lw=1.5, label=f"robot {i}")
    else:
        ax.plot([], [], "-", color=colors[run.n_robots // 2], lw=1.5,
                label=f"robots 0-{run.n_robots - 1} (colour: index)")  # fmt: skip
    ax.plot(*run.target_p[::s].T, "--", color="green", lw=1.4, label="target path")
    ax.plot(*run.target_p[-1], "*", color="green", ms=14, label="target (end)")
    ax.add_patch(Circle(run.target_p[-1], ctrl["r_tau"], fill=False, ls=":", color="green",
                        lw=1.0, label="target reached within $r^\\tau$"))  # fmt: skip
    snapshots = _snapshot_ticks(run, analysis)
    if run.n_obstacles:
        _obstacles(ax, run, snapshots, s)
    crowded = run.n_robots > 20
    link_width, dot = (0.4, 8) if crowded else (1.1, 22)
    for k in snapshots:
        p = run.p[k]
        pairs = neighbour_pairs(p, float(run.r_alpha[k]))
        if len(pairs):
            ax.add_collection(LineCollection(p[pairs], colors="black", linewidths=link_width))
        # *p.T is exactly (x, y), which mypy cannot tell from an array of unknown length.
        ax.scatter(  # type: ignore[misc]
            *p.T, s=dot, c=colors, edgecolors="black", linewidths=0.4, zorder=3
        )
        ax.annotate(
            f"{run.t[k]:.0f} s",
            p.max(axis=0),
            xytext=(4, 4),
            textcoords="offset points",
            fontsize=8,
        )
    ax.plot([], [], "-o", color="black", ms=4, lw=1.1, label="snapshot: $\\alpha$-links")
    if not crowded:
        ax.plot(*run.p[0].T, "o", mfc="none", mec="gray", ms=9, zorder=4, label="start")
    pad = 0.04 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{analysis.scenario or 'run'}: trajectories")
    ax.grid(alpha=0.3)
    # Below the axes: it hides no start point and leaves the map its whole width.
    fig.legend(loc="outside lower center", ncol=5, fontsize=8, frameon=False)
    return fig


def _time_axes(run: RunData, analysis: Analysis) -> tuple[Figure, Any, int]:
    """A figure for one quantity over sim time: the shrink/split shading, the run's time
    span, its axis labels; and the tick stride that keeps the lines light."""
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    ax = fig.subplots()
    _shade(ax, analysis)
    ax.set_xlim(run.t[0], run.t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.grid(alpha=0.3)
    return fig, ax, _stride(run.n_ticks)


def _size(run: RunData, analysis: Analysis, series: TickSeries) -> Figure:
    ctrl = run.controller
    fig, ax, s = _time_axes(run, analysis)
    ax.plot(run.t[::s], series.mean_link_distance[::s], color="tab:blue", lw=1.2,
            label="mean neighbour distance")  # fmt: skip
    ax.plot(run.t[::s], run.r_k[::s], color="black", lw=1.2, ls="--", label="$r_k^\\alpha$")
    ax.axhline(ctrl["r0_alpha"], color="gray", lw=0.8, ls=":", label="$r_0^\\alpha$, $r_1^\\alpha$")
    ax.axhline(ctrl["r1_alpha"], color="gray", lw=0.8, ls=":")
    settled = analysis.formation_time_s
    if settled is not None:
        ax.axvline(settled, color="tab:green", lw=0.9, ls="--",
                   label=f"links settled ({settled:.0f} s)")  # fmt: skip
    formed = analysis.connected_formation_time_s
    if formed is not None:
        ax.axvline(formed, color="tab:green", lw=1.2, label=f"formation ({formed:.0f} s)")
    low = min(ctrl["r1_alpha"], float(np.nanmin(run.r_k))) * 0.8
    high = ctrl["r0_alpha"] * 1.5
    ax.set_ylim(max(0.0, low), high)
    ax.set_title(f"{analysis.scenario or 'run'}: swarm size")
    links = _link_count(ax, run.t, series.n_links)
    handles, labels = ax.get_legend_handles_labels()
    # below the axes: inside, the right axis's steps would cross it
    entries = ([*handles, links], [*labels, links.get_label()])
    fig.legend(*entries, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    return fig


LINKS_LABEL = (
    "$\\alpha$-links (right axis): each one gained or lost moves the mean, e.g. a diagonal "
    "crossing $r^\\alpha$"
)


def _link_count(ax: Axes, t: np.ndarray, n_links: np.ndarray) -> Any:
    """The number of alpha-links on a right axis: the mean link length jumps whenever a link
    comes or goes (paper-fig5's rhombus: its diagonal, about r_0 sqrt 2, crossing r^alpha),
    which without it reads as an unexplained spike."""
    right = ax.twinx()
    keep = np.r_[True, np.diff(n_links) != 0]  # the steps only: exact, and light at N = 100
    keep[-1] = True
    (line,) = right.step(
        t[keep], n_links[keep], where="post", color="0.55", lw=0.8, label=LINKS_LABEL
    )
    right.set_ylabel("$\\alpha$-links")
    right.set_ylim(0, max(1, int(n_links.max())) * 2.2)  # in the lower half: under the lines
    right.yaxis.set_major_locator(MaxNLocator(integer=True))
    return line


def _distances(run: RunData, analysis: Analysis, series: TickSeries) -> Figure:
    ctrl = run.controller
    fig, ax, s = _time_axes(run, analysis)
    ax.plot(run.t[::s], series.min_robot_distance[::s], color="tab:blue", lw=1.2,
            label="min robot-robot")  # fmt: skip
    if run.n_obstacles:
        ax.plot(run.t[::s], series.min_obstacle_distance[::s], color="firebrick", lw=1.2,
                label="min robot-obstacle")  # fmt: skip
    ax.axhline(ctrl["r1_alpha"], color="gray", lw=0.9, ls="--", label="$r_1^\\alpha$")
    radius = analysis.collision_radius
    ax.axhline(radius, color="black", lw=0.9, ls=":", label=f"collision radius ({radius:g} m)")
    ax.set_yscale("log")  # contacts near the radius and ranges of 100s of m on one axis
    lows = [series.min_robot_distance, series.min_obstacle_distance]
    lowest = min(float(np.nanmin(x)) for x in lows if np.isfinite(x).any())
    ax.set_ylim(max(min(lowest, radius if radius > 0 else lowest) * 0.5, 1e-3), None)
    ax.set_title(
        f"{analysis.scenario or 'run'}: closest approaches ({analysis.collisions} collisions)"
    )
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    return fig


@dataclass(frozen=True)
class PlotStyle:
    """How the figures are written: ``--format`` and ``--no-title``."""

    format: str = "png"  # png, pdf or svg
    title: bool = True


FORMATS = ("png", "pdf", "svg")
DEFAULT_STYLE = PlotStyle()


def figures(run: RunData, analysis: Analysis) -> dict[str, Figure]:
    """The run's figures by name: trajectories, size, distances."""
    series = tick_series(run, float(analysis.collision_radius))
    return {
        "trajectories": _trajectories(run, analysis),
        "size": _size(run, analysis, series),
        "distances": _distances(run, analysis, series),
    }


def legend_labels(fig: Figure) -> list[str]:
    """Every legend entry of a figure (its axes' legends and its own)."""
    legends = [ax.get_legend() for ax in fig.axes] + list(fig.legends)
    return [t.get_text() for legend in legends if legend is not None for t in legend.texts]


def save(fig: Figure, path: Path, style: PlotStyle) -> Path:
    if not style.title:
        for ax in fig.axes:
            ax.set_title("")
    fig.savefig(path, dpi=DPI, bbox_inches="tight", pad_inches=0.08)
    return path


def write_plots(
    run: RunData, analysis: Analysis, directory: str | Path, style: PlotStyle = DEFAULT_STYLE
) -> list[Path]:
    """Write trajectories, size and distances (.png, .pdf or .svg) into ``directory``."""
    if style.format not in FORMATS:
        raise ValueError(f"format {style.format!r}: expected one of {', '.join(FORMATS)}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return [
        save(fig, directory / f"{name}.{style.format}", style)
        for name, fig in figures(run, analysis).items()
    ]
