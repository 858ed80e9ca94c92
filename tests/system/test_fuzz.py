"""``swarm fuzz`` against a running lockstep swarm: nothing it sends changes the run."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from agent.node import WIRING as AGENT_WIRING
from coordinator.node import WIRING as COORDINATOR_WIRING
from swarm.config.run import RunConfig
from swarm.config.scenario import load_scenario
from swarm.trace.reader import read_run
from swarm.trace.recorder import WIRING as RECORDER_WIRING
from swarm.transport.wiring import subscribes
from swarm.wire.keys import Keys
from tests.processes import (
    SWARM,
    InterruptedRun,
    Reaper,
    free_port,
    gone,
    node_pids,
    router,
    simulate,
    stop_all,
)
from world.node import WIRING as WORLD_WIRING

pytestmark = pytest.mark.timeout(400)
COUNT = 10_000


def receivers(keys: Keys, key: str, n: int) -> int:
    """How many nodes subscribe to ``key`` (each rejects a fuzzed message once)."""
    config = RunConfig(load_scenario("paper-fig5", duration=1.0), "lockstep", 1.0, 100.0,
                       100.0, 10.0, True)  # fmt: skip
    nodes = [(WORLD_WIRING, None), (COORDINATOR_WIRING, None), (RECORDER_WIRING, None)]
    nodes += [(AGENT_WIRING, i) for i in range(n)]
    return sum(subscribes(wiring, keys, config, robot, key) for wiring, robot in nodes)


def test_ten_thousand_fuzzed_messages_leave_the_run_unchanged(
    tmp_path: Path, reaper: Reaper
) -> None:
    port = free_port()
    run = f"fuzz{port}"
    keys = Keys(run)
    endpoint = f"tcp/127.0.0.1:{port}"
    hub = router(port)
    trace = tmp_path / "run.mcap"
    try:
        launcher = InterruptedRun(reaper, [
            "paper-fig5", "--duration", "600", "-o", str(trace), "--run-id", run,
            f"--connect={endpoint}", "--no-analysis",
        ])  # fmt: skip
        fuzz = subprocess.run(
            [*SWARM, "fuzz", f"--connect={endpoint}", "--run-id", run, "--count", str(COUNT),
             "--seed", "14"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert fuzz.returncode == 0, fuzz.stderr
        # after fuzz's last round trip through the router
        output = launcher.interrupt(timeout=120)
    finally:
        stop_all([hub])
    assert launcher.returncode == 130, output  # stopped by the SIGINT, by nothing else
    assert "Traceback" not in output and "error:" not in output, output
    assert all(gone(pid) for pid in node_pids(output).values())
    report = json.loads(fuzz.stdout)
    assert report["total"] == COUNT == sum(report["sent"].values())
    # the trajectory is the reference's, tick for tick
    ran = read_run(trace)
    reference = simulate(tmp_path / "ref.mcap", ["paper-fig5", "--duration",
                                                 f"{(ran.n_ticks + 1) * 0.01:.2f}"])  # fmt: skip
    done = subprocess.run([*SWARM, "compare", str(reference), str(trace), "--json"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    body = json.loads(done.stdout)
    assert body["common_ticks"] == ran.n_ticks > 0
    assert body["position"]["max"] == 0.0
    # every node that received a fuzzed message rejected it, and counted it
    expected = sum(n * receivers(keys, key, 4) for key, n in report["sent"].items())
    analysis = subprocess.run([*SWARM, "analyze", str(trace), "--json"], capture_output=True,
                              text=True, timeout=120)  # fmt: skip
    rejected = json.loads(analysis.stdout)["rejected"]
    print(f"fuzz: {COUNT} sent, {expected} rejections expected, {ran.n_ticks} ticks:", rejected)
    assert rejected["total"] == expected, rejected["by_reason"]
