"""The ``swarm`` command line: help with examples, the scenario list, usage errors, --robots."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader

from swarm.cli import main
from swarm.config.scenario import builtin_names, load_scenario

Cli = Callable[..., subprocess.CompletedProcess[str]]


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_top_level_help_has_examples() -> None:
    # The installed console script, not just the module.
    swarm = Path(sys.executable).with_name("swarm")
    result = subprocess.run([str(swarm), "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0
    assert "examples:" in result.stdout
    assert "swarm simulate paper-fig5" in result.stdout
    for command in ("scenarios", "simulate"):
        assert command in result.stdout


def test_simulate_help_has_examples(swarm_cli: Cli) -> None:
    result = swarm_cli("simulate", "--help")
    assert result.returncode == 0
    assert "examples:" in result.stdout
    assert "swarm simulate paper-fig5" in result.stdout
    assert "--robots N" in result.stdout and "--set SECTION.KEY=VALUE" in result.stdout


def test_no_command_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage: swarm" in capsys.readouterr().out


def _main_status(argv: list[str]) -> int:
    """main(argv) in-process; argparse's usage errors leave through SystemExit."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["bogus"], "invalid choice: 'bogus'"),
        (["simulate"], "the following arguments are required: scenario"),
        (["simulate", "paper-fig5", "--duration", "abc"], "--duration: invalid float value"),
        (["simulate", "paper-fig5", "--robots", "2.5"], "--robots: invalid int value"),
        (["simulate", "paper-fig5", "--bogus"], "unrecognized arguments: --bogus"),
        (["simulate", "paper-fig5", "--run-id", "a b", "-o", "x.mcap"], "--run-id 'a b'"),
        (["simulate", "paper-fig5", "--run-id", "a\n", "-o", "x.mcap"], "--run-id 'a\\n'"),
    ],
)
def test_usage_errors_are_one_line(
    args: list[str], expect: str, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    status = _main_status(args)
    err = capsys.readouterr().err
    assert status == 2, err
    assert len(err.splitlines()) == 1, err
    assert expect in err and err.startswith("swarm")
    assert not (tmp_path / "x.mcap").exists()


def test_usage_error_through_the_real_cli(swarm_cli: Cli) -> None:
    line = one_error_line(swarm_cli("simulate", "paper-fig5", "--duration", "abc"))
    assert line.startswith("swarm simulate: error: argument --duration")


def test_scenarios_lists_every_builtin(swarm_cli: Cli) -> None:
    result = swarm_cli("scenarios")
    assert result.returncode == 0, result.stderr
    names = [line.split()[0] for line in result.stdout.splitlines()]
    assert "paper-fig5" in names
    assert names == builtin_names()
    fig5 = next(line for line in result.stdout.splitlines() if line.startswith("paper-fig5"))
    assert "4 robots" in fig5 and "4 obstacles" in fig5


@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_scenario_loads(name: str) -> None:
    loaded = load_scenario(name)
    assert loaded.source == name
    assert loaded.scenario.meta.name == name


def _min_distance(points: list[tuple[float, float]], others: list[tuple[float, float]]) -> float:
    return min((math.dist(p, q) for p in points for q in others), default=math.inf)


@pytest.mark.parametrize("n", [2, 3, 4, 7, 16, 100])
def test_robots_flag_is_deterministic_and_clear(n: int) -> None:
    first = load_scenario("paper-fig5", robots=n).scenario
    second = load_scenario("paper-fig5", robots=n).scenario
    positions = first.robots.positions
    assert positions == second.robots.positions
    assert len(positions) == n == first.n_robots
    original = load_scenario("paper-fig5").scenario.robots.positions
    # The scenario's own robots keep their places; the others are added around them.
    assert positions[: min(n, 4)] == original[: min(n, 4)]
    ctrl = first.controller
    pairs = itertools.combinations(positions, 2)
    # No two robots closer than r_1^alpha, the closest the controller ever wants them.
    assert min(math.dist(p, q) for p, q in pairs) >= ctrl.r1_alpha
    # Added robots start outside every obstacle's sensing range, so none starts in a collision.
    obstacles = [o.position for o in first.obstacles]
    assert _min_distance(positions[4:], obstacles) > ctrl.r_beta
    assert _min_distance(positions, obstacles) > first.world.collision_radius


def _resolved_positions(trace: Path) -> list[list[float]]:
    with trace.open("rb") as f:
        for attachment in make_reader(f).iter_attachments():
            if attachment.name == "scenario.resolved.json":
                return json.loads(attachment.data)["robots"]["positions"]
    raise AssertionError("no scenario.resolved.json attachment")


def test_robots_flag_through_the_cli(tmp_path: Path) -> None:
    # Two runs at once: the same 7 start positions both times, and the ones load_scenario gives.
    argv = ["simulate", "paper-fig5", "--robots", "7", "--duration", "0.05", "--no-progress"]
    procs = []
    for k in range(2):
        command = [sys.executable, "-m", "swarm.cli", *argv, "-o", f"run{k}.mcap"]
        procs.append(
            subprocess.Popen(
                command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
        )
    try:
        for proc in procs:
            stdout, stderr = proc.communicate(timeout=120)
            assert proc.returncode == 0, stderr
            assert "7 robots" in stdout
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    expected = [list(p) for p in load_scenario("paper-fig5", robots=7).scenario.robots.positions]
    assert _resolved_positions(tmp_path / "run0.mcap") == expected
    assert _resolved_positions(tmp_path / "run1.mcap") == expected
