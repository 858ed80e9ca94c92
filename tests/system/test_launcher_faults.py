"""Faults of the launcher's own processes: the agent zygote killed, a second Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import pytest

from tests.system.test_distributed import SWARM, gone, node_pids

pytestmark = pytest.mark.timeout(180)


def started_run(trace: Path) -> tuple[subprocess.Popen[str], list[str]]:
    """A long lockstep run, once the world reports progress."""
    launcher = subprocess.Popen(
        [*SWARM, "run", "paper-fig5", "--duration", "120", "-o", str(trace), "--no-analysis"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    lines: list[str] = []
    for line in launcher.stderr:  # type: ignore[union-attr]
        lines.append(line)
        if line.startswith("progress:"):
            break
    return launcher, lines


def parent_of(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def finish(launcher: subprocess.Popen[str], lines: list[str]) -> str:
    try:
        _, rest = launcher.communicate(timeout=90)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    return "".join(lines) + rest


def test_kill_9_of_the_agent_zygote_ends_the_run_with_a_reason(tmp_path: Path) -> None:
    launcher, lines = started_run(tmp_path / "run.mcap")
    pids = node_pids("".join(lines))
    zygote = parent_of(pids["agent#0"])
    assert zygote != launcher.pid and all(parent_of(pids[f"agent#{i}"]) == zygote for i in range(4))
    os.kill(zygote, signal.SIGKILL)
    output = finish(launcher, lines)
    assert launcher.returncode == 1, output
    assert f"the agent zygote (pid {zygote}) exited with status -9" in output
    assert "left the run at tick" in output  # the world saw its agents go
    assert all(gone(pid) for pid in pids.values()), output


def test_a_second_ctrl_c_ends_everything_at_once(tmp_path: Path) -> None:
    launcher, lines = started_run(tmp_path / "run.mcap")
    pids = node_pids("".join(lines))
    launcher.send_signal(signal.SIGINT)
    launcher.send_signal(signal.SIGINT)
    output = finish(launcher, lines)
    assert launcher.returncode == 130, output
    assert all(gone(pid) for pid in pids.values()), output


def test_sigterm_to_every_agent_at_once_leaves_no_message_after_a_tally(tmp_path: Path) -> None:
    launcher, lines = started_run(tmp_path / "run.mcap")
    pids = node_pids("".join(lines))
    for i in range(4):
        os.kill(pids[f"agent#{i}"], signal.SIGTERM)
    output = finish(launcher, lines)
    assert launcher.returncode == 1, output
    # Each agent stops on its signal, or, if the world's end (the first agent to go ends the
    # run) reaches it before its own signal is handled, ends the run as asked: both close
    # with a tally, and nothing may follow it.
    agents_closing = [
        line for line in output.splitlines()
        if line.startswith("[agent#") and ("stopped by SIGTERM" in line or "] done;" in line)
    ]  # fmt: skip
    assert len(agents_closing) == 4 and "stopped by SIGTERM" in output, output
    # a message after its tally would be one more recorded than the tally says were sent:
    # the recorder would report "still missing: KEY: sent N, recorded N + 1"
    assert "still missing" not in output and "(incomplete run)" in output
    assert all(gone(pid) for pid in pids.values()), output
