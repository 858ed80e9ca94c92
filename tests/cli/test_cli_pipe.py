"""A reader that leaves early (``| head``) must not turn into a traceback."""

from __future__ import annotations

import subprocess
import sys


def test_closed_stdout_ends_quietly_with_sigpipe_status() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarm.cli", "scenarios"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None
    proc.stdout.close()  # the reader is gone before the first line is written
    _, stderr = proc.communicate(timeout=60)
    assert stderr == b""
    assert proc.returncode == 141
