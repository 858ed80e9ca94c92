"""Traces for Foxglove (issue 17), read back with the ``mcap`` package, from real runs:
``swarm simulate`` and a lockstep ``swarm run`` (its n + 4 processes), each started here as a
subprocess with its own run id.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

SWARM = [sys.executable, "-m", "swarm.cli"]
RUN_TIMEOUT_S = 180
DURATION = "2"


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [*SWARM, *args, "--no-progress"],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "sim.mcap"
    _run(
        ["simulate", "paper-fig5", "--duration", DURATION, "--run-id", "fox-sim-a", "-o", str(out)]
    )
    return out


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    _run(["run", "paper-fig5", "--duration", DURATION, "--run-id", "fox-run-b", "-o", str(out),
          "--no-analysis"])  # fmt: skip
    return out


def _metadata(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        return next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "swarm.run")


def _messages(path: Path) -> list[tuple[object, object, object]]:
    with path.open("rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


@pytest.mark.timeout(RUN_TIMEOUT_S * 2)
@pytest.mark.parametrize("which", ["simulated", "lockstep"])
def test_log_time_is_the_sim_time_of_the_tick(which: str, request: pytest.FixtureRequest) -> None:
    import msgpack

    path: Path = request.getfixturevalue(which)
    assert _metadata(path)["timeline"] == "sim"
    checked = 0
    for _schema, channel, message in _messages(path):
        if channel.message_encoding != "msgpack":  # type: ignore[attr-defined]
            continue
        header = msgpack.unpackb(message.data)  # type: ignore[attr-defined]
        assert message.log_time == round(header["t"] * 1e9)  # type: ignore[attr-defined]
        assert message.publish_time == header["stamp_ns"]  # type: ignore[attr-defined]
        checked += 1
    assert checked > 200
