"""The channel model in the distributed lockstep nodes: real processes, real Zenoh on loopback.

``swarm run --latency ... --seed S`` must equal ``swarm simulate`` with the same flags bit for
bit (docs/latency.md): each receiving node applies the model to its own links. Each run has
its own run id and a free port (``swarm run`` picks one); the launcher stops every process it
started, and the test checks none is left.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from swarm.analysis.compare import compare_runs
from swarm.trace.reader import read_run
from tests.processes import channel_layout, gone, node_pids, simulate, swarm_run

FIG5 = ["paper-fig5", "--duration", "3"]
NETWORK = [
    "--latency", "state=5ticks+-2ticks,loss=10%",
    "--latency", "rk=2ticks",
    "--latency", "command=1ticks,loss=5%",
    "--seed", "7",
]  # fmt: skip


@pytest.mark.parametrize("compensate", [False, True], ids=["plain", "compensated"])
def test_lockstep_run_with_a_channel_model_equals_simulate(
    tmp_path: Path, compensate: bool
) -> None:
    extra = ["--set", "network.compensate=true"] if compensate else []
    trace = tmp_path / "run.mcap"
    done = swarm_run([*FIG5, *NETWORK, *extra, "-o", str(trace), "--no-analysis",
                      "--run-id", f"net-{'comp' if compensate else 'plain'}"])  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert all(gone(pid) for pid in node_pids(done.stderr).values())
    reference = simulate(tmp_path / "ref.mcap", [*FIG5, *NETWORK, *extra])
    run, ref = read_run(trace), read_run(reference)
    comparison = compare_runs(ref, run)
    assert comparison.ticks_a == comparison.ticks_b == comparison.common_ticks == 300
    for name, deviation in comparison.fields.items():
        assert deviation.max == 0.0, (name, deviation)
    assert run.invalid_messages == 0 and run.duplicate_messages == 0
    # The recorder states the channel model, as simulate does.
    assert json.loads(run.metadata["network"]) == json.loads(ref.metadata["network"])
    assert run.metadata["network_seed"] == "7"
    assert json.loads(run.metadata["network"])["compensate"] is compensate
    # The model changed the run: without it the trajectories differ.
    plain = read_run(simulate(tmp_path / "plain.mcap", FIG5))
    assert compare_runs(plain, run).position.max > 1e-6


def test_lockstep_run_equals_simulate_while_a_robot_stops_sensing_under_a_state_delay(
    tmp_path: Path,
) -> None:
    # Issue 13. Robot 0 stops sensing at tick ~20 (tests/nodes/test_distributed_logic.py,
    # SENSING_STOPS); with the state 3 ticks late its repulsion stays non-zero until ~23. The
    # coordinator used to read tick k's `sensed` list as (0, 0) for it and dropped r_k early.
    args = ["paper-fig5", "--duration", "0.5", "--set", "controller.r_beta=221.45",
            "--latency", "state=3ticks", "--seed", "7"]  # fmt: skip
    trace = tmp_path / "run.mcap"
    done = swarm_run([*args, "-o", str(trace), "--no-analysis", "--run-id", "net-stops"])
    assert done.returncode == 0, done.stderr
    assert all(gone(pid) for pid in node_pids(done.stderr).values())
    reference = simulate(tmp_path / "ref.mcap", args)
    run, ref = read_run(trace), read_run(reference)
    comparison = compare_runs(ref, run)
    assert comparison.common_ticks == 50
    for name, deviation in comparison.fields.items():
        assert deviation.max == 0.0, (name, deviation)
    # Every robot sends its repulsion every tick, in the run and in simulate's trace alike.
    layout = channel_layout(trace)
    assert layout == channel_layout(reference)
    assert {layout[f"agent/{i}/repulsion"] for i in range(4)} == {50}
