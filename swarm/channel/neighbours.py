"""The neighbour channel at its receivers: what each robot holds of every other robot.

Robot i holds, of each robot j != i, the newest p_j, v_j that has arrived on the (i, j) link
(docs/latency.md, "The neighbour channel"). :class:`NeighbourLinks` is that receiving end for
a block of receivers: all N robots in the reference, one robot in its own process. It steps
the links' delay line once per tick on the true positions of that tick (a ranged link is
decided on its sending distance), keeps each link's held state, and returns per receiver:

- ``source``: the send tick of the state it holds of each robot (its own entry: the tick);
- ``heard``: whether robot j counts at all for eq. 2: robot i heard j (or knew j's initial
  state, see below) and the held state is no older than ``network.max_age``; never itself;
- ``p``, ``v``: the held states (carried forward by their age under ``compensate``).

Before the first arrival a link holds robot j's tick-0 state, as the state channel does (the
initial conditions are known), but only if j was within ``comm_range`` of i at tick 0: the
initial conditions a robot knows are those of the robots it can hear. The range loss and the
blackouts decide messages, not that knowledge.

Every number is elementwise in the links, so a block's rows equal each receiver alone, bit
for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from swarm.channel.model import (
    NO_MESSAGE,
    DelayLine,
    NetworkModel,
    link_distances,
    predict_positions,
)


@dataclass(frozen=True)
class NeighbourHold:
    """What a block of n receivers holds of the N robots at one tick."""

    source: np.ndarray  # (n, N) int64: send tick of the held state of robot j
    heard: np.ndarray  # (n, N) bool: robot j is heard and fresh enough (never j = i)
    p: np.ndarray  # (n, N, 2) the held positions (row i's entry i: its own true one)
    v: np.ndarray  # (n, N, 2)

    def age_ticks(self, tick: int) -> np.ndarray:
        """(n, N) how many ticks old each held state is."""
        return cast(np.ndarray, tick - self.source)


def _pairs(receivers: np.ndarray, n_robots: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The links into each receiver, receiver-major: (receiver, sender, its row in the block)."""
    senders = np.arange(n_robots)
    receiver = np.repeat(receivers, n_robots)
    sender = np.tile(senders, receivers.shape[0])
    row = np.repeat(np.arange(receivers.shape[0]), n_robots)
    keep = receiver != sender
    return receiver[keep], sender[keep], row[keep]


class NeighbourTicks:
    """Which send tick each neighbour link into ``receivers`` holds, and whom they hear;
    call :meth:`step` once per tick, in order. (The analysis replays just this.)"""

    def __init__(self, model: NetworkModel, receivers: np.ndarray | list[int]) -> None:
        self.model = model
        self.receivers = np.asarray(receivers, dtype=np.int64)
        n, n_all = self.receivers.shape[0], model.n_robots
        self.receiver, self.sender, self.row = _pairs(self.receivers, n_all)
        self.line = DelayLine(model.neighbour_link(self.receiver, self.sender))
        self.own = (np.arange(n), self.receivers)
        self.held = np.full((n, n_all), NO_MESSAGE, dtype=np.int64)
        self._known = np.zeros((n, n_all), dtype=bool)  # the initial state known (tick 0)

    def step(self, tick: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The true positions at ``tick`` -> per link whose held send tick changed: (its
        row, its sender, the new send tick). :attr:`held` then holds every link's."""
        distance = link_distances(p, self.receiver, self.sender) if self.model.ranged else None
        if tick == 0:
            known = np.ones(self.receiver.shape[0], dtype=bool)
            if self.model.comm_range is not None and distance is not None:
                known = distance <= self.model.comm_range
            self._known[self.row, self.sender] = known
        held = self.line.step(tick, distance)
        changed = held != self.held[self.row, self.sender]
        self.held[self.row[changed], self.sender[changed]] = held[changed]
        return np.flatnonzero(changed), held[changed]

    def source_and_heard(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, N) the send tick of each held state (tick 0's before any arrives; the tick
        itself for a robot's own entry), and whether it counts for eq. 2."""
        source = np.maximum(self.held, 0)
        source[self.own] = tick
        heard = (self.held != NO_MESSAGE) | self._known
        limit = self.model.max_age_ticks
        if limit is not None:
            heard &= tick - source <= limit
        heard[self.own] = False
        return source, heard


class NeighbourLinks:
    """The neighbour links into ``receivers`` with the states they hold; call :meth:`step`
    once per tick, in order."""

    def __init__(self, model: NetworkModel, receivers: np.ndarray | list[int]) -> None:
        self.model = model
        self.ticks = NeighbourTicks(model, receivers)
        n, n_all = self.ticks.receivers.shape[0], model.n_robots
        self._p = np.zeros((n, n_all, 2))
        self._v = np.zeros((n, n_all, 2))
        self._history: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def step(self, tick: int, p: np.ndarray, v: np.ndarray) -> NeighbourHold:
        """The true positions and velocities of every robot at ``tick`` (what robot j sends on
        each link now) -> what the receivers hold at ``tick``."""
        ticks = self.ticks
        if tick == 0:  # every link starts on robot j's initial state
            self._p[:] = p[None]
            self._v[:] = v[None]
        self._history[tick] = (p, v)
        links, sent = ticks.step(tick, p)
        rows, senders = ticks.row[links], ticks.sender[links]
        for s in np.unique(sent).tolist():
            at = sent == s
            history_p, history_v = self._history[s]
            self._p[rows[at], senders[at]] = history_p[senders[at]]
            self._v[rows[at], senders[at]] = history_v[senders[at]]
        self._p[ticks.own] = p[ticks.receivers]
        self._v[ticks.own] = v[ticks.receivers]
        oldest = ticks.line.oldest_in_flight()
        for old in [t for t in self._history if t < oldest]:
            del self._history[old]
        source, heard = ticks.source_and_heard(tick)
        p_held, v_held = self._p.copy(), self._v.copy()
        if self.model.compensate:
            age = (tick - source).astype(float) * self.model.dt
            p_held = predict_positions(p_held, v_held, age[..., None])
        return NeighbourHold(source, heard, p_held, v_held)
