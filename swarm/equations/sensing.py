"""Obstacle sensing (eqs. 10 and 11): which obstacles each robot perceives within r^beta."""

from __future__ import annotations

from typing import cast

import numpy as np


def sense_obstacles(p: np.ndarray, obstacle_p: np.ndarray, r_beta: float) -> np.ndarray:
    """c_i^o as a boolean (N, M) array: obstacle o is within r^beta of robot i."""
    diff = p[:, None, :] - obstacle_p[None, :, :]
    distance = np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])
    return cast(np.ndarray, distance <= r_beta)
