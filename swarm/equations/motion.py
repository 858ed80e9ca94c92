"""Target and obstacle motion: stationary, constant velocity, or piecewise-linear waypoints.

Positions are evaluated in closed form at t = tick * dt, never integrated, so every process
that evaluates them gets the same floats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.config.scenario import Mover


@dataclass(frozen=True)
class Movers:
    """A set of moving points; linear ones are evaluated together, waypoint ones by table."""

    origin: np.ndarray  # (K, 2) position at t = 0 of the linear movers
    velocity: np.ndarray  # (K, 2)
    waypoints: tuple[np.ndarray | None, ...]  # per mover: (W, 3) [t, x, y] rows, or None

    @classmethod
    def from_scenario(cls, movers: list[Mover]) -> Movers:
        origin = np.array([m.position or (0.0, 0.0) for m in movers], dtype=float).reshape(-1, 2)
        velocity = np.array([m.velocity for m in movers], dtype=float).reshape(-1, 2)
        tables = tuple(
            None if m.waypoints is None else np.array(m.waypoints, dtype=float) for m in movers
        )
        return cls(origin, velocity, tables)

    def __len__(self) -> int:
        return int(self.origin.shape[0])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities at time ``t``, each (K, 2)."""
        p = self.origin + self.velocity * t
        v = self.velocity.copy()
        for k, table in enumerate(self.waypoints):
            if table is not None:
                p[k], v[k] = _along_waypoints(table, t)
        return p, v


def _along_waypoints(table: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    times = table[:, 0]
    position = np.array([np.interp(t, times, table[:, 1]), np.interp(t, times, table[:, 2])])
    if t < times[0] or t >= times[-1]:
        return position, np.zeros(2)
    seg = int(np.searchsorted(times, t, side="right")) - 1
    span = times[seg + 1] - times[seg]
    return position, (table[seg + 1, 1:] - table[seg, 1:]) / span


def target_at(target: Movers, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The single target's position and velocity, each (2,)."""
    p, v = target.at(t)
    return p[0], v[0]
