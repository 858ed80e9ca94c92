"""Acceptance runs of the built-in scenarios: each is simulated once through ``swarm simulate``
and judged on its ``swarm analyze`` metrics (timelines: docs/scenarios.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.metrics import Analysis, Span, analyze
from swarm.cli import main
from swarm.config.scenario import builtin_names, load_scenario
from swarm.trace.reader import read_run

R0, R1, R_TAU = 20.0, 10.0, 50.0
PAPER = ("paper-fig5", "paper-fig7", "paper-fig9")
MOVING = "moving-obstacles"


@pytest.fixture(scope="module")
def traces(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Lazily simulate each scenario once per session; later lookups reuse the trace."""
    folder = tmp_path_factory.mktemp("scenario-traces")

    class _Traces(dict):
        def __missing__(self, name: str) -> Path:
            path = folder / f"{name}.mcap"
            assert main(["simulate", name, "-o", str(path), "--no-progress"]) == 0
            self[name] = path
            return path

    return _Traces()


@pytest.fixture(scope="module")
def metrics(traces: dict[str, Path]) -> dict[str, Analysis]:
    class _Metrics(dict):
        def __missing__(self, name: str) -> Analysis:
            self[name] = analyze(traces[name])
            return self[name]

    return _Metrics()


def _overlaps(interval: Span, lo: float, hi: float) -> bool:
    return interval[0] <= hi and interval[1] >= lo


def _reformed_and_reached(m: Analysis) -> None:
    assert m.collisions == 0
    assert m.final_rk == pytest.approx(R0)
    assert m.final_components == 1
    assert m.time_to_target_s is not None
    assert m.final_target_distance <= R_TAU


def test_every_builtin_loads_and_is_listed(capsys: pytest.CaptureFixture[str]) -> None:
    names = builtin_names()
    assert {*PAPER, MOVING} <= set(names)
    for name in names:
        assert load_scenario(name).scenario.meta.name == name
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(names)
    for name, line in zip(names, lines, strict=True):
        assert line.split()[0] == name


def test_fig5_keeps_formation_while_shrinking(metrics: dict[str, Analysis]) -> None:
    m = metrics["paper-fig5"]
    assert m.formation_time_s is not None and m.formation_time_s <= 70.0
    assert any(_overlaps(iv, 100.0, 250.0) for iv in m.shrink_intervals)
    assert m.split_intervals == ()
    _reformed_and_reached(m)


@pytest.mark.parametrize("name", ["paper-fig7", "paper-fig9"])
def test_shrink_then_split_then_reform(metrics: dict[str, Analysis], name: str) -> None:
    m = metrics[name]
    assert m.shrink_intervals and m.split_intervals
    first_split = m.split_intervals[0][0]
    assert m.shrink_intervals[0][1] < first_split
    assert m.rk_min < R1
    assert m.min_robot_distance >= 0.8 * R1
    _reformed_and_reached(m)
    # The split breaks the links; the robots travel as free groups and re-link later,
    # the paper's "links broken, robots become free robots" phase.
    broken = [iv for iv in m.disconnected_intervals if iv[0] >= m.shrink_intervals[0][1]]
    assert broken and broken[0][0] == pytest.approx(first_split)
    assert broken[-1][1] - broken[0][0] >= 100.0


def test_fig7_timeline(metrics: dict[str, Analysis]) -> None:
    m = metrics["paper-fig7"]
    assert any(_overlaps(iv, 100.0, 260.0) for iv in m.shrink_intervals)
    assert all(_overlaps(iv, 400.0, 560.0) for iv in m.split_intervals)


def test_fig9_timeline(metrics: dict[str, Analysis]) -> None:
    m = metrics["paper-fig9"]
    assert m.robots == 7
    assert any(_overlaps(iv, 180.0, 260.0) for iv in m.shrink_intervals)
    assert all(_overlaps(iv, 560.0, 680.0) for iv in m.split_intervals)


def test_moving_obstacles_are_avoided(
    traces: dict[str, Path], metrics: dict[str, Analysis]
) -> None:
    m = metrics[MOVING]
    assert m.collisions == 0
    assert m.time_to_target_s is not None
    assert m.final_target_distance <= R_TAU
    run = read_run(traces[MOVING], commands=False)
    displacement = run.obstacle_p - run.obstacle_p[:1]
    furthest = np.hypot(displacement[..., 0], displacement[..., 1]).max(axis=0)
    assert np.all(furthest > 10.0), furthest  # every obstacle really moves in the trace
