"""The channel model in realtime: injected at each receiver, every decision in the trace.

Real processes and real Zenoh on loopback, as in tests/system/test_distributed.py. The injected
delay is sim time: a receiver holds a message ``delay_s / speed`` wall seconds, so at
``--speed 2`` a 30 ms state delay holds each state (and sensing) message 15 ms.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

from swarm.analysis.netstats import latency_stats, net_decisions
from swarm.channel.model import NetworkModel
from swarm.trace.reader import read_run
from tests.processes import SWARM, gone, node_pids, simulate, swarm_run

SPEED = 2.0
LOSS = 0.2
SEED = 3
RUN = ["paper-fig5", "--duration", "6", "--mode", "realtime", "--speed", str(SPEED),
       "--latency", "state=30ms,loss=20%", "--seed", str(SEED)]  # fmt: skip


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rt") / "rt.mcap"
    done = swarm_run([*RUN, "-o", str(out), "--no-analysis", "--run-id", "rt-net"])
    assert done.returncode == 0, done.stderr
    assert all(gone(pid) for pid in node_pids(done.stderr).values())
    return out


def test_every_decision_is_recorded_and_is_the_models(trace: Path) -> None:
    nets, _ = net_decisions(trace)
    run = read_run(trace)
    model = NetworkModel.build({"state": "30ms,loss=20%"}, run.n_robots, run.dt, SEED)
    links = {r: model.link("state", [r]) for r in range(run.n_robots)}
    seen: dict[tuple[int, int], int] = {}
    unreleased = 0
    entries = [e for n in nets for e in zip(n.channels, n.robots, n.send_ticks, n.lost,
                                            n.injected_s, n.measured_s, strict=True)]  # fmt: skip
    # Only the modelled link is decided: the perfect ones pass straight through.
    assert entries and {e[0] for e in entries} == {"state"}
    for _, robot, tick, lost, injected, measured in sorted(entries, key=lambda e: e[2]):
        seen[(robot, tick)] = lost
        assert bool(links[robot].decide(tick, 0).lost[0]) == bool(lost)
        if lost:
            assert injected == 0.0 and measured == -1.0
        else:
            assert injected == pytest.approx(0.030 / SPEED, abs=1e-9)
            # The real Zenoh latency adds to the injected delay, never subtracts.
            assert measured == -1.0 or measured >= injected
            unreleased += measured == -1.0
    # Only what was still held at the end has no measurement: a few 15 ms of messages per robot.
    assert unreleased <= 10 * run.n_robots
    # State and sensing of a tick share one decision; a robot gets a sensing message only in
    # the ticks in which it senses an obstacle (docs/protocol.md).
    sensing = sum(n for key, n in run.channel_counts.items() if "/world/sensing/" in key)
    assert len(seen) <= len(entries) <= len(seen) + sensing
    n = len(seen)
    rate = sum(seen.values()) / n
    assert abs(rate - LOSS) <= 4.5 * math.sqrt(LOSS * (1 - LOSS) / n), (rate, n)


def test_analyze_separates_injected_from_measured(trace: Path) -> None:
    done = subprocess.run([*SWARM, "analyze", str(trace), "--json"], capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    latency = json.loads(done.stdout)["latency"]
    assert set(latency) == {"state"}
    state = latency["state"]
    assert state["injected_s"]["p50"] == pytest.approx(0.030 / SPEED)
    assert state["measured_s"]["p50"] >= state["injected_s"]["p50"]
    assert state["measured_s"]["max"] >= state["measured_s"]["p99"] >= state["measured_s"]["p50"]
    assert state["transport_s"]["n"] > 0  # world -> recorder, undelayed
    assert state["decided"] == state["lost"] + state["injected_s"]["n"]
    assert state["loss_rate"] == pytest.approx(state["lost"] / state["decided"])


def test_a_trace_without_decisions_has_no_latency(tmp_path: Path) -> None:
    reference = simulate(tmp_path / "sim.mcap", ["paper-fig5", "--duration", "0.5"])
    assert latency_stats(reference) is None
