"""Each metric of swarm.analysis.metrics on small hand-built runs with hand-computed answers."""

from __future__ import annotations

import json
import re
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.metrics import EXTRA_KEYS, KEYS, analyze, intervals, tick_series
from swarm.cli import main
from swarm.trace.reader import RunData

DOCS = Path(__file__).resolve().parents[2] / "docs" / "trace-format.md"


def make_run(
    p: np.ndarray,
    r_k: np.ndarray | float = 20.0,
    r_alpha: np.ndarray | float = 30.0,
    *,
    dt: float = 1.0,
    obstacle_p: np.ndarray | None = None,
    target_p: np.ndarray | None = None,
    sensed: np.ndarray | None = None,
    r_tau: float = 50.0,
    collision_radius: float = 1.0,
) -> RunData:
    """A RunData as read_run would return it; r_1 = 10 and r_0 = 20 as in Table I."""
    p = np.asarray(p, dtype=float)
    t_count, n = p.shape[:2]
    full = np.full(t_count, 1.0)
    obstacles = np.zeros((t_count, 0, 2)) if obstacle_p is None else np.asarray(obstacle_p)
    target = np.full((t_count, 2), 1e6) if target_p is None else np.asarray(target_p, float)
    config = {
        "sim": {"dt": dt},
        "controller": {"r0_alpha": 20.0, "r1_alpha": 10.0, "r_tau": r_tau, "r_beta": 30.0},
        "world": {"collision_radius": collision_radius},
    }
    return RunData(
        tick=np.arange(t_count),
        t=np.arange(t_count) * dt,
        p=p,
        v=np.zeros_like(p),
        target_p=target,
        target_v=np.zeros((t_count, 2)),
        obstacle_p=obstacles,
        r_k=full * r_k,
        r_alpha=full * r_alpha,
        k_d=np.zeros(t_count),
        u=None,
        sensed_count=np.zeros((t_count, n), dtype=np.int64) if sensed is None else sensed,
        metadata={"run_id": "hand", "scenario": "hand-built"},
        config=config,
        channel_counts={},
    )


def triangle(side: float) -> np.ndarray:
    """An equilateral triangle: three links of length ``side``."""
    return np.array([[0.0, 0.0], [side, 0.0], [side / 2, side * np.sqrt(3) / 2]])


def sensed_from(tick: int, t_count: int, n: int) -> np.ndarray:
    sensed = np.zeros((t_count, n), dtype=np.int64)
    sensed[tick:, 0] = 1
    return sensed


# Sides per tick: 25 is out of the +-5 % band of r_k = 20 (19..21), the rest are in it.
SIDES = [25, 25, 25, 25, 20, 20, 20.5, 20, 21, 20]


def formation_run(sides: list[float], sense_at: int = 7, r_k_last: float = 20.0) -> RunData:
    p = np.stack([triangle(s) for s in sides])
    r_k = np.full(len(sides), 20.0)
    r_k[-1] = r_k_last
    return make_run(p, r_k, sensed=sensed_from(sense_at, len(sides), 3))


def test_formation_time_is_the_start_of_the_last_good_stretch_before_sensing() -> None:
    result = analyze(formation_run(SIDES))
    assert result.formation_time_s == 4.0
    assert result.first_obstacle_sensed_s == 7.0


def test_no_formation_if_the_band_breaks_just_before_the_first_obstacle() -> None:
    sides = [*SIDES]
    sides[6] = 22.0  # out of band at tick 6; the obstacle is sensed at tick 7
    assert analyze(formation_run(sides)).formation_time_s is None
    # ... but the same break after the first obstacle does not matter.
    sides = [*SIDES]
    sides[8] = 22.0
    assert analyze(formation_run(sides)).formation_time_s == 4.0


def test_a_robot_without_links_delays_only_the_connected_formation_time() -> None:
    p = np.stack([np.vstack([triangle(20.0), [[500.0, 500.0]]]) for _ in range(6)])
    result = analyze(make_run(p))  # links in band, but robot 3 is alone
    assert result.formation_time_s == 0.0
    assert result.connected_formation_time_s is None
    assert result.max_components == 2
    assert result.disconnected_intervals == ((0.0, 5.0),)  # ticks 0..5, dt = 1


def test_disconnected_intervals_span_the_broken_links_and_end_when_they_relink() -> None:
    apart = np.vstack([triangle(20.0), [[500.0, 500.0]]])
    joined = np.vstack([triangle(20.0), [[10.0, -17.32]]])  # 4th robot 20 m from two others
    p = np.stack([joined, joined, apart, apart, apart, joined, joined])
    result = analyze(make_run(p))
    assert result.disconnected_intervals == ((2.0, 4.0),)
    assert result.final_components == 1


