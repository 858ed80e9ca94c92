"""Gray failures with real processes (issue 26, docs/reliability.md "Stalled"): a node that
holds its liveliness token but makes no progress (SIGSTOP: a debugger, swap, a frozen VM) is
lost by the same policy as a dead one, and once thawed it finds out and starts over at the
current tick. The run goes on through both, to the end the test chooses."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from swarm.transport.stall import COMMAND_STALL_S, RK_STALL_S
from tests.processes import PROGRESS, LiveRun, Reaper
from tests.system.test_node_loss import (
    AFTER_REJOIN_TICKS,
    LONG,
    REJOINED,
    RUN,
    Killed,
    assert_braked,
    assert_interrupted,
    assert_nobody_collided,
    faults,
    killed_run,
)

pytestmark = pytest.mark.timeout(420)

FROZEN_S = 15.0  # as in the issue: longer than the 10 s zenoh lease and the peer timeout


def freeze_and_thaw(tmp_path: Path, reaper: Reaper, node: str, *flags: str) -> Killed:
    """``swarm run`` with ``node`` stopped (SIGSTOP) at the first progress line for FROZEN_S,
    then continued; interrupted once it has rejoined and the run has gone on past that."""
    trace = tmp_path / "run.mcap"
    run = LiveRun(reaper, [*RUN, "-o", str(trace), "--no-analysis", *LONG, *flags])
    run.expect(PROGRESS.pattern)
    run.kill(node, signal.SIGSTOP)
    time.sleep(FROZEN_S)
    run.kill(node, signal.SIGCONT)
    rejoined = run.expect(REJOINED)
    run.past(int(rejoined["tick"]) + AFTER_REJOIN_TICKS)
    output = run.interrupt()
    assert run.returncode is not None
    return killed_run(trace, run.returncode, output, run.pids)


def test_a_frozen_agent_is_stalled_braked_and_rejoins_when_thawed(
    tmp_path: Path, reaper: Reaper
) -> None:
    frozen = freeze_and_thaw(tmp_path, reaper, "agent#1")
    assert_interrupted(frozen)  # every node, the thawed one too, went on to the Ctrl-C
    assert "restarted as pid" not in frozen.output  # the same process took up again
    seen = frozen.analysis["faults"]
    kinds = [(f["node"], f["kind"]) for f in seen if f["observer"] == "world"]
    ((node, _),) = {k for k in kinds if k[1] == "stalled"}
    assert [k for k in kinds if k[0] == node] == [(node, "stalled"), (node, "rejoined")]
    # the coordinator names it too if it was waiting for its repulsion (a sensing robot)
    assert {f["kind"] for f in seen if f["observer"] == "coordinator"} <= {"stalled"}
    (stalled,) = [f for f in faults(frozen, node, "stalled") if f["observer"] == "world"]
    (rejoined,) = faults(frozen, node, "rejoined")
    # named after the world's wait for its command, not after the lease or peer timeout
    assert COMMAND_STALL_S <= stalled["detected_after_s"] < COMMAND_STALL_S + 2.0
    assert rejoined["recovered_after_s"] > FROZEN_S - COMMAND_STALL_S - 1.0
    assert_nobody_collided(frozen)
    robot = int(node.removeprefix("agent/"))
    assert_braked(frozen.run, robot, stalled["tick"], rejoined["tick"] - 1)
    run = frozen.run
    assert run.u is not None
    after = (run.tick >= rejoined["tick"]) & (run.tick < run.tick[-1])
    assert np.isfinite(run.u[after, robot]).all()  # its commands again, after the thaw
    assert not frozen.analysis["rejected"]["by_reason"].get("future")  # no future storm


def test_a_frozen_coordinator_is_stalled_held_and_rejoins_when_thawed(
    tmp_path: Path, reaper: Reaper
) -> None:
    frozen = freeze_and_thaw(tmp_path, reaper, "coordinator")
    assert_interrupted(frozen)
    assert "restarted as pid" not in frozen.output
    (stalled,) = faults(frozen, "coordinator", "stalled")
    (rejoined,) = faults(frozen, "coordinator", "rejoined")
    assert not faults(frozen, "coordinator", "lost")
    assert RK_STALL_S <= stalled["detected_after_s"] < RK_STALL_S + 2.0
    agents = {f"agent/{i}" for i in range(4)}
    # the agents held r_k, fell back after the hold, and resumed with the thawed one's
    assert {f["observer"] for f in faults(frozen, "coordinator", "held")} == agents
    assert {f["observer"] for f in faults(frozen, "coordinator", "fallback")} == agents
    assert {f["observer"] for f in faults(frozen, "coordinator", "resumed")} == agents
    assert_nobody_collided(frozen)
    run = frozen.run
    inside = set(range(int(run.tick[0]), int(run.tick[-1]) + 1)) - set(run.tick.tolist())
    assert not inside and frozen.analysis["incomplete_ticks"] <= 1
    assert np.isfinite(run.r_k).all() and int(run.tick[-1]) > rejoined["tick"]
