"""The single-process reference run: world, agents and coordinator composed in one loop.

It is the oracle the distributed processes are checked against, so it calls exactly the
functions they call, in the same order, on the same data.

With a channel model (``[network]``, swarm/channel/model.py) every receiver works from what it
holds: robot i from its delayed copy of the state (its own position included) and of r_k,
the coordinator from each robot's delayed repulsion, the world from each robot's delayed
command. Robots holding the same (state tick, r_k tick) are computed in one call; the
controller functions are row-wise bit-identical, so grouping never changes a number.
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
from swarm.config.scenario import Scenario
from swarm.equations.adaptation import Adaptation, adapt
from swarm.equations.controller import command_step, repulsion_step
from swarm.equations.forces import ObstacleForce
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
    ctrl, dt, n = scenario.controller, scenario.sim.dt, scenario.n_robots
    world = WorldModel(scenario)
    total = scenario.n_ticks if n_ticks is None else n_ticks
    robots = np.arange(n)
    lines: dict[str, DelayLine] = {c: model.delay_line(c, robots) for c in CHANNELS}
    # What each receiver holds before the first message arrives: the initial conditions,
    # known to all (the tick-0 state), nothing sensed (so r_k = r_0^alpha), and u = 0.
    no_adaptation = adapt(np.zeros(n), np.zeros(n), ctrl)
    observations: dict[int, Observation] = {}
    repulsions: dict[int, ObstacleForce] = {}
    adaptations: dict[int, Adaptation] = {}
    commands: dict[int, np.ndarray] = {}
    histories: tuple[dict[int, Any], ...] = (repulsions, adaptations, commands)
    for k in range(total):
        if should_stop is not None and should_stop():
            return
        obs = observations[k] = world.observe()

        # Agents, step 1: each on its copy of the state (tick 0's until one arrives).
        held_state = lines["state"].step(k)
        state = np.maximum(held_state, 0)
        state_groups = _groups(state, robots)
        views = {s: delayed_view(observations[s], k, dt, model.compensate)
                 for s, _ in state_groups}  # fmt: skip
        if len(state_groups) == 1:
            view = views[state_groups[0][0]]
            repulsion = repulsion_step(view.p, view.v, view.obstacle_p, view.obstacle_v,
                                       view.sensed, ctrl)  # fmt: skip
        else:
            force, magnitude, count = np.empty((n, 2)), np.empty(n), np.empty(n)
            for s, rows in state_groups:
                view = views[s]
                part = repulsion_step(view.p[rows], view.v[rows], view.obstacle_p,
                                      view.obstacle_v, view.sensed[rows], ctrl)  # fmt: skip
                force[rows], magnitude[rows], count[rows] = (
                    part.force, part.magnitude_sum, part.count,
                )  # fmt: skip
            repulsion = ObstacleForce(force, magnitude, count)
        repulsions[k] = repulsion

        # The coordinator: eq. 19 on each robot's repulsion as it holds it (none yet: zero).
        held_rep = lines["repulsion"].step(k)
        sums, sensed = np.zeros(n), np.zeros(n)
        for s, rows in _groups(held_rep, robots):
            if s != NO_MESSAGE:
                sums[rows] = repulsions[s].magnitude_sum[rows]
                sensed[rows] = repulsions[s].count[rows]
        adaptation = adaptations[k] = adapt(sums, sensed, ctrl)

        # Agents, step 2: on the same state copy and their copy of r_k.
        held_rk = lines["rk"].step(k)
        u = np.empty((n, 2))
        pairs = state * (k + 2) + (held_rk + 1)  # one number per (state tick, r_k tick)
        for pair, rows in _groups(pairs, robots):
            s, r = divmod(pair, k + 2)
            view, r = views[s], r - 1
            ad = no_adaptation if r == NO_MESSAGE else adaptations[r]
            u[rows] = command_step(rows, view.p, view.v, view.target_p, view.target_v,
                                   _rows_of(repulsion, rows), ad, ctrl)  # fmt: skip
        commands[k] = u

        # The world: each robot's command as it holds it (none yet: u = 0).
        held_u = lines["command"].step(k)
        applied = np.zeros((n, 2))
        for s, rows in _groups(held_u, robots):
            if s != NO_MESSAGE:
                applied[rows] = commands[s][rows]

        held = Held(held_state.copy(), held_rep.copy(), held_rk.copy(), held_u.copy(), applied)
        yield TickRecord(obs, repulsion, adaptation, u, held)
        world.advance(applied)

        if k % PRUNE_EVERY == PRUNE_EVERY - 1:
            _prune(observations, lines["state"].oldest_needed(), keep=0)
            for history, channel in zip(histories, CHANNELS[1:], strict=True):
                _prune(history, lines[channel].oldest_needed())


def _groups(held: np.ndarray, robots: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(value, rows holding it) for each distinct value, in increasing order of value."""
    first = held[0]
    if (held == first).all():  # the common case: every robot holds the same tick
        return [(int(first), robots)]
    return [(s, np.flatnonzero(held == s)) for s in sorted(set(held.tolist()))]


def _prune(history: dict[int, Any], oldest: int, keep: int | None = None) -> None:
    for tick in [t for t in history if t < oldest and t != keep]:
        del history[tick]
