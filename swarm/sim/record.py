"""The reference run written as a trace: what ``swarm simulate`` does, as one function."""

from __future__ import annotations

import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from swarm.channel.model import rk_omitted
from swarm.config.scenario import LoadedScenario, Scenario
from swarm.sim.reference import TickRecord, simulate
from swarm.sim.trace_process import TraceJob, TraceProcess
from swarm.sim.tracing import BlockWriter, TickBlock, scene_every
from swarm.trace.live import LiveView
from swarm.trace.writer import TraceWriter, network_metadata
from swarm.wire.keys import Keys

BLOCK_TICKS = 256  # ticks per block handed to the writer (at most): ~120 KB at N = 4
BLOCK_BYTES = 2 << 20  # ... and at most ~this much of arrays: the writer's queue holds 32


def block_ticks(scenario: Scenario) -> int:
    """Ticks per block: BLOCK_TICKS, fewer for a swarm whose ticks are large, so that what
    waits for the writer stays under ~64 MiB (N = 100: 256 ticks of ~7 KB; N = 1,000: 30)."""
    n, m = scenario.n_robots, len(scenario.obstacles)
    tick_bytes = 8 * (6 * n + 4 * m + 2 * n + 10) + n * m  # TickBlock's arrays, one tick
    return max(1, min(BLOCK_TICKS, BLOCK_BYTES // tick_bytes))


LIVE_BLOCK_TICKS = 1  # a live viewer sees each tick as it is computed
# ticks x robots from which the writer process pays: its ~0.3-0.5 s start-up against the
# ~45 us per tick (N = 4) or ~550 (N = 100) the block writer costs the loop; 2,000 ticks at
# N = 4 ran at 4,483 ticks/s with the process, 10,424 without (bench/bench_trace.py)
PROCESS_ROBOT_TICKS = 40_000


class BlockSink(Protocol):
    def write(self, block: TickBlock) -> None: ...


def reference_trace(
    loaded: LoadedScenario,
    output: str | Path,
    run_id: str | None = None,
    *,
    on_tick: Callable[[int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    live: LiveView | None = None,
) -> int:
    """Run the single-process reference on ``loaded`` and write its MCAP trace to
    ``output``; returns the number of ticks written. ``on_tick(ticks)`` is called after
    each tick, ``should_stop()`` before each; the run id defaults to the scenario's name;
    ``live`` also serves the trace's scene, summary and poses to Foxglove viewers.
    Raises OSError if ``output`` cannot be written.

    The trace is written by a second process (``swarm.sim.trace_process``) in blocks of
    ticks, so that the loop and the writer run on two cores at once; a short run (below
    PROCESS_ROBOT_TICKS) writes its blocks here, since it would not earn back the writer's
    start-up, and with ``live`` it is written here a tick at a time, since the live view's
    server lives in this process."""
    scenario = loaded.scenario
    keys = Keys(run_id or re.sub(r"[^A-Za-z0-9_-]", "-", scenario.meta.name)[:64] or "run")
    extra = network_metadata(loaded)
    if live is None and scenario.n_ticks * scenario.n_robots >= PROCESS_ROBOT_TICKS:
        job = TraceJob(str(output), keys.run, loaded, "swarm simulate", extra)
        with TraceProcess(job) as process:
            return run_into(loaded, process, block_ticks(scenario), on_tick, should_stop)
    every, omit_rk = scene_every(scenario), rk_omitted("lockstep", scenario)
    ticks = block_ticks(scenario) if live is None else LIVE_BLOCK_TICKS
    with TraceWriter(output, keys, loaded, "swarm simulate", extra, live=live) as writer:
        blocks = BlockWriter(writer, scenario, every, omit_rk)
        return run_into(loaded, blocks, ticks, on_tick, should_stop)


def run_into(
    loaded: LoadedScenario,
    sink: BlockSink,
    block_ticks: int = BLOCK_TICKS,
    on_tick: Callable[[int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> int:
    """Run the reference on ``loaded``, handing ``sink`` its ticks in blocks of
    ``block_ticks`` (a :class:`BlockWriter` or a :class:`TraceProcess`); returns the ticks."""
    ticks = 0
    records: list[TickRecord] = []
    stamps: list[int] = []
    try:
        for record in simulate(loaded.scenario, should_stop=should_stop):
            records.append(record)
            stamps.append(time.time_ns())  # the tick's publish_time: when it was computed
            ticks += 1
            if len(records) == block_ticks:
                sink.write(TickBlock.of(records, stamps))
                records, stamps = [], []
            if on_tick is not None:
                on_tick(ticks)
    finally:
        if records:  # whole ticks only, also when the loop raised
            sink.write(TickBlock.of(records, stamps))
    return ticks
