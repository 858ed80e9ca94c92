"""The world's state and its two moves per tick: observe, then advance.

Both the single-process reference and the world node drive this same object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.config.scenario import Scenario
from swarm.equations.dynamics import integrate
from swarm.equations.motion import Movers, target_at
from swarm.equations.sensing import sense_obstacles


@dataclass(frozen=True)
class Observation:
    """Everything the world knows at the start of a tick."""

    tick: int
    t: float
    p: np.ndarray  # (N, 2)
    v: np.ndarray  # (N, 2)
    target_p: np.ndarray  # (2,)
    target_v: np.ndarray  # (2,)
    obstacle_p: np.ndarray  # (M, 2)
    obstacle_v: np.ndarray  # (M, 2)
    sensed: np.ndarray  # (N, M) bool, c_i^o


class WorldModel:
    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        robots = scenario.robots
        self.p = np.array(robots.positions, dtype=float)
        n = self.p.shape[0]
        self.v = np.array(robots.velocities or [(0.0, 0.0)] * n, dtype=float)
        self.obstacles = Movers.from_scenario(scenario.obstacles)
        self.target = Movers.from_scenario([scenario.target])
        self.tick = 0

    @property
    def t(self) -> float:
        return self.tick * self.scenario.sim.dt

    def observe(self) -> Observation:
        t = self.t
        target_p, target_v = target_at(self.target, t)
        obstacle_p, obstacle_v = self.obstacles.at(t)
        sensed = sense_obstacles(self.p, obstacle_p, self.scenario.controller.r_beta)
        return Observation(
            self.tick, t, self.p, self.v, target_p, target_v, obstacle_p, obstacle_v, sensed
        )

    def advance(self, u: np.ndarray) -> None:
        sim = self.scenario.sim
        self.p, self.v = integrate(
            self.p, self.v, u, self.scenario.robots.mass, sim.dt, sim.integrator
        )
        self.tick += 1


def sensed_by(obs: Observation, robot: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What robot ``robot`` senses: obstacle ids, positions and velocities, in obstacle order."""
    ids = np.flatnonzero(obs.sensed[robot])
    return ids, obs.obstacle_p[ids], obs.obstacle_v[ids]
