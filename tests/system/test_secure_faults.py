"""Faults in the secure profile with real processes (issues 14 and 16): kill -9 of the router
or of an agent during ``swarm run --secure``. The launcher restarts the router with the run's
certificates and ACL and every node reconnects over mTLS, the run then equal to the
reference; a restarted agent gets its own certificate (the launcher's ``--cert=agent-{i}``)
and takes its own robot's slot again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.processes import LiveRun, Reaper, assert_a_prefix_of_the_reference
from tests.system.test_node_loss import (
    LONG,
    RUN,
    assert_interrupted,
    assert_nobody_collided,
    faults,
    rejoined_and_on,
    run_and_kill,
)

pytestmark = pytest.mark.timeout(420)

TLS_ROUTER = "(secure profile: mTLS, the ACL of run"
NODES = ("world", "coordinator", "recorder", *(f"agent#{i}" for i in range(4)))
AFTER_RESUME_TICKS = 300


def resumed_and_on(run: LiveRun) -> None:
    """Until every node has resumed without the router and the run has gone on past that."""
    waiting = set(NODES)
    while waiting:
        waiting.discard(run.expect(r"^\[(?P<node>[^\]]+)\] resumed after")["node"])
    run.past(run.progressed() + AFTER_RESUME_TICKS)


def test_a_secure_run_resumes_after_a_kill_9_of_the_router_equal_to_the_reference(
    tmp_path: Path, reaper: Reaper
) -> None:
    killed = run_and_kill(tmp_path, reaper, "router", "--secure", *LONG, until=resumed_and_on)
    out = killed.output
    assert_interrupted(killed)
    assert "(tls)" in out, out
    assert f"the router (pid {killed.pids['router']}) exited with status -9; restarting" in out
    # the restarted router listens on TLS with the run's certificates and ACL, as the first
    listening = [line for line in out.splitlines() if line.startswith("[router] router listening")]
    assert len(listening) == 2 and all(
        "on tls/" in line and TLS_ROUTER in line for line in listening
    ), listening
    for node in NODES:  # each node reconnected (over mTLS: the router takes nothing else)
        assert f"[{node}] resumed after" in out, (node, out)
    assert "error:" not in out, out
    (lost,) = faults(killed, "router", "lost")
    (back,) = faults(killed, "router", "rejoined")
    assert 0 < lost["tick"] <= back["tick"] and back["recovered_after_s"] > 0
    assert_a_prefix_of_the_reference(tmp_path / "run.mcap", RUN, tmp_path)


def test_a_secure_agent_killed_restarts_with_its_own_certificate_and_rejoins(
    tmp_path: Path, reaper: Reaper
) -> None:
    killed = run_and_kill(tmp_path, reaper, "agent#1", "--secure", *LONG, until=rejoined_and_on)
    out = killed.output
    assert_interrupted(killed)
    assert "(tls)" in out and "restarted as pid" in out, out
    # its certificate is agent-1's: the id is the certificate's, so it is robot 1 again
    (lost,) = [f for f in killed.analysis["faults"] if f["kind"] == "lost"]
    assert lost["node"] == "agent/1", killed.analysis["faults"]
    (rejoined,) = faults(killed, "agent/1", "rejoined")
    assert rejoined["tick"] > lost["tick"]
    assert "denied" not in out.lower() and "unauthorized" not in out.lower(), out
    assert_nobody_collided(killed)
    run = killed.run
    assert run.u is not None
    # its commands again, every tick but maybe the last, whose commands the interrupt may cut
    # (as in test_node_loss)
    after = (run.tick >= rejoined["tick"]) & (run.tick < run.tick[-1])
    assert np.isfinite(run.u[after, 1]).all()
