"""A robot's two steps per tick, for any block of rows.

Step 1 (on the world's state and sensing): eq. 9, and eq. 19's inputs for the coordinator.
Step 2 (on the coordinator's r_k^alpha): eqs. 14-17 and 22-24, summed by eq. 8.
The reference runs both on all rows at once; a robot process runs them on its own row.
"""

from __future__ import annotations

import numpy as np

from swarm.config.scenario import Controller
from swarm.equations.adaptation import Adaptation
from swarm.equations.forces import (
    NeighbourView,
    ObstacleForce,
    control,
    neighbour_force,
    obstacle_force,
    target_force,
    target_gain,
)


def repulsion_step(
    p: np.ndarray,
    v: np.ndarray,
    obstacle_p: np.ndarray,
    obstacle_v: np.ndarray,
    sensed: np.ndarray,
    ctrl: Controller,
) -> ObstacleForce:
    return obstacle_force(p, v, obstacle_p, obstacle_v, sensed, ctrl)


def command_step(
    rows: np.ndarray | slice,
    all_p: np.ndarray,
    all_v: np.ndarray,
    target_p: np.ndarray,
    target_v: np.ndarray,
    repulsion: ObstacleForce,
    adaptation: Adaptation,
    ctrl: Controller,
    neighbours: NeighbourView | None = None,
) -> np.ndarray:
    """u for ``rows`` (eq. 8), indices or a slice; ``all_p``/``all_v`` are every robot's
    shared state. A robot process passes its row as a slice: a view costs it less than the
    copies that indexing with an array makes.

    With ``neighbours`` (the neighbour channel), the rows' own p_i, v_i still come from
    ``all_p``/``all_v``, as do the target terms; the neighbour term reads each row's view of
    the others, and only the robots it hears. ``target_p``/``target_v`` may be one per row."""
    p, v = all_p[rows], all_v[rows]
    r_alpha, k_d = adaptation.r_alpha, adaptation.k_d
    if neighbours is None:
        f_j = neighbour_force(p, v, rows, all_p, all_v, r_alpha, k_d, ctrl)
    else:
        f_j = neighbour_force(
            p, v, rows, neighbours.p, neighbours.v, r_alpha, k_d, ctrl, neighbours.heard
        )
    k_t = target_gain(adaptation.r_k, ctrl)
    f_t = target_force(p, v, target_p, target_v, k_t, ctrl)
    return control(repulsion.force, f_j, f_t)
