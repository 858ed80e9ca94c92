"""Node loss with real processes (issue 14, docs/reliability.md): kill -9 of an agent or of
the coordinator during a lockstep ``swarm run paper-fig5``. The run goes on to its end, the
launcher restarts the node (or, with ``--restart never``, does not), and the trace shows the
fault events, the safe behaviour (the lost robot braked, nobody collided) and the resumed
control."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.node import RK_HOLD_S
from swarm.equations.dynamics import BRAKE_RATE_PER_S
from swarm.trace.reader import RunData, read_run
from tests.processes import PROGRESS, SWARM, LiveRun, Reaper, gone

pytestmark = pytest.mark.timeout(420)

# r_beta = 250 m: robots 0-2 sense an obstacle from the start, so r_k flows every tick and the
# coordinator is on the path. The kill comes with the launcher's first progress line (2 s of
# wall time in). A run that waits for a node to come back is long (600 s of sim time) and
# is interrupted once the node has rejoined and the run has gone on past that: its length in
# wall time is that of the events, whatever the machine's speed.
RUN = ["paper-fig5", "--set", "controller.r_beta=250.0"]
LONG = ["--duration", "600"]
AFTER_REJOIN_TICKS = 300  # how far past the rejoin a run goes before it is interrupted
REJOINED = r"\] (?P<node>\S+) rejoined at tick (?P<tick>\d+)"
# Nobody collided: the paper's robots are points, so the bound is the analysis's own
# collision radius (docs/trace-format.md), and in any case more than a metre, far below the
# ~14 m the formation keeps when nothing fails.
MIN_DISTANCE_M = 1.0


@dataclass(frozen=True)
class Killed:
    status: int
    output: str
    analysis: dict[str, Any]
    run: RunData
    pids: dict[str, int]


def run_and_kill(
    tmp_path: Path,
    reaper: Reaper,
    node: str,
    *flags: str,
    until: Callable[[LiveRun], None] | None = None,
    at: str = PROGRESS.pattern,
) -> Killed:
    """``swarm run`` with ``node`` killed at the first line matching ``at`` (by default the
    first progress line); then, with ``until``, interrupted once ``until`` returns, else left
    to end by itself."""
    trace = tmp_path / "run.mcap"
    run = LiveRun(reaper, [*RUN, "-o", str(trace), "--no-analysis", *flags])
    run.expect(at)
    run.kill(node)
    if until is None:
        output = run.finish()
    else:
        until(run)
        output = run.interrupt()
    status = run.returncode
    assert status is not None
    return killed_run(trace, status, output, run.pids)


def rejoined_and_on(run: LiveRun) -> None:
    """Until a lost node has rejoined and the run has gone AFTER_REJOIN_TICKS past that."""
    rejoined = run.expect(REJOINED)
    run.past(int(rejoined["tick"]) + AFTER_REJOIN_TICKS)


def killed_run(trace: Path, status: int, output: str, pids: dict[str, int]) -> Killed:
    analyzed = subprocess.run(
        [*SWARM, "analyze", str(trace), "--json"], capture_output=True, text=True, check=False
    )
    assert analyzed.returncode == 0, analyzed.stderr
    analysis = json.loads(analyzed.stdout)
    print(f"status {status}, min robot distance {analysis['min_robot_distance']} m, faults:")
    for fault in analysis["faults"]:
        print(f"  {fault}")
    return Killed(status, output, analysis, read_run(trace), pids)


def faults(killed: Killed, node: str, kind: str) -> list[dict[str, Any]]:
    return [f for f in killed.analysis["faults"] if f["node"] == node and f["kind"] == kind]


def assert_nobody_collided(killed: Killed) -> None:
    a = killed.analysis
    assert a["collisions"] == 0, a
    assert a["min_robot_distance"] > max(MIN_DISTANCE_M, a["collision_radius"] or 0.0), a


def assert_completed(killed: Killed, ticks: int) -> None:
    """The run ended by itself after all its ``ticks``, every node gone."""
    assert f"lockstep run of {ticks} ticks" in killed.output, killed.output
    assert "(incomplete run)" not in killed.output, killed.output
    assert killed.analysis["ticks"] >= ticks - 10 and not killed.analysis["truncated"]
    assert all(gone(pid) for pid in killed.pids.values()), killed.output


def assert_interrupted(killed: Killed) -> None:
    """Stopped by Ctrl-C once the test had seen what it waited for: a complete trace up to
    the stop, every node gone."""
    assert killed.status == 130, killed.output
    assert not killed.analysis["truncated"] and killed.analysis["ticks"] > AFTER_REJOIN_TICKS
    assert all(gone(pid) for pid in killed.pids.values()), killed.output


def assert_braked(run: RunData, robot: int, first: int, last: int) -> None:
    """Ticks ``first``..``last`` under the brake: v_{k+1} = (1 - c dt) v_k exactly (eq. 1
    under u = -c m v with a zero-order hold), so its speed fell geometrically."""
    index = {int(k): i for i, k in enumerate(run.tick)}
    v = np.array([run.v[index[k], robot] for k in range(first, last + 2)])
    np.testing.assert_allclose(v[1:], v[:-1] * (1 - BRAKE_RATE_PER_S * run.dt), rtol=1e-9)
    speed = np.linalg.norm(v, axis=1)
    assert speed[-1] <= speed[0] * (1 - BRAKE_RATE_PER_S * run.dt) ** (last + 1 - first) + 1e-12


def robot_of(killed: Killed, lost: dict[str, Any]) -> int:
    return int(lost["node"].removeprefix("agent/"))


def test_kill_9_of_an_agent_is_braked_restarted_and_rejoins(tmp_path: Path, reaper: Reaper) -> None:
    killed = run_and_kill(tmp_path, reaper, "agent#1", *LONG, until=rejoined_and_on)
    assert_interrupted(killed)
    assert "agent#1 (pid" in killed.output and "restarted as pid" in killed.output
    (lost,) = [f for f in killed.analysis["faults"] if f["kind"] == "lost"]
    node = lost["node"]
    (rejoined,) = faults(killed, node, "rejoined")
    assert rejoined["tick"] > lost["tick"] and rejoined["recovered_after_s"] > 0
    assert 0 <= lost["detected_after_s"] < 1.0  # the liveliness token: within a second
    assert_nobody_collided(killed)
    robot = robot_of(killed, lost)
    assert_braked(killed.run, robot, lost["tick"], rejoined["tick"] - 1)
    run = killed.run
    assert run.u is not None
    # control resumed, every tick but maybe the last, whose commands the interrupt may cut
    after = (run.tick >= rejoined["tick"]) & (run.tick < run.tick[-1])
    while_lost = (run.tick > lost["tick"]) & (run.tick < rejoined["tick"])
    assert np.isfinite(run.u[after, robot]).all()
    assert np.isnan(run.u[while_lost, robot]).all()  # the world braked it meanwhile


def test_kill_9_of_the_coordinator_is_held_then_resumed(tmp_path: Path, reaper: Reaper) -> None:
    killed = run_and_kill(tmp_path, reaper, "coordinator", *LONG, until=rejoined_and_on)
    assert_interrupted(killed)
    assert "coordinator (pid" in killed.output and "restarted as pid" in killed.output
    (lost,) = faults(killed, "coordinator", "lost")
    (rejoined,) = faults(killed, "coordinator", "rejoined")
    agents = {f"agent/{i}" for i in range(4)}
    held = faults(killed, "coordinator", "held")
    resumed = faults(killed, "coordinator", "resumed")
    assert {f["observer"] for f in held} == {f["observer"] for f in resumed} == agents
    assert {f["tick"] for f in resumed} == {rejoined["tick"]}
    hold_ticks = round(RK_HOLD_S / killed.run.dt)
    fallback = faults(killed, "coordinator", "fallback")
    if rejoined["tick"] - lost["tick"] > hold_ticks:  # down longer than the hold
        assert {f["observer"] for f in fallback} == agents
        # the hold counts from the last r_k the agent used; its `held` event is stamped with
        # the tick it noticed the loss on, which may be that one or the one before
        assert all(f["tick"] - h["tick"] in (hold_ticks, hold_ticks + 1) for f, h in zip(
            sorted(fallback, key=lambda f: f["observer"]),
            sorted(held, key=lambda f: f["observer"]), strict=True))  # fmt: skip
    else:
        assert not fallback
    assert_nobody_collided(killed)
    # every tick has the r_k the agents used: held, r_0^alpha, then the restarted one's
    run = killed.run
    # from the agents' `held` to the state saying so, the reader fills in the held r_k too:
    # no tick inside the run is missing, only the last may be, cut by the interrupt
    inside = set(range(int(run.tick[0]), int(run.tick[-1]) + 1)) - set(run.tick.tolist())
    assert not inside and killed.analysis["incomplete_ticks"] <= 1
    assert np.isfinite(run.r_k).all() and int(run.tick[-1]) > rejoined["tick"]


def test_with_restart_never_a_lost_agent_brakes_and_the_run_completes(
    tmp_path: Path, reaper: Reaper
) -> None:
    # 40 s of sim time, so that the run goes on without the agent for thousands of ticks
    # after the kill (2 s of wall time into the ticking), to its end: the world waits for no
    # lost agent. (A kill before the first progress is a start-up failure: the launcher then
    # stops the run.)
    killed = run_and_kill(tmp_path, reaper, "agent#2", "--restart", "never", "--duration", "40")
    assert killed.status == 1, killed.output  # a node failed, and nothing replaced it
    assert "restarted as pid" not in killed.output
    assert "exited with status -9" in killed.output
    (lost,) = [f for f in killed.analysis["faults"] if f["kind"] == "lost"]
    assert [f["kind"] for f in killed.analysis["faults"]] == ["lost"]
    assert_completed(killed, 4000)
    assert lost["tick"] < 3000, "the run must go on well past the kill"
    assert_nobody_collided(killed)
    last = int(killed.run.tick[-1])
    assert_braked(killed.run, robot_of(killed, lost), lost["tick"], last - 1)
