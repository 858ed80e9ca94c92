"""The sweep figure's critical delays: three marks within a tick of each other are drawn
apart in a zoomed inset (and as a band on every panel), not as three overlapping lines."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from swarm.analysis import sweep_plots
from swarm.analysis.sweep_plots import critical_marks, zoom_window

GOLDEN = Path(__file__).parents[1] / "golden" / "sweep-pair.json"


def _result(delays: list[int], measured_ticks: int) -> dict[str, Any]:
    result = json.loads(GOLDEN.read_text())
    base = result["points"][0]
    points = []
    for k, ticks in enumerate(delays):
        point = copy.deepcopy(base)
        point.update(index=k, delay_ticks=ticks, delay_s=ticks * 0.01)
        points.append(point)
    result["points"] = points
    result["measured_critical_delay"]["seconds"] = measured_ticks * 0.01
    return result


def test_the_marks_are_the_predicted_and_measured_delays_in_ticks() -> None:
    result = _result([0, 10, 20, 30, 40], 34)  # predicted 33.71 continuous, 33.21 lockstep
    xs = [x for x, _ in critical_marks(result, "delay_ticks")]
    assert xs == pytest.approx([33.7099, 33.2106, 34.0])
    assert critical_marks(result, "loss") == []


def test_zoom_only_when_marks_crowd() -> None:
    # 33.21 .. 34.0 on a 0-40 axis: 0.5 apart, under 2 % of 40: zoom to twice their spread
    assert zoom_window([33.71, 33.21, 34.0], 40.0) == pytest.approx((32.025, 35.185))
    assert zoom_window([10.0, 30.0], 40.0) is None  # far apart: plain lines
    assert zoom_window([33.0], 40.0) is None


def test_crowded_marks_get_an_inset_and_a_single_legend_entry_each(tmp_path: Path) -> None:
    figures = []
    real_save = sweep_plots.save

    def keep(fig: Any, path: Path, style: Any) -> Path:
        figures.append(fig)
        return real_save(fig, path, style)

    sweep_plots.save = keep  # the figure itself, to look inside
    try:
        sweep_plots.write_sweep_plots(_result([0, 10, 20, 30, 33, 34, 40], 34), tmp_path)
    finally:
        sweep_plots.save = real_save
    (fig,) = figures
    first = fig.axes[0]
    insets = list(first.child_axes)
    # the marks 33.2106 .. 34.0 ticks: the window twice their spread about their middle
    assert len(insets) == 1
    assert insets[0].get_xlim() == pytest.approx((33.6053 - 1.5788, 33.6053 + 1.5788))
    assert (
        len([line for line in insets[0].get_lines() if line.get_linestyle() in ("--", "-.", ":")])
        >= 3
    )
    labels = [t.get_text() for legend in fig.legends for t in legend.texts]
    assert sum(label.startswith("predicted") for label in labels) == 2
    assert sum(label.startswith("measured") for label in labels) == 1
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"
