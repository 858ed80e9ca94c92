"""What the world publishes in a tick: the state, each sensing robot's obstacles, the truth."""

from __future__ import annotations

import numpy as np

from swarm.equations.world_model import Observation, sensed_by
from swarm.wire.keys import Keys
from swarm.wire.members import WORLD
from swarm.wire.messages import NO_ROBOTS, Header, Obstacles, Out, Sensing, State


def sensing_robots(obs: Observation) -> np.ndarray:
    """The robots that sense at least one obstacle: ``State.sensed``, ascending."""
    return np.flatnonzero(obs.sensed.any(axis=1))


def world_messages(
    keys: Keys,
    obs: Observation,
    stamp_ns: int,
    truth: bool = True,
    lost: np.ndarray = NO_ROBOTS,
    coordinator: bool = True,
) -> list[Out]:
    """State, the sensing of each robot that senses something, and (``truth``) the
    obstacles, in send order: the robots' inputs first, the recorder's ground truth last,
    off the tick's critical path. Without a recorder nobody takes the truth.

    ``lost``: robots whose agent is lost (docs/reliability.md). They are left out of
    ``sensed`` and get no sensing: nobody computes or waits for their repulsion."""
    header = Header(obs.tick, obs.t, WORLD, stamp_ns)
    sensed = sensing_robots(obs)
    if lost.size:
        sensed = np.setdiff1d(sensed, lost).astype(np.int64)
    state = State(header, obs.p, obs.v, obs.target_p, obs.target_v, sensed, lost, coordinator)
    out: list[Out] = [(keys.state(), state)]
    for i in sensed.tolist():
        ids, p, v = sensed_by(obs, i)
        out.append((keys.sensing(i), Sensing(header, i, ids, p, v)))
    if truth:
        out.append((keys.obstacles(), Obstacles(header, obs.obstacle_p, obs.obstacle_v)))
    return out
