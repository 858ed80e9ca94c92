"""One point of ``swarm sweep``, run in a worker process: the reference (lockstep) or a
distributed ``swarm run`` (realtime), its trace, and its judgement (swarm.analysis.sweep)."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

from swarm.analysis.sweep import GridPoint, SweepConfig, SweepError, point_result
from swarm.channel.model import rk_omitted
from swarm.cli.args import node_argv, scenario_argv
from swarm.config.scenario import LoadedScenario, load_scenario, with_network_flags
from swarm.sim.record import run_into
from swarm.sim.tracing import BlockWriter, scene_every
from swarm.trace.reader import read_run
from swarm.trace.writer import TraceWriter, network_metadata
from swarm.wire.keys import Keys


def _write_lockstep_trace(config: SweepConfig, point: GridPoint, path: Path, run_id: str) -> None:
    """The reference run of one point, written as ``swarm simulate`` writes it."""
    loaded = load_point(config, point)
    scenario = loaded.scenario
    extra = network_metadata(loaded)
    every = scene_every(scenario)
    omit_rk = rk_omitted("lockstep", scenario)
    with TraceWriter(
        path, Keys(run_id), loaded, producer="swarm sweep", extra_metadata=extra
    ) as writer:
        run_into(loaded, BlockWriter(writer, scenario, every, omit_rk))


def load_point(config: SweepConfig, point: GridPoint) -> LoadedScenario:
    loaded = load_scenario(config.scenario, config.overrides, config.robots, config.duration)
    return with_network_flags(loaded, point.latency_flags(), point.seed)


def realtime_command(config: SweepConfig, point: GridPoint, path: Path, run_id: str) -> list[str]:
    """The ``swarm run --mode realtime`` command line of one point."""
    scenario = scenario_argv(
        config.scenario, config.overrides, config.robots, config.duration,
        point.latency_flags(), point.seed,
    )  # fmt: skip
    speed = [] if config.speed is None else [f"--speed={config.speed!r}"]
    return node_argv(
        "run", *scenario, "--mode=realtime", *speed, f"--output={path}", f"--run-id={run_id}",
        "--no-progress", "--no-analysis",
    )  # fmt: skip


def run_point(config: SweepConfig, point: GridPoint, directory: str) -> dict[str, Any]:
    """Run one point, write its trace into ``directory``, and judge it from the trace.

    Runs in a worker process (spawned): everything it needs comes in its arguments.
    """
    path = Path(directory) / f"{point.label()}.mcap"
    run_id = f"sweep-{point.index:03d}"
    if config.mode == "lockstep":
        _write_lockstep_trace(config, point, path, run_id)
    else:
        done = subprocess.run(
            realtime_command(config, point, path, run_id),
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            lines = (done.stderr or done.stdout).strip().splitlines() or ["(no output)"]
            raise SweepError(f"point {point.label()}: swarm run exited {done.returncode}: "
                             f"{lines[-1]}")  # fmt: skip
    return point_result(config, point, path, read_run(path, commands=False))
