"""The single-process reference run: world, agents and coordinator composed in one loop.

It is the oracle the distributed processes are checked against, so it calls exactly the
functions they call, in the same order, on the same data.

With a channel model (``[network]``, swarm/channel/model.py) every receiver works from what it
holds: robot i from its delayed copy of the state (its own position included) and of r_k,
the coordinator from each robot's delayed repulsion, the world from each robot's delayed
command. With the neighbour channel modelled, robot i's state copy gives only its own state,
the target and its sensing, and its view of each robot j comes from the (i, j) link
(swarm/channel/neighbours.py). Robots holding the same (state tick, r_k tick) are computed in
one call; the controller functions are row-wise bit-identical, so grouping never changes a
number.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from swarm.channel.model import (
    CHANNELS,
    NO_MESSAGE,
    DelayLine,
    NetworkModel,
    network_model,
    predict_positions,
)
from swarm.channel.neighbours import NeighbourHold, NeighbourLinks
from swarm.config.scenario import Scenario
from swarm.equations.adaptation import Adaptation, adapt
from swarm.equations.controller import command_step, repulsion_step
from swarm.equations.forces import NeighbourView, ObstacleForce
from swarm.equations.world_model import Observation, WorldModel

PRUNE_EVERY = 256  # ticks between dropping history no link can still deliver


@dataclass(frozen=True)
class Held:
    """Per robot, the send tick each receiver holds this tick (``NO_MESSAGE``: none yet)."""

    state: np.ndarray  # (N,) at robot i
    repulsion: np.ndarray  # (N,) robot i's, at the coordinator
    rk: np.ndarray  # (N,) at robot i
    command: np.ndarray  # (N,) robot i's, at the world
    applied_u: np.ndarray  # (N, 2) the commands the world integrates this tick
    neighbour: NeighbourHold | None = None  # what robot i holds of robot j (neighbour channel)


@dataclass(frozen=True)
class TickRecord:
    """One tick of the closed loop: what the world saw and what every node computed."""

    obs: Observation
    repulsion: ObstacleForce
    adaptation: Adaptation
    u: np.ndarray  # (N, 2) as the agents sent it
    held: Held | None = None  # with a channel model only


def close_loop(obs: Observation, scenario: Scenario) -> TickRecord:
    ctrl = scenario.controller
    rows = np.arange(obs.p.shape[0])
    repulsion = repulsion_step(obs.p, obs.v, obs.obstacle_p, obs.obstacle_v, obs.sensed, ctrl)
    adaptation = adapt(repulsion.magnitude_sum, repulsion.count, ctrl)
    u = command_step(rows, obs.p, obs.v, obs.target_p, obs.target_v, repulsion, adaptation, ctrl)
    return TickRecord(obs, repulsion, adaptation, u)


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_HEAP_KEPT_BYTES = 64 << 20


def keep_freed_blocks() -> None:
    """Let glibc reuse the loop's large freed blocks instead of returning them to the kernel.

    At N = 100 a tick's neighbour step builds (N, N, 2) temporaries of 160 KB, and by default
    glibc hands blocks that size back when they are freed (mmap threshold, heap trimming), so
    every tick faulted them in again page by page: the all-rows step at N = 100 took ~2.9x
    as long that way (bench/bench_neighbour_step.py). It changes this process's allocator settings
    only: the process then keeps up to 128 MiB of freed memory for reuse instead of handing
    it back. A libc without ``mallopt`` is left as it is.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError, TypeError):
        return
    mallopt(_M_MMAP_THRESHOLD, _HEAP_KEPT_BYTES)
    mallopt(_M_TRIM_THRESHOLD, 2 * _HEAP_KEPT_BYTES)


