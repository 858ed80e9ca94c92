"""`swarm run --plots DIR --video FILE` records, analyses, plots and films in one command,
one summary."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest
from PIL import Image

Cli = Callable[..., subprocess.CompletedProcess[str]]


@pytest.mark.timeout(150)
def test_run_with_plots_prints_the_summary_once_and_writes_the_figures_and_video(
    swarm_cli: Cli, tmp_path: Path
) -> None:
    video = ["--video", "run.gif", "--fps", "5", "--video-speed", "1", "--video-size", "160x96"]
    done = swarm_cli(
        "run",
        "paper-fig5",
        "--duration",
        "2",
        "--plots",
        "plots",
        "--no-progress",
        *video,
        timeout=140,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("formation rmse") == 1  # the summary, once
    assert done.stdout.startswith("run paper-fig5")
    for name in ("trajectories", "size", "distances"):
        png = tmp_path / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"swarm run: plot plots/{name}.png" in done.stderr
    assert (tmp_path / "runs" / "paper-fig5.mcap").is_file()
    # 200 ticks to 1.99 s, a frame every 0.2 s of sim: 0.0 .. 1.8 s
    assert "swarm run: video: run.gif (10 frames, 2.0 s at 5 fps, 1x sim speed)" in done.stderr
    with Image.open(tmp_path / "run.gif") as gif:
        assert gif.n_frames == 10 and gif.size == (160, 96)
