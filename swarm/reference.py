"""The single-process reference run: world, agents and coordinator composed in one loop.

It is the oracle the distributed processes are checked against, so it calls exactly the
functions they call, in the same order, on the same data.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from agent.controller import command_step, repulsion_step
from agent.forces import ObstacleForce
from coordinator.adaptation import Adaptation, adapt
from swarm.scenario import Scenario
from world.model import Observation, WorldModel


@dataclass(frozen=True)
class TickRecord:
    """One tick of the closed loop: what the world saw and what every node computed."""

    obs: Observation
    repulsion: ObstacleForce
    adaptation: Adaptation
    u: np.ndarray  # (N, 2)


def close_loop(obs: Observation, scenario: Scenario) -> TickRecord:
    ctrl = scenario.controller
    rows = np.arange(obs.p.shape[0])
    repulsion = repulsion_step(obs.p, obs.v, obs.obstacle_p, obs.obstacle_v, obs.sensed, ctrl)
    adaptation = adapt(repulsion.magnitude_sum, repulsion.count, ctrl)
    u = command_step(rows, obs.p, obs.v, obs.target_p, obs.target_v, repulsion, adaptation, ctrl)
    return TickRecord(obs, repulsion, adaptation, u)


def simulate(
    scenario: Scenario, n_ticks: int | None = None, should_stop: Callable[[], bool] | None = None
) -> Iterator[TickRecord]:
    """Yield one record per tick, ``n_ticks`` of them (the scenario's duration by default)."""
    world = WorldModel(scenario)
    total = scenario.n_ticks if n_ticks is None else n_ticks
    for _ in range(total):
        if should_stop is not None and should_stop():
            return
        record = close_loop(world.observe(), scenario)
        yield record
        world.advance(record.u)
