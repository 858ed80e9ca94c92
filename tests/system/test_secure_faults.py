"""Faults in the secure profile with real processes (issues 14 and 16): kill -9 of the router
or of an agent during ``swarm run --secure``. The launcher restarts the router with the run's
certificates and ACL and every node reconnects over mTLS, the run then equal to the
reference; a restarted agent gets its own certificate (the launcher's ``--cert=agent-{i}``)
and takes its own robot's slot again."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.system.test_node_loss import (
    assert_nobody_collided,
    faults,
    gone,
    run_and_kill,
)

pytestmark = pytest.mark.timeout(420)

SWARM = [sys.executable, "-m", "swarm.cli"]
# run_and_kill's paper-fig5 (r_beta = 250 m, so r_k flows every tick), 40 s of sim time:
# the kill comes with the first progress line, the router is back within a second or two
DURATION = ["--duration", "40"]
TICKS = 4000
TLS_ROUTER = "(secure profile: mTLS, the ACL of run"


def test_a_secure_run_resumes_after_a_kill_9_of_the_router_equal_to_the_reference(
    tmp_path: Path,
) -> None:
    killed = run_and_kill(tmp_path, "router", "--secure", *DURATION)
    out = killed.output
    assert killed.status == 0, out
    assert "(tls)" in out, out
    assert f"the router (pid {killed.pids['router']}) exited with status -9; restarting" in out
    # the restarted router listens on TLS with the run's certificates and ACL, as the first
    listening = [line for line in out.splitlines() if line.startswith("[router] router listening")]
    assert len(listening) == 2 and all(
        "on tls/" in line and TLS_ROUTER in line for line in listening
    ), listening
    nodes = ["world", "coordinator", "recorder", *(f"agent#{i}" for i in range(4))]
    for node in nodes:  # each node reconnected (over mTLS: the router takes nothing else)
        assert f"[{node}] resumed after" in out, (node, out)
    assert "error:" not in out and "(incomplete run)" not in out, out
    assert f"[world] {TICKS} ticks in" in out, out
    assert all(gone(pid) for pid in killed.pids.values()), out
    (lost,) = faults(killed, "router", "lost")
    (back,) = faults(killed, "router", "rejoined")
    assert 0 < lost["tick"] <= back["tick"] and back["recovered_after_s"] > 0
    reference = tmp_path / "reference.mcap"
    done = subprocess.run(
        [*SWARM, "simulate", "paper-fig5", *DURATION, "--set", "controller.r_beta=250.0",
         "-o", str(reference), "--no-progress"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    compared = subprocess.run(
        [*SWARM, "compare", str(tmp_path / "run.mcap"), str(reference)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert compared.returncode == 0 and "runs are identical" in compared.stdout, compared.stdout


def test_a_secure_agent_killed_restarts_with_its_own_certificate_and_rejoins(
    tmp_path: Path,
) -> None:
    killed = run_and_kill(tmp_path, "agent#1", "--secure", *DURATION)
    out = killed.output
    assert killed.status == 0, out
    assert "(tls)" in out and "restarted as pid" in out, out
    # its certificate is agent-1's: the id is the certificate's, so it is robot 1 again
    (lost,) = [f for f in killed.analysis["faults"] if f["kind"] == "lost"]
    assert lost["node"] == "agent/1", killed.analysis["faults"]
    (rejoined,) = faults(killed, "agent/1", "rejoined")
    assert rejoined["tick"] > lost["tick"]
    assert "denied" not in out.lower() and "unauthorized" not in out.lower(), out
    assert f"[world] {TICKS} ticks in" in out and "(incomplete run)" not in out, out
    assert killed.analysis["ticks"] >= TICKS - 10 and not killed.analysis["truncated"]
    assert all(gone(pid) for pid in killed.pids.values()), out
    assert_nobody_collided(killed)
    run = killed.run
    assert run.u is not None
    assert np.isfinite(run.u[run.tick >= rejoined["tick"], 1]).all()  # its commands again
