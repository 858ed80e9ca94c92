"""Metrics of one run, from its trace: what Section V of the paper reads off Figs. 5-9.

:func:`analyze` returns an :class:`Analysis`, whose :meth:`Analysis.to_json` is the document of
``swarm analyze --json`` (the keys are :data:`KEYS` then :data:`EXTRA_KEYS`, in that order,
described in docs/trace-format.md, "Analysis"). Everything is vectorised over ticks; the pairwise
distances are computed in blocks of ticks so N = 100 robots fit in memory.

Definitions (r_k = r_k^alpha and r^alpha from the coordinator's rk message of the same tick):

- alpha-link: a robot pair with ||p_i - p_j|| <= r^alpha (the neighbour set of eq. 8).
- formation time: the first time after which, until the first obstacle is sensed, there is
  at least one alpha-link and every alpha-link stays within +-5 % of r_k (the issue's
  definition: it says nothing of robots that have no link yet).
- connected formation time (extra): the same, with the alpha-graph also one component, so
  every robot is linked. In paper-fig5 robot 2 starts 52-60 m from the others, beyond
  r^alpha = 30, and joins only after the obstacles, so this one is None there.
- contact episode: a maximal run of ticks in which one robot-robot or robot-obstacle pair is
  closer than the collision radius (config ``world.collision_radius``).
- shrink interval: a maximal run of ticks with r_1 <= r_k < r_0; split: r_k < r_1. Runs of
  one kind less than :data:`MERGE_GAP_S` apart are merged into one episode (the gap may be of
  another kind), so a robot flickering at the edge of r^beta is not reported as many
  shrinks. Intervals are [t of the first tick, t of the last tick].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from swarm.trace.graph import count_components
from swarm.trace.reader import RunData, read_run

FORMATION_TOLERANCE = 0.05  # links within +-5 % of r_k^alpha count as "in formation"
MERGE_GAP_S = 1.0  # shrink/split runs closer than this are one episode
CHUNK_ELEMENTS = 2_000_000  # pair distances per block of ticks (~16 MB of float64)
OPT_DIGITS = 6  # every float of the analysis is rounded to this, to drop float noise

KEYS = (
    "formation_time_s",
    "min_robot_distance",
    "min_robot_distance_time_s",
    "min_obstacle_distance",
    "min_obstacle_distance_time_s",
    "collisions",
    "rk_min",
    "shrink_intervals",
    "split_intervals",
    "formation_rmse",
    "max_components",
    "time_to_target_s",
    "final_target_distance",
)


# [start, end] of an episode, in s of sim time (rounded as every float here). Always finite:
# the times are the states' headers, which the wire codec refuses when they are not.
Span = tuple[float, float]


@dataclass(frozen=True)
class Rejected:
    """What the nodes rejected (their tallies in the trace): the total, per reason, per key
    (then per reason), per node."""

    total: int
    by_reason: dict[str, int]
    by_key: dict[str, dict[str, int]]
    by_node: dict[str, int]

    def to_json(self) -> dict[str, Any]:
        return {"total": self.total, "by_reason": dict(self.by_reason),
                "by_key": {k: dict(v) for k, v in self.by_key.items()},
                "by_node": dict(self.by_node)}  # fmt: skip


@dataclass(frozen=True)
class Analysis:
    """The metrics of one run. The fields are the JSON keys, in the JSON's order: the
    issue's metrics (:data:`KEYS`), then the extras for the summary and for scenario checks
    (:data:`EXTRA_KEYS`). Floats are rounded and None where a metric does not apply."""

    formation_time_s: float | None
    min_robot_distance: float | None
    min_robot_distance_time_s: float | None
    min_obstacle_distance: float | None
    min_obstacle_distance_time_s: float | None
    collisions: int
    rk_min: float | None
    shrink_intervals: tuple[Span, ...]
    split_intervals: tuple[Span, ...]
    formation_rmse: float | None
    max_components: int
    time_to_target_s: float | None
    final_target_distance: float | None
    # extras
    connected_formation_time_s: float | None
    first_obstacle_sensed_s: float | None
    robot_collisions: int
    obstacle_collisions: int
    collision_radius: float
    final_rk: float | None
    final_components: int
    # When the links are broken (the paper's "robots become free robots"): the split
    # (r_k < r_1) breaks them, and they stay broken until the groups re-link.
    disconnected_intervals: tuple[Span, ...]
    time_shrunk_s: float | None
    time_split_s: float | None
    ticks: int
    duration_s: float | None
    robots: int
    obstacles: int
    scenario: str
    run_id: str
    incomplete_ticks: int
    invalid_messages: int
    rejected: Rejected
    truncated: bool
    # Each node lost, back, or a fault policy acting (fault_events; docs/reliability.md).
    faults: tuple[dict[str, Any], ...]
    # A new metric is a field here (last, so the JSON's order is kept), a value in analyze().

    def to_json(self) -> dict[str, Any]:
        """The JSON-ready dict of ``swarm analyze --json``: spans as [a, b] lists, nested
        records as their own ``to_json()``."""
        return {f.name: _json_value(getattr(self, f.name)) for f in fields(self)}


def _json_value(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_json_value(v) for v in value]
    if hasattr(value, "to_json"):
        return value.to_json()
    return value


# Also returned, for the summary and for scenario checks (docs/trace-format.md).
EXTRA_KEYS = tuple(f.name for f in fields(Analysis))[len(KEYS) :]


@dataclass(frozen=True)
class TickSeries:
    """Per-tick quantities behind the metrics (also what the plots draw)."""

    min_robot_distance: np.ndarray  # (T,) m
    min_obstacle_distance: np.ndarray  # (T,) m, NaN without obstacles
    n_links: np.ndarray  # (T,) alpha-links
    mean_link_distance: np.ndarray  # (T,) m, NaN without links
    link_sq_error: np.ndarray  # (T,) sum over links of (d - r_k)^2
    links_in_band: np.ndarray  # (T,) bool: every link within FORMATION_TOLERANCE of r_k
    components: np.ndarray  # (T,) connected components of the alpha-graph
    target_distance: np.ndarray  # (T,) m, centroid to target
    robot_contacts: int  # contact episodes, robot-robot
    obstacle_contacts: int  # contact episodes, robot-obstacle


def _contact_starts(below: np.ndarray, previous: np.ndarray) -> int:
    """Rising edges of ``below`` (C, K) given the row before it."""
    before = np.concatenate([previous[None], below[:-1]], axis=0)
    return int(np.count_nonzero(below & ~before))


def _components(packed: np.ndarray, n: int, pairs: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Components per tick from bit-packed adjacency rows, solved once per distinct pattern."""
    t = packed.shape[0]
    if t == 0:
        return np.zeros(0, dtype=np.int64)
    changed = np.ones(t, dtype=bool)
    changed[1:] = np.any(packed[1:] != packed[:-1], axis=1)
    run_of_tick = np.cumsum(changed) - 1
    patterns, inverse = np.unique(packed[changed], axis=0, return_inverse=True)
    n_pairs = pairs[0].shape[0]
    per_pattern = np.empty(patterns.shape[0], dtype=np.int64)
    for k, row in enumerate(patterns):
        on = np.unpackbits(row, count=n_pairs).astype(bool)
        per_pattern[k] = count_components(n, pairs[0][on], pairs[1][on])
    return per_pattern[inverse.reshape(-1)][run_of_tick]


