"""``swarm compare`` on reference traces: identical runs, a perturbed run, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SWARM = [sys.executable, "-m", "swarm.cli"]


def _simulate(path: Path, *extra: str) -> Path:
    subprocess.run(
        [*SWARM, "simulate", "paper-fig5", "--duration", "1", "-o", str(path), "--no-progress",
         *extra],
        check=True, capture_output=True, timeout=120,
    )  # fmt: skip
    return path


@pytest.fixture(scope="module")
def traces(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    d = tmp_path_factory.mktemp("compare")
    a = _simulate(d / "a.mcap")
    b = _simulate(d / "b.mcap")
    # A different controller gain changes the commands from tick 0 and the positions after.
    c = _simulate(d / "c.mcap", "--set", "controller.k_ip_t=1.7")
    return a, b, c


def _compare(a: Path, b: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*SWARM, "compare", str(a), str(b), *extra], capture_output=True,
                          text=True, timeout=60)  # fmt: skip


def test_identical_runs(traces: tuple[Path, Path, Path]) -> None:
    a, b, _ = traces
    done = _compare(a, b, "--json")
    assert done.returncode == 0
    body = json.loads(done.stdout)
    assert body["same"] and body["common_ticks"] == 100
    assert all(body[k]["max"] == 0.0 and body[k]["first_tick"] is None
               for k in ("position", "velocity", "command", "r_k"))  # fmt: skip


def test_different_runs_report_the_first_tick(traces: tuple[Path, Path, Path]) -> None:
    a, _, c = traces
    done = _compare(a, c, "--json")
    assert done.returncode == 1
    body = json.loads(done.stdout)
    assert body["command"]["first_tick"] == 0 and body["command"]["max"] > 0
    assert body["position"]["first_tick"] == 1  # tick 0 is the shared initial state
    assert body["position"]["max"] > 0
    text = _compare(a, c).stdout
    assert "first differs: tick 1" in text and "runs are different" in text
    # a tolerance above the deviation counts as equal
    loose = _compare(a, c, "--tolerance", "1e6")
    assert loose.returncode == 0 and "equal within" in loose.stdout


def test_bad_input_is_one_line_and_status_2(
    tmp_path: Path, traces: tuple[Path, Path, Path]
) -> None:
    done = _compare(tmp_path / "nope.mcap", traces[0])
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr


def test_compare_json_is_strict_json_when_a_deviation_is_infinite() -> None:
    import json as _json

    from swarm.analysis.compare import _finite

    body = {"position": {"max": float("inf"), "first_tick": 3}, "r_k": [1.0, float("-inf")]}
    text = _json.dumps(_finite(body), allow_nan=False)
    assert "Infinity" not in text and _json.loads(text)["position"]["max"] == "missing_in_one"
