"""The real node logic composed in one process: world, coordinator and agents, no Zenoh.

The same :class:`~swarm.transport.loop.Logic` classes that ``swarm run`` runs as processes are
driven here tick by tick by a simulated transport: every message goes through the wire codec
(msgpack) and is delivered to the nodes whose :data:`WIRING` subscribes to its key, in the
order it was sent, as Zenoh delivers one publisher's messages. So a lockstep run composed here
and the single-process reference (:mod:`swarm.sim.reference`) must agree bit for bit, and the
differential tests check that over many random scenarios and channel models at a cost of
milliseconds per tick instead of a run of processes.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agent.node import Agent
from coordinator.node import Coordinator
from swarm.config.run import RunConfig
from swarm.config.scenario import LoadedScenario
from swarm.transport.events import Inbound
from swarm.transport.loop import Logic
from swarm.transport.wiring import Handler, subscribes
from swarm.wire.keys import Keys
from swarm.wire.messages import Command, Message, Out, Rk, State, decode, encode
from world.node import World

RUN_ID = "composed"


@dataclass(frozen=True)
class ComposedTick:
    """What the composed nodes sent for one tick."""

    tick: int
    p: NDArray[np.float64]  # (N, 2) the world's state of this tick
    v: NDArray[np.float64]  # (N, 2)
    u: NDArray[np.float64]  # (N, 2) each robot's command for this tick, as its agent sent it
    r_k: float | None  # the coordinator's r_k^alpha of this tick; None: not sent (nobody senses)
    messages: tuple[Out, ...]  # every message of this tick, in send order


class Composition:
    """World, coordinator and N agents for one lockstep run of ``loaded``."""

    def __init__(self, loaded: LoadedScenario) -> None:
        scenario = loaded.scenario
        # lockstep, no recorder: the timing fields only matter to realtime runs and timeouts
        self.config = RunConfig(loaded, "lockstep", 1.0, 1.0, 1.0, 10.0, False)
        self.keys = Keys(RUN_ID)
        self.n = scenario.n_robots
        self.world = World(self.keys, self.config, Counter())
        self.coordinator = Coordinator(self.keys, self.config, Counter())
        self.agents = [Agent(i, self.keys, self.config, Counter()) for i in range(self.n)]
        self._nodes: list[tuple[Logic, int | None]] = [
            (self.world, None),
            (self.coordinator, None),
            *((agent, agent.robot) for agent in self.agents),
        ]
        self._handlers = [(node, robot, node.handlers()) for node, robot in self._nodes]
        self._routes: dict[str, list[Handler]] = {}

    def receivers(self, key: str) -> list[Handler]:
        """The handlers a message on ``key`` reaches: those of the nodes whose wiring
        subscribes to it (computed once per key, as a Zenoh subscription matches once)."""
        route = self._routes.get(key)
        if route is None:
            kind = self.keys.kind_of(key)
            route = [
                handlers[kind]
                for node, robot, handlers in self._handlers
                if node.wiring is not None
                and kind in handlers
                and subscribes(node.wiring, self.keys, self.config, robot, key)
            ]
            self._routes[key] = route
        return route

    def _deliver(self, key: str, message: Message) -> list[Out]:
        from_wire = decode(message.kind, encode(message))
        inbound = Inbound(key, from_wire, b"", 0)
        out: list[Out] = []
        for handler in self.receivers(key):
            out += handler(inbound)
        return out

    def ticks(self) -> Iterator[ComposedTick]:
        """Run the whole scenario; one :class:`ComposedTick` per world tick, in order."""
        pending: deque[Out] = deque(self.world.start(time.monotonic()))
        current: list[Out] = []
        tick = 0
        while pending:
            key, message = pending.popleft()
            if isinstance(message, State) and message.header.tick > tick:
                yield self._tick(tick, current)
                tick, current = message.header.tick, []
            current.append((key, message))
            pending.extend(self._deliver(key, message))
        if current:
            yield self._tick(tick, current)

    def _tick(self, tick: int, messages: list[Out]) -> ComposedTick:
        state = next(m for _, m in messages if isinstance(m, State))
        u = np.full((self.n, 2), np.nan)
        r_k: float | None = None
        for _, message in messages:
            if isinstance(message, Command) and message.header.tick == tick:
                u[message.robot] = message.u
            elif isinstance(message, Rk) and message.header.tick == tick:
                r_k = message.r_k
        return ComposedTick(tick, state.p, state.v, u, r_k, tuple(messages))
