"""The three control forces of eq. 8, vectorised over a block of robot rows.

Every function takes the rows it computes for (``p``, ``v``: shape (n, 2)) separately from the
data it reads (all robots, the sensed obstacles, the target). The single-process reference
passes all N rows at once; a robot process passes its own single row. Both paths run the very
same numpy operations per element, and every reduction runs over the same axis of the same
layout, so they give bit-identical results (pinned by tests/test_bit_identity.py).

Symbols follow the paper; see docs/model.md for the mapping and the interpretations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.scenario import Controller

# Robots and obstacles are points, so a distance of exactly zero has no direction. Clamping
# keeps the arithmetic finite; the analysis reports any such approach as a collision.
MIN_DISTANCE = 1e-9


@dataclass(frozen=True)
class ObstacleForce:
    """Eq. 9 for a block of robots, and the inputs of eq. 19 it produces."""

    force: np.ndarray  # f_i^o, (n, 2)
    magnitude_sum: np.ndarray  # sum over sensed o of ||F_i^o(p_i)|| (eq. 12), (n,)
    count: np.ndarray  # sum over o of c_i^o (eq. 11), (n,)


def _offsets(p: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectors p_i - q and their lengths, shapes (n, K, 2) and (n, K)."""
    diff = p[:, None, :] - points[None, :, :]
    distance = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])
    return diff, distance


def obstacle_force(
    p: np.ndarray,
    v: np.ndarray,
    obstacle_p: np.ndarray,
    obstacle_v: np.ndarray,
    sensed: np.ndarray,
    ctrl: Controller,
) -> ObstacleForce:
    """Eqs. 9, 11 and 12.

    ``sensed`` is c_i^o as floats, shape (n, K): 1 where obstacle o is within r^beta of robot i
    (eq. 10), else 0. A robot process is given only its sensed obstacles, so its row is all ones.
    """
    diff, distance = _offsets(p, obstacle_p)
    d = np.maximum(distance, MIN_DISTANCE)
    # Eq. 12's scalar factor; it is >= 0 for d <= r^beta, so it is also ||F_i^o||.
    magnitude = sensed * (
        (1.0 / d - 1.0 / ctrl.r_beta) * ctrl.k_ip_o / (d * d) - ctrl.k_ip_delta * (d - ctrl.r_beta)
    )
    repulsion = magnitude[..., None] * (diff / d[..., None])
    damping = ctrl.k_iv_o * sensed[..., None] * (v[:, None, :] - obstacle_v[None, :, :])
    return ObstacleForce(
        force=(repulsion - damping).sum(axis=1),
        magnitude_sum=magnitude.sum(axis=1),
        count=sensed.sum(axis=1),
    )


def neighbour_force(
    p: np.ndarray,
    v: np.ndarray,
    rows: np.ndarray,
    all_p: np.ndarray,
    all_v: np.ndarray,
    r_alpha: float,
    k_d: float,
    ctrl: Controller,
) -> np.ndarray:
    """Eqs. 2, 14, 15 and 17: f_i^j for the robots ``rows`` (indices into ``all_p``)."""
    diff, distance = _offsets(p, all_p)
    is_self = rows[:, None] == np.arange(all_p.shape[0])[None, :]
    linked = ((distance <= r_alpha) & ~is_self).astype(float)  # c_i^j, eq. 15
    d = np.maximum(distance, MIN_DISTANCE)
    k1, k2 = ctrl.k_ip_1j, ctrl.k_ip_2j
    # Eq. 17 (the gradient of eq. 16 with its sign typo fixed; see docs/model.md).
    scalar = linked * ((k1 / d + k_d) * k1 / (d * d) - k2 * (d - ctrl.r1_alpha))
    attraction_repulsion = scalar[..., None] * (diff / d[..., None])
    damping = ctrl.k_iv_j * linked[..., None] * (v[:, None, :] - all_v[None, :, :])
    return (attraction_repulsion - damping).sum(axis=1)


def target_gain(r_k: float, ctrl: Controller) -> float:
    """Eq. 24's k_t. ``scaled`` multiplies the printed gain by r_0^alpha (docs/model.md)."""
    r = max(r_k, ctrl.r1_alpha)
    if ctrl.target_gain == "literal":
        return ctrl.k_ip_t / r
    return ctrl.k_ip_t * ctrl.r0_alpha / r


def target_force(
    p: np.ndarray,
    v: np.ndarray,
    target_p: np.ndarray,
    target_v: np.ndarray,
    k_t: float,
    ctrl: Controller,
) -> np.ndarray:
    """Eqs. 22 and 23: f_i^t, shape (n, 2)."""
    diff = p - target_p[None, :]
    distance = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])
    inside = (distance < ctrl.r_tau)[:, None]
    far_scale = (k_t / np.maximum(distance, MIN_DISTANCE))[:, None]
    attraction = np.where(inside, -(k_t / ctrl.r_tau) * diff, -far_scale * diff)
    return attraction - ctrl.k_iv_t * (v - target_v[None, :])


def control(f_o: np.ndarray, f_j: np.ndarray, f_t: np.ndarray) -> np.ndarray:
    """Eq. 8: u_i = f_i^o + f_i^j + f_i^t."""
    return f_o + f_j + f_t
