"""``swarm sweep``: flags, the grid, the JSON, determinism, and a critical delay known by
construction (two robots, whose theory is a closed form: docs/latency.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.analysis.metrics import EXTRA_KEYS, KEYS
from swarm.analysis.netstats import latency_stats
from swarm.analysis.sweep import (
    DelayAxis,
    LossAxis,
    SweepError,
    grid,
    parse_delay_list,
    parse_loss_list,
)
from swarm.cli import main
from swarm.cli.sweep import JSON_KEYS

# Two robots 22 m apart (the equilibrium is 20 m), no obstacles, a far target. The theory's
# critical state delay for the pair is 0.3371 s, first unstable at 34 ticks (dt = 0.01).
PAIR = """
[meta]
name = "pair"

[sim]
dt = 0.01
duration = 40.0

[robots]
positions = [[0.0, 0.0], [22.0, 0.0]]

[target]
position = [1000.0, 0.0]
"""

POINT_KEYS = {
    "index", "delay_channel", "delay_s", "delay_ticks", "delays_s", "loss_channel", "loss",
    "seed", "latency", "window_s", "window_ticks", "oscillation_m", "oscillation_limit_m",
    "window_components", "fewest_components_before", "verdict", "trace",
}  # fmt: skip


@pytest.fixture
def pair(tmp_path: Path) -> str:
    path = tmp_path / "pair.toml"
    path.write_text(PAIR)
    return str(path)


def sweep_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    assert main(["sweep", *args, "--json", "--no-progress", "--jobs", "1"]) == 0
    return json.loads(capsys.readouterr().out)


def test_delay_and_loss_lists_parse() -> None:
    assert parse_delay_list("state=0,5,10,25ticks") == DelayAxis("state", (0, 5, 10, 25), "ticks")
    rk = parse_delay_list("rk=0,50,100ms")
    assert rk.channel == "rk" and rk.unit == "s"
    assert rk.values == pytest.approx((0.0, 0.05, 0.1))
    assert parse_delay_list("command=1s,2s").values == (1.0, 2.0)
    assert parse_loss_list("0,5,10%", "state") == LossAxis("state", (0.0, 0.05, 0.1))
    assert parse_loss_list("rk=0,0.5", "state") == LossAxis("rk", (0.0, 0.5))


@pytest.mark.parametrize(
    "text",
    ["state", "state=", "state=0,5", "state=0,,5ticks", "warp=0,5ticks", "state=0,5s,10ms",
     "state=a,5ticks", "state=5,5ticks", "state=-1,5ticks"],
)  # fmt: skip
def test_bad_delay_lists_are_refused(text: str) -> None:
    with pytest.raises(SweepError, match="--latency"):
        parse_delay_list(text)


@pytest.mark.parametrize("text", ["", "0,150%", "x=0,5%", "0,a", "0,1.5", "5,5%"])
def test_bad_loss_lists_are_refused(text: str) -> None:
    with pytest.raises(SweepError, match="--loss"):
        parse_loss_list(text, "state")


@pytest.mark.parametrize(
    "flags",
    [["--latency", "state=0,5"], ["--latency", "state=0,5furlongs"], ["--loss", "0,200%"],
     ["--latency", "nope=1,2ticks"], ["--latency", "state=1ticks", "--seeds", "0"], []],
)  # fmt: skip
def test_bad_sweep_flags_are_one_line_and_exit_2(
    pair: str, flags: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sweep", pair, *flags, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("swarm: error: --")


def test_a_bad_list_through_the_real_cli_is_one_line_and_exit_2(pair: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "sweep", pair, "--latency", "state=0,5,10"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "--latency" in done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""


def test_the_grid_is_every_combination_seed_fastest() -> None:
    points = grid(
        [DelayAxis("state", (0.0, 10.0, 20.0), "ticks"), DelayAxis("rk", (0.0, 5.0), "ticks")],
        LossAxis("state", (0.0, 0.1)),
        [7, 8],
    )
    assert len(points) == 3 * 2 * 2 * 2
    assert [p.index for p in points] == list(range(24))
    assert [p.seed for p in points[:4]] == [7, 8, 7, 8]
    assert points[1].latency_flags() == ["state=0ticks", "rk=0ticks"]
    assert points[-1].latency_flags() == ["state=20ticks,loss=0.1", "rk=5ticks"]
    with pytest.raises(SweepError, match="swept twice"):
        grid([DelayAxis("state", (1.0,), "ticks")] * 2, None, [0])


def test_json_has_the_documented_keys_and_one_point_per_grid_point(
    pair: str, capsys: pytest.CaptureFixture[str]
) -> None:
    result = sweep_json(
        capsys, pair, "--latency", "state=0,10ticks", "--loss", "0,10%", "--seeds", "2",
        "--duration", "2", "--window", "1",
    )  # fmt: skip
    assert set(result) == set(JSON_KEYS)
    assert len(result["points"]) == 2 * 2 * 2
    for point in result["points"]:
        assert set(point) == set(KEYS) | set(EXTRA_KEYS) | POINT_KEYS
    assert [(p["delay_ticks"], p["loss"], p["seed"]) for p in result["points"][:3]] == [
        (0, 0.0, 0), (0, 0.0, 1), (0, 0.1, 0),
    ]  # fmt: skip
    assert result["points"][4]["delay_s"] == pytest.approx(0.1)
    assert set(result["predicted_critical_delay"]) >= {"seconds", "ticks", "first_unstable_tick"}
    assert set(result["measured_critical_delay"]) >= {"seconds", "ticks", "verdicts"}
    assert result["delay_channel"] == "state" and result["loss_channel"] == "state"


def test_a_sweep_is_deterministic_for_its_seeds(
    pair: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = (pair, "--latency", "state=5ticks", "--loss", "30%", "--duration", "10", "--window", "2")
    first = sweep_json(capsys, *args, "--seed", "3")
    again = sweep_json(capsys, *args, "--seed", "3")
    other = sweep_json(capsys, *args, "--seed", "4")
    assert first == again
    assert first["points"][0]["min_robot_distance"] != other["points"][0]["min_robot_distance"]


def test_the_measured_critical_delay_of_a_pair_is_between_known_bounds(
    pair: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """0 and 20 ticks are far below the pair's 34-tick limit and settle; 60 ticks is far
    above it and must fail. The parallel path (spawned workers) gives the same numbers."""
    args = [pair, "--latency", "state=0,20,60ticks", "--window", "10"]
    result = sweep_json(capsys, *args)
    verdicts = [p["verdict"] for p in result["points"]]
    assert verdicts[:2] == ["ok", "ok"] and verdicts[2] in ("oscillates", "split", "collides")
    assert result["points"][0]["oscillation_m"] < 0.01
    assert result["predicted_critical_delay"]["first_unstable_tick"] == 34
    assert result["predicted_critical_delay"]["seconds"] == pytest.approx(0.3371, abs=1e-4)
    measured = result["measured_critical_delay"]
    assert measured["ticks"] == 60 and measured["seconds"] == pytest.approx(0.6)
    assert measured["largest_passing_below"] == pytest.approx(0.2)

    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "sweep", *args, "--jobs", "2", "--json",
         "--out", str(tmp_path / "traces"), "--plots", str(tmp_path / "plots")],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    parallel = json.loads(done.stdout)
    assert len(list((tmp_path / "traces").glob("*.mcap"))) == 3
    assert (tmp_path / "plots" / "sweep.png").stat().st_size > 10_000
    strip = {"trace", "run_id"}
    assert [{k: v for k, v in p.items() if k not in strip} for p in parallel["points"]] == [
        {k: v for k, v in p.items() if k not in strip} for p in result["points"]
    ]


def test_a_realtime_sweep_runs_each_point_distributed_with_its_injected_delay(
    pair: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = sweep_json(
        capsys, pair, "--latency", "state=0,40ms", "--mode", "realtime", "--speed", "4",
        "--duration", "3", "--window", "1", "--out", str(tmp_path),
    )  # fmt: skip
    assert result["mode"] == "realtime"
    assert [p["delay_s"] for p in result["points"]] == pytest.approx([0.0, 0.04])
    traces = sorted(tmp_path.glob("*.mcap"))
    assert len(traces) == 2
    # 40 ms of sim time at --speed 4 is held 10 ms of wall time by each receiving agent.
    assert latency_stats(traces[0]) is None  # a perfect link is neither decided nor reported
    state = latency_stats(traces[1])["state"]
    assert state["decided"] > 0 and state["injected_s"]["p50"] == pytest.approx(0.01)
    assert state["measured_s"]["p50"] >= state["injected_s"]["p50"]
