"""``swarm theory --plots``: the formation the theory linearises, and each channel's mode
that goes unstable at the critical delay."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from swarm.analysis.plots import PlotStyle, save
from swarm.analysis.stability import CriticalDelay
from swarm.analysis.theory import Formation


def _draw_formation(ax: Axes, formation: Formation) -> None:
    p = formation.positions
    r_alpha = 1.5 * formation.r_k
    for i in range(p.shape[0]):
        for j in range(i + 1, p.shape[0]):
            if np.hypot(*(p[i] - p[j])) <= r_alpha:
                ax.plot(*p[[i, j]].T, color="#888888", lw=1.2, zorder=1)
    ax.scatter(p[:, 0], p[:, 1], s=60, color="#1f77b4", zorder=2)
    for i, (x, y) in enumerate(p):
        ax.annotate(str(i), (x, y), textcoords="offset points", xytext=(5, 5), fontsize=8)
    # a square box at least r_k around the formation, so a pair (all on one line) is drawn
    centre = (p.max(axis=0) + p.min(axis=0)) / 2.0
    half = max(float(np.ptp(p, axis=0).max()) / 2.0, 0.5 * formation.r_k) + 0.6 * formation.r_k
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")


def formation_figure(formation: Formation, style: PlotStyle) -> Figure:
    fig = Figure(figsize=(5.0, 4.6))
    ax = fig.add_subplot()
    _draw_formation(ax, formation)
    if style.title:
        zone = "inside r^tau" if formation.near_target.all() else "far from the target"
        ax.set_title(
            f"{formation.name}: {formation.shape.describe()}\n{zone},"
            f" t = {formation.time_s:g} s of the undelayed run",
            fontsize=9,
        )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return fig


def mode_figure(formation: Formation, result: CriticalDelay, style: PlotStyle) -> Figure:
    """The critical eigen-branch's motion: each robot's displacement at phases 0 and 90
    degrees of the oscillation (real and imaginary parts of the unit mode vector)."""
    fig = Figure(figsize=(5.0, 4.6))
    ax = fig.add_subplot()
    _draw_formation(ax, formation)
    assert result.mode is not None
    v = result.mode.reshape(-1, 2)
    v = v * np.exp(-1j * np.angle(v.ravel()[np.argmax(np.abs(v.ravel()))]))  # largest real
    scale = 0.6 * formation.r_k / max(float(np.abs(v).max()), 1e-12)
    p = formation.positions
    for part, colour, label in ((v.real, "#d62728", "phase 0"), (v.imag, "#2ca02c", "phase 90")):
        ax.quiver(
            p[:, 0],
            p[:, 1],
            part[:, 0] * scale,
            part[:, 1] * scale,
            color=colour,
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.006,
            label=label,
        )
    ax.legend(fontsize=8, loc="lower left")
    if style.title:
        ax.set_title(
            f"{result.channel}: the mode that goes unstable at {result.delay_s:.4g} s\n"
            f"omega {result.omega:.3f} rad/s, stiffness {result.mode_stiffness:.3g},"
            f" damping {result.mode_damping:.3g}",
            fontsize=9,
        )
    return fig


def write_theory_plots(
    formation: Formation, results: dict[str, CriticalDelay], directory: Path, style: PlotStyle
) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = [
        save(formation_figure(formation, style), directory / f"formation.{style.format}", style)
    ]
    for channel, result in results.items():
        if result.mode is not None and np.isfinite(result.delay_s) and result.delay_s > 0:
            figure = mode_figure(formation, result, style)
            written.append(save(figure, directory / f"mode-{channel}.{style.format}", style))
    return written
