"""The alpha-graph of one tick: pair distances, nearest neighbours, connected components.

Shared by the analysis of a whole run (``swarm.analysis.metrics``, vectorised over ticks) and
the per-tick summary written into every trace (``swarm.trace.plottable``), so both count
components the same way (:func:`count_components`).
"""

from __future__ import annotations

from functools import cache, lru_cache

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


@lru_cache(maxsize=64)
def _components_of_pattern(n: int, pattern: bytes) -> int:
    i, j = np.nonzero(np.frombuffer(pattern, dtype=bool).reshape(n, n))
    return count_components(n, i, j)


def link_components(links: np.ndarray) -> int:
    """Components of the graph with the (N, N) boolean adjacency ``links``; a link pattern
    seen recently is not solved again (a formation keeps its links for many ticks, and at
    N = 100 the union-find over its links would be most of a tick's summary)."""
    return _components_of_pattern(links.shape[0], np.ascontiguousarray(links).tobytes())


@cache
def upper_mask(n: int) -> np.ndarray:
    """(N, N) True above the diagonal: each robot pair once."""
    mask = np.triu(np.ones((n, n), dtype=bool), k=1)
    mask.setflags(write=False)
    return mask


@cache
def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each robot pair i < j once, in row-major order: (i, j), and their flat positions
    i * n + j and j * n + i in an (N, N) matrix."""
    i, j = np.triu_indices(n, k=1)
    arrays = (i, j, i * n + j, j * n + i)
    for array in arrays:
        array.setflags(write=False)
    return arrays


def pair_distances(p: np.ndarray) -> np.ndarray:
    """(..., P) ||p_i - p_j|| of each pair of :func:`pair_indices`, for (..., N, 2) ``p``."""
    i, j, _, _ = pair_indices(p.shape[-2])
    x, y = p[..., 0], p[..., 1]
    return np.hypot(x[..., i] - x[..., j], y[..., i] - y[..., j])


def distance_matrix(p: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
    """(..., N, N) ||p_i - p_j||, inf on the diagonal (a robot is not its own neighbour), for
    (..., N, 2) ``p`` (whose :func:`pair_distances` are ``pairs`` if given). Each pair's
    distance is computed once and mirrored: p_j - p_i is -(p_i - p_j) exactly and hypot
    ignores signs, so the matrix is the one computed in full, at half the hypot calls (the
    costliest part of a 100-robot summary)."""
    n = p.shape[-2]
    _, _, upper, lower = pair_indices(n)
    d = np.empty((*p.shape[:-2], n * n))
    pairs = pair_distances(p) if pairs is None else pairs
    d[..., upper] = pairs
    d[..., lower] = pairs
    d[..., :: n + 1] = np.inf
    return d.reshape(*p.shape[:-2], n, n)


def nearest_obstacle(p: np.ndarray, obstacle_p: np.ndarray) -> np.ndarray | None:
    """(N,) distance from each robot to its closest obstacle; None without obstacles."""
    if not obstacle_p.shape[0]:
        return None
    diff = p[:, None, :] - obstacle_p[None, :, :]
    return np.hypot(diff[..., 0], diff[..., 1]).min(axis=1)
