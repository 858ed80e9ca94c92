"""The distributed runtime with real processes and real Zenoh sessions on loopback.

Every test has its own run id and its own free port; every process started here is stopped
in a ``finally`` or by the ``reaper`` fixture (tests/conftest.py).
Runs are shortened (a few sim seconds) to keep CI small.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.metrics import analyze
from swarm.config.scenario import builtin_names
from swarm.trace.reader import read_run
from tests.processes import (
    RUN_TIMEOUT_S,
    SWARM,
    InterruptedRun,
    Reaper,
    channel_layout,
    free_port,
    gone,
    max_position_deviation,
    node_env,
    node_pids,
    router,
    simulate,
    start,
    stop_all,
    swarm_run,
)


def fig9_args() -> list[str]:
    if "paper-fig9" in builtin_names():
        return ["paper-fig9", "--duration", "1.5"]
    return ["paper-fig5", "--robots", "7", "--duration", "1.5"]


@pytest.mark.parametrize(
    "args",
    [
        ["paper-fig5", "--duration", "3"],  # nothing sensed: no sensing, repulsion or rk
        # nobody senses an obstacle until robot 2 does, from tick 78 on
        ["paper-fig5", "--duration", "1.5", "--set", "controller.r_beta=213.6"],
    ],
    ids=["nothing-sensed", "sensing-from-tick-78"],
)
def test_lockstep_run_equals_simulate_fig5_with_n_plus_4_processes(
    tmp_path: Path, args: list[str]
) -> None:
    trace = tmp_path / "run.mcap"
    done = swarm_run([*args, "-o", str(trace), "--no-analysis"])
    assert done.returncode == 0, done.stderr
    pids = node_pids(done.stderr)
    assert len(pids) == 4 + 4 and len(set(pids.values())) == 8
    assert {"router", "world", "coordinator", "recorder"} <= set(pids)
    assert all(gone(pid) for pid in pids.values())
    # agents were started without --id and claimed every slot
    assert sorted(re.findall(r"claimed robot slot (\d+) of 4", done.stderr)) == list("0123")
    reference = simulate(tmp_path / "ref.mcap", args)
    assert max_position_deviation(reference, trace) <= 1e-9
    # the recorder lost nothing: every channel holds what the reference trace holds
    layout, ticks = channel_layout(trace), read_run(trace).n_ticks
    assert layout == channel_layout(reference)
    sensing = {k for k in layout if "/sensing/" in k or k.endswith(("/repulsion", "/rk"))}
    if "--set" in args:
        assert sensing == {"world/sensing/2", "agent/2/repulsion", "coordinator/rk"}
        assert {layout[k] for k in sensing} == {ticks - 78}
    else:
        assert not sensing
    assert {layout[k] for k in set(layout) - sensing} == {ticks}
    run = read_run(trace)
    assert run.invalid_messages == 0 and run.duplicate_messages == 0


def test_two_concurrent_runs_share_a_router_and_both_equal_the_reference(tmp_path: Path) -> None:
    port = free_port()
    hub = router(port)
    args = fig9_args()
    try:
        procs = [
            subprocess.Popen(
                [
                    *SWARM,
                    "run",
                    *args,
                    "-o",
                    str(tmp_path / f"{name}.mcap"),
                    "--run-id",
                    name,
                    f"--connect=tcp/127.0.0.1:{port}",
                    "--no-progress",
                    "--no-analysis",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for name in ("first", "second")
        ]
        outputs = [p.communicate(timeout=RUN_TIMEOUT_S) for p in procs]
        for proc, (_, err) in zip(procs, outputs, strict=True):
            assert proc.returncode == 0, err
            assert "router" not in node_pids(err)  # both runs use the one router above
    finally:
        stop_all([hub])
    reference = simulate(tmp_path / "ref.mcap", args)
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    assert max_position_deviation(reference, first) <= 1e-9
    assert max_position_deviation(first, second) == 0.0
    done = subprocess.run([*SWARM, "compare", str(first), str(second)], capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0 and "identical" in done.stdout


def test_start_barrier_timeout_names_who_is_missing() -> None:
    port = free_port()
    run = f"barrier{port}"
    env = node_env(port, run)
    hub = router(port)
    procs = [hub]
    try:
        coordinator = start(["coordinator"], env)
        procs.append(coordinator)
        world = start(["world", "paper-fig5", "--start-timeout", "3"], env)
        procs.append(world)
        out, _ = world.communicate(timeout=60)
        assert world.returncode == 1
        line = next(ln for ln in out.splitlines() if "start barrier" in ln)
        assert "missing: agent/0 (slot not claimed), agent/1 (slot not claimed)" in line
        assert "agent/3 (slot not claimed), recorder" in line
        assert "coordinator" not in line
    finally:
        stop_all(procs)


def test_slot_claims_refuse_duplicate_and_out_of_range_ids() -> None:
    port = free_port()
    env = node_env(port, f"slots{port}")
    hub = router(port)
    procs = [hub]
    try:
        world = start(["world", "paper-fig5", "--robots", "2", "--start-timeout", "60"], env)
        procs.append(world)
        first = start(["agent", "--id", "1"], env)
        procs.append(first)
        assert "claimed robot slot 1 of 2" in first.stdout.readline()  # type: ignore[union-attr]
        duplicate = start(["agent", "--id", "1"], env)
        out_of_range = start(["agent", "--id", "5"], env)
        free = start(["agent"], env)  # no --id: gets the one slot left
        procs += [duplicate, out_of_range, free]
        out, _ = duplicate.communicate(timeout=60)
        assert duplicate.returncode == 2 and "robot id 1 is already claimed" in out
        out, _ = out_of_range.communicate(timeout=60)
        assert out_of_range.returncode == 2 and "robot id 5 is out of range" in out
        assert "claimed robot slot 0 of 2" in free.stdout.readline()  # type: ignore[union-attr]
    finally:
        stop_all(procs)


def test_sigint_stops_every_node_and_leaves_a_readable_trace(
    tmp_path: Path, reaper: Reaper
) -> None:
    trace = tmp_path / "stopped.mcap"
    launcher = InterruptedRun(reaper, ["paper-fig5", "-o", str(trace), "--no-analysis"])
    output = launcher.interrupt()
    assert launcher.returncode == 130, output
    pids = node_pids(output)
    assert all(gone(pid) for pid in pids.values()), output
    run = read_run(trace)
    assert run.tick.size > 0 and run.invalid_messages == 0
    assert np.all(np.diff(run.tick) == 1)


def test_realtime_run_reaches_the_target(tmp_path: Path) -> None:
    trace = tmp_path / "rt.mcap"
    # A sped-up realtime run: 400 s of sim time (the reference reaches the target at 291 s) in
    # 80 s of wall time. Faster runs make the data staler relative to the dynamics: measured on
    # this 2-core machine, --speed 20 and once --speed 10 went unstable near the obstacles
    # (stale repulsion), and --speed 8 did once under CI's load (1.5 km off at the end). That
    # is the realtime mode's real effect, not a defect; --speed 5 leaves it a margin.
    done = swarm_run([
        "paper-fig5", "--mode", "realtime", "--speed", "5", "--set", "sim.dt=0.05",
        "--duration", "400", "--agent-rate", "20", "--coordinator-rate", "20",
        "-o", str(trace), "--no-analysis",
    ])  # fmt: skip
    assert done.returncode == 0, done.stderr
    # "Reached" as swarm analyze defines it for every scenario: the centroid within r^tau.
    # Under CPU load a realtime swarm lags the moving target by tens of metres; that is the
    # mode's stale-data effect, so the test asks no closer tracking than the analysis does.
    result = analyze(trace)
    assert result.time_to_target_s is not None
    assert result.final_target_distance < 50.0  # r^tau of Table I
    # realtime traces carry the measured latency: log time after publish time
    from mcap.reader import make_reader

    with trace.open("rb") as f:
        latencies = [
            m.log_time - m.publish_time
            for _, ch, m in make_reader(f).iter_messages()
            if ch.topic.endswith("/command")
        ]
    assert len(latencies) > 100 and min(latencies) > 0
