"""The three control forces of eq. 8, vectorised over a block of robot rows.

Every function takes the rows it computes for (``p``, ``v``: shape (n, 2)) separately from the
data it reads (all robots, the sensed obstacles, the target). The single-process reference
passes all N rows at once; a robot process passes its own single row. Both paths run the very
same numpy operations per element, and every reduction runs over the same axis of the same
layout, so they give bit-identical results (pinned by tests/unit/test_bit_identity.py).

Symbols follow the paper; see docs/model.md for the mapping and the interpretations.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import cast

import numpy as np

from swarm.config.scenario import Controller

# Robots and obstacles are points, so a distance of exactly zero has no direction. Clamping
# keeps the arithmetic finite; the analysis reports any such approach as a collision.
MIN_DISTANCE = 1e-9


@dataclass(frozen=True)
class ObstacleForce:
    """Eq. 9 for a block of robots, and the inputs of eq. 19 it produces."""

    force: np.ndarray  # f_i^o, (n, 2)
    magnitude_sum: np.ndarray  # sum over sensed o of ||F_i^o(p_i)|| (eq. 12), (n,)
    count: np.ndarray  # sum over o of c_i^o (eq. 11), (n,)


def _length(diff: np.ndarray) -> np.ndarray:
    """The length of each [x, y] along the last axis.

    Only IEEE-754 basic operations (no hypot, einsum or BLAS), so the bits are the same on
    every conforming host, not just on this one. x^2 + y^2 is one addition of two views
    rather than numpy's reduce over an axis of length 2, which sets up an iterator for two
    numbers; a robot process pays for every numpy call.
    """
    square = diff * diff
    return cast(np.ndarray, np.sqrt(square[..., 0] + square[..., 1]))


def _not_self(rows: np.ndarray | slice, n_all: int) -> np.ndarray:
    """j != i for the rows (n, N): eq. 15 links a robot to others only. A robot process's
    row (a slice) gets the same mask every tick, so a slice's is built once."""
    if isinstance(rows, slice):
        return _not_self_of_slice(rows.start, rows.stop, rows.step, n_all)
    j = np.arange(n_all)
    return cast(np.ndarray, j != j[rows, None])


@functools.lru_cache(maxsize=64)
def _not_self_of_slice(
    start: int | None, stop: int | None, step: int | None, n_all: int
) -> np.ndarray:
    mask = _not_self(np.arange(n_all)[start:stop:step], n_all)
    mask.flags.writeable = False  # shared by every call with these rows
    return mask


def _sum_over_j(terms: np.ndarray) -> np.ndarray:
    """Sum per-pair vectors (n, N, 2) over j into (n, 2), adding in j order.

    ``np.add.accumulate`` is sequential by definition, whatever the layout or the number of
    rows, so a row's sum is the same sequence of additions alone or among all rows.
    """
    return np.add.accumulate(terms, axis=1)[:, -1]


def _sum_rows(row: np.ndarray, terms: np.ndarray, n: int) -> np.ndarray:
    """Sum per-pair vectors (L, 2) into their rows (n, 2), adding in pair order.

    ``np.add.at`` accumulates unbuffered, sequentially in index order from 0.0 (as
    ``np.bincount`` does, bit for bit, in two calls per column), and pairs come from
    ``np.nonzero`` in row-major order, so a row's sum is the same sequence of additions
    whether it is computed alone or within all rows: that is what makes the robot process
    and the reference bit-identical, without relying on numpy's reduction strategy.
    """
    out = np.zeros((n, 2))
    np.add.at(out, row, terms)
    return out


def obstacle_force(
    p: np.ndarray,
    v: np.ndarray,
    obstacle_p: np.ndarray,
    obstacle_v: np.ndarray,
    sensed: np.ndarray,
    ctrl: Controller,
) -> ObstacleForce:
    """Eqs. 9, 11 and 12.

    ``sensed`` is c_i^o, shape (n, K), boolean or 0/1: obstacle o is within r^beta of robot i
    (eq. 10). A robot process is given only its sensed obstacles, so its row is all ones.
    """
    n = p.shape[0]
    row, col = np.nonzero(sensed)
    if not row.size:  # nothing sensed, the usual case: eqs. 9, 11 and 12 are empty sums
        return ObstacleForce(np.zeros((n, 2)), np.zeros(n), np.zeros(n))
    diff = p[row] - obstacle_p[col]
    d = np.maximum(_length(diff), MIN_DISTANCE)
    # Eq. 12's scalar factor; it is >= 0 for d <= r^beta, so it is also ||F_i^o||.
    magnitude = (1.0 / d - 1.0 / ctrl.r_beta) * ctrl.k_ip_o / (d * d) - ctrl.k_ip_delta * (
        d - ctrl.r_beta
    )
    repulsion = (magnitude / d)[:, None] * diff
    damping = ctrl.k_iv_o * (v[row] - obstacle_v[col])
    return ObstacleForce(
        force=_sum_rows(row, repulsion - damping, n),
        magnitude_sum=np.bincount(row, weights=magnitude, minlength=n),
        count=np.bincount(row, minlength=n).astype(float),
    )


