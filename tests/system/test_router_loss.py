"""The router's row of the fault policy (issue 14, docs/reliability.md "Router lost"), with
real processes and kill -9: the nodes wait for the router, reconnect when it is back and
resume; lockstep resumes where it stopped, bit for bit the reference; in realtime the robots
whose commands stop brake; a router that does not return ends each node with one line."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.metrics import analyze
from swarm.trace.reader import read_run
from tests.processes import LiveRun, Reaper, assert_a_prefix_of_the_reference
from tests.system.test_node_loss import LONG
from tests.system.test_secure_faults import resumed_and_on

pytestmark = pytest.mark.timeout(300)

SWARM = [sys.executable, "-m", "swarm.cli"]
NODES = ("world", "coordinator", "recorder", "agent#0", "agent#1", "agent#2", "agent#3")
OUTAGE_S = 3.0  # realtime: how long the router stays away, past the world's command timeout


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def node_pids(output: str) -> dict[str, int]:
    match = re.search(r"\d+ node processes \(.*?\): (.*)", output)
    assert match, output
    return {name: int(pid) for name, pid in (p.split("=") for p in match.group(1).split(", "))}


def started_run(*args: str) -> tuple[subprocess.Popen[str], list[str]]:
    """``swarm run ARGS``, once the world has made progress (the router is then mid-run)."""
    launcher = subprocess.Popen(
        [*SWARM, "run", *args, "--no-analysis"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[str] = []
    for line in launcher.stderr:  # type: ignore[union-attr]
        lines.append(line)
        if line.startswith("progress:"):
            break
    return launcher, lines


def finish(launcher: subprocess.Popen[str], lines: list[str]) -> str:
    try:
        _, rest = launcher.communicate(timeout=180)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    return "".join(lines) + rest


def router(endpoint: str) -> subprocess.Popen[str]:
    """A ``swarm router`` of the test's own, once it listens."""
    proc = subprocess.Popen(
        [*SWARM, "router", f"--listen={endpoint}"], stderr=subprocess.PIPE, text=True
    )
    for line in proc.stderr:  # type: ignore[union-attr]
        if line.startswith("router listening on"):
            return proc
    raise AssertionError(f"the router did not come up on {endpoint}")


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def each_node_said(output: str, text: str) -> list[str]:
    """The nodes that did not log ``text``."""
    return [n for n in NODES if not re.search(rf"^\[{re.escape(n)}\] {text}", output, re.M)]


# Without a channel model paper-fig5 senses nothing for its first 40 s: only states and
# commands flow. With one, every agent sends its repulsion and the coordinator its r_k every
# tick, so each kind of message is in flight when the router dies.
@pytest.mark.parametrize("channel", [(), ("--latency", "rk=2ticks")], ids=["plain", "rk-delay"])
def test_a_lockstep_run_resumes_after_a_kill_9_of_the_router_equal_to_the_reference(
    tmp_path: Path, reaper: Reaper, channel: tuple[str, ...]
) -> None:
    trace = tmp_path / "run.mcap"
    run = LiveRun(reaper, ["paper-fig5", *LONG, *channel, "-o", str(trace), "--no-analysis"])
    run.progressed()
    router_pid = run.kill("router")
    resumed_and_on(run)
    output = run.interrupt()
    assert run.returncode == 130, output
    assert f"the router (pid {router_pid}) exited with status -9; restarting it" in output
    assert not each_node_said(output, "lost the connection to the router; waiting"), output
    assert not each_node_said(output, r"resumed after [\d.]+ s without the router"), output
    assert "error:" not in output, output
    away = [float(s) for s in re.findall(r"resumed after ([\d.]+) s without the router", output)]
    print(f"router lost to resumed: {min(away):.2f}-{max(away):.2f} s over {len(away)} nodes")
    assert_a_prefix_of_the_reference(trace, ["paper-fig5", *channel], tmp_path)
    # a resend that a receiver already holds is dropped as a copy, never rejected (a node
    # logs its first rejection of each reason, and counts them in its tally)
    assert "rejected (" not in output, output
    assert analyze(trace).rejected.total == 0
    # the world's fault events: the router lost at a tick and back after a positive time
    (lost, back) = [f for f in read_run(trace).faults if f["node"] == "router"]
    assert (lost["kind"], back["kind"]) == ("lost", "rejoined"), (lost, back)
    assert 0 < lost["tick"] <= back["tick"] and back["recovered_after_s"] > 0, (lost, back)


def test_a_router_that_does_not_return_ends_each_node_after_the_router_timeout(
    tmp_path: Path,
) -> None:
    endpoint = free_endpoint()
    own = router(endpoint)  # not the launcher's: nobody restarts it
    try:
        launcher, lines = started_run(
            "paper-fig5", "--duration", "120", "-o", str(tmp_path / "run.mcap"),
            "--connect", endpoint, "--router-timeout", "2",
        )  # fmt: skip
        os.kill(own.pid, signal.SIGKILL)
        output = finish(launcher, lines)
    finally:
        stop(own)
    assert launcher.returncode == 1, output
    said = r"error: lost the connection to the router, which did not return within 2 s"
    assert not each_node_said(output, said), output
    assert "Traceback" not in output, output


def test_a_realtime_run_brakes_the_robots_while_the_router_is_away_and_then_goes_on(
    tmp_path: Path,
) -> None:
    endpoint, trace = free_endpoint(), tmp_path / "run.mcap"
    own = router(endpoint)
    try:
        launcher, lines = started_run(
            "paper-fig5", "--mode", "realtime", "--duration", "15", "-o", str(trace),
            "--connect", endpoint,
        )  # fmt: skip
        os.kill(own.pid, signal.SIGKILL)
        own.wait()
        time.sleep(OUTAGE_S)  # the fault's length, not a timed assertion
        own = router(endpoint)
        output = finish(launcher, lines)
    finally:
        stop(own)
    assert launcher.returncode == 0, output
    assert not each_node_said(output, r"resumed after [\d.]+ s without the router"), output
    assert "messages lost while the router was away" in output, output
    run = read_run(trace)
    gap = int(np.argmax(np.diff(run.tick)))  # the last tick recorded before the outage
    dt = run.config["sim"]["dt"]
    assert (run.tick[gap + 1] - run.tick[gap]) * dt > OUTAGE_S - 1.0, run.tick[gap : gap + 2]
    speed = np.linalg.norm(run.v, axis=2)  # (T, N)
    before, after = speed[gap], speed[gap + 1]
    print(f"speed before the outage {before.round(2)}, after {after.round(2)} m/s")
    # 1 s of the last command, then >= 1 s of u = -m v / 1 s: at most e^-1 of the speed
    assert np.all(after < 0.5 * before), (before, after)
    assert run.n_ticks - (gap + 1) > 100  # and the run went on under control


@pytest.mark.parametrize(
    ("flag", "env"),
    [(("--router-timeout", "-1"), {}), (("--router-timeout", "nan"), {}),
     ((), {"SWARM_ROUTER_TIMEOUT": "abc"})],
    ids=["negative", "nan", "env"],
)  # fmt: skip
def test_a_bad_router_timeout_is_one_line_and_status_2(
    flag: tuple[str, ...], env: dict[str, str]
) -> None:
    done = subprocess.run(
        [*SWARM, "agent", "--run-id", "x", "--connect", "tcp/127.0.0.1:1", *flag],
        capture_output=True, text=True, timeout=60, env={**os.environ, **env},
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "router" in done.stderr.lower()
