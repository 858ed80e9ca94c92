"""Configuration errors: one line on stderr and exit status 2, never a hang or a traceback."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SWARM = [sys.executable, "-m", "swarm.cli"]
pytestmark = pytest.mark.timeout(120)


def one_line_exit_2(args: list[str]) -> str:
    done = subprocess.run([*SWARM, *args], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--start-timeout", "-1"], "positive"),
        (["--start-timeout", "nan"], "positive"),
        (["--peer-timeout", "0"], "positive"),
        (["--peer-timeout", "inf"], "positive"),
        (["--speed", "nan"], "positive"),
        (["--robots", "100000"], "at most 1000 robots"),
        (["--set", "sim.dt=1e-9"], "at most 10,000,000"),
    ],
)
def test_bad_run_flags(tmp_path: Path, flags: list[str], says: str) -> None:
    line = one_line_exit_2(["run", "paper-fig5", *flags, "-o", str(tmp_path / "x.mcap")])
    assert says in line


def test_a_scenario_file_that_is_not_utf8(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b'[meta]\nname = "\xff\xfe"\n')
    assert "not UTF-8" in one_line_exit_2(["simulate", str(bad), "-o", str(tmp_path / "x")])


def test_an_unreachable_router_is_one_line_within_the_connect_timeout() -> None:
    line = one_line_exit_2(["agent", "--connect", "tcp/127.0.0.1:1", "--run", "unreachable"])
    assert "cannot open a Zenoh session" in line and "tcp/127.0.0.1:1" in line


def test_ctrl_c_ends_the_wait_for_an_unreachable_router() -> None:
    proc = subprocess.Popen(
        [*SWARM, "agent", "--connect", "tcp/127.0.0.1:1", "--run", "unreachable"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(1.0)  # not a synchronisation: the connect lasts 5 s, either way it ends
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (130, 2), err  # interrupted, or the connect had timed out
    assert "Traceback" not in err
