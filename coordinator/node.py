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

import contextlib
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
from swarm.wire.messages import (
    NO_ROBOTS,
    End,
    Header,
    Net,
    Out,
    Reason,
    Repulsion,
    Rk,
    State,
    Tally,
    end_problem,
)


def lockstep(config: RunConfig) -> bool:
    return config.mode == "lockstep"


WIRING = Wiring(
    member=COORDINATOR,
    inputs=(
        Input(Key("repulsions"), Repulsion, "on_repulsion"),
        Input(Key("end"), End, "on_end"),
        # lockstep: the tick to take up after a restart, and who senses when an agent is lost
        Input(Key("state"), State, "on_state", when=lockstep),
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
        joining: bool = False,
    ) -> None:
        super().__init__()
        self.keys, self.config, self.counts, self.clock = keys, config, counts, clock
        # joining: restarted in a run in progress; it takes up at the first state it gets
        # and drops the repulsions before it (docs/protocol.md)
        self.joining = joining
        self.state_tick = -1  # lockstep: the tick of the last state taken
        self.state_needs_rk = False  # ... and whether its agents wait for r_k from here
        self.state_sensed = NO_ROBOTS  # ... and who senses in it
        self.dropped: set[int] = set()  # lost in the tick being gathered, before their repulsion
        # agents whose token went but whom no state has listed as lost yet
        self.unconfirmed: set[int] = set()
        # joining: the newest repulsion of each robot, for the tick it takes up at (the state
        # of that tick may come out of the runtime's backlog after them)
        self.early: dict[int, Repulsion] = {}
        self.joined_at = 0  # the tick it took up at: older repulsions were the agents' to drop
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

    def on_state(self, state: State) -> list[Out]:
        """Lockstep: the world's state of the tick being gathered (or of a later tick when
        nobody sensed in between). Only its tick and ``sensed`` list are used."""
        tick = state.header.tick
        if state.p.shape[0] != self.n:
            raise Rejected(f"a state of {state.p.shape[0]} robots in a run of {self.n}",
                           Reason.INCONSISTENT)  # fmt: skip
        if self.joining:
            if not state.coordinator:
                return []  # the world does not count on this coordinator yet
            # take up here: the agents wait for this tick's r_k; what was gathered before
            # belongs to ticks they commanded without it
            self.joining = False
            self.joined_at = tick
            self._restart_gathering(tick)
            self._take(state)
            out: list[Out] = []
            for message in self.early.values():
                if message.header.tick == tick:
                    with contextlib.suppress(Rejected):  # counted when it first came
                        out += self.on_repulsion(message)
            self.early.clear()
            return out
        self._check_state_tick(tick)
        if tick > self.tick:  # nobody sensed in the ticks between: no repulsion, no r_k
            self._restart_gathering(tick)
        self._take(state)
        if self.unconfirmed:
            self.unconfirmed -= set(state.lost.tolist())  # the world knows: not in sensed
            self.dropped = {i for i in self.unconfirmed if i in state.sensed.tolist()}
            return self._lockstep_rk()
        return []

    def _take(self, state: State) -> None:
        self.state_tick, self.state_sensed = state.header.tick, state.sensed
        self.state_needs_rk = state.coordinator and (bool(state.sensed.size) or not self.omit_rk)

    def _check_state_tick(self, tick: int) -> None:
        """The world publishes every tick, in order, and tick k + 1 only once r_k of tick k
        is out where its agents wait for it: any other state is stale or ahead of its time."""
        last = self.state_tick
        if tick == last:
            raise Rejected(f"a second state of tick {tick}", Reason.DUPLICATE)
        if tick < last:
            raise Rejected(f"state of tick {tick} after tick {last}", Reason.STALE)
        if tick > last + 1 or (self.state_needs_rk and self.tick <= last):
            raise Rejected(f"state of tick {tick} while gathering tick {self.tick}",
                           Reason.FUTURE)  # fmt: skip

    def _restart_gathering(self, tick: int) -> None:
        self.tick = tick
        self.magnitudes[:] = 0.0
        self.counts_sensed[:] = 0.0
        self.have[:] = False
        self.expected_count = None
        self.dropped.clear()

    def on_repulsion(self, message: Repulsion) -> list[Out]:
        if self.joining and not self.realtime:
            if message.robot < self.n:  # of a tick before it takes up, or of that one
                self.early[message.robot] = message
            return []
        if message.header.tick < self.joined_at and not self.realtime:
            return []  # queued before it took up, handled after (the runtime's backlog)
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
        gathering = count is None and self.dropped and self.state_tick == self.tick
        if gathering and set(self.state_sensed.tolist()) <= self.dropped:
            count = len(self.dropped)  # every robot that senses in it was lost before sending
        if count is None or np.count_nonzero(self.have) + len(self.dropped) < count:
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
        self.dropped.clear()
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
        member = presence.member
        if member.startswith("agent/") and not self.realtime:
            # Lost before its repulsion of a tick whose state lists it as sensing: the others
            # wait for an r_k that must not wait for it (the world's next state leaves it out
            # of sensed). Its loss may also reach this node before that state does.
            robot = int(member.split("/")[1])
            if presence.alive:
                self.unconfirmed.discard(robot)
                return []
            self.unconfirmed.add(robot)
            sensing = self.state_tick == self.tick and robot in self.state_sensed.tolist()
            if sensing and robot < self.n and not self.have[robot]:
                self.dropped.add(robot)
                return self._lockstep_rk()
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
