"""Eq. 1: double-integrator robots, m_i dv_i/dt = u_i, advanced by one step."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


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


# The safe policy of a robot nobody commands (docs/model.md, docs/reliability.md): the world,
# which owns the physics, brakes a robot whose agent is lost (or, in realtime, whose commands
# stopped arriving) with u = -c m v, i.e. dv/dt = -c v: its speed decays as e^{-c t} (halved
# in 0.69 s at c = 1/s) and it comes to rest in place, where the others keep it as a
# neighbour (eq. 9). |u| = c m |v| stays inside the controller's own range (|u| <= 28.3 N
# measured over the built-in scenarios, |v| <= 4.9 m/s: <= 4.9 m N).
BRAKE_RATE_PER_S = 1.0


def braking(v: NDArray[np.float64], mass: float) -> NDArray[np.float64]:
    """The braking command u = -c m v of robots with velocities ``v`` (c: BRAKE_RATE_PER_S)."""
    return (-BRAKE_RATE_PER_S * mass) * v
