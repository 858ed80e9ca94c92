"""``swarm sweep --scheduler``: the points as tasks on a real Dask cluster (a ``dask
scheduler`` and two ``dask worker`` processes on localhost), with the same JSON as the same
sweep run locally."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cli.test_sweep import PAIR
from tests.processes import Reaper, free_port

distributed = pytest.importorskip("distributed")

DASK = shutil.which("dask", path=str(Path(sys.executable).parent))


def sweep(*args: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "sweep", *args, "--json", "--no-progress"],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout)


@pytest.fixture
def cluster(reaper: Reaper, tmp_path: Path) -> str:
    assert DASK is not None, "the dask command comes with distributed"
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    common = {"cwd": tmp_path, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    reaper.start(
        [
            DASK,
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-dashboard",
            "--no-show",
        ],
        **common,
    )
    for _ in range(2):
        reaper.start(
            [
                DASK,
                "worker",
                address,
                "--nworkers",
                "1",
                "--nthreads",
                "1",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
            ],
            **common,
        )
    with distributed.Client(address, timeout="60s") as client:
        client.wait_for_workers(2, timeout=120)
    return address


def test_a_sweep_on_a_dask_cluster_equals_the_local_sweep(cluster: str, tmp_path: Path) -> None:
    scenario = tmp_path / "pair.toml"
    scenario.write_text(PAIR)
    args = [
        str(scenario),
        "--latency",
        "state=0,20,60ticks",
        "--loss",
        "10%",
        "--seeds",
        "2",
        "--duration",
        "6",
        "--window",
        "3",
    ]
    local = sweep(*args, "--jobs", "2")
    remote = sweep(*args, "--scheduler", cluster)
    assert remote == local
    assert len(remote["points"]) == 6 and len(remote["aggregates"]) == 3
    assert {p["verdict"] for p in remote["points"]} <= {
        "ok",
        "oscillates",
        "split",
        "diverges",
        "unjudged",
    }


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path) -> None:
    scenario = tmp_path / "pair.toml"
    scenario.write_text(PAIR)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm.cli",
            "sweep",
            str(scenario),
            "--latency",
            "state=0ticks",
            "--duration",
            "2",
            "--scheduler",
            f"tcp://127.0.0.1:{free_port()}",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "--scheduler" in done.stderr
