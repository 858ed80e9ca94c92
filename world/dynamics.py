"""Eq. 1: double-integrator robots, m_i dv_i/dt = u_i, advanced by one step."""

from __future__ import annotations

import numpy as np


def integrate(
    p: np.ndarray, v: np.ndarray, u: np.ndarray, mass: float, dt: float, integrator: str
) -> tuple[np.ndarray, np.ndarray]:
    """Advance all robots by ``dt`` under the command ``u`` held constant over the step.

    ``zoh`` (the default) is the exact solution of eq. 1 under a zero-order hold: the
    controller is a sampled-data controller, and this leaves the sampling as the only
    approximation. The Euler variants are kept for comparison (docs/model.md).
    """
    a = u / mass
    if integrator == "zoh":
        return p + v * dt + (0.5 * dt * dt) * a, v + a * dt
    if integrator == "semi_implicit_euler":
        v_next = v + a * dt
        return p + v_next * dt, v_next
    if integrator == "explicit_euler":
        return p + v * dt, v + a * dt
    raise ValueError(f"unknown integrator {integrator!r}")


def braking(v: np.ndarray, mass: float, brake_time: float) -> np.ndarray:
    """u = -c v with c = m / brake_time: under eq. 1 the speed decays as exp(-t / brake_time),
    so a robot comes to rest where it is, without a target or a neighbour to steer by."""
    return (-mass / brake_time) * v
