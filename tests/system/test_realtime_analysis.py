"""A realtime trace is analysed on every tick it can support (r_k held, commands as received)."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.summary import gaps_line
from swarm.trace.reader import read_run

Cli = Callable[..., subprocess.CompletedProcess[str]]


@pytest.mark.timeout(200)
def test_realtime_run_is_analysed_on_at_least_95_percent_of_its_ticks(
    swarm_cli: Cli, tmp_path: Path
) -> None:
    done = swarm_cli("run", "paper-fig5", "--mode", "realtime", "--speed", "8", "--duration",
                     "40", "-o", "rt.mcap", "--no-progress", timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr
    run = read_run(tmp_path / "rt.mcap")
    assert run.channel_counts  # the world published 4000 states
    states = next(n for topic, n in run.channel_counts.items() if topic.endswith("world/state"))
    assert states == 4000
    assert run.n_ticks >= 0.95 * states, (run.n_ticks, run.unused)
    assert run.incomplete_ticks == sum(run.unused.values())
    assert run.u is not None and (~np.isnan(run.u)).all(axis=(1, 2)).mean() > 0.95
    line = gaps_line(run)
    assert line is not None and f"ticks analysed        {run.n_ticks} of " in line
    assert "r_k^alpha held from its last message" in line
    assert done.stdout.count("ticks analysed") == 1  # swarm run's summary shows it


def test_held_values_are_the_last_at_or_before_each_tick() -> None:
    from swarm.trace.reader import _held, _unused

    states = {k: None for k in range(6)}
    held = _held({2: "a", 4: "b"}, states)
    assert held == {2: "a", 3: "a", 4: "b", 5: "b"}
    states4 = {k: (0.0, np.zeros((4, 2))) for k in range(6)}
    assert _unused(set(range(7)), states4, held, 4, True) == {
        "before the first r_k": 2,
        "no world state": 1,
    }
