"""The alpha-graph of one tick: pair distances, nearest neighbours, connected components.

Shared by the analysis of a whole run (``swarm.analysis.metrics``, vectorised over ticks) and
the per-tick summary written into every trace (``swarm.trace.plottable``), so both count
components and distances the same way.
"""

from __future__ import annotations

from functools import cache

import numpy as np


def count_components(n: int, i: np.ndarray, j: np.ndarray) -> int:
    """Connected components of the graph on ``n`` nodes with edges ``(i[k], j[k])``."""
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    count = n
    for a, b in zip(i.tolist(), j.tolist(), strict=True):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            count -= 1
    return count


@cache
def upper_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The index pairs i < j of ``n`` robots (cached: a tick of a run has one N)."""
    i, j = np.triu_indices(n, k=1)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


def pair_distances(p: np.ndarray) -> np.ndarray:
    """(P,) ||p_i - p_j|| over :func:`upper_pairs`."""
    i, j = upper_pairs(p.shape[0])
    diff = p[i] - p[j]
    return np.hypot(diff[:, 0], diff[:, 1])


def nearest_robot(p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) distance from each robot to its closest other robot (inf when N = 1), given the
    :func:`pair_distances` ``d`` of ``p``."""
    n = p.shape[0]
    if n < 2:
        return np.full(n, np.inf)
    i, j = upper_pairs(n)
    full = np.empty((n, n))
    full[i, j] = d
    full[j, i] = d
    np.fill_diagonal(full, np.inf)
    return full.min(axis=1)


def nearest_obstacle(p: np.ndarray, obstacle_p: np.ndarray) -> np.ndarray | None:
    """(N,) distance from each robot to its closest obstacle; None without obstacles."""
    if not obstacle_p.shape[0]:
        return None
    diff = p[:, None, :] - obstacle_p[None, :, :]
    return np.hypot(diff[..., 0], diff[..., 1]).min(axis=1)