def test_no_formation_time_without_any_link() -> None:
    p = np.stack([np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]]) for _ in range(6)])
    result = analyze(make_run(p))  # every robot alone: "all links in band" holds vacuously
    assert result.formation_time_s is None
    assert result.connected_formation_time_s is None


def test_formation_rmse_over_links_after_formation_time_and_not_when_split() -> None:
    # Ticks 4..8: sides 20, 20, 20.5, 20, 21 -> 15 links, sum of squares 3 * (0.25 + 1).
    # Tick 9 has r_k = 9 < r_1 (split) and its links (d - r_k = 11) must be left out.
    result = analyze(formation_run(SIDES, r_k_last=9.0))
    assert result.formation_rmse == pytest.approx(np.sqrt(3.75 / 15))
    assert result.formation_rmse == pytest.approx(0.5)
    assert result.split_intervals == ((9.0, 9.0),)


def test_shrink_and_split_intervals_with_merging_of_short_gaps() -> None:
    r_k = np.full(50, 20.0)  # dt = 0.1
    r_k[2:5] = 15.0  # shrink 0.2-0.4
    r_k[6:10] = 12.0  # shrink 0.6-0.9, 0.2 s after the last: merged into 0.2-0.9
    r_k[30:33] = 8.0  # split 3.0-3.2
    r_k[33:35] = 15.0  # shrink 3.3-3.4, 2.4 s after 0.9: its own interval
    p = np.repeat(triangle(20.0)[None], 50, axis=0)
    result = analyze(make_run(p, r_k, 1.5 * r_k, dt=0.1))
    assert result.shrink_intervals == ((0.2, 0.9), (3.3, 3.4))
    assert result.split_intervals == ((3.0, 3.2),)
    assert result.rk_min == 8.0
    assert result.time_shrunk_s == pytest.approx(0.9)
    assert result.time_split_s == pytest.approx(0.3)


def test_intervals_without_merging_and_at_the_edges() -> None:
    t = np.arange(8.0)
    mask = np.array([1, 1, 0, 1, 0, 0, 1, 1], dtype=bool)
    assert intervals(mask, t, merge_gap=0.0) == [[0.0, 1.0], [3.0, 3.0], [6.0, 7.0]]
    assert intervals(mask, t, merge_gap=2.5) == [[0.0, 3.0], [6.0, 7.0]]
    assert intervals(np.zeros(8, dtype=bool), t) == []


def test_components_of_the_alpha_graph() -> None:
    square = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    pairs = np.array([[0.0, 0.0], [10.0, 0.0], [100.0, 0.0], [110.0, 0.0]])
    apart = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0], [300.0, 0.0]])
    chain = np.array([[0.0, 0.0], [25.0, 0.0], [50.0, 0.0], [300.0, 0.0]])
    p = np.stack([square, pairs, apart, chain, chain])
    run = make_run(p)
    assert tick_series(run, 1.0).components.tolist() == [1, 2, 4, 2, 2]
    result = analyze(run)
    assert (result.max_components, result.final_components) == (4, 2)


def _brute_components(adj: np.ndarray) -> int:
    seen, count = set(), 0
    for start in range(adj.shape[0]):
        if start in seen:
            continue
        count += 1
        queue = deque([start])
        seen.add(start)
        while queue:
            i = queue.popleft()
            for j in np.flatnonzero(adj[i]).tolist():
                if j not in seen:
                    seen.add(j)
                    queue.append(j)
    return count


def test_a_hundred_robots_in_small_blocks_match_a_per_tick_brute_force() -> None:
    rng = np.random.default_rng(3)
    t_count, n = 12, 100
    p = rng.uniform(0, 150, size=(t_count, n, 2))
    p[5, 7] = p[5, 8] + [0.3, 0.0]  # one contact, inside one block
    r_alpha = rng.uniform(5, 25, size=t_count)
    run = make_run(p, r_k=r_alpha / 1.5, r_alpha=r_alpha)
    small = tick_series(run, 1.0, chunk_elements=10_000)  # 2 ticks per block
    whole = tick_series(run, 1.0)
    for k in range(t_count):
        d = np.linalg.norm(p[k, :, None] - p[k, None, :], axis=-1)
        upper = d[np.triu_indices(n, 1)]
        adj = (d <= r_alpha[k]) & ~np.eye(n, dtype=bool)
        links = upper[upper <= r_alpha[k]]
        assert small.components[k] == whole.components[k] == _brute_components(adj)
        assert small.min_robot_distance[k] == pytest.approx(upper.min(), rel=1e-12)
        assert small.n_links[k] == links.size
        assert small.mean_link_distance[k] == pytest.approx(links.mean())
    assert len(set(small.components.tolist())) > 1  # the graphs differ between ticks
    assert small.robot_contacts == whole.robot_contacts >= 1


