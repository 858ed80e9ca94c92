"""swarm/sim/rundata.py: the reference run in memory reads as its trace reads, so a sweep
point judged without a trace is judged as it would be from one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.metrics import analyze
from swarm.config.scenario import load_scenario, with_network_flags
from swarm.sim.record import reference_trace
from swarm.sim.rundata import reference_run
from swarm.trace.reader import read_run

ARRAYS = (
    "tick",
    "t",
    "p",
    "v",
    "target_p",
    "target_v",
    "obstacle_p",
    "r_k",
    "r_alpha",
    "k_d",
    "u",
    "sensed_count",
)


@pytest.mark.parametrize(
    ("scenario", "latency"),
    [("paper-fig7", []), ("paper-fig5", ["state=5ticks+-2ticks,loss=10%", "rk=2ticks"])],
)
def test_the_run_in_memory_equals_its_trace(
    scenario: str, latency: list[str], tmp_path: Path
) -> None:
    duration = 8.0 if scenario == "paper-fig5" else 110.0  # fig7 senses from 98 s
    loaded = with_network_flags(load_scenario(scenario, duration=duration), latency, 3)
    path = tmp_path / "run.mcap"
    reference_trace(loaded, path, "memory")
    traced, memory = read_run(path), reference_run(loaded, "memory")
    for name in ARRAYS:
        assert np.array_equal(getattr(memory, name), getattr(traced, name)), name
    assert memory.config == traced.config
    assert analyze(memory) == analyze(traced)
