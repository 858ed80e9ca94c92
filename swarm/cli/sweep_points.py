"""The tasks of ``swarm sweep``, run in a worker process (a spawned local one, or a Dask
worker): one point (the reference in lockstep, a distributed ``swarm run`` in realtime),
judged from its run; and one group's undelayed baseline (swarm.analysis.theory).

Everything a task needs comes in its arguments, and what it returns is plain data, so the
same task gives the same answer wherever it runs.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

from swarm.analysis.sweep import GridPoint, SweepConfig, SweepError, Variant, point_result
from swarm.analysis.theory import Baseline, baseline
from swarm.channel.model import rk_omitted
from swarm.cli.args import node_argv, scenario_argv
from swarm.config.scenario import LoadedScenario, load_scenario, with_network_flags
from swarm.sim.record import run_into
from swarm.sim.rundata import reference_run
from swarm.sim.tracing import BlockWriter, scene_every
from swarm.trace.reader import read_run
from swarm.trace.writer import TraceWriter, network_metadata
from swarm.wire.keys import Keys


def load_group(config: SweepConfig, group: Variant) -> LoadedScenario:
    """The scenario of one group: the sweep's ``--set`` and the group's ``--vary`` values,
    scaled to its robot count."""
    robots = group.robots if group.robots is not None else config.robots
    overrides = (*config.overrides, *group.overrides())
    return load_scenario(config.scenario, overrides, robots, config.duration)


def load_point(config: SweepConfig, point: GridPoint) -> LoadedScenario:
    return with_network_flags(load_group(config, point.group), point.latency_flags(), point.seed)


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


def realtime_command(config: SweepConfig, point: GridPoint, path: Path, run_id: str) -> list[str]:
    """The ``swarm run --mode realtime`` command line of one point."""
    robots = point.group.robots if point.group.robots is not None else config.robots
    scenario = scenario_argv(
        config.scenario,
        (*config.overrides, *point.group.overrides()),
        robots,
        config.duration,
        point.latency_flags(),
        point.seed,
    )
    speed = [] if config.speed is None else [f"--speed={config.speed!r}"]
    return node_argv(
        "run",
        *scenario,
        "--mode=realtime",
        *speed,
        f"--output={path}",
        f"--run-id={run_id}",
        "--no-progress",
        "--no-analysis",
    )


def run_point(config: SweepConfig, point: GridPoint, directory: str) -> dict[str, Any]:
    """Run one point and judge it: its trace written into ``directory`` (realtime, or
    lockstep with ``keep_traces``), else the lockstep reference judged in memory."""
    path = Path(directory) / f"{point.label()}.mcap"
    run_id = f"sweep-{point.index:03d}"
    if config.mode == "lockstep" and not config.keep_traces:
        return point_result(config, point, None, reference_run(load_point(config, point), run_id))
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
            last = lines[-1]
            raise SweepError(f"point {point.label()}: swarm run exited {done.returncode}: {last}")
    return point_result(config, point, path, read_run(path, commands=False))


def run_baseline(config: SweepConfig, group: Variant) -> Baseline:
    """The group's undelayed reference run, judged, and the formation it settles into."""
    return baseline(load_group(config, group), config.window_s)
