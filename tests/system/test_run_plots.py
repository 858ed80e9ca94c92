"""`swarm run --plots DIR` records, analyses and plots in one command, one summary."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

Cli = Callable[..., subprocess.CompletedProcess[str]]


@pytest.mark.timeout(150)
def test_run_with_plots_prints_the_summary_once_and_writes_the_figures(
    swarm_cli: Cli, tmp_path: Path
) -> None:
    done = swarm_cli("run", "paper-fig5", "--duration", "2", "--plots", "plots", "--no-progress",
                     timeout=140)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("formation rmse") == 1  # the summary, once
    assert done.stdout.startswith("run paper-fig5")
    for name in ("trajectories", "size", "distances"):
        png = tmp_path / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"swarm run: plot plots/{name}.png" in done.stderr
    assert (tmp_path / "runs" / "paper-fig5.mcap").is_file()
