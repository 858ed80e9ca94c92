"""One vocabulary: summary, JSON and plot legends agree (formation, disconnected, split)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from swarm.analysis.metrics import analyze, tick_series
from swarm.analysis.plots import (
    DISCONNECTED_LABEL,
    LINKS_LABEL,
    SPLIT_LABEL,
    _link_count,
    _obstacles,
    figures,
    legend_labels,
)
from swarm.analysis.summary import summary_lines
from swarm.analysis.sweep_plots import PANELS, _honest_span, _panels
from swarm.cli import main
from swarm.trace.reader import read_run


@pytest.fixture(scope="module")
def fig5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    trace = tmp_path_factory.mktemp("fig5") / "fig5.mcap"
    assert main(["simulate", "paper-fig5", "--duration", "4", "-o", str(trace), "-q"]) == 0
    return trace


def test_paper_fig5_is_disconnected_never_split_in_summary_json_and_legends(fig5: Path) -> None:
    run = read_run(fig5, commands=False)
    a = analyze(run)
    # robot 3 (index 2) starts beyond r^alpha: disconnected from the start, r_k untouched
    assert a.split_intervals == () and a.time_split_s == 0.0
    assert a.disconnected_intervals == ((0.0, pytest.approx(run.t[-1])),)
    lines = summary_lines(a)
    split = [line for line in lines if "split" in line]
    assert split == ["  split                 none (r_k^alpha < r_1^alpha)"]
    disconnected = next(line for line in lines if line.lstrip().startswith("disconnected"))
    assert f"0.0-{run.t[-1]:.1f} s" in disconnected
    formation = next(line for line in lines if line.lstrip().startswith("formation "))
    assert "never (every robot linked" in formation
    labels = [label for fig in figures(run, a).values() for label in legend_labels(fig)]
    assert DISCONNECTED_LABEL in labels
    assert SPLIT_LABEL not in labels and not any("split" in label for label in labels)
    # the robot key and the r^tau circle are in the trajectories' legend
    trajectories = legend_labels(figures(run, a)["trajectories"])
    assert [f"robot {i}" for i in range(4)] == [x for x in trajectories if x.startswith("robot")]
    assert any("r^\\tau" in x for x in trajectories)


def test_plots_in_svg_and_pdf_without_titles(fig5: Path, tmp_path: Path) -> None:
    for fmt, magic in (("svg", b"<?xml"), ("pdf", b"%PDF")):
        out = tmp_path / fmt
        argv = ["analyze", str(fig5), "--plots", str(out), "--format", fmt, "--no-title", "-q"]
        assert main(argv) == 0
        for name in ("trajectories", "size", "distances"):
            assert (out / f"{name}.{fmt}").read_bytes().startswith(magic)


def test_moving_obstacles_are_drawn_at_each_snapshot(tmp_path: Path) -> None:
    trace, toml = tmp_path / "moving.mcap", tmp_path / "moving.toml"
    fig5 = (Path(__file__).parents[2] / "swarm/config/scenarios/paper-fig5.toml").read_text()
    head = fig5.split("[[obstacles]]")[0]
    toml.write_text(
        head + "[[obstacles]]\nposition = [150.0, 40.0]\nvelocity = [-5.0, 0.0]\n\n"
        "[target]\nposition = [400.0, 300.0]\nvelocity = [0.3, -0.2]\n"
    )
    argv = ["simulate", str(toml), "--duration", "6", "-o", str(trace), "-q"]
    assert main(argv) == 0
    run = read_run(trace, commands=False)
    assert "obstacle path" in legend_labels(figures(run, analyze(run))["trajectories"])
    ax = Figure().subplots()
    _obstacles(ax, run, [0, 200, 400, run.n_ticks - 1], 1)
    centres = [tuple(p.center) for p in ax.patches if p.get_fill()]
    assert [x for x, _ in centres] == pytest.approx([150.0, 140.0, 130.0, 120.05])


def test_sweep_plot_drops_empty_panels_and_does_not_zoom_on_noise() -> None:
    point = {"oscillation_m": 0.0, "min_robot_distance": 19.0, "formation_rmse": 0.0397,
             "time_to_target_s": None}  # fmt: skip
    assert [m for m, _ in _panels([point])] == [m for m, _ in PANELS if m != "time_to_target_s"]
    ax = Figure().subplots()
    ax.plot([0, 1, 2], [0.03966, 0.03971, 0.03968])
    _honest_span(ax)
    low, high = ax.get_ylim()
    assert low == 0.0 and high >= 0.03971 * 1.25


def test_the_size_plot_counts_the_links_whose_coming_and_going_moves_the_mean(
    fig5: Path,
) -> None:
    """The mean link length jumps when a link comes or goes (paper-fig5's rhombus: its
    diagonal crossing r^alpha); the size plot shows the count on a right axis."""
    run = read_run(fig5, commands=False)
    size = figures(run, analyze(run))["size"]
    assert LINKS_LABEL in legend_labels(size)
    _, right = size.axes
    (steps,) = right.get_lines()
    assert set(steps.get_ydata()) == set(tick_series(run, 1.0).n_links.tolist())
    # by hand: a point where the count starts, at each change, and at the end
    ax = Figure().subplots()
    t = np.arange(10.0)
    line = _link_count(ax, t, np.array([2, 2, 3, 3, 3, 4, 4, 2, 2, 2]))
    assert line.get_xdata().tolist() == [0.0, 2.0, 5.0, 7.0, 9.0]
    assert line.get_ydata().tolist() == [2, 3, 4, 2, 2]
