"""Eqs. 19-21: the desired neighbour distance and what follows from it.

The coordinator node and the single-process reference both call :func:`adapt` on the
per-robot repulsion sums, in robot order, so both get the same floats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.config.scenario import Controller


@dataclass(frozen=True)
class Adaptation:
    r_k: float  # r_k^alpha, eq. 19 (may fall below r_1^alpha, or below zero: the split branch)
    r_alpha: float  # interaction range r^alpha, eq. 20
    k_d: float  # balance gain k_d, eqs. 18 and 21


def desired_distance(magnitude_sums: np.ndarray, counts: np.ndarray, ctrl: Controller) -> float:
    """Eq. 19 with c_o = c / sum c_i^o; with no obstacle sensed the sum is empty: r_0^alpha."""
    sensed = float(np.sum(counts))
    if sensed == 0.0:
        return ctrl.r0_alpha
    c_o = ctrl.c / sensed
    return ctrl.r0_alpha - c_o * float(np.sum(magnitude_sums))


def in_formation(r_k: float, ctrl: Controller) -> bool:
    """The first branch of eqs. 20, 21 and 24: r_1^alpha <= r_k^alpha <= r_0^alpha."""
    return ctrl.r1_alpha <= r_k <= ctrl.r0_alpha


def interaction_range(r_k: float, ctrl: Controller) -> float:
    """Eq. 20."""
    return 1.5 * r_k if in_formation(r_k, ctrl) else ctrl.r1_alpha


def balance_gain(r_k: float, ctrl: Controller) -> float:
    """Eq. 21 (eq. 18 on its first branch): F_i^j of eq. 17 vanishes at d = r_k^alpha."""
    k1, k2, r1 = ctrl.k_ip_1j, ctrl.k_ip_2j, ctrl.r1_alpha
    if in_formation(r_k, ctrl):
        return k2 * (r_k - r1) * r_k * r_k / k1 - k1 / r_k
    return -k1 / r1


def adapt(magnitude_sums: np.ndarray, counts: np.ndarray, ctrl: Controller) -> Adaptation:
    r_k = desired_distance(magnitude_sums, counts, ctrl)
    return Adaptation(r_k, interaction_range(r_k, ctrl), balance_gain(r_k, ctrl))


def unsensed(ctrl: Controller) -> Adaptation:
    """Eqs. 19-21 in a tick in which no robot senses an obstacle: eq. 19's sum is empty."""
    return adapt(np.zeros(1), np.zeros(1), ctrl)
