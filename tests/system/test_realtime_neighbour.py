"""The neighbour channel in realtime: each agent decides its N - 1 links into itself, per state.

Real processes and real Zenoh on loopback, as in tests/system/test_realtime_network.py. Every
decision of every link (i, j) is in the trace (the agent's ``net``, channel ``neighbour``,
robot j) and is the model's for the positions of that state; ``swarm analyze`` reads the age
of information from these reports.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.netstats import net_decisions
from swarm.channel.model import NetworkModel
from swarm.channel.neighbours import NeighbourDecisions
from swarm.trace.reader import read_run
from swarm.wire.members import robot_of_member
from tests.processes import SWARM, gone, node_pids, swarm_run

SPEED = 2.0
SEED = 5
LINKS = {"neighbour": "40ms+-20ms,loss=10%", "neighbour@1:0": "blackout=2/s:0.3s:fixed"}
RUN = [
    "paper-fig5",
    "--duration",
    "6",
    "--mode",
    "realtime",
    "--speed",
    str(SPEED),
    "--seed",
    str(SEED),
    *[f"--latency={k}={v}" for k, v in LINKS.items()],
]


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rt") / "rt.mcap"
    done = swarm_run([*RUN, "-o", str(out), "--no-analysis", "--run-id", "rt-neighbour"])
    assert done.returncode == 0, done.stderr
    assert all(gone(pid) for pid in node_pids(done.stderr).values())
    return out


def test_every_link_of_every_state_is_decided_as_the_model_decides(trace: Path) -> None:
    nets, _ = net_decisions(trace)
    run = read_run(trace)
    model = NetworkModel.build(LINKS, run.n_robots, run.dt, SEED)
    at = {int(t): k for k, t in enumerate(run.tick.tolist())}
    by_receiver: dict[int, dict[int, dict[int, tuple[int, float, float]]]] = {}
    for net in nets:
        receiver = robot_of_member(net.header.sender)
        rows = zip(
            net.channels,
            net.robots,
            net.send_ticks,
            net.lost,
            net.injected_s,
            net.measured_s,
            strict=True,
        )
        for channel, sender, tick, lost, injected, measured in rows:
            assert channel == "neighbour" and receiver is not None and sender != receiver
            ticks = by_receiver.setdefault(receiver, {}).setdefault(tick, {})
            ticks[sender] = (lost, injected, measured)
    assert set(by_receiver) == set(range(run.n_robots))
    checked = 0
    for receiver, ticks in by_receiver.items():
        decisions = NeighbourDecisions(model, receiver)
        for tick in sorted(ticks):
            # every state the agent got: all N - 1 links decided (perfect or not)
            assert sorted(ticks[tick]) == sorted(set(range(run.n_robots)) - {receiver})
            if tick not in at:
                continue
            want = decisions.decide(tick, run.p[at[tick]])
            for sender, lost, delay in zip(
                decisions.sender.tolist(), want.lost.tolist(), want.delay_s.tolist(), strict=True
            ):
                got_lost, injected, measured = ticks[tick][sender]
                assert bool(got_lost) == lost, (receiver, sender, tick)
                if not lost:
                    assert injected == pytest.approx(delay / SPEED, abs=1e-9)
                    assert measured == -1.0 or measured >= injected
                checked += 1
    assert checked > 0.9 * run.n_ticks * run.n_robots * (run.n_robots - 1)


def test_the_blacked_out_link_loses_whole_outages(trace: Path) -> None:
    """Robot 1's link from robot 0 has only fixed 0.3 s (30-tick) outages: it loses runs of
    whole outages (back to back ones make a multiple), and nothing else."""
    nets, _ = net_decisions(trace)
    decided: dict[int, int] = {}
    for net in nets:
        if robot_of_member(net.header.sender) != 1:
            continue
        for sender, tick, was_lost in zip(net.robots, net.send_ticks, net.lost, strict=True):
            if sender == 0:
                decided[tick] = was_lost
    ticks = sorted(decided)
    lost = np.array([decided[t] for t in ticks], dtype=int)
    assert np.array_equal(np.diff(ticks), np.ones(len(ticks) - 1))  # every state decided
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost, [0]])))
    runs = (edges[1::2] - edges[::2]).tolist()
    if lost[-1]:
        runs = runs[:-1]  # cut by the end of the run
    assert runs and all(r % 30 == 0 for r in runs), runs


def test_analyze_reports_the_age_of_information_from_the_agents_reports(trace: Path) -> None:
    done = subprocess.run(
        [*SWARM, "analyze", str(trace), "--json"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    aoi = document["age_of_information"]
    assert aoi["channel"] == "neighbour" and aoi["source"] == "reported"
    ages = {r["robot"]: r for r in aoi["robots"]}
    heard = [r for r in ages.values() if r["mean_s"] is not None]
    assert heard, aoi
    for robot in heard:  # a state is at least its injected 20-60 ms old (sim time) when used
        assert robot["mean_s"] >= 0.02 and robot["max_s"] >= robot["p99_s"] >= 0.02
    # robot 1 hears robot 0 through 0.3 s outages: its oldest states are older than those
    # a link without them holds (0.06 s of delay, a few lost in a row)
    if ages[1]["max_s"] is not None:
        assert ages[1]["max_s"] >= 0.3
    neighbour = document["latency"]["neighbour"]
    assert neighbour["decided"] == neighbour["lost"] + neighbour["injected_s"]["n"]
    assert neighbour["transport_s"] is None