def simulate(
    scenario: Scenario, n_ticks: int | None = None, should_stop: Callable[[], bool] | None = None
) -> Iterator[TickRecord]:
    """Yield one record per tick, ``n_ticks`` of them (the scenario's duration by default)."""
    keep_freed_blocks()
    model = network_model(scenario)
    if model.active:
        yield from _simulate_network(scenario, model, n_ticks, should_stop)
        return
    world = WorldModel(scenario)
    total = scenario.n_ticks if n_ticks is None else n_ticks
    for _ in range(total):
        if should_stop is not None and should_stop():
            return
        record = close_loop(world.observe(), scenario)
        yield record
        world.advance(record.u)


def delayed_view(obs: Observation, tick: int, dt: float, compensate: bool) -> Observation:
    """What a robot holding ``obs`` knows at ``tick``; with compensation, every position
    (robots, obstacles, target) carried forward by the age of the data."""
    if not compensate:
        return obs
    age = (tick - obs.tick) * dt
    return replace(
        obs,
        p=predict_positions(obs.p, obs.v, age),
        obstacle_p=predict_positions(obs.obstacle_p, obs.obstacle_v, age),
        target_p=predict_positions(obs.target_p, obs.target_v, age),
    )


def _rows_of(force: ObstacleForce, rows: np.ndarray) -> ObstacleForce:
    return ObstacleForce(force.force[rows], force.magnitude_sum[rows], force.count[rows])


def _simulate_network(
    scenario: Scenario,
    model: NetworkModel,
    n_ticks: int | None,
    should_stop: Callable[[], bool] | None,
) -> Iterator[TickRecord]:
    loop = _NetworkLoop(scenario, model)
    total = scenario.n_ticks if n_ticks is None else n_ticks
    for k in range(total):
        if should_stop is not None and should_stop():
            return
        record = loop.tick(k)
        yield record
        loop.world.advance(record.held.applied_u if record.held is not None else record.u)
        if k % PRUNE_EVERY == PRUNE_EVERY - 1:
            loop.prune()