def test_collisions_are_contact_episodes_of_robots_and_obstacles() -> None:
    d = [0.5, 0.5, 5.0, 5.0, 0.8, 5.0, 0.99, 1.0]  # robot 1's x; robot 0 stays at the origin
    y = [5.0, 5.0, 0.3, 5.0, 5.0, 5.0, 5.0, 5.0]  # the obstacle's y, at x = 0
    p = np.array([[[0.0, 0.0], [x, 0.0]] for x in d])
    obstacles = np.array([[[0.0, yy]] for yy in y])
    run = make_run(p, obstacle_p=obstacles, collision_radius=1.0)
    result = analyze(run)
    # robot-robot: ticks 0-1, 4, 6 (1.0 is not closer than 1.0); robot-obstacle: tick 2
    assert (result.robot_collisions, result.obstacle_collisions) == (3, 1)
    assert result.collisions == 4
    assert (result.min_robot_distance, result.min_robot_distance_time_s) == (0.5, 0.0)
    assert (result.min_obstacle_distance, result.min_obstacle_distance_time_s) == (0.3, 2.0)
    # Episodes that straddle block boundaries are counted once.
    one_tick_blocks = tick_series(run, 1.0, chunk_elements=1)
    assert (one_tick_blocks.robot_contacts, one_tick_blocks.obstacle_contacts) == (3, 1)


def test_time_to_target_is_when_the_centroid_enters_r_tau() -> None:
    p = np.repeat(np.array([[[-1.0, 0.0], [1.0, 0.0]]]), 11, axis=0)  # centroid at the origin
    target = np.array([[100.0 - 10.0 * k, 0.0] for k in range(11)])
    result = analyze(make_run(p, target_p=target, r_tau=50.0))
    assert result.time_to_target_s == 5.0  # distance 50 <= r^tau at t = 5
    assert result.final_target_distance == 0.0
    far = analyze(make_run(p, target_p=np.full((11, 2), 100.0), r_tau=50.0))
    assert far.time_to_target_s is None
    assert far.final_target_distance == pytest.approx(100.0 * np.sqrt(2))


def test_without_obstacles_the_obstacle_metrics_are_null() -> None:
    result = analyze(make_run(np.stack([triangle(20.0)] * 3)))
    assert result.min_obstacle_distance is None
    assert result.min_obstacle_distance_time_s is None
    assert result.first_obstacle_sensed_s is None
    assert result.formation_time_s == 0.0  # formed from the start, never disturbed
    json.dumps(result.to_json())


def _documented_keys() -> list[str]:
    section = DOCS.read_text().split("## Analysis", 1)[1]
    keys: list[str] = []
    for line in section.splitlines():
        if line.startswith("| `"):
            first_cell = line.split("|")[1]
            keys += re.findall(r"`([a-z_]+)`", first_cell)
    return keys


def test_swarm_analyze_json_prints_exactly_the_documented_keys(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trace = tmp_path / "short.mcap"
    args = ["simulate", "paper-fig5", "-o", str(trace), "--duration", "1", "--no-progress"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["analyze", str(trace), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    # `latency` is added by `swarm analyze` from the trace's net decisions (swarm/netstats.py),
    # `judgement` by the judge (swarm/analysis/judge.py), `age_of_information` from the channel
    # model replayed or reported (swarm/analysis/information.py)
    assert list(out) == [*KEYS, *EXTRA_KEYS, "latency", "judgement", "age_of_information"]
    # `parts` and `gaps` only for a run read from several files (tests/unit/test_trace_parts.py),
    # `realtime` only for a realtime trace (tests/unit/test_pace.py)
    assert "realtime" not in out
    assert sorted([*out, "parts", "gaps", "realtime"]) == sorted(_documented_keys())
    assert out["latency"] is None  # no channel model in realtime: no decisions
    assert out["age_of_information"] is None  # no channel model
    assert out["ticks"] == 100 and out["robots"] == 4 and out["scenario"] == "paper-fig5"
    assert out["collisions"] == 0 and out["time_to_target_s"] is None


def test_swarm_analyze_plots_writes_three_pngs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trace = tmp_path / "short.mcap"
    args = ["simulate", "paper-fig5", "-o", str(trace), "--duration", "2", "--no-progress"]
    assert main(args) == 0
    assert main(["analyze", str(trace), "--plots", str(tmp_path / "plots")]) == 0
    out = capsys.readouterr().out
    for name in ("trajectories.png", "size.png", "distances.png"):
        png = tmp_path / "plots" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"plot: {png}" in out


def test_swarm_analyze_missing_file_is_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "/nonexistent/run.mcap"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such file" in err
