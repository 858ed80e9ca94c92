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
    Decisions,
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


def initially_known(model: NetworkModel, receivers: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """(n, N): whether each receiver knows robot j's tick-0 state before any message: if j
    was within ``comm_range`` of it at tick 0 (always, without a range); never itself."""
    n_all = p0.shape[0]
    known = np.ones((receivers.shape[0], n_all), dtype=bool)
    if model.comm_range is not None:
        receiver, sender, row = _pairs(receivers, n_all)
        known[row, sender] = link_distances(p0, receiver, sender) <= model.comm_range
    known[np.arange(receivers.shape[0]), receivers] = False
    return known


def source_and_heard(
    model: NetworkModel, held: np.ndarray, known: np.ndarray, tick: int, receivers: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(n, N) the send tick of each held state (tick 0's before any arrived; ``tick`` for a
    receiver's own entry), and whether it counts for eq. 2: heard or initially known, and
    no older than ``network.max_age`` at ``tick``; never the receiver itself."""
    own = (np.arange(receivers.shape[0]), receivers)
    source = np.maximum(held, 0)
    source[own] = tick
    heard = (held != NO_MESSAGE) | known
    limit = model.max_age_ticks
    if limit is not None:
        heard &= tick - source <= limit
    heard[own] = False
    return source, heard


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
        self._known = np.zeros((n, n_all), dtype=bool)

    def step(self, tick: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The true positions at ``tick`` -> per link whose held send tick changed: (its
        index among the links, the new send tick). :attr:`held` then holds every link's."""
        if tick == 0:
            self._known = initially_known(self.model, self.receivers, p)
        distance = link_distances(p, self.receiver, self.sender) if self.model.ranged else None
        held = self.line.step(tick, distance)
        changed = held != self.held[self.row, self.sender]
        self.held[self.row[changed], self.sender[changed]] = held[changed]
        return np.flatnonzero(changed), held[changed]

    def source_and_heard(self, tick: int) -> tuple[np.ndarray, np.ndarray]:
        """What :func:`source_and_heard` says of the links at ``tick``."""
        return source_and_heard(self.model, self.held, self._known, tick, self.receivers)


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


# -- realtime: the links into one robot, message by message -----------------------------------


@dataclass(frozen=True)
class HeardState:
    """Robot ``sender``'s state of ``send_tick`` as its link into a robot delivers it."""

    sender: int
    send_tick: int
    p: np.ndarray  # (2,)
    v: np.ndarray  # (2,)

    kind = "neighbour"  # as a message's: what a node's realtime mode dispatches on


class NeighbourDecisions:
    """Realtime: the model's decisions for the links into ``robot``, one state at a time.

    The q-th state of a tick (a world that publishes one twice) gets fresh draws; a state
    older than one already decided steps a fresh block up to its tick, which decides exactly
    as the first would have (the chains and blackouts are pure functions of the draws)."""

    def __init__(self, model: NetworkModel, robot: int) -> None:
        self.model = model
        self.receiver, self.sender, _ = _pairs(np.array([robot], dtype=np.int64), model.n_robots)
        self._link = model.neighbour_link(self.receiver, self.sender)
        self._stepped = -1
        self._last: tuple[int, int] = (-1, -1)  # (tick, q) of the last state decided

    def decide(self, tick: int, p: np.ndarray) -> Decisions:
        """For the state of ``tick`` (every robot's true positions ``p`` then): per sender,
        in :attr:`sender` order."""
        last_tick, q = self._last
        q = q + 1 if tick == last_tick else 0
        self._last = (tick, q)
        if tick < self._stepped:
            self._link = self.model.neighbour_link(self.receiver, self.sender)
        self._stepped = max(self._stepped, tick)
        ranged = self.model.ranged
        distance = link_distances(p, self.receiver, self.sender) if ranged else None
        return self._link.decide(tick, q, distance)


class NeighbourTable:
    """Realtime: the newest state each link into ``robot`` has delivered, by send tick (the
    tick-0 state, from the scenario's initial conditions, before any: as
    :class:`NeighbourTicks` holds it, known if within range at tick 0)."""

    def __init__(self, model: NetworkModel, robot: int, p0: np.ndarray, v0: np.ndarray) -> None:
        self.model = model
        self.receivers = np.array([robot], dtype=np.int64)
        self.held = np.full((1, model.n_robots), NO_MESSAGE, dtype=np.int64)
        self._known = initially_known(model, self.receivers, p0)
        self._p = np.array(p0, dtype=float)[None].copy()
        self._v = np.array(v0, dtype=float)[None].copy()

    def offer(self, state: HeardState) -> bool:
        """Keep ``state`` unless the link already delivered a newer one; whether it was kept."""
        j = state.sender
        if state.send_tick < self.held[0, j]:
            return False  # jitter released an older state after a newer one
        self.held[0, j] = state.send_tick
        self._p[0, j], self._v[0, j] = state.p, state.v
        return True

    def hold(self, tick: int) -> NeighbourHold:
        """What the robot holds at ``tick`` (the tick of its own state): its own entry is
        not read by the force."""
        source, heard = source_and_heard(self.model, self.held, self._known, tick, self.receivers)
        return NeighbourHold(source, heard, self._p.copy(), self._v.copy())