@dataclass(frozen=True)
class NeighbourView:
    """What each robot of a block holds of every robot, when its neighbours' states reach it
    over links of their own (the neighbour channel, docs/latency.md): a view per row, and
    whom the row hears. Only the neighbour term (eqs. 2, 14, 15, 17) reads it."""

    p: np.ndarray  # (n, N, 2): row i's p_j as robot i holds it (its own entry is not read)
    v: np.ndarray  # (n, N, 2)
    heard: np.ndarray  # (n, N) bool: robot i hears robot j, and its state is fresh enough


def neighbour_force(
    p: np.ndarray,
    v: np.ndarray,
    rows: np.ndarray | slice,
    all_p: np.ndarray,
    all_v: np.ndarray,
    r_alpha: float,
    k_d: float,
    ctrl: Controller,
    heard: np.ndarray | None = None,
) -> np.ndarray:
    """Eqs. 2, 14, 15 and 17: f_i^j for the robots ``rows`` of ``all_p`` (indices or a slice).

    ``all_p``, ``all_v``: every robot's state, (N, 2) shared by the rows, or (n, N, 2) as
    each row holds it. ``heard`` (n, N): only these pairs can be linked; a robot never heard,
    or heard too long ago, is no neighbour (eq. 2's N_i^alpha without it).

    Every pair (i, j) is evaluated and an unlinked one adds 0.0 (:func:`_sum_over_j`): for one
    row that is fewer numpy calls than gathering the linked pairs, and a numpy call is most
    of what a robot process pays for its step. The (n, N, 2) arrays are column-major
    (order "F"), so that numpy's inner loops run over robots rather than over [x, y]; for
    all rows that, and the reference's allocator setting (``keep_freed_blocks`` in
    swarm/sim/reference.py), keep the dense form as fast as the gathered one.
    """
    offsets = np.subtract(p[:, None], all_p, order="F")  # p_i - p_j, (n, N, 2)
    distance = _length(offsets)
    linked = (distance <= r_alpha) & _not_self(rows, all_p.shape[-2])  # c_i^j (eqs. 2, 15)
    if heard is not None:
        linked &= heard
    d = np.maximum(distance, MIN_DISTANCE)
    k1, k2 = ctrl.k_ip_1j, ctrl.k_ip_2j
    # Eq. 17 (the gradient of eq. 16 with its sign typo fixed; see docs/model.md):
    # (k1 / d + k_d) * k1 / d^2 - k2 * (d - r_1^alpha), with k1 / d computed once.
    a = k1 / d
    scalar = (a + k_d) * a / d - k2 * (d - ctrl.r1_alpha)
    damping = ctrl.k_iv_j * np.subtract(v[:, None], all_v, order="F")
    terms = (scalar / d)[..., None] * offsets - damping
    return _sum_over_j(np.where(linked[..., None], terms, 0.0))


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
    toward = target_p - p  # -(p_i - p_t): eq. 23's direction, without a negation
    # Eq. 23's two branches share the direction, and its scale is k_t / r^tau inside r^tau and
    # k_t / d outside: k_t / max(d, r^tau), which also never divides by d = 0.
    scale = k_t / np.maximum(_length(toward), ctrl.r_tau)
    return cast(np.ndarray, scale[:, None] * toward - ctrl.k_iv_t * (v - target_v))


def control(f_o: np.ndarray, f_j: np.ndarray, f_t: np.ndarray) -> np.ndarray:
    """Eq. 8: u_i = f_i^o + f_i^j + f_i^t."""
    return cast(np.ndarray, f_o + f_j + f_t)
