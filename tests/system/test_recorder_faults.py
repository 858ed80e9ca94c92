"""Recorder faults with real processes: killed, stopped, an unwritable trace, a full disk."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import uuid
from pathlib import Path

import pytest

from tests.processes import SWARM, LiveRun, Reaper, gone

pytestmark = pytest.mark.timeout(240)


def analyze_json(trace: Path) -> dict:
    done = subprocess.run([*SWARM, "analyze", str(trace), "--json"], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


# 30 s of sim time: the signal comes with the first progress line (2 s of wall time into the
# ticking, tick ~1,000-2,000 here), and the run goes on past it to its end.
RUN = ["paper-fig5", "--duration", "30", "--no-analysis"]
TICKS = 3000


def signalled_recorder(tmp_path: Path, reaper: Reaper, signum: int) -> tuple[LiveRun, str]:
    """The run, with the recorder sent ``signum`` at the first progress line, to its end."""
    run = LiveRun(reaper, [*RUN, "-o", str(tmp_path / "run.mcap")])
    at = run.progressed()
    assert at < TICKS - 500, "the run must go on well past the signal"
    run.kill("recorder", signum)
    return run, run.finish()


def test_kill_9_of_the_recorder_leaves_a_readable_trace(tmp_path: Path, reaper: Reaper) -> None:
    trace = tmp_path / "run.mcap"
    run, output = signalled_recorder(tmp_path, reaper, signal.SIGKILL)
    # the run goes on without its observer (a new recorder writes run.part2.mcap:
    # tests/system/test_recorder_restart.py)
    assert run.returncode == 0, output
    assert f"[world] {TICKS} ticks in" in output, output
    assert "left the run at tick" not in output and "did not confirm" not in output
    assert all(gone(pid) for pid in run.pids.values()), output
    result = analyze_json(trace)
    assert result["truncated"] is True and result["ticks"] > 0


def test_sigterm_to_the_recorder_closes_a_complete_file(tmp_path: Path, reaper: Reaper) -> None:
    trace = tmp_path / "run.mcap"
    run, output = signalled_recorder(tmp_path, reaper, signal.SIGTERM)
    assert run.returncode == 0, output  # the run went on; a restarted recorder took over
    assert f"[world] {TICKS} ticks in" in output, output
    assert "restarted it" in output and (tmp_path / "run.part2.mcap").is_file(), output
    result = analyze_json(trace)
    assert result["truncated"] is False and result["ticks"] > 0


def test_an_unwritable_trace_path_stops_before_any_node_starts(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    done = subprocess.run([*SWARM, "run", "paper-fig5", "-o", str(blocker / "run.mcap")],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().count("\n") == 0 and "run.mcap" in done.stderr
    assert "node processes" not in done.stderr


@pytest.fixture
def small_disk(tmp_path: Path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mount = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mount.mkdir()
    # 2 MiB: a 300 s run's trace needs several times that, and the first second's flushed
    # chunks (with the typed Foxglove channels, ~0.5 MB) fit before the disk is full
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_is_one_line_status_2_and_a_readable_trace(small_disk: Path) -> None:
    trace = small_disk / "run.mcap"
    done = subprocess.run(
        [*SWARM, "run", "paper-fig5", "--duration", "300", "-o", str(trace), "--no-progress"],
        capture_output=True, text=True, timeout=200,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "No space left on device" in done.stderr
    assert "Traceback" not in done.stderr
    result = analyze_json(trace)
    assert result["truncated"] is True and result["ticks"] > 0
