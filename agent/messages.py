"""What a robot publishes in a tick: its eq. 19 inputs to the coordinator, its u_i to the world."""

from __future__ import annotations

import numpy as np

from swarm.equations.forces import ObstacleForce
from swarm.wire.keys import Keys
from swarm.wire.members import agent_name
from swarm.wire.messages import Command, Header, Out, Repulsion


def repulsion_message(
    keys: Keys,
    tick: int,
    t: float,
    robot: int,
    repulsion: ObstacleForce,
    row: int,
    sensing: int,
    stamp_ns: int,
) -> Out:
    """Robot ``robot``'s eq. 19 inputs, taken from row ``row`` of ``repulsion``; ``sensing``
    robots sense an obstacle in this tick."""
    header = Header(tick, t, agent_name(robot), stamp_ns)
    magnitude, count = float(repulsion.magnitude_sum[row]), float(repulsion.count[row])
    return keys.repulsion(robot), Repulsion(header, robot, magnitude, count, sensing)


def command_message(
    keys: Keys, tick: int, t: float, robot: int, u: np.ndarray, stamp_ns: int
) -> Out:
    """Robot ``robot``'s u_i; ``u`` is its (2,) row."""
    return keys.command(robot), Command(Header(tick, t, agent_name(robot), stamp_ns), robot, u)
