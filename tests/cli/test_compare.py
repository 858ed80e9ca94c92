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


def test_compare_says_why_runs_differ(tmp_path: Path, traces: tuple[Path, Path, Path]) -> None:
    a, _, c = traces
    longer = _simulate(tmp_path / "longer.mcap", "--duration", "2")
    done = _compare(a, longer)
    assert done.returncode == 1
    # the common ticks agree: the reason is the tick ranges, not a deviation
    assert "max |deviation| 0.000e+00" in done.stdout
    assert "why: tick ranges differ: A 0-99 (100 ticks), B 0-199 (200 ticks)" in done.stdout
    assert "why: scenarios differ: sim.duration 1.0 vs 2.0" in done.stdout
    assert "scenarios differ: controller.k_ip_t 1.6 vs 1.7" in _compare(a, c).stdout
    more = _simulate(tmp_path / "five.mcap", "--robots", "5")
    body = json.loads(_compare(a, more, "--json").stdout)
    assert not body["same"] and body["position"]["max"] is None
    assert any(r.startswith("robot counts differ (4 and 5)") for r in body["reasons"])


def test_compare_json_is_json_even_when_a_value_is_missing(
    traces: tuple[Path, Path, Path],
) -> None:
    from dataclasses import asdict, replace

    from swarm.analysis.compare import _json_safe, compare_runs
    from swarm.trace.reader import read_run

    run = read_run(traces[0])
    p = run.p.copy()
    p[5, 0, 0] = float("nan")  # a value present in one run only: an infinite deviation
    comparison = compare_runs(run, replace(run, p=p))
    assert comparison.position.max == float("inf")
    text = json.dumps(_json_safe(asdict(comparison)), allow_nan=False)
    assert "Infinity" not in text and json.loads(text)["position"]["max"] is None
