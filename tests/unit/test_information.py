"""Age of information (swarm/analysis/information.py): ``swarm analyze``'s ``age_of_information``.

The lockstep replay on a trace's positions must give what the reference's own receivers held
in the run (its records carry each link's send tick and heard mask); the figures are then
computed from those by hand, per robot, and compared with the JSON.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.information import _reported, _Reports, age_of_information, network_of
from swarm.cli import main
from swarm.config.scenario import Network, Scenario, load_scenario
from swarm.sim.reference import simulate
from swarm.trace.reader import read_run
from tests.unit.test_analysis import make_run, triangle

# Six robots near obstacles (tests/unit/test_neighbour.py's), 8 s at dt = 0.05.
SCENARIO = """
[sim]
dt = 0.05
duration = 8.0

[robots]
positions = [[0, 0], [12, 3], [5, 14], [-9, 8], [20, 20], [-5, -12]]

[[obstacles]]
position = [18, 8]

[[obstacles]]
position = [-14, -3]

[target]
position = [300, 200]
velocity = [0.3, -0.2]
"""


def _simulate(tmp_path: Path, flags: list[str], capsys: pytest.CaptureFixture[str]) -> Path:
    scenario = tmp_path / "six.toml"
    scenario.write_text(SCENARIO)
    trace = tmp_path / "run.mcap"
    argv = ["simulate", str(scenario), "-o", str(trace), "--no-progress", "-q", *flags]
    assert main(argv) == 0
    capsys.readouterr()
    return trace


def _analyze_json(trace: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(["analyze", str(trace), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _by_hand(scenario: Scenario) -> list[dict[str, float | None]]:
    """From the reference's own records: per robot, the ages (s) of the states it held of its
    true neighbours, and the share of its ticks with one not heard."""
    records = list(simulate(scenario))
    n, dt = scenario.n_robots, scenario.sim.dt
    ages: list[list[int]] = [[] for _ in range(n)]
    missing = [0] * n
    for record in records:
        k, p = record.obs.tick, record.obs.p
        hold = record.held.neighbour
        for i in range(n):
            lacking = False
            for j in range(n):
                near = j != i and np.linalg.norm(p[i] - p[j]) <= record.adaptation.r_alpha
                if not near:
                    continue
                if hold.heard[i, j]:
                    ages[i].append(int(k - hold.source[i, j]))
                else:
                    lacking = True
            missing[i] += lacking
    out: list[dict[str, float | None]] = []
    for i in range(n):
        stats: dict[str, float | None] = {"mean_s": None, "p99_s": None, "max_s": None}
        if ages[i]:
            ordered = np.sort(np.array(ages[i]))
            p99 = ordered[int(np.ceil(0.99 * ordered.size)) - 1]
            stats = {
                "mean_s": float(ordered.mean() * dt),
                "p99_s": float(p99 * dt),
                "max_s": float(ordered.max() * dt),
            }
        out.append(stats | {"missing_share": missing[i] / len(records)})
    return out


def test_the_replay_gives_what_the_reference_held_in_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    flags = [
        "--latency",
        "neighbour=3ticks+-3ticks:exp,loss=ge:5%/30%",
        "--latency",
        "neighbour@4=blackout=1/s:0.5s",
        "--seed",
        "4",
        "--set",
        "network.comm_range=18",
        "--set",
        "network.max_age=0.4",
    ]
    trace = _simulate(tmp_path, flags, capsys)
    aoi = _analyze_json(trace, capsys)["age_of_information"]
    assert aoi["channel"] == "neighbour" and aoi["source"] == "replayed"
    table = {
        "comm_range": 18.0,
        "max_age": 0.4,
        "seed": 4,
        "neighbour": "3ticks+-3ticks:exp,loss=ge:5%/30%",
        "neighbour@4": "blackout=1/s:0.5s",
    }
    loaded = load_scenario(str(tmp_path / "six.toml"))
    scenario = loaded.scenario.model_copy(update={"network": Network.model_validate(table)})
    missing_any = False
    for got, expected in zip(aoi["robots"], _by_hand(scenario), strict=True):
        for key in ("mean_s", "p99_s", "max_s", "missing_share"):
            if expected[key] is None:
                assert got[key] is None, (got, key)
            else:
                assert got[key] == pytest.approx(expected[key], abs=1e-6), (got, key)
        missing_any = missing_any or bool(expected["missing_share"])
    assert missing_any  # the range and the staleness do drop neighbours in this run
    assert aoi["all"]["max_s"] == max(r["max_s"] for r in aoi["robots"] if r["max_s"] is not None)


def test_under_the_state_channel_every_neighbour_is_as_old_as_the_state(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trace = _simulate(tmp_path, ["--latency", "state=5ticks"], capsys)
    aoi = _analyze_json(trace, capsys)["age_of_information"]
    assert aoi["channel"] == "state"
    for robot in aoi["robots"]:
        if robot["max_s"] is not None:
            assert robot["max_s"] == pytest.approx(0.25) and robot["p99_s"] == pytest.approx(0.25)
            assert robot["missing_share"] == 0.0
    run = read_run(trace, commands=False)
    assert age_of_information(run).to_json() == aoi


def test_the_summary_says_it_only_when_the_channel_model_is_active(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = tmp_path / "six.toml"
    scenario.write_text(SCENARIO)
    for flags, shown in (([], False), (["--latency", "neighbour=2ticks"], True)):
        trace = tmp_path / "s.mcap"
        argv = ["simulate", str(scenario), "-o", str(trace), "--no-progress", *flags]
        assert main(argv) == 0
        printed = capsys.readouterr().out
        assert ("neighbour info age" in printed) == shown, printed
        assert main(["analyze", str(trace)]) == 0
        line = [x for x in capsys.readouterr().out.splitlines() if "neighbour info age" in x]
        assert len(line) == int(shown)
        if shown:
            assert "mean 0.10 s, p99 0.10 s, max 0.10 s (the neighbour channel" in line[0]


def test_in_realtime_the_ages_are_read_from_what_the_agents_report() -> None:
    """Robot 0 commands at k + 0.5 ticks of wall time on its own state of tick k; the world
    stamps tick k at k ticks. Robot 1's states reach it 2 ticks late; robot 2's never (lost):
    robot 0 holds robot 2's initial state, which max_age = 3 ticks keeps up to tick 3."""
    tick_ns = 100_000_000  # dt = 0.1 s at speed 1
    run = make_run(np.stack([triangle(20.0)] * 10), dt=0.1)
    config = run.config | {
        "robots": {"positions": triangle(20.0).tolist()},
        "network": {"neighbour": "none", "max_age": 0.3},
    }
    run = replace(run, config=config, metadata=run.metadata | {"mode": "realtime"})
    reports = _Reports(
        state_stamps={k: k * tick_ns for k in range(10)},
        commands={0: [(k * tick_ns + tick_ns // 2, k) for k in range(10)]},
        released={0: [(1, s, 0.2) for s in range(10)]},
    )
    aoi = _reported(run, network_of(run), reports)
    assert aoi is not None and aoi.channel == "neighbour" and aoi.source == "reported"
    zero = aoi.robots[0]
    # ages: robot 1 [0, 1, 2 x 8], robot 2 [0, 1, 2, 3] (then stale: missing at 4..9)
    assert zero.mean_s == pytest.approx(round(23 / 14 * 0.1, 6))
    assert (zero.p99_s, zero.max_s, zero.missing_share) == (0.3, 0.3, 0.6)
    assert aoi.robots[1].mean_s is None  # it reported no command
    assert aoi.all.max_s == 0.3
