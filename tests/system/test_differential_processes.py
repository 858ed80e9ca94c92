"""The differential cases through real processes: ``swarm run`` (lockstep, one process per
robot, over Zenoh) against ``swarm simulate``, on a few cases the property test's strategy
draws with a fixed seed (derandomized), each written as a scenario TOML file; and a few that
always draw the neighbour channel."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, Phase, assume, given, settings

from swarm.channel.model import network_model
from tests.strategies import Case, cases

SWARM = [sys.executable, "-m", "swarm.cli"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*SWARM, *args], capture_output=True, text=True, timeout=240)


PROCESS_CASES = settings(
    max_examples=5,
    derandomize=True,  # the same cases every run: CI is reproducible
    database=None,
    phases=[Phase.generate],  # a failure here is shrunk by the in-process test, not by runs
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


def assert_run_equals_simulate(where: Path, case: Case) -> None:
    toml = where / "case.toml"
    toml.write_bytes(tomli_w.dumps(case.data).encode())
    run, sim = where / "run.mcap", where / "sim.mcap"
    done = _run("run", str(toml), "-o", str(run), "--no-progress", "--no-analysis")
    assert done.returncode == 0, done.stderr[-2000:]
    done = _run("simulate", str(toml), "-o", str(sim), "--no-progress")
    assert done.returncode == 0, done.stderr[-2000:]
    compared = _run("compare", str(run), str(sim))
    assert compared.returncode == 0, f"{case.data}\n{compared.stdout}"
    assert "runs are identical" in compared.stdout


def _worth_processes(case: Case) -> None:
    """Cases worth a run of processes: several robots, a channel model, some ticks."""
    scenario = case.loaded.scenario
    assume(scenario.n_robots >= 3 and scenario.n_ticks >= 40)
    assume(network_model(scenario).active)


@pytest.mark.timeout(900)
@PROCESS_CASES
@given(cases(network=True))
def test_a_lockstep_swarm_run_equals_swarm_simulate_on_drawn_cases(
    tmp_path_factory: pytest.TempPathFactory, case: Case
) -> None:
    _worth_processes(case)
    assert_run_equals_simulate(tmp_path_factory.mktemp("case"), case)


@pytest.mark.timeout(900)
@settings(PROCESS_CASES, max_examples=3)
@given(cases(network=True, neighbour="always"))
def test_the_neighbour_channel_through_processes_equals_swarm_simulate(
    tmp_path_factory: pytest.TempPathFactory, case: Case
) -> None:
    """Every agent steps its own N - 1 neighbour links (per-link specs, ranges, staleness,
    blackouts) as the reference steps all N(N - 1): the same bits through real processes."""
    _worth_processes(case)
    assert_run_equals_simulate(tmp_path_factory.mktemp("case"), case)
