"""The reference run written as a trace: what ``swarm simulate`` does, as one function."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

from swarm.channel.model import rk_omitted
from swarm.config.scenario import LoadedScenario
from swarm.sim.reference import simulate
from swarm.sim.tracing import scene_every, write_reference_tick
from swarm.trace.live import LiveView
from swarm.trace.writer import TraceWriter, network_metadata
from swarm.wire.keys import Keys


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
    Raises OSError if ``output`` cannot be written."""
    scenario = loaded.scenario
    keys = Keys(run_id or re.sub(r"[^A-Za-z0-9_-]", "-", scenario.meta.name)[:64] or "run")
    every = scene_every(scenario)
    omit_rk = rk_omitted("lockstep", scenario)
    ticks = 0
    writer = TraceWriter(
        output,
        keys,
        loaded,
        producer="swarm simulate",
        extra_metadata=network_metadata(loaded),
        live=live,
    )
    with writer:
        for record in simulate(scenario, should_stop=should_stop):
            write_reference_tick(writer, record, scenario, every, omit_rk)
            ticks += 1
            if on_tick is not None:
                on_tick(ticks)
    return ticks
