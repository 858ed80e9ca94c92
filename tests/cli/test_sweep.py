"""``swarm sweep``: flags, the grid, the JSON, determinism, and a critical delay known by
construction (two robots, whose theory is a closed form: docs/latency.md)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.analysis.metrics import EXTRA_KEYS, KEYS
from swarm.analysis.netstats import latency_stats
from swarm.analysis.sweep import (
    DelayAxis,
    JitterAxis,
    LossAxis,
    SweepError,
    Variant,
    VaryAxis,
    grid,
    groups,
    measured_critical_delay,
    parse_delay_list,
    parse_jitter_list,
    parse_loss_list,
    parse_robots,
    parse_vary,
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
    "group", "vary", "jitter_channel", "jitter_s", "oscillation_halves_m", "window_shape",
    "reason",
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
    assert parse_delay_list("neighbour=0,200,400ticks").channel == "neighbour"
    assert parse_loss_list("neighbour=0,5%", "state") == LossAxis("neighbour", (0.0, 0.05))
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


# --- issue 25: honest verdicts, any parameter, statistics, CSV, report, theory ------------------


def test_vary_robots_and_jitter_lists_parse_and_make_the_grid() -> None:
    vary = parse_vary("controller.k_iv_j=0.5,1,2")
    assert vary == VaryAxis("controller.k_iv_j", ("0.5", "1", "2"))
    arrays = parse_vary("robots.positions=[[0,0],[22,0]],[[0,0],[30,0]]")
    assert arrays.values == ("[[0,0],[22,0]]", "[[0,0],[30,0]]")
    assert parse_robots("4,6") == (4, 6)
    jitter = parse_jitter_list("0,5ticks:normal", "state")
    assert jitter == JitterAxis("state", (0.0, 5.0), "ticks", "normal")
    points = grid(
        [DelayAxis("state", (10.0, 20.0), "ticks")],
        LossAxis("state", (0.1,)),
        [0, 1],
        jitter=jitter,
        scenarios=groups([vary], (4, 6)),
    )
    assert len(points) == 3 * 2 * 2 * 2 * 2
    assert points[0].group == Variant((("controller.k_iv_j", "0.5"),), 4)
    assert points[2].latency_flags() == ["state=10ticks+-5ticks:normal,loss=0.1"]
    assert points[-1].group.robots == 6 and points[-1].seed == 1
    for bad in ("controller.k_iv_j", "controller.k_iv_j=", "x=1,1", "controller.k_iv_j=1,,2"):
        with pytest.raises(SweepError, match="--vary"):
            parse_vary(bad)
    for bad in ("4,x", "4,4", ""):
        with pytest.raises(SweepError, match="--robots"):
            parse_robots(bad)


def _row(delay: float, verdict: str, seed: int = 0) -> dict:
    return {
        "delay_channel": "state",
        "delay_s": delay,
        "loss": 0.0,
        "verdict": verdict,
        "seed": seed,
    }


@pytest.mark.parametrize(
    ("verdicts", "seconds", "note"),
    [
        (["ok", "ok", "oscillates"], 0.3, ""),
        (["unjudged", "unjudged", "split"], None, "unjudged: not bracketed"),
        (["oscillates", "split", "split"], None, "already fails"),
        (["ok", "unjudged", "ok"], None, "no swept delay failed"),
        (["unjudged", "unjudged", "unjudged"], None, "could be judged"),
    ],
)
def test_the_measured_critical_delay_needs_a_judged_pass_right_below_it(
    verdicts: list[str], seconds: float | None, note: str
) -> None:
    rows = [_row(0.1 * (i + 1), v) for i, v in enumerate(verdicts)]
    measured = measured_critical_delay(rows, 0.01)
    assert measured["seconds"] == (None if seconds is None else pytest.approx(seconds))
    assert note in measured["note"]


def test_one_failing_seed_fails_the_delay_and_one_unjudged_seed_does_not_pass_it() -> None:
    rows = [
        _row(0.1, "ok"),
        _row(0.1, "ok", 1),
        _row(0.2, "ok"),
        _row(0.2, "unjudged", 1),
        _row(0.3, "ok"),
        _row(0.3, "collides", 1),
    ]
    measured = measured_critical_delay(rows, 0.01)
    assert measured["seconds"] is None and measured["first_failure_s"] == pytest.approx(0.3)


def test_a_too_short_duration_says_so_at_the_start_and_judges_nothing(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """paper-fig5's first 20 s: a 3-robot chain and a lone robot (issue 25)."""
    args = [
        "sweep",
        "paper-fig5",
        "--latency",
        "state=0,25,35ticks",
        "--duration",
        "20",
        "--json",
        "--no-progress",
        "--jobs",
        "1",
    ]
    assert main(args) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert "--duration 20 s (the scenario runs 600 s)" in captured.err
    assert result["measured_critical_delay"]["seconds"] is None
    assert result["predicted_critical_delay"]["seconds"] is None
    assert [p["verdict"] for p in result["points"]][:2] == ["unjudged", "unjudged"]
    assert all(p["reason"].startswith("disconnected") for p in result["points"][:2])


