"""Real processes for the tests: the ``swarm`` CLI as a child, nodes by hand, a free port, a
``swarm run`` interrupted once under way, and the reaper that ends what a test started.

Shared by tests/nodes/ and tests/system/ (and imported as ``tests.processes``, like
tests/strategies.py); the ``reaper`` fixture that owns a :class:`Reaper` is in tests/conftest.py.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from swarm.trace.reader import read_run
from swarm.transport.queues import get_within
from swarm.wire.keys import topic_kind
from swarm.wire.messages import DATA_KINDS

SWARM = [sys.executable, "-m", "swarm.cli"]
# The longest a whole `swarm run` of a test may take: a hang's limit, not a speed (the longest
# run by design, the 80 s realtime one, started under CI's load in up to a minute).
RUN_TIMEOUT_S = 300
# What a process group is given to end on SIGTERM at a test's end (a launcher stops its
# nodes in that time) before SIGKILL.
REAP_GRACE_S = 10.0
# What a hung run's processes are given to print their stacks (SIGUSR1) before SIGINT.
STACKS_S = 2.0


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


# How long a test waits for the next line it expects from a run: generous, because a loaded
# machine (CI with other jobs, a CPU hog) may run the nodes at a fraction of their speed, and
# a hang still fails within the test's own timeout.
LINE_TIMEOUT_S = 180.0
# A run's progress lines: "progress: tick K/TOTAL, ..." every 2 s of wall time.
PROGRESS = re.compile(r"^progress: tick (?P<tick>\d+)/")


class LiveRun:
    """``swarm run ARGS`` as a test drives it: its stderr read as it comes (on a thread), the
    test waiting for the lines that say what happened (events, not sleeps), a node of the
    launcher's killed by its name, then the run interrupted as Ctrl-C would or left to end.

    Its stdout is not read. If a test fails before the run has ended, the reaper ends it."""

    def __init__(self, reaper: Reaper, args: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = reaper.start(
            [*SWARM, "run", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env
        )
        self.lines: list[str] = []
        self._unread: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._pids: dict[str, int] | None = None

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._unread.put(line)
        self._unread.put(None)  # the end of its stderr: the launcher has exited

    def expect(
        self, pattern: str | re.Pattern[str], timeout: float = LINE_TIMEOUT_S
    ) -> re.Match[str]:
        """The next line (from here on) that matches ``pattern``; fails if the run ends first."""
        while True:
            try:
                line = get_within(self._unread, timeout)
            except queue.Empty:
                raise AssertionError(
                    f"no line matching {pattern!r} within {timeout:g} s:\n{self.output}"
                ) from None
            if line is None:
                self._unread.put(None)
                raise AssertionError(
                    f"the run ended before a line matching {pattern!r}:\n{self.output}"
                )
            self.lines.append(line)
            match = re.search(pattern, line)
            if match is not None:
                return match

    def progressed(self) -> int:
        """Waits for the next progress line; the tick it reports."""
        return int(self.expect(PROGRESS)["tick"])

    def past(self, tick: int) -> int:
        """Waits for a progress line at or past ``tick``; the tick it reports."""
        while (reported := self.progressed()) < tick:
            pass
        return reported

    @property
    def pids(self) -> dict[str, int]:
        """The launcher's nodes by name (its first line names them, before any node starts)."""
        if self._pids is None:
            named = r"\d+ node processes \("
            seen = [line for line in self.lines if re.search(named, line)]
            self._pids = node_pids(seen[0] if seen else self.expect(named).string)
        return self._pids

    def kill(self, node: str, signum: int = signal.SIGKILL) -> int:
        """``kill -SIGNUM`` of a node, by the launcher's name for it; its pid."""
        pid = self.pids[node]
        os.kill(pid, signum)
        return pid

    def interrupt(self, timeout: float = 60.0) -> str:
        """SIGINT to the launcher alone; its whole stderr, once it has ended."""
        self.proc.send_signal(signal.SIGINT)
        return self.finish(timeout)

    def finish(self, timeout: float = LINE_TIMEOUT_S) -> str:
        """Its whole stderr, once the launcher has ended of itself. One still running after
        ``timeout`` fails the test with its output and, first, every process's stacks."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            dump_stacks(self.proc.pid)
            self.proc.send_signal(signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=REAP_GRACE_S)
            self._reader.join(timeout=REAP_GRACE_S)
            while not self._unread.empty() and (line := self._unread.get_nowait()) is not None:
                self.lines.append(line)
            raise AssertionError(
                f"swarm run still ran after {timeout} s; its stacks and output:\n{self.output}"
            ) from None
        self._reader.join(timeout=timeout)
        while (line := self._unread.get()) is not None:
            self.lines.append(line)
        self._unread.put(None)
        return self.output

    @property
    def output(self) -> str:
        return "".join(self.lines)

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode


class InterruptedRun(LiveRun):
    """``swarm run ARGS``, started and read on stderr up to its first ``progress:`` line (the
    world's first report: every node is up and ticking), to be interrupted as Ctrl-C would."""

    def __init__(self, reaper: Reaper, args: list[str]) -> None:
        super().__init__(reaper, args)
        self.progressed()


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
    """``swarm run`` to its end. One that hangs past RUN_TIMEOUT_S fails the test with its
    output and, first, every process's Python stacks (SIGUSR1): the evidence of the hang."""
    command = [*SWARM, "run", *args, "--no-progress"]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    with subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    ) as proc:
        try:
            out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            dump_stacks(proc.pid)
            proc.send_signal(signal.SIGINT)
            try:
                out, err = proc.communicate(timeout=REAP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
            raise AssertionError(
                f"swarm run {' '.join(args)} still ran after {RUN_TIMEOUT_S} s; its stacks and"
                f" output:\n{err}\n{out}"
            ) from None
    return subprocess.CompletedProcess(command, proc.returncode, out, err)


def dump_stacks(pid: int) -> None:
    """SIGUSR1 to ``pid`` and every process below it: each prints its threads' Python stacks
    on its stderr (swarm.cli.main.entry), which a launcher passes on; then a moment for them."""
    for each in [pid, *descendants(pid)]:
        with contextlib.suppress(ProcessLookupError):
            os.kill(each, signal.SIGUSR1)
    time.sleep(STACKS_S)


def descendants(pid: int) -> list[int]:
    """Every live process below ``pid`` (read from /proc: children's children too)."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        children = parents.get(todo.pop(), [])
        found.extend(children)
        todo.extend(children)
    return found


def simulate(out: Path, args: list[str]) -> Path:
    done = subprocess.run(
        [*SWARM, "simulate", *args, "-o", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stderr
    return out


def assert_a_prefix_of_the_reference(trace: Path, args: list[str], tmp_path: Path) -> None:
    """Every tick of a run (interrupted, so shorter than its scenario) equals the same tick of
    ``swarm simulate ARGS`` run as long: positions and velocities bit for bit, and every
    command the trace holds (the last tick's may be missing, cut by the interrupt)."""
    run = read_run(trace)
    ticks = int(run.tick[-1]) + 1
    assert np.array_equal(run.tick, np.arange(ticks)), "a tick is missing from the run"
    duration = ["--duration", repr(ticks * run.dt)]
    reference = read_run(simulate(tmp_path / "reference.mcap", [*args, *duration]))
    assert reference.tick.size == ticks
    np.testing.assert_array_equal(run.p, reference.p)
    np.testing.assert_array_equal(run.v, reference.v)
    assert run.u is not None and reference.u is not None
    held = np.isfinite(run.u)
    assert held[:-1].all(), "a command before the last tick is missing"
    np.testing.assert_array_equal(run.u[held], reference.u[held])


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
