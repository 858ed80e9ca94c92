"""``swarm coordinator``: eqs. 19-21 from every robot's repulsion, published as r_k^alpha.

Lockstep: r_k of tick k is computed once the repulsion of every robot that senses something
in tick k is in (each repulsion says how many do), by :func:`swarm.equations.adaptation.adapt` on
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
from typing import Any, Protocol

import numpy as np

from coordinator.messages import rk_message
from swarm.channel.model import network_model, rk_omitted
from swarm.channel.realtime import RealtimeLinks
from swarm.channel.receiver import Arrival, Delivery, Direct, LinkName, LockstepReceiver, Receiver
from swarm.config.run import RunConfig
from swarm.equations.adaptation import Adaptation, adapt
from swarm.transport.events import Presence, RouterLink
from swarm.transport.loop import Logic, NodeFailure, Rejected, say, tally_after
from swarm.transport.stall import RK_STALL_S, STALL_TIMEOUT_S
from swarm.transport.wiring import Input, Key, Output, Wiring, channels_of
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, WORLD, agent_name, robot_of_member
from swarm.wire.messages import (
    NO_ROBOTS,
    End,
    Fault,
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
        Input(Key("repulsions"), Repulsion, "on_repulsion", channel="repulsion"),
        Input(Key("end"), End, "on_end"),
        # lockstep: the tick to take up after a restart, and who senses when an agent is lost
        Input(Key("state"), State, "on_state", when=lockstep),
    ),
    outputs=(
        Output(Key("rk"), Rk),
        Output(Key("tally", "member"), Tally),
        Output(Key("net", "member"), Net),
        Output(Key("fault", "member"), Fault),
    ),
)


class Coordinator(Logic):
    """Eqs. 19-21 for the run; what differs between the modes is its :attr:`mode`
    (:class:`LockstepCoordinator`, :class:`RealtimeCoordinator`)."""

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
        # joining: restarted in a run in progress; in lockstep it takes up at the first
        # state it gets and drops the repulsions before it (docs/protocol.md)
        self.joining = joining
        self.thawed = False  # it started over after a stop of its own (on_thaw)
        self.ctrl = config.scenario.controller
        self.n = config.scenario.n_robots
        # Each robot's eq. 19 inputs: lockstep, what it sent for the tick being gathered (zero
        # for a robot that senses nothing); realtime, its latest repulsion.
        self.magnitudes = np.zeros(self.n)
        self.counts_sensed = np.zeros(self.n)
        self.t = 0.0
        self.omit_rk = rk_omitted(config.mode, config.scenario)
        self.started = False
        self.mode: CoordinatorMode = (
            RealtimeCoordinator(self) if config.mode == "realtime" else LockstepCoordinator(self)
        )

    def on_state(self, state: State) -> list[Out]:
        """Lockstep: the world's state of the tick being gathered (or of a later tick when
        nobody sensed in between). Only its tick and ``sensed`` list are used."""
        if state.p.shape[0] != self.n:
            raise Rejected(
                f"a state of {state.p.shape[0]} robots in a run of {self.n}", Reason.INCONSISTENT
            )
        return self.mode.on_state(state)

    def on_repulsion(self, message: Repulsion) -> list[Out]:
        return self.mode.on_repulsion(message)

    def check_robot(self, message: Repulsion) -> None:
        if message.robot >= self.n:
            raise Rejected(f"robot {message.robot} is not in this run of {self.n}", Reason.SENDER)

    def fault_event(self, tick: int, node: str, detected: float) -> Out:
        """``node`` stalled in ``tick``, as the coordinator saw it (docs/reliability.md)."""
        fault = Fault(
            Header(tick, self.t, COORDINATOR, self.clock()), node, "stalled", detected, 0.0
        )
        return (self.keys.fault(COORDINATOR), fault)

    def rk_message(self, tick: int, adaptation: Adaptation) -> Out:
        return rk_message(self.keys, tick, self.t, adaptation, self.clock())

    def on_router(self, link: RouterLink) -> list[Out]:
        self.mode.on_router(link.up)
        return []

    def on_thaw(self, now: float, frozen_s: float) -> None:
        self.mode.on_thaw(now)
        if self.started and not self.joining and frozen_s >= RK_STALL_S:
            # The world waits RK_STALL_S for its r_k: it was lost, though the states that
            # say so may have gone with its session. Back as a restart is.
            say(f"stopped for {frozen_s:.1f} s: counted as stalled, it takes up again")
            self.mode.start_over()
            self.announce_again = True
            self.thawed = True

    def deadline(self) -> float | None:
        return self.mode.deadline()

    def on_timer(self, now: float) -> list[Out]:
        return self.mode.on_timer(now)

    def release_at(self) -> float | None:
        return self.mode.release_at()

    def on_release(self, now: float) -> list[Out]:
        return self.mode.on_release(now)

    def _tally(self, tick: int, t: float) -> list[Out]:
        reports = self.mode.closing()  # the channel model's last decisions go first
        header = Header(tick, t, COORDINATOR, self.clock())
        return [*reports, (self.keys.tally(COORDINATOR), tally_after(header, self.counts, reports))]

    def on_end(self, end: End) -> list[Out]:
        problem = end_problem(end, self.config.scenario.n_ticks, self.mode.handled_tick())
        if problem is not None:
            raise Rejected(problem, Reason.INCONSISTENT)
        self.finished = True
        return self._tally(end.header.tick, end.header.t)

    def on_stop(self) -> list[Out]:
        return self._tally(self.mode.stop_tick(), self.t)

    def on_presence(self, presence: Presence) -> list[Out]:
        # the world's token goes only when the world exits: the run is over, started or not
        if presence.member == WORLD and not presence.alive:
            if self.thawed and self.joining:
                say("the world left while the coordinator was out of the run")
                self.finished = True
                return []
            raise NodeFailure("the world left the run without ending it")
        robot = robot_of_member(presence.member)
        if robot is not None:
            return self.mode.on_agent(robot, presence.alive)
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


class CoordinatorMode(Protocol):
    """What the coordinator does with its inputs in one mode of running."""

    def on_state(self, state: State) -> list[Out]: ...
    def on_repulsion(self, message: Repulsion) -> list[Out]: ...
    def on_agent(self, robot: int, alive: bool) -> list[Out]: ...
    def on_router(self, up: bool) -> None: ...
    def on_thaw(self, now: float) -> None: ...
    def start_over(self) -> None: ...
    def deadline(self) -> float | None: ...
    def on_timer(self, now: float) -> list[Out]: ...
    def release_at(self) -> float | None: ...
    def on_release(self, now: float) -> list[Out]: ...
    def handled_tick(self) -> int | None: ...
    def stop_tick(self) -> int: ...
    def closing(self) -> list[Out]: ...


class LockstepCoordinator:
    """Lockstep: r_k of tick k once the repulsion of every robot that senses something in
    tick k is in (each repulsion says how many do); with a channel model, on each robot's
    repulsion as its ``repulsion`` link holds it at tick k."""

    def __init__(self, coordinator: Coordinator) -> None:
        self.c = coordinator
        n = coordinator.n
        self.state_tick = -1  # the tick of the last state taken
        self.state_needs_rk = False  # ... and whether its agents wait for r_k from here
        self.state_sensed = NO_ROBOTS  # ... and who senses in it
        self.dropped: set[int] = set()  # lost in the tick being gathered, before their repulsion
        # agents whose token went but whom no state has listed as lost yet
        self.unconfirmed: set[int] = set()
        # joining: the newest repulsion of each robot, for the tick it takes up at (the state
        # of that tick may come out of the runtime's backlog after them)
        self.early: dict[int, Repulsion] = {}
        self.joined_at = 0  # the tick it took up at: older repulsions were the agents' to drop
        self.counted = True  # whether the last state counted on this coordinator
        # since when it waits for repulsions of the tick whose state it holds (None: it does
        # not); a sensing robot that sends none within STALL_TIMEOUT_S is stalled
        self.wait_since: float | None = None
        self.router_away = False
        # the tick being gathered, how many robots send a repulsion for it (as the
        # repulsions say; None until the first is in) and who has sent
        self.tick = 0
        self.expected_count: int | None = None
        self.have = np.zeros(n, dtype=bool)
        # The channel model (docs/latency.md): each robot's (magnitude sum, count) as the
        # coordinator holds it, (0, 0) until the first arrives.
        network = network_model(coordinator.config.scenario)
        self.modelled = network.active
        self.links: Receiver[tuple[float, float]] = (
            LockstepReceiver(network, lambda _link: (0.0, 0.0)) if network.active else Direct()
        )

    def on_state(self, state: State) -> list[Out]:
        tick = state.header.tick
        if not self.c.joining and self.counted and not state.coordinator and tick > self.state_tick:
            # The world no longer counts on it (its token went, or it stalled): it starts
            # over as a restart does, and declares its token again to be readmitted.
            self.start_over()
            self.c.announce_again = True
        if self.c.joining:
            return self._take_up(state)
        self._check_state_tick(tick)
        if tick > self.tick:  # nobody sensed in the ticks between: no repulsion, no r_k
            self._restart_gathering(tick)
        self._take(state)
        if self.unconfirmed:
            self.unconfirmed -= set(state.lost.tolist())  # the world knows: not in sensed
            self.dropped = {i for i in self.unconfirmed if i in state.sensed.tolist()}
            return self._rk()
        return []

    def _take_up(self, state: State) -> list[Out]:
        """A restart: take up at this state, where the agents wait for this tick's r_k;
        what was gathered before belongs to ticks they commanded without it."""
        if not state.coordinator:
            return []  # the world does not count on this coordinator yet
        tick = state.header.tick
        self.c.joining = False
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

    def _take(self, state: State) -> None:
        self.state_tick, self.state_sensed = state.header.tick, state.sensed
        needs = bool(state.sensed.size) or not self.c.omit_rk
        self.state_needs_rk = state.coordinator and needs
        self.counted = state.coordinator
        self.wait_since = time.monotonic() if self.state_needs_rk and state.sensed.size else None

    def _check_state_tick(self, tick: int) -> None:
        """The world publishes every tick, in order, and tick k + 1 only once r_k of tick k
        is out where its agents wait for it: any other state is stale or ahead of its time."""
        last = self.state_tick
        if tick == last:
            raise Rejected(f"a second state of tick {tick}", Reason.DUPLICATE)
        if tick < last:
            raise Rejected(f"state of tick {tick} after tick {last}", Reason.STALE)
        if tick > last + 1 or (self.state_needs_rk and self.tick <= last):
            raise Rejected(f"state of tick {tick} while gathering tick {self.tick}", Reason.FUTURE)

    def _restart_gathering(self, tick: int) -> None:
        self.tick = tick
        self.c.magnitudes[:] = 0.0
        self.c.counts_sensed[:] = 0.0
        self.have[:] = False
        self.expected_count = None
        self.dropped.clear()

    def on_repulsion(self, message: Repulsion) -> list[Out]:
        c = self.c
        if c.joining:
            if message.robot < c.n:  # of a tick before it takes up, or of that one
                self.early[message.robot] = message
            return []
        if message.header.tick < self.joined_at:
            return []  # queued before it took up, handled after (the runtime's backlog)
        c.started = True
        c.check_robot(message)
        robot, tick = message.robot, message.header.tick
        if c.omit_rk and self.expected_count is None and tick > self.tick:
            self.tick = tick  # nobody sensed in the ticks between: no repulsion, no r_k
        self._check_repulsion(message)
        c.magnitudes[robot] = message.magnitude_sum
        c.counts_sensed[robot] = message.count
        self.have[robot] = True
        c.t = message.header.t
        return self._rk()

    def _check_repulsion(self, message: Repulsion) -> None:
        robot, tick = message.robot, message.header.tick
        if tick != self.tick:
            raise Rejected(
                f"repulsion for tick {tick} while gathering tick {self.tick}",
                Reason.STALE if tick < self.tick else Reason.FUTURE,
            )
        if self.have[robot]:
            raise Rejected(
                f"a second repulsion from robot {robot} for tick {tick}", Reason.DUPLICATE
            )
        if not 1 <= message.sensing <= self.c.n:
            raise Rejected(
                f"repulsion of tick {tick} says {message.sensing} robots sense", Reason.INCONSISTENT
            )
        if self.expected_count is None:
            self.expected_count = message.sensing
        elif message.sensing != self.expected_count:
            raise Rejected(
                f"repulsions of tick {tick} disagree on how many robots sense", Reason.INCONSISTENT
            )

    def _rk(self) -> list[Out]:
        c = self.c
        count = self.expected_count
        gathering = count is None and self.dropped and self.state_tick == self.tick
        if gathering and set(self.state_sensed.tolist()) <= self.dropped:
            count = len(self.dropped)  # every robot that senses in it was lost before sending
        if count is None or np.count_nonzero(self.have) + len(self.dropped) < count:
            return []  # a repulsion of this tick is on its way
        tick = self.tick
        magnitudes, counts = c.magnitudes, c.counts_sensed
        if self.modelled:
            # Every robot's link carries its message of this tick, as the reference's do.
            held = [
                self._held(i, tick, float(m), float(k))
                for i, (m, k) in enumerate(zip(magnitudes, counts, strict=True))
            ]
            magnitudes = np.array([m for m, _ in held])
            counts = np.array([k for _, k in held])
        # Always sent from here: without a channel model a completed tick had a repulsion, and
        # with one r_k goes every tick (rk_omitted).
        out = [c.rk_message(tick, adapt(magnitudes, counts, c.ctrl))]
        c.magnitudes[:] = 0.0
        c.counts_sensed[:] = 0.0
        self.have[:] = False
        self.expected_count = None
        self.dropped.clear()
        self.tick += 1
        self.wait_since = None
        return out

    def _held(self, robot: int, tick: int, magnitude: float, count: float) -> tuple[float, float]:
        link = LinkName("repulsion", robot)
        [delivery] = self.links.arrive(Arrival(link, tick, (magnitude, count), tick))
        return delivery.message

    def on_agent(self, robot: int, alive: bool) -> list[Out]:
        """Lost before its repulsion of a tick whose state lists it as sensing: the others
        wait for an r_k that must not wait for it (the world's next state leaves it out of
        sensed). Its loss may also reach this node before that state does."""
        if alive:
            self.unconfirmed.discard(robot)
            return []
        self.unconfirmed.add(robot)
        sensing = self.state_tick == self.tick and robot in self.state_sensed.tolist()
        if sensing and robot < self.c.n and not self.have[robot]:
            self.dropped.add(robot)
            return self._rk()
        return []

    def start_over(self) -> None:
        """Take up at the next state that counts on it, as a restarted coordinator does."""
        self.c.joining = True
        self.early.clear()

    def on_thaw(self, now: float) -> None:
        if self.wait_since is not None:
            self.wait_since = now  # its own freeze is no stall of the agents

    def on_router(self, up: bool) -> None:
        self.router_away = not up
        if up and self.wait_since is not None:
            self.wait_since = time.monotonic()  # nobody answered without the router

    def deadline(self) -> float | None:
        if self.wait_since is None or self.router_away:
            return None
        return self.wait_since + STALL_TIMEOUT_S

    def on_timer(self, now: float) -> list[Out]:
        """A sensing robot sent no repulsion for this tick within STALL_TIMEOUT_S: its agent
        stalled. r_k goes without it, as for an agent whose token went (the world brakes it),
        and the trace says so: an r_k without a robot's repulsion is not the reference's."""
        waited = 0.0 if self.wait_since is None else now - self.wait_since
        self.wait_since = None
        if self.c.joining or self.state_tick != self.tick:
            return []
        missing = [i for i in self.state_sensed.tolist() if i < self.c.n and not self.have[i]]
        self.dropped.update(missing)
        faults = [self.c.fault_event(self.tick, agent_name(i), waited) for i in missing]
        return [*faults, *self._rk()]

    def release_at(self) -> float | None:
        return None

    def on_release(self, now: float) -> list[Out]:
        return []

    def handled_tick(self) -> int | None:
        # gathering tick k: the world is at k (r_k not out yet) or at k - 1 (nobody sensed)
        return None if self.c.omit_rk else self.tick - 1

    def stop_tick(self) -> int:
        return self.tick

    def closing(self) -> list[Out]:
        return []


class RealtimeCoordinator:
    """Realtime: r_k on the coordinator's own timer (``coordinator_rate``), from the newest
    repulsion each robot's link has delivered (zero for a robot not heard from yet)."""

    def __init__(self, coordinator: Coordinator) -> None:
        self.c = coordinator
        config = coordinator.config
        self.links = RealtimeLinks.of(
            network_model(config.scenario),
            config.speed,
            coordinator.keys,
            COORDINATOR,
            channels_of(WIRING),
            clock=coordinator.clock,
        )
        self.latest_tick = -1  # the tick of the latest repulsion
        self.repulsion_tick = np.zeros(coordinator.n, dtype=np.int64)  # ... of each robot
        self._period = 1.0 / (config.coordinator_rate * config.speed)
        self._next = 0.0

    def on_state(self, state: State) -> list[Out]:
        return []  # not subscribed in realtime (WIRING: when=lockstep)

    def on_repulsion(self, message: Repulsion) -> list[Out]:
        self.c.check_robot(message)
        return self._deliver(self.links.arrive(message, f"repulsion:{message.robot}"))

    def _deliver(self, deliveries: list[Delivery[Any]]) -> list[Out]:
        c = self.c
        for delivery in deliveries:
            message: Repulsion = delivery.message
            c.started = True
            robot, tick = message.robot, message.header.tick
            if tick < self.repulsion_tick[robot]:
                continue  # a jittered older repulsion released after a newer one
            self.repulsion_tick[robot] = tick
            c.magnitudes[robot] = message.magnitude_sum
            c.counts_sensed[robot] = message.count
            if tick >= self.latest_tick:
                self.latest_tick, c.t = tick, message.header.t
        return self.links.reports()

    def on_agent(self, robot: int, alive: bool) -> list[Out]:
        return []  # nobody waits for a repulsion in realtime

    def on_router(self, up: bool) -> None:
        pass

    def on_thaw(self, now: float) -> None:
        pass  # nobody waits for a repulsion in realtime

    def start_over(self) -> None:
        pass  # its timer sends r_k; the world counts on it again once its token is back

    def deadline(self) -> float | None:
        if not self.c.started:
            return None
        if self._next == 0.0:
            self._next = time.monotonic()
        return self._next

    def on_timer(self, now: float) -> list[Out]:
        self._next = max(self._next + self._period, now - self._period)
        c = self.c
        adaptation = adapt(c.magnitudes, c.counts_sensed, c.ctrl)
        return [c.rk_message(max(self.latest_tick, 0), adaptation)]

    def release_at(self) -> float | None:
        return self.links.release_at()

    def on_release(self, now: float) -> list[Out]:
        return self._deliver(self.links.release())

    def handled_tick(self) -> int | None:
        return None

    def stop_tick(self) -> int:
        return 0

    def closing(self) -> list[Out]:
        return self.links.close()