class _NetworkLoop:
    """The closed loop under a channel model, one tick at a time: every receiver works from
    what its links hold (docs/latency.md, "What a receiver holds")."""

    def __init__(self, scenario: Scenario, model: NetworkModel) -> None:
        self.scenario, self.model = scenario, model
        self.ctrl, self.dt, n = scenario.controller, scenario.sim.dt, scenario.n_robots
        self.world = WorldModel(scenario)
        self.robots = np.arange(n)
        self.lines: dict[str, DelayLine] = {c: model.delay_line(c, self.robots) for c in CHANNELS}
        # Robot i's view of robot j from the (i, j) link, when the neighbour channel is
        # modelled; otherwise from the state robot i holds.
        self.neighbours = NeighbourLinks(model, self.robots) if model.neighbours_modelled else None
        # What each receiver holds before the first message arrives: the initial conditions,
        # known to all (the tick-0 state), nothing sensed (so r_k = r_0^alpha), and u = 0.
        self.no_adaptation = adapt(np.zeros(n), np.zeros(n), self.ctrl)
        self.observations: dict[int, Observation] = {}
        self.repulsions: dict[int, ObstacleForce] = {}
        self.adaptations: dict[int, Adaptation] = {}
        self.commands: dict[int, np.ndarray] = {}

    def tick(self, k: int) -> TickRecord:
        obs = self.observations[k] = self.world.observe()
        held_state = self.lines["state"].step(k)
        state = np.maximum(held_state, 0)
        views = {s: delayed_view(self.observations[s], k, self.dt, self.model.compensate)
                 for s, _ in _groups(state, self.robots)}  # fmt: skip
        neighbours = None if self.neighbours is None else self.neighbours.step(k, obs.p, obs.v)
        repulsion = self.repulsions[k] = self._repulse(state, views)
        held_rep = self.lines["repulsion"].step(k)
        adaptation = self.adaptations[k] = self._adapt(held_rep)
        held_rk = self.lines["rk"].step(k)
        u = self.commands[k] = self._command(k, state, views, held_rk, repulsion, neighbours)
        held_u = self.lines["command"].step(k)
        applied = np.zeros((self.robots.shape[0], 2))
        for s, rows in _groups(held_u, self.robots):
            if s != NO_MESSAGE:
                applied[rows] = self.commands[s][rows]
        copies = (held_state.copy(), held_rep.copy(), held_rk.copy(), held_u.copy())
        held = Held(*copies, applied, neighbours)
        return TickRecord(obs, repulsion, adaptation, u, held)

    def _repulse(self, state: np.ndarray, views: dict[int, Observation]) -> ObstacleForce:
        """Agents, step 1: eq. 9, each on its copy of the state (tick 0's until one arrives)."""
        ctrl, groups = self.ctrl, _groups(state, self.robots)
        if len(groups) == 1:
            view = views[groups[0][0]]
            return repulsion_step(view.p, view.v, view.obstacle_p, view.obstacle_v,
                                  view.sensed, ctrl)  # fmt: skip
        n = self.robots.shape[0]
        force, magnitude, count = np.empty((n, 2)), np.empty(n), np.empty(n)
        for s, rows in groups:
            view = views[s]
            part = repulsion_step(view.p[rows], view.v[rows], view.obstacle_p,
                                  view.obstacle_v, view.sensed[rows], ctrl)  # fmt: skip
            force[rows], magnitude[rows], count[rows] = (
                part.force, part.magnitude_sum, part.count,
            )  # fmt: skip
        return ObstacleForce(force, magnitude, count)

    def _adapt(self, held_rep: np.ndarray) -> Adaptation:
        """The coordinator: eq. 19 on each robot's repulsion as it holds it (none yet: zero)."""
        n = self.robots.shape[0]
        sums, sensed = np.zeros(n), np.zeros(n)
        for s, rows in _groups(held_rep, self.robots):
            if s != NO_MESSAGE:
                sums[rows] = self.repulsions[s].magnitude_sum[rows]
                sensed[rows] = self.repulsions[s].count[rows]
        return adapt(sums, sensed, self.ctrl)

    def _command(
        self,
        k: int,
        state: np.ndarray,
        views: dict[int, Observation],
        held_rk: np.ndarray,
        repulsion: ObstacleForce,
        neighbours: NeighbourHold | None,
    ) -> np.ndarray:
        """Agents, step 2: on the same state copy, their copy of r_k, and (the neighbour
        channel) their view of the other robots."""
        u = np.empty((self.robots.shape[0], 2))
        pairs = state * (k + 2) + (held_rk + 1)  # one number per (state tick, r_k tick)
        for pair, rows in _groups(pairs, self.robots):
            s, r = divmod(pair, k + 2)
            view, r = views[s], r - 1
            ad = self.no_adaptation if r == NO_MESSAGE else self.adaptations[r]
            seen = None
            if neighbours is not None:
                seen = NeighbourView(neighbours.p[rows], neighbours.v[rows], neighbours.heard[rows])
            u[rows] = command_step(rows, view.p, view.v, view.target_p, view.target_v,
                                   _rows_of(repulsion, rows), ad, self.ctrl, seen)  # fmt: skip
        return u

    def prune(self) -> None:
        """Drop the history no link can still deliver."""
        _prune(self.observations, self.lines["state"].oldest_needed(), keep=0)
        histories: tuple[dict[int, Any], ...] = (self.repulsions, self.adaptations, self.commands)
        for history, channel in zip(histories, CHANNELS[1:], strict=True):
            _prune(history, self.lines[channel].oldest_needed())


def _groups(held: np.ndarray, robots: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(value, rows holding it) for each distinct value, in increasing order of value."""
    first = held[0]
    if (held == first).all():  # the common case: every robot holds the same tick
        return [(int(first), robots)]
    return [(s, np.flatnonzero(held == s)) for s in sorted(set(held.tolist()))]


def _prune(history: dict[int, Any], oldest: int, keep: int | None = None) -> None:
    for tick in [t for t in history if t < oldest and t != keep]:
        del history[tick]
