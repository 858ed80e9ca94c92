"""``swarm coordinator``: eqs. 19-21 from every robot's repulsion, published as r_k^alpha.

Lockstep: r_k of tick k is computed once the repulsion of every robot that senses something
in tick k is in (each repulsion says how many do), by :func:`coordinator.adaptation.adapt` on
the sums of all N robots in robot order (zero for a robot that senses nothing), as the
reference does. When no robot senses anything eq. 19 has an empty sum and r_k is not sent
(``rk_omitted``). With a channel model every robot sends its repulsion every tick (each works
from the state it holds, which tick k's ``sensed`` list does not describe) and r_k goes every
tick.
Realtime: on its own timer, from the latest repulsion of each robot (zero for a robot not
heard from yet).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

import numpy as np

from coordinator.adaptation import adapt
from coordinator.messages import rk_message
from swarm.channel.model import Inbox, network_model, rk_omitted
from swarm.config.run import RunConfig
from swarm.transport.events import Presence
from swarm.transport.loop import Logic, NodeFailure, Rejected
from swarm.transport.wiring import Input, Key, Output, Wiring
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, WORLD
from swarm.wire.messages import End, Header, Net, Out, Reason, Repulsion, Rk, Tally, end_problem

WIRING = Wiring(
    member=COORDINATOR,
    inputs=(
        Input(Key("repulsions"), Repulsion, "on_repulsion"),
        Input(Key("end"), End, "on_end"),
    ),
    outputs=(
        Output(Key("rk"), Rk),
        Output(Key("tally", "member"), Tally),
        Output(Key("net", "member"), Net),
    ),
)


class Coordinator(Logic):
    wiring = WIRING

    def __init__(
        self,
        keys: Keys,
        config: RunConfig,
        counts: Counter[str],
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        super().__init__()
        self.keys, self.config, self.counts, self.clock = keys, config, counts, clock
        self.ctrl = config.scenario.controller
        self.n = config.scenario.n_robots
        self.realtime = config.mode == "realtime"
        # Each robot's eq. 19 inputs: lockstep, what it sent for the tick being gathered (zero
        # for a robot that senses nothing); realtime, its latest repulsion.
        self.magnitudes = np.zeros(self.n)
        self.counts_sensed = np.zeros(self.n)
        # lockstep: the tick being gathered, how many robots send a repulsion for it (as the
        # repulsions say; None until the first is in) and who has sent
        self.tick = 0
        self.t = 0.0
        self.expected_count: int | None = None
        self.have = np.zeros(self.n, dtype=bool)
        self.omit_rk = rk_omitted(config.mode, config.scenario)
        # realtime: the tick of the latest repulsion, overall and per robot
        self.latest_tick = -1
        self.repulsion_tick = np.zeros(self.n, dtype=np.int64)
        self._period = 1.0 / (config.coordinator_rate * config.speed)
        self._next = 0.0
        self.started = False
        # The channel model (docs/latency.md), lockstep only: each robot's (magnitude sum,
        # count) as the coordinator holds it, (0, 0) until the first arrives. None: fast path.
        network = network_model(config.scenario)
        self.repulsion_in: list[Inbox] | None = None
        if network.active and not self.realtime:
            self.repulsion_in = [network.inbox("repulsion", i, (0.0, 0.0)) for i in range(self.n)]

    def on_repulsion(self, message: Repulsion) -> list[Out]:
        self.started = True
        robot, tick = message.robot, message.header.tick
        if robot >= self.n:
            raise Rejected(f"robot {robot} is not in this run of {self.n}", Reason.SENDER)
        if self.realtime:
            if tick < self.repulsion_tick[robot]:
                return []  # a jittered older repulsion released after a newer one
            self.repulsion_tick[robot] = tick
            self.magnitudes[robot] = message.magnitude_sum
            self.counts_sensed[robot] = message.count
            if tick >= self.latest_tick:
                self.latest_tick, self.t = tick, message.header.t
            return []
        if self.omit_rk and self.expected_count is None and tick > self.tick:
            self.tick = tick  # nobody sensed in the ticks between: no repulsion, no r_k
        if tick != self.tick:
            raise Rejected(f"repulsion for tick {tick} while gathering tick {self.tick}",
                           Reason.STALE if tick < self.tick else Reason.FUTURE)  # fmt: skip
        if self.have[robot]:
            raise Rejected(f"a second repulsion from robot {robot} for tick {tick}",
                           Reason.DUPLICATE)  # fmt: skip
        if not 1 <= message.sensing <= self.n:
            raise Rejected(f"repulsion of tick {tick} says {message.sensing} robots sense",
                           Reason.INCONSISTENT)  # fmt: skip
        if self.expected_count is None:
            self.expected_count = message.sensing
        elif message.sensing != self.expected_count:
            raise Rejected(f"repulsions of tick {tick} disagree on how many robots sense",
                           Reason.INCONSISTENT)  # fmt: skip
        self.magnitudes[robot] = message.magnitude_sum
        self.counts_sensed[robot] = message.count
        self.have[robot] = True
        self.t = message.header.t
        return self._lockstep_rk()

    def _lockstep_rk(self) -> list[Out]:
        count = self.expected_count
        if count is None or np.count_nonzero(self.have) < count:
            return []  # a repulsion of this tick is on its way
        tick = self.tick
        magnitudes, counts = self.magnitudes, self.counts_sensed
        if self.repulsion_in is not None:
            # Every robot's link carries its message of this tick, as the reference's do.
            held = [
                inbox.receive(tick, (float(m), float(c)))[1]
                for inbox, m, c in zip(self.repulsion_in, magnitudes, counts, strict=True)
            ]
            magnitudes = np.array([m for m, _ in held])
            counts = np.array([c for _, c in held])
        # Always sent from here: without a channel model a completed tick had a repulsion, and
        # with one r_k goes every tick (rk_omitted).
        out = [rk_message(self.keys, tick, self.t, adapt(magnitudes, counts, self.ctrl),
                          self.clock())]  # fmt: skip
        self.magnitudes[:] = 0.0
        self.counts_sensed[:] = 0.0
        self.have[:] = False
        self.expected_count = None
        self.tick += 1
        return out

    def deadline(self) -> float | None:
        if not self.realtime or not self.started:
            return None
        if self._next == 0.0:
            self._next = time.monotonic()
        return self._next

    def on_timer(self, now: float) -> list[Out]:
        self._next = max(self._next + self._period, now - self._period)
        adaptation = adapt(self.magnitudes, self.counts_sensed, self.ctrl)
        return [rk_message(self.keys, max(self.latest_tick, 0), self.t, adaptation, self.clock())]

    def _tally(self, tick: int, t: float) -> list[Out]:
        header = Header(tick, t, COORDINATOR, self.clock())
        return [(self.keys.tally(COORDINATOR), Tally(header, dict(self.counts)))]

    def on_end(self, end: End) -> list[Out]:
        # gathering tick k: the world is at k (r_k not out yet) or at k - 1 (nobody sensed)
        handled = None if self.realtime or self.omit_rk else self.tick - 1
        problem = end_problem(end, self.config.scenario.n_ticks, handled)
        if problem is not None:
            raise Rejected(problem, Reason.INCONSISTENT)
        self.finished = True
        return self._tally(end.header.tick, end.header.t)

    def on_stop(self) -> list[Out]:
        return self._tally(self.tick, self.t)

    def on_presence(self, presence: Presence) -> list[Out]:
        # the world's token goes only when the world exits: the run is over, started or not
        if presence.member == WORLD and not presence.alive:
            raise NodeFailure("the world left the run without ending it")
        return []

    def stalled(self, idle: float) -> str | None:
        if self.omit_rk:
            # Silence is normal here: nothing comes while nobody senses, for minutes of a run.
            # A stuck run is the world's to report (it names the missing commands), and the
            # world's token going away ends this node (on_presence).
            return None
        if self.started and idle > self.config.peer_timeout:
            return f"no repulsion from the agents for {self.config.peer_timeout:g} s"
        return None
