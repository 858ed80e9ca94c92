"""``--video`` on analyze and simulate (swarm run's: tests/system/test_run_plots.py): the file
is a real video whose frames are counted by decoding it, made with the ffmpeg of the
imageio-ffmpeg wheel while no ffmpeg is on PATH."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest
from PIL import Image

SWARM = [sys.executable, "-m", "swarm.cli"]
SMALL = ["--video-size", "320x180", "--fps", "10", "--video-speed", "2"]


def _swarm(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    # PATH empty: no system ffmpeg can be found, only the one inside the wheel
    env = {k: v for k, v in os.environ.items() if k != "IMAGEIO_FFMPEG_EXE"}
    env["PATH"] = ""
    return subprocess.run(
        [*SWARM, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=180, check=False
    )


@pytest.fixture(scope="module")
def trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("video") / "fig5.mcap"
    done = _swarm(
        "simulate", "paper-fig5", "--duration", "6", "-o", str(path), "-q", cwd=path.parent
    )
    assert done.returncode == 0, done.stderr
    return path


def _frames(path: Path) -> list[np.ndarray]:
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    return [np.frombuffer(f, np.uint8).reshape(height, width, 3) for f in reader]


def test_analyze_writes_an_mp4_of_every_frame(trace: Path, tmp_path: Path) -> None:
    done = _swarm("analyze", str(trace), "--video", "fig5.mp4", *SMALL, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    # 600 ticks, the last at 5.99 s; a frame every 2 / 10 = 0.2 s of sim: 0.0 .. 5.8 s
    assert "video: fig5.mp4 (30 frames, 3.0 s at 10 fps, 2x sim speed)" in done.stdout
    assert imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "fig5.mp4")) == (30, 3.0)
    frames = _frames(tmp_path / "fig5.mp4")
    assert len(frames) == 30 and frames[0].shape == (180, 320, 3)
    # the still shows the robots: tab10's blue (31, 119, 180) of robot 0, and more than
    # the white field with its grid
    blue = np.abs(frames[0].astype(int) - (31, 119, 180)).max(axis=2) < 40
    assert blue.sum() >= 4
    assert len(np.unique(frames[0].reshape(-1, 3), axis=0)) > 50
    assert not np.array_equal(frames[0], frames[-1])  # it moves


def test_simulate_writes_a_gif(tmp_path: Path) -> None:
    done = _swarm(
        "simulate",
        "paper-fig5",
        "--duration",
        "3",
        "-o",
        "t.mcap",
        "--video",
        "t.gif",
        *SMALL,
        "--video-view",
        "whole",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    assert "video: t.gif (15 frames" in done.stdout
    with Image.open(tmp_path / "t.gif") as gif:
        assert gif.n_frames == 15 and gif.size == (320, 180)
    assert done.stderr == ""  # no ffmpeg chatter


def test_quiet_writes_the_video_and_says_nothing(trace: Path, tmp_path: Path) -> None:
    done = _swarm("analyze", str(trace), "--video", "q.gif", *SMALL, "-q", cwd=tmp_path)
    assert (done.returncode, done.stdout, done.stderr) == (0, "", "")
    with Image.open(tmp_path / "q.gif") as gif:
        assert gif.n_frames == 30


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--video", "fig5.avi"], "--video fig5.avi: the file must end in .mp4 or .gif"),
        (["--video", "v.mp4", "--video-size", "big"], "expected WIDTHxHEIGHT"),
        (["--video", "v.mp4", "--fps", "0"], "expected a positive finite number"),
        (["--video", "nodir/sub/v.mp4", "--video-size", "10x10"], "each side from 64"),
    ],
)
def test_bad_video_flags_are_one_line(
    trace: Path, tmp_path: Path, flags: list[str], message: str
) -> None:
    done = _swarm("analyze", str(trace), *flags, cwd=tmp_path)
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing written