def test_seeds_give_means_intervals_and_shares_and_the_csv_has_one_row_per_point(
    pair: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    csv_path = tmp_path / "out.csv"
    result = sweep_json(
        capsys,
        pair,
        "--vary",
        "controller.k_iv_j=1,2",
        "--latency",
        "state=0,60ticks",
        "--loss",
        "30%",
        "--seeds",
        "3",
        "--duration",
        "6",
        "--window",
        "3",
        "--csv",
        str(csv_path),
        "--report",
        str(tmp_path / "report"),
    )
    assert len(result["points"]) == 2 * 2 * 3 and len(result["aggregates"]) == 4
    first = result["aggregates"][0]
    assert first["seeds"] == [0, 1, 2] and first["vary"] == {"controller.k_iv_j": "1"}
    values = [p["min_robot_distance"] for p in result["points"][:3]]
    m = first["metrics"]["min_robot_distance"]
    assert m["mean"] == pytest.approx(sum(values) / 3)
    assert m["low"] < m["mean"] < m["high"]
    assert sum(s["share"] for s in first["verdicts"].values()) == pytest.approx(1.0)
    rows = list(csv.DictReader(csv_path.open()))
    assert len(rows) == 4 and float(rows[0]["min_robot_distance_mean"]) == pytest.approx(m["mean"])
    assert {r["controller.k_iv_j"] for r in rows} == {"1", "2"}
    # the pair's constant-delay ticks are 34 (k_iv_j = 1) and 28 (k_iv_j = 2); loss takes from
    # them, more damping too
    ticks = [s["predicted"]["first_unstable_tick"] for s in result["series"]]
    assert ticks[0] <= 34 and ticks[1] <= 28 and ticks[1] < ticks[0]
    page = (tmp_path / "report" / "index.html").read_text()
    assert "data:image/png;base64," in page and "swarm sweep" in page
    assert "--vary controller.k_iv_j=1,2" in result["command"]


def test_swarm_theory_prints_every_channel_for_the_settled_pair(
    pair: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["theory", pair, "--duration", "20", "--json", "--plots", str(tmp_path)]) == 0
    document = json.loads(capsys.readouterr().out)
    predictions = document["predictions"]
    assert document["baseline"]["formation"]["name"] == "pair"
    assert predictions["state"]["seconds"] == pytest.approx(0.3371, abs=1e-4)
    assert predictions["neighbour"]["first_unstable_tick"] == 145
    assert predictions["rk"]["seconds"] is None and "constant" in predictions["rk"]["note"]
    assert (tmp_path / "formation.png").exists() and (tmp_path / "mode-state.png").exists()
    assert (
        main(
            [
                "theory",
                pair,
                "--duration",
                "20",
                "--channel",
                "state",
                "--latency",
                "state=10ticks,loss=50%",
                "--json",
            ]
        )
        == 0
    )
    lossy = json.loads(capsys.readouterr().out)["predictions"]["state"]
    assert lossy["excess_age_ticks"] == pytest.approx(1.0)
    assert lossy["sampled_ticks"] < predictions["state"]["sampled_ticks"]
    assert 0.5 < lossy["critical_loss"] < 1.0
