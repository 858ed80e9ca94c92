"""Real processes for the tests: the ``swarm`` CLI as a child, nodes by hand, a free port, a
``swarm run`` interrupted once under way, and the reaper that ends what a test started.

Shared by tests/nodes/ and tests/system/ (and imported as ``tests.processes``, like
tests/strategies.py); the ``reaper`` fixture that owns a :class:`Reaper` is in tests/conftest.py.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from swarm.trace.reader import read_run
from swarm.wire.keys import topic_kind
from swarm.wire.messages import DATA_KINDS

SWARM = [sys.executable, "-m", "swarm.cli"]
RUN_TIMEOUT_S = 120
# What a process group is given to end on SIGTERM at a test's end (a launcher stops its
# nodes in that time) before SIGKILL.
REAP_GRACE_S = 10.0


def free_port() -> int:
    """A TCP port on loopback that nothing listens on (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Reaper:
    """Starts processes, each in its own process group, and ends every group left when the
    test ends (passed or failed): SIGTERM first, so a launcher stops its nodes, then SIGKILL.

    A group outlives its leader (a launcher's children, a node's threads in a zygote), so the
    groups are signalled even when the process started here has already exited."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen[str]] = []

    def start(self, argv: list[str], **popen: Any) -> subprocess.Popen[str]:
        proc: subprocess.Popen[str] = subprocess.Popen(
            argv, start_new_session=True, text=True, **popen
        )
        self._procs.append(proc)
        return proc

    def reap(self) -> None:
        for proc in self._procs:
            _signal_group(proc, signal.SIGTERM)
        for proc in self._procs:
            try:
                proc.communicate(timeout=REAP_GRACE_S)
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.communicate()
        for proc in self._procs:  # what ignored SIGTERM after its leader had gone
            _signal_group(proc, signal.SIGKILL)


def _signal_group(proc: subprocess.Popen[str], signum: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signum)  # the group's id is its leader's pid (start_new_session)


class InterruptedRun:
    """``swarm run ARGS``, started and read on stderr up to its first ``progress:`` line (the
    world's first report: every node is up and ticking), to be interrupted as Ctrl-C would.

    Its stdout is not read. If a test fails before :meth:`interrupt`, the reaper ends it."""

    def __init__(self, reaper: Reaper, args: list[str]) -> None:
        self.proc = reaper.start(
            [*SWARM, "run", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        self._lines: list[str] = []
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._lines.append(line)
            if line.startswith("progress:"):
                break

    def interrupt(self, timeout: float = 60.0) -> str:
        """SIGINT to the launcher alone; its whole stderr, once it has ended."""
        self.proc.send_signal(signal.SIGINT)
        _, rest = self.proc.communicate(timeout=timeout)
        return "".join(self._lines) + rest

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode


def node_env(port: int, run: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(SWARM_CONNECT=f"tcp/127.0.0.1:{port}", SWARM_RUN=run, OPENBLAS_NUM_THREADS="1")
    return env


def start(args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*SWARM, *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def stop_all(procs: list[subprocess.Popen[str]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def router(port: int) -> subprocess.Popen[str]:
    proc = start(["router", f"--listen=tcp/127.0.0.1:{port}"])
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "router listening" in line, line
    return proc


def swarm_run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SWARM, "run", *args, "--no-progress"],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )


def simulate(out: Path, args: list[str]) -> Path:
    done = subprocess.run(
        [*SWARM, "simulate", *args, "-o", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stderr
    return out


def max_position_deviation(a: Path, b: Path) -> float:
    done = subprocess.run([*SWARM, "compare", str(a), str(b), "--json"], capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    body = json.loads(done.stdout)
    assert body["common_ticks"] == body["ticks_a"] == body["ticks_b"] > 0
    return float(body["position"]["max"])


def node_pids(output: str) -> dict[str, int]:
    match = re.search(r"(\d+) node processes \(.*?\): (.*)", output)
    assert match, output
    pids = dict(item.split("=") for item in match.group(2).split(", "))
    assert len(pids) == int(match.group(1))
    return {name: int(pid) for name, pid in pids.items()}


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie of ours would still answer; the launcher reaps its children
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] == "Z"


def channel_layout(trace: Path) -> dict[str, int]:
    """Messages per wire channel, keyed by topic (the key without the run id), no "/"."""
    counts = read_run(trace).channel_counts
    return {k.lstrip("/"): n for k, n in counts.items() if topic_kind(k)[1] in DATA_KINDS}