def tick_series(
    run: RunData, collision_radius: float, chunk_elements: int = CHUNK_ELEMENTS
) -> TickSeries:
    """Pairwise quantities per tick, in blocks of about ``chunk_elements`` pair distances."""
    t, n, m = run.n_ticks, run.n_robots, run.n_obstacles
    i, j = np.triu_indices(n, k=1)
    n_pairs = i.shape[0]
    block = max(1, chunk_elements // max(n_pairs, n * m, 1))
    min_rr = np.full(t, np.inf)
    min_ro = np.full(t, np.inf)
    n_links = np.zeros(t, dtype=np.int64)
    link_sum = np.zeros(t)
    sq_err = np.zeros(t)
    in_band = np.zeros(t, dtype=bool)
    packed = np.zeros((t, (n_pairs + 7) // 8), dtype=np.uint8)
    prev_rr = np.zeros(n_pairs, dtype=bool)
    prev_ro = np.zeros(n * m, dtype=bool)
    robot_contacts = obstacle_contacts = 0
    for a in range(0, t, block):
        b = min(t, a + block)
        p = run.p[a:b]
        diff = p[:, i] - p[:, j]
        d = np.hypot(diff[..., 0], diff[..., 1])  # (C, P)
        r_k = run.r_k[a:b, None]
        adj = d <= run.r_alpha[a:b, None]
        err = d - r_k
        if n_pairs:
            min_rr[a:b] = d.min(axis=1)
        n_links[a:b] = adj.sum(axis=1)
        link_sum[a:b] = np.where(adj, d, 0.0).sum(axis=1)
        sq_err[a:b] = np.where(adj, err * err, 0.0).sum(axis=1)
        in_band[a:b] = np.all(~adj | (np.abs(err) <= FORMATION_TOLERANCE * r_k), axis=1)
        packed[a:b] = np.packbits(adj, axis=1)
        below = d < collision_radius
        robot_contacts += _contact_starts(below, prev_rr)
        prev_rr = below[-1]
        if m:
            od = run.p[a:b, :, None, :] - run.obstacle_p[a:b, None, :, :]
            do = np.hypot(od[..., 0], od[..., 1]).reshape(b - a, n * m)
            do = np.where(np.isnan(do), np.inf, do)  # a tick missing its obstacles message
            min_ro[a:b] = do.min(axis=1)
            below = do < collision_radius
            obstacle_contacts += _contact_starts(below, prev_ro)
            prev_ro = below[-1]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_link = np.where(n_links > 0, link_sum / np.maximum(n_links, 1), np.nan)
    min_ro[np.isinf(min_ro)] = np.nan
    centroid = run.p.mean(axis=1)
    target_distance = np.hypot(*(centroid - run.target_p).T)
    return TickSeries(
        min_robot_distance=min_rr,
        min_obstacle_distance=min_ro,
        n_links=n_links,
        mean_link_distance=mean_link,
        link_sq_error=sq_err,
        links_in_band=in_band,
        components=_components(packed, n, (i, j)),
        target_distance=target_distance,
        robot_contacts=robot_contacts,
        obstacle_contacts=obstacle_contacts,
    )


def intervals(mask: np.ndarray, t: np.ndarray, merge_gap: float = MERGE_GAP_S) -> list[list[float]]:
    """Maximal runs of ``mask`` as [t_first, t_last], merging runs less than merge_gap apart."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    out: list[list[float]] = []
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        if out and t[s] - out[-1][1] < merge_gap:
            out[-1][1] = float(t[e])
        else:
            out.append([float(t[s]), float(t[e])])
    return out


def _first(mask: np.ndarray) -> int | None:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def _opt(x: float | None, digits: int = OPT_DIGITS) -> float | None:
    """A JSON-ready float (None for missing/NaN), rounded to drop float noise."""
    if x is None or not math.isfinite(float(x)):
        return None
    return round(float(x), digits)


def formation_start(good: np.ndarray, first_sensed: int | None) -> int | None:
    """Index from which ``good`` holds until ``first_sensed`` (exclusive; the end if None)."""
    end = good.shape[0] if first_sensed is None else first_sensed
    if end == 0 or not good[end - 1]:
        return None
    bad = np.flatnonzero(~good[:end])
    return int(bad[-1]) + 1 if bad.size else 0


def analyze(run: RunData | str | Path) -> Analysis:
    """The metrics of one run (a trace path or a RunData)."""
    if not isinstance(run, RunData):
        run = read_run(run, commands=False)
    ctrl = run.controller
    r0, r1, r_tau = float(ctrl["r0_alpha"]), float(ctrl["r1_alpha"]), float(ctrl["r_tau"])
    collision_radius = float(run.config.get("world", {}).get("collision_radius", 0.0))
    s = tick_series(run, collision_radius)
    t = run.t

    first_sensed = None
    if run.sensed_count is not None:
        first_sensed = _first(np.maximum(run.sensed_count, 0).sum(axis=1) > 0)
    linked_in_band = s.links_in_band & (s.n_links > 0)
    start = formation_start(linked_in_band, first_sensed)
    connected_start = formation_start(linked_in_band & (s.components == 1), first_sensed)

    rmse = None
    if start is not None:
        sel = np.zeros(run.n_ticks, dtype=bool)
        sel[start:] = True
        sel &= run.r_k >= r1
        links = int(s.n_links[sel].sum())
        if links:
            rmse = math.sqrt(float(s.link_sq_error[sel].sum()) / links)

    k_rr = int(np.argmin(s.min_robot_distance)) if run.n_robots > 1 else None
    has_obstacle = run.n_obstacles > 0 and not np.all(np.isnan(s.min_obstacle_distance))
    k_ro = int(np.nanargmin(s.min_obstacle_distance)) if has_obstacle else None
    reached = _first(s.target_distance <= r_tau)
    shrink = (run.r_k >= r1) & (run.r_k < r0)
    split = run.r_k < r1
    dt = run.dt
    return Analysis(
        formation_time_s=_opt(t[start]) if start is not None else None,
        min_robot_distance=_opt(s.min_robot_distance[k_rr]) if k_rr is not None else None,
        min_robot_distance_time_s=_opt(t[k_rr]) if k_rr is not None else None,
        min_obstacle_distance=_opt(s.min_obstacle_distance[k_ro]) if k_ro is not None else None,
        min_obstacle_distance_time_s=_opt(t[k_ro]) if k_ro is not None else None,
        collisions=s.robot_contacts + s.obstacle_contacts,
        rk_min=_opt(run.r_k.min()),
        shrink_intervals=_spans(intervals(shrink, t)),
        split_intervals=_spans(intervals(split, t)),
        formation_rmse=_opt(rmse),
        max_components=int(s.components.max()),
        time_to_target_s=_opt(t[reached]) if reached is not None else None,
        final_target_distance=_opt(s.target_distance[-1]),
        # extras
        connected_formation_time_s=(
            _opt(t[connected_start]) if connected_start is not None else None
        ),
        first_obstacle_sensed_s=_opt(t[first_sensed]) if first_sensed is not None else None,
        robot_collisions=s.robot_contacts,
        obstacle_collisions=s.obstacle_contacts,
        collision_radius=collision_radius,
        final_rk=_opt(run.r_k[-1]),
        final_components=int(s.components[-1]),
        disconnected_intervals=_spans(intervals(s.components > 1, t)),
        time_shrunk_s=_opt(np.count_nonzero(shrink) * dt),
        time_split_s=_opt(np.count_nonzero(split) * dt),
        ticks=run.n_ticks,
        duration_s=_opt(t[-1] - t[0] + dt),
        robots=run.n_robots,
        obstacles=run.n_obstacles,
        scenario=run.metadata.get("scenario", ""),
        run_id=run.metadata.get("run_id", ""),
        incomplete_ticks=run.incomplete_ticks,
        invalid_messages=run.invalid_messages,
        rejected=rejected_counts(run.rejected),
        truncated=run.truncated,
        faults=fault_events(run.faults),
    )


def _spans(runs: list[list[float]]) -> tuple[Span, ...]:
    return tuple((round(a, OPT_DIGITS), round(b, OPT_DIGITS)) for a, b in runs)


FAULT_FIELDS = ("node", "kind", "tick", "t", "observer", "detected_after_s", "recovered_after_s")


def fault_events(faults: list[dict[str, Any]]) -> tuple[dict[str, Any], ...]:
    """The trace's fault events (docs/reliability.md), by tick: each a node lost, back, or a
    policy acting, with the observer's time to detect it and to recover."""
    ordered = sorted(faults, key=lambda f: (f["tick"], f["node"], f["observer"]))
    return tuple({name: f[name] for name in FAULT_FIELDS} for f in ordered)


def rejected_counts(by_node: dict[str, dict[str, dict[str, int]]]) -> Rejected:
    """What the nodes rejected (their tallies): the total, per reason, per key, per node."""
    by_reason: dict[str, int] = {}
    by_key: dict[str, dict[str, int]] = {}
    nodes: dict[str, int] = {}
    for node, reasons in sorted(by_node.items()):
        for reason, keys in reasons.items():
            for key, n in keys.items():
                by_reason[reason] = by_reason.get(reason, 0) + n
                per_key = by_key.setdefault(key, {})
                per_key[reason] = per_key.get(reason, 0) + n
                nodes[node] = nodes.get(node, 0) + n
    return Rejected(sum(nodes.values()), by_reason, by_key, nodes)
