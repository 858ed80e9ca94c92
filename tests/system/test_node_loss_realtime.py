"""Node loss in realtime with real processes (issue 14, docs/reliability.md): kill -9 of an
agent or of the coordinator during a realtime ``swarm run paper-fig5``. The run goes on on the
wall clock, the launcher restarts the node, and the trace shows the fault events, the lost
robot braked by the world, nobody collided and the resumed control. The lockstep rows are in
tests/system/test_node_loss.py, whose helpers these tests share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.processes import Reaper
from tests.system.test_node_loss import (
    Killed,
    assert_braked,
    assert_nobody_collided,
    faults,
    gone,
    robot_of,
    run_and_kill,
)

pytestmark = pytest.mark.timeout(420)

# 60 s of sim time on the wall clock. The kill comes with the launcher's first progress line
# (2 s in); a restarted node takes 2-3 s to import and join on a quiet machine, and took more
# than the 13 s left of a 15 s run under CI's load, so the run outlasts that by a wide margin.
# (test_node_loss.RUN sets r_beta = 250 m: robots 0-2 sense from the start, so the
# coordinator's r_k matters all along.)
REALTIME = ["--mode", "realtime", "--duration", "60", "--speed", "1"]
TICKS = 6000
AGENTS = {f"agent/{i}" for i in range(4)}
LAG_TICKS = 25  # an agent's view of the world's tick may lag: 0.25 s of wall time here


def assert_completed(killed: Killed) -> None:
    assert killed.status == 0, killed.output
    assert f"realtime run of {TICKS} ticks" in killed.output, killed.output
    assert "(incomplete run)" not in killed.output, killed.output
    # realtime: the world's ticks are all published; the recorder may miss none of them
    assert killed.analysis["ticks"] >= TICKS - 2 and not killed.analysis["truncated"]
    assert all(gone(pid) for pid in killed.pids.values()), killed.output


def test_realtime_kill_9_of_an_agent_is_braked_restarted_and_rejoins(
    tmp_path: Path, reaper: Reaper
) -> None:
    killed = run_and_kill(tmp_path, reaper, "agent#1", *REALTIME)
    assert_completed(killed)
    assert "agent#1 (pid" in killed.output and "restarted as pid" in killed.output
    (lost,) = [f for f in killed.analysis["faults"] if f["kind"] == "lost"]
    (rejoined,) = faults(killed, lost["node"], "rejoined")
    assert rejoined["tick"] > lost["tick"] and rejoined["recovered_after_s"] > 0
    # the liveliness token, then the runtime's 0.5 s check that it is not the router's loss
    assert 0 <= lost["detected_after_s"] < 1.0
    assert_nobody_collided(killed)
    robot, run = robot_of(killed, lost), killed.run
    # the world braked it on its own clock: v_{k+1} = (1 - c dt) v_k, tick after tick
    assert_braked(run, robot, lost["tick"] + 1, rejoined["tick"] - 2)
    assert run.u is not None
    while_lost = (run.tick > lost["tick"]) & (run.tick < rejoined["tick"])
    assert np.isnan(run.u[while_lost, robot]).all()  # no command acted: the world braked it
    after = run.u[run.tick >= rejoined["tick"], robot]
    assert np.isfinite(after).all()
    # the restarted agent's own commands, not the last one held: they change as it steers
    assert len(np.unique(after, axis=0)) > 100, after


def test_realtime_kill_9_of_the_coordinator_is_held_then_resumed(
    tmp_path: Path, reaper: Reaper
) -> None:
    killed = run_and_kill(tmp_path, reaper, "coordinator", *REALTIME)
    assert_completed(killed)
    assert "coordinator (pid" in killed.output and "restarted as pid" in killed.output
    (lost,) = faults(killed, "coordinator", "lost")
    (rejoined,) = faults(killed, "coordinator", "rejoined")
    assert rejoined["tick"] > lost["tick"] and rejoined["recovered_after_s"] > 0
    held = {f["observer"]: f for f in faults(killed, "coordinator", "held")}
    resumed = {f["observer"]: f for f in faults(killed, "coordinator", "resumed")}
    fallback = {f["observer"]: f for f in faults(killed, "coordinator", "fallback")}
    # each agent held once and resumed once, with the world's loss and rejoin between
    assert len(faults(killed, "coordinator", "held")) == len(held) == 4, killed.analysis
    assert len(faults(killed, "coordinator", "resumed")) == len(resumed) == 4, killed.analysis
    assert set(held) == set(resumed) == AGENTS and set(fallback) <= AGENTS
    for agent in AGENTS:
        assert 0 <= held[agent]["detected_after_s"] < 1.0
        # with the world's notice or before: the agent says it at its next command, on the
        # latest state it has, and it commands at its own rate (a few ticks apart here)
        assert held[agent]["tick"] <= lost["tick"] + LAG_TICKS
        assert resumed[agent]["tick"] >= rejoined["tick"]  # once the world counts on it
        if agent in fallback:
            assert held[agent]["tick"] < fallback[agent]["tick"] < resumed[agent]["tick"]
    assert_nobody_collided(killed)
    run = killed.run
    assert killed.analysis["incomplete_ticks"] <= 1  # the tick of the loss may lack its r_k
    assert np.isfinite(run.r_k).all() and int(run.tick[-1]) > rejoined["tick"]
