"""One robot's controller (eqs. 8-24) as node logic; ``swarm agent`` runs it as its own process.

It knows what the paper's robot knows: the shared state and target, the obstacles it senses
(from the world, on its own key, sent only in ticks where it senses one: the state's
``sensed`` list says which) and the coordinator's r_k^alpha (implied by that list when nobody
senses anything, see ``swarm.channel.model.rk_omitted``). Its two steps call
:func:`swarm.equations.controller.repulsion_step` and
:func:`swarm.equations.controller.command_step` on its own row, the same functions the
reference calls on all rows, so lockstep is bit-identical.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, cast

import numpy as np

from agent.messages import command_message, repulsion_message
from swarm.channel.model import FIRST_MESSAGE, network_model, predict_positions, rk_omitted
from swarm.channel.neighbours import (
    HeardState,
    NeighbourDecisions,
    NeighbourLinks,
    NeighbourTable,
)
from swarm.channel.realtime import RealtimeLinks
from swarm.channel.receiver import Arrival, Delivery, Direct, LinkName, LockstepReceiver, Receiver
from swarm.config.run import RunConfig
from swarm.equations.adaptation import Adaptation, balance_gain, interaction_range, unsensed
from swarm.equations.controller import command_step, repulsion_step
from swarm.equations.forces import NeighbourView, ObstacleForce
from swarm.transport.events import Presence, RouterLink
from swarm.transport.loop import Logic, NodeFailure, Rejected, say, tally_after
from swarm.transport.stall import COMMAND_STALL_S, RK_STALL_S
from swarm.transport.wiring import Input, Key, Output, Wiring, channels_of
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, WORLD, agent_name
from swarm.wire.messages import (
    Command,
    End,
    Fault,
    Header,
    Net,
    Out,
    Reason,
    Repulsion,
    Rk,
    Sensing,
    State,
    Tally,
    end_problem,
)


@dataclass(frozen=True)
class View:
    """What the robot works from in a tick: the (state, sensing) pair it holds, positions
    carried forward by the data's age when the channel model compensates."""

    p: np.ndarray  # (N, 2) robot positions
    v: np.ndarray  # (N, 2)
    sensed_p: np.ndarray  # (M_i, 2) the obstacles it senses
    sensed_v: np.ndarray  # (M_i, 2)
    target_p: np.ndarray  # (2,)
    target_v: np.ndarray  # (2,)


def view_of(state: State, sensing: Sensing, tick: int, dt: float, compensate: bool) -> View:
    """As ``delayed_view`` in swarm/sim/reference.py does for all robots, on this robot's data."""
    p, sensed_p, target_p = state.p, sensing.p, state.target_p
    if compensate:
        age = (tick - state.header.tick) * dt
        p = predict_positions(state.p, state.v, age)
        sensed_p = predict_positions(sensing.p, sensing.v, age)
        target_p = predict_positions(state.target_p, state.target_v, age)
    return View(p, state.v, sensed_p, sensing.v, target_p, state.target_v)


def _older(message: State | Sensing | Rk, held: State | Sensing | Rk | None) -> bool:
    return held is not None and message.header.tick < held.header.tick


WIRING = Wiring(
    member="agent/<i>",
    inputs=(
        Input(Key("state"), State, "on_state", channel="state"),
        Input(Key("rk"), Rk, "on_rk", channel="rk"),
        Input(Key("end"), End, "on_end"),
        # its sensing rides its state's link: one decision for both (docs/latency.md)
        Input(Key("sensing", "robot"), Sensing, "on_sensing", channel="state"),
    ),
    outputs=(
        Output(Key("repulsion", "robot"), Repulsion),
        Output(Key("command", "robot"), Command),
        Output(Key("tally", "member"), Tally),
        Output(Key("net", "member"), Net),
        Output(Key("fault", "member"), Fault),
    ),
)

# The coordinator-loss policy (docs/reliability.md): an agent that cannot have r_k holds the
# last one it had for RK_HOLD_S, then takes r_0^alpha (eq. 19 with nothing sensed: the
# unsqueezed formation). Lockstep counts sim seconds, so that the trajectory after a loss
# depends on the tick of the loss only, not on how fast the machine ran; realtime counts wall
# seconds from the last r_k received, the only clock its agents share with the coordinator.
RK_HOLD_S = 2.0


@dataclass
class RkHold:
    """What an agent knows of the coordinator's absence: since when it holds r_k, and
    whether it fell back to r_0^alpha (None: it has r_k from the coordinator)."""

    held_since_t: float | None = None  # sim time (lockstep) or monotonic (realtime)
    held_since_wall: float = 0.0
    fallen_back: bool = False
    lost_notice: bool = False  # its token went, and no state has said so yet


class Agent(Logic):
    """Robot ``robot``'s controller. What differs between the modes is its :attr:`mode`:
    :class:`LockstepAgent` (repulsion on (state, sensing) of tick k, then the command on r_k
    of tick k) or :class:`RealtimeAgent` (both on a timer, from the latest data)."""

    wiring = WIRING

    def __init__(
        self,
        robot: int,
        keys: Keys,
        config: RunConfig,
        counts: Counter[str],
        clock: Callable[[], int] = time.time_ns,
        joining: bool = False,
    ) -> None:
        super().__init__()
        # joining: this agent came up in a run in progress (a restart); in lockstep it takes
        # up at the first state that does not list it as lost, whatever its tick
        # (docs/protocol.md)
        self.joining = joining
        self.thawed = False  # it started over after a stop of its own (on_thaw)
        self.hold = RkHold()
        self.rk_at = 0.0  # monotonic time of the last r_k taken
        self.robot, self.keys, self.config, self.counts, self.clock = (
            robot,
            keys,
            config,
            counts,
            clock,
        )
        self.member = agent_name(robot)
        self.ctrl = config.scenario.controller
        self.n = config.scenario.n_robots
        self.n_obstacles = len(config.scenario.obstacles)
        self.total = config.scenario.n_ticks
        self.rows = slice(robot, robot + 1)
        # What it holds: in lockstep the messages of the tick it is at, in realtime the
        # newest that its links delivered.
        self.state: State | None = None
        self.sensing: Sensing | None = None
        self.rk: Rk | None = None
        self.unsensed = unsensed(self.ctrl)  # r_k of a tick in which nothing is sensed
        self.started = False
        # What a tick in which this robot senses nothing gives, built once: most ticks are
        # such ticks, and each numpy call costs a robot process microseconds. Eq. 9 over the
        # empty set is 0 whatever p_i, so repulsion_step's one evaluation serves every tick.
        empty = np.zeros((0, 2))
        self.no_obstacle = (np.zeros(0, dtype=np.int64), empty, empty)
        self.no_repulsion = repulsion_step(
            np.zeros((1, 2)), np.zeros((1, 2)), empty, empty, np.ones((1, 0)), self.ctrl
        )
        self.mode: AgentMode = (
            RealtimeAgent(self) if config.mode == "realtime" else LockstepAgent(self)
        )

    # -- the two steps, on this robot's row of what it holds (a View)
    def repulse(self, view: View) -> ObstacleForce:
        if not view.sensed_p.shape[0]:
            return self.no_repulsion
        i = self.robot
        ones = np.ones((1, view.sensed_p.shape[0]))
        return repulsion_step(
            view.p[i : i + 1], view.v[i : i + 1], view.sensed_p, view.sensed_v, ones, self.ctrl
        )

    def command(
        self,
        view: View,
        repulsion: ObstacleForce,
        adaptation: Adaptation,
        neighbours: NeighbourView | None = None,
    ) -> np.ndarray:
        """u_i; ``neighbours``: what its neighbour links hold of the others (the neighbour
        channel), else every robot's state from ``view``."""
        u = command_step(
            self.rows,
            view.p,
            view.v,
            view.target_p,
            view.target_v,
            repulsion,
            adaptation,
            self.ctrl,
            neighbours,
        )
        return cast(np.ndarray, u[0])

    def repulsion_out(self, tick: int, t: float, repulsion: ObstacleForce, sensing: int) -> Out:
        """Its eq. 19 inputs for the coordinator; ``sensing`` robots send one for ``tick``."""
        return repulsion_message(
            self.keys, tick, t, self.robot, repulsion, 0, sensing, self.clock()
        )

    def command_out(self, tick: int, t: float, u: np.ndarray) -> Out:
        """Its u_i for the world."""
        return command_message(self.keys, tick, t, self.robot, u, self.clock())

    def implied_sensing(self, state: State) -> Sensing:
        """The sensing a state implies for a robot it does not list: no message comes."""
        return Sensing(state.header, self.robot, *self.no_obstacle)

    def senses_in(self, state: State) -> bool:
        """Whether this robot senses something in ``state``."""
        sensed = state.sensed
        # a list's `in`, not numpy's ==: one numpy call instead of two, each costly here
        return bool(sensed.size) and self.robot in sensed.tolist()

    # -- what a message must agree with before it can act (docs/reliability.md)
    def check_state(self, state: State) -> None:
        if state.p.shape[0] != self.n:
            raise Rejected(
                f"a state of {state.p.shape[0]} robots in a run of {self.n}", Reason.INCONSISTENT
            )

    def check_rk(self, rk: Rk) -> None:
        # eqs. 20-21 follow from r_k alone: a coordinator's r_alpha and k_d are exactly these
        if rk.r_alpha != interaction_range(rk.r_k, self.ctrl) or rk.k_d != balance_gain(
            rk.r_k, self.ctrl
        ):
            raise Rejected(
                f"r_alpha, k_d do not follow from r_k = {rk.r_k:g} (eqs. 20-21)",
                Reason.INCONSISTENT,
            )

    # -- handlers: checked here, then the mode's
    def on_state(self, state: State) -> list[Out]:
        self.check_state(state)
        return self.mode.on_state(state)

    def on_sensing(self, sensing: Sensing) -> list[Out]:
        m = self.n_obstacles
        if sensing.ids.size and int(sensing.ids[-1]) >= m:  # ascending: the last is the largest
            raise Rejected(
                f"sensing of obstacle {int(sensing.ids[-1])} in a run of {m}", Reason.INCONSISTENT
            )
        return self.mode.on_sensing(sensing)

    def on_rk(self, rk: Rk) -> list[Out]:
        self.check_rk(rk)
        return self.mode.on_rk(rk)

    def deadline(self) -> float | None:
        return self.mode.deadline()

    def on_timer(self, now: float) -> list[Out]:
        return self.mode.on_timer(now)

    def release_at(self) -> float | None:
        return self.mode.release_at()

    def on_release(self, now: float) -> list[Out]:
        return self.mode.on_release(now)

    def on_router(self, link: RouterLink) -> list[Out]:
        self.mode.on_router(link)
        return []

    def on_thaw(self, now: float, frozen_s: float) -> None:
        if self.rk_at:
            self.rk_at = now  # its own freeze is no silence of the coordinator
        self.mode.on_thaw(now)
        if self.started and frozen_s >= COMMAND_STALL_S:
            # The world waits COMMAND_STALL_S for its command: it was lost, though the
            # states that say so may have gone with its session (the router drops a client
            # silent for its lease); a state of the current tick would be a `future` one.
            say(f"stopped for {frozen_s:.1f} s: counted as stalled, it takes up again")
            self.found_lost()
            self.thawed = True

    def found_lost(self) -> None:
        """A state lists this robot as lost while it took part (its token went, or the
        world found it stalled): it starts over as a restart does, and declares its token
        again, so that the world readmits it (docs/reliability.md, "Stalled")."""
        self.started, self.joining = False, True
        self.announce_again = True

    # -- the coordinator lost: hold the last r_k, then fall back (RK_HOLD_S)
    def fault_event(self, event: str, detected: float, recovered: float) -> Out:
        header = Header(max(self.mode.event_tick(), 0), self._t(), self.member, self.clock())
        fault = Fault(header, COORDINATOR, event, max(detected, 0.0), max(recovered, 0.0))
        return (self.keys.fault(self.member), fault)

    def _t(self) -> float:
        return 0.0 if self.state is None else self.state.header.t

    def held_adaptation(
        self, now: float, since: float | None = None
    ) -> tuple[Adaptation, list[Out]]:
        """The r_k to use without the coordinator at ``now`` (sim or monotonic seconds), for
        a hold that starts now, or at ``since`` (realtime: when the last r_k came)."""
        hold, out = self.hold, []
        wall = time.monotonic()
        if hold.held_since_t is None:
            hold.held_since_t = now if since is None else since
            hold.held_since_wall = wall
            out.append(self.fault_event("held", wall - self.rk_at if self.rk_at else 0.0, 0.0))
        if self.rk is None or now - hold.held_since_t >= RK_HOLD_S:
            if not hold.fallen_back:
                hold.fallen_back = True
                out.append(self.fault_event("fallback", 0.0, 0.0))
            return self.unsensed, out
        return adaptation_of(self.rk), out

    def resumed(self) -> list[Out]:
        if self.hold.held_since_t is None:
            return []
        since = time.monotonic() - self.hold.held_since_wall
        self.hold = RkHold()
        return [self.fault_event("resumed", 0.0, since)]

    # -- the end of the run
    def _tally(self, tick: int, t: float) -> list[Out]:
        reports = self.mode.closing()  # the channel model's last decisions go first
        header = Header(tick, t, self.member, self.clock())
        return [*reports, (self.keys.tally(self.member), tally_after(header, self.counts, reports))]

    def on_end(self, end: End) -> list[Out]:
        problem = end_problem(end, self.total, self.mode.handled_tick())
        if problem is not None:
            raise Rejected(problem, Reason.INCONSISTENT)
        self.finished = True
        return self._tally(end.header.tick, end.header.t)

    def on_presence(self, presence: Presence) -> list[Out]:
        # the world's token goes only when the world exits: the run is over, started or not
        if presence.member == WORLD and not presence.alive:
            if self.thawed and not self.started:
                # lost while it was stopped, the run went on, and its end went with the
                # session: the world's own exit status says how it ended
                say("the world left while this agent was out of the run")
                self.finished = True
                return []
            raise NodeFailure("the world left the run without ending it")
        if presence.member == COORDINATOR and self.started:
            # Lost: stop waiting now, for the r_k of this tick too (the state that says so
            # comes only with the next tick). Back: the world's next state says when.
            self.hold.lost_notice = not presence.alive
            if not presence.alive:
                return self.mode.on_coordinator_lost()
        return []

    def on_stop(self) -> list[Out]:
        return self._tally(max(self.mode.stop_tick(), 0), 0.0)

    def stalled(self, idle: float) -> str | None:
        if self.started and idle > self.config.peer_timeout:
            return f"no data from the world or the coordinator for {self.config.peer_timeout:g} s"
        return None


def adaptation_of(rk: Rk) -> Adaptation:
    return Adaptation(rk.r_k, rk.r_alpha, rk.k_d)


class AgentMode(Protocol):
    """What an agent does with its inputs in one mode of running (lockstep, realtime)."""

    def on_state(self, state: State) -> list[Out]: ...
    def on_sensing(self, sensing: Sensing) -> list[Out]: ...
    def on_rk(self, rk: Rk) -> list[Out]: ...
    def on_coordinator_lost(self) -> list[Out]: ...
    def on_router(self, link: RouterLink) -> None: ...
    def on_thaw(self, now: float) -> None: ...
    def deadline(self) -> float | None: ...
    def on_timer(self, now: float) -> list[Out]: ...
    def release_at(self) -> float | None: ...
    def on_release(self, now: float) -> list[Out]: ...
    def event_tick(self) -> int: ...
    def handled_tick(self) -> int | None: ...
    def stop_tick(self) -> int: ...
    def closing(self) -> list[Out]: ...


class LockstepAgent:
    """Lockstep: the only tick it can use is the one it has not commanded yet (the world
    publishes tick k + 1 only after every command of tick k). The repulsion goes out once
    the state and sensing of tick k are in, the command once r_k of tick k is; with a
    channel model both work from what the robot's links hold at tick k (its ``state`` link
    carries the pair, its ``rk`` link the r_k it would use, and with the neighbour channel
    its N - 1 neighbour links what it holds of each other robot: the same
    :class:`~swarm.channel.neighbours.NeighbourLinks` the reference steps for all robots,
    fed the true state of tick k)."""

    def __init__(self, agent: Agent) -> None:
        self.agent = agent
        scenario = agent.config.scenario
        network = network_model(scenario)
        self.modelled = network.active
        self.compensate = network.compensate
        self.dt = scenario.sim.dt
        self.omit_rk = rk_omitted("lockstep", scenario)
        initial = {"state": FIRST_MESSAGE, "rk": agent.unsensed}
        self.links: Receiver[Any] = (
            LockstepReceiver(network, lambda link: initial[link.channel])
            if network.active
            else Direct()
        )
        self.joined_at = 0  # the tick it took up at: what is older belongs to its first life
        self.no_rk_tick = -1  # the last tick commanded without the coordinator
        self.repulsion: ObstacleForce | None = None
        self.repulsion_tick = -1  # the tick self.repulsion belongs to
        self.commanded_tick = -1
        self.senses = False  # whether this robot senses something in the state it holds
        self.view: View | None = None  # the view of self.repulsion_tick
        self.neighbour_links = (
            NeighbourLinks(network, [agent.robot]) if network.neighbours_modelled else None
        )
        self.neighbours: NeighbourView | None = None  # what they hold at self.repulsion_tick
        # since when it waits for the coordinator's r_k of its tick (None: it does not); a
        # coordinator that sends none within RK_STALL_S is stalled, and the agent holds
        self.rk_wait_since: float | None = None
        self.router_away = False

    def _check_tick(self, tick: int, what: str) -> None:
        due = self.commanded_tick + 1
        if tick < due:
            raise Rejected(f"{what} of tick {tick}: this robot is at tick {due}", Reason.STALE)
        if tick > due:
            raise Rejected(f"{what} of tick {tick}: this robot is at tick {due}", Reason.FUTURE)

    def _waiting_to_join(self) -> bool:
        """A restarted agent before the state it takes up at: what it gets is not its yet."""
        return self.agent.joining and not self.agent.started

    def _hold(self, channel: str, tick: int, message: Any) -> Any:
        """What this robot's ``channel`` link holds at ``tick``, given tick k's message."""
        link = LinkName(channel, self.agent.robot)
        [delivery] = self.links.arrive(Arrival(link, tick, message, tick))
        return delivery.message

    def on_state(self, state: State) -> list[Out]:
        agent, tick = self.agent, state.header.tick
        if state.lost.size and agent.robot in state.lost.tolist():
            if agent.started:  # the world gave up on it (gone, or stalled): start over
                # The real next state only: a forged one ahead must not knock it out. One
                # that missed those states while stopped knows it from its thaw (on_thaw).
                self._check_tick(tick, "state")
                agent.found_lost()
            return []  # the world brakes this robot; it waits for a state that names it
        if tick < self.joined_at:
            return []  # queued before it took up, handled after (the runtime's backlog)
        if self._waiting_to_join():
            self._take_up(tick)
        self._check_tick(tick, "state")
        if agent.state is not None and agent.state.header.tick == tick:
            raise Rejected(f"a second state of tick {tick}", Reason.DUPLICATE)
        if not state.coordinator:
            agent.hold.lost_notice = False  # the world knows: from here on its flag rules
        agent.state = state
        agent.started = True
        self.senses = agent.senses_in(state)
        if not self.senses and not _older(state, agent.sensing):
            agent.sensing = agent.implied_sensing(state)
        return self._repulsion()

    def _take_up(self, tick: int) -> None:
        """A restart takes up here: the world waits for this tick's command."""
        agent = self.agent
        self.commanded_tick = self.repulsion_tick = tick - 1
        self.joined_at = tick
        if agent.sensing is not None and agent.sensing.header.tick != tick:
            agent.sensing = None  # kept while it waited: only this tick's counts
        agent.joining = False

    def on_sensing(self, sensing: Sensing) -> list[Out]:
        agent = self.agent
        if self._waiting_to_join():
            # The state it takes up at may reach it after this (one comes from the runtime's
            # backlog, the other straight from Zenoh): kept, the newest, until then.
            if not _older(sensing, agent.sensing):
                agent.sensing = sensing
            return []
        if sensing.header.tick < self.joined_at:
            return []
        self._check_tick(sensing.header.tick, "sensing")
        agent.sensing = sensing
        return self._repulsion()

    def _repulsion(self) -> list[Out]:
        agent = self.agent
        state, sensing = agent.state, agent.sensing
        if state is None or sensing is None or state.header.tick != sensing.header.tick:
            return []  # the other half of tick k is on its way
        tick = state.header.tick
        if tick <= self.repulsion_tick:
            return []
        # The pair of tick k goes in; the pair this robot holds comes out. The outgoing
        # repulsion still carries tick k and its t.
        held_state, held_sensing = self._hold("state", tick, (state, sensing))
        self.view = view_of(held_state, held_sensing, tick, self.dt, self.compensate)
        if self.neighbour_links is not None:  # robot j sends its state of tick k to it now
            hold = self.neighbour_links.step(tick, state.p, state.v)
            self.neighbours = NeighbourView(hold.p, hold.v, hold.heard)
        self.repulsion = agent.repulse(self.view)
        self.repulsion_tick = tick
        out: list[Out] = []
        if self.modelled:
            # With a channel model the repulsion is eq. 9 on the held (older) sensing, not on
            # tick k's: tick k's `sensed` list cannot tell the coordinator whose is (0, 0), so
            # every robot sends one, every tick.
            out.append(agent.repulsion_out(tick, state.header.t, self.repulsion, agent.n))
        elif self.senses:  # a robot that senses nothing has (0, 0), as the coordinator knows
            senders = state.sensed.size
            out.append(agent.repulsion_out(tick, state.header.t, self.repulsion, senders))
        if self.omit_rk and not state.sensed.size:
            out.extend(self._command(agent.unsensed, tick))
        elif not state.coordinator or agent.hold.lost_notice:
            out.extend(self._without_coordinator(state))
        elif agent.rk is not None and agent.rk.header.tick == tick:
            out.extend(self._command(adaptation_of(agent.rk), tick))
        else:
            self.rk_wait_since = time.monotonic()  # the coordinator's r_k is awaited
        return out

    def _without_coordinator(self, state: State) -> list[Out]:
        adaptation, out = self.agent.held_adaptation(state.header.t)
        tick = state.header.tick
        commanded = self._command(adaptation, tick, held=True)
        if commanded:
            self.no_rk_tick = tick
        return out + commanded

    def on_rk(self, rk: Rk) -> list[Out]:
        agent, tick = self.agent, rk.header.tick
        if self._waiting_to_join():
            if not _older(rk, agent.rk):  # as a sensing: kept until the state it takes up at
                agent.rk = rk
            return []
        if tick == self.no_rk_tick or tick < self.joined_at:
            return []  # of a tick commanded without the coordinator, or before this one joined
        if tick <= self.commanded_tick and agent.hold.held_since_t is not None:
            return []  # a late r_k of a tick commanded on the held one: a thawed coordinator
        self._check_tick(tick, "rk")
        agent.rk = rk
        agent.rk_at = time.monotonic()
        return self._command(adaptation_of(rk), tick)

    def _command(self, adaptation: Adaptation, tick: int, held: bool = False) -> list[Out]:
        agent = self.agent
        state = agent.state
        if state is None or self.repulsion is None:
            return []
        if tick != self.repulsion_tick or tick <= self.commanded_tick:
            return []  # the repulsion of this tick is still to come, or it was commanded
        adaptation = self._hold("rk", tick, adaptation)
        assert self.view is not None  # set with self.repulsion in _repulsion
        u = agent.command(self.view, self.repulsion, adaptation, self.neighbours)
        self.commanded_tick = tick
        self.rk_wait_since = None
        out = [] if held else self._resumed_if_waited(state)
        out.append(agent.command_out(tick, state.header.t, u))
        return out

    def _resumed_if_waited(self, state: State) -> list[Out]:
        """A command on the coordinator's r_k after a hold: control by r_k has resumed."""
        hold = self.agent.hold
        if hold.held_since_t is None or not state.coordinator or hold.lost_notice:
            return []
        return self.agent.resumed()

    def on_coordinator_lost(self) -> list[Out]:
        state = self.agent.state
        waiting = (
            state is not None
            and self.repulsion_tick == state.header.tick
            and self.commanded_tick < state.header.tick
        )
        if state is not None and waiting:
            return self._without_coordinator(state)
        return []

    def on_thaw(self, now: float) -> None:
        if self.rk_wait_since is not None:
            self.rk_wait_since = now

    def on_router(self, link: RouterLink) -> None:
        self.router_away = not link.up
        if link.up and self.rk_wait_since is not None:
            self.rk_wait_since = time.monotonic()  # nobody answered without the router

    def deadline(self) -> float | None:
        # lockstep runs on its inputs alone, but for a coordinator that stalls
        if self.rk_wait_since is None or self.router_away:
            return None
        return self.rk_wait_since + RK_STALL_S

    def on_timer(self, now: float) -> list[Out]:
        """No r_k of its tick within RK_STALL_S: the coordinator stalled; hold, as for a
        coordinator whose token went (the world's next state says so too)."""
        self.rk_wait_since = None
        state = self.agent.state
        if not self.agent.started or state is None or self.commanded_tick >= self.repulsion_tick:
            return []  # waiting to take up again, or commanded meanwhile
        return self._without_coordinator(state)

    def release_at(self) -> float | None:
        return None

    def on_release(self, now: float) -> list[Out]:
        return []

    def event_tick(self) -> int:
        return self.repulsion_tick

    def handled_tick(self) -> int | None:
        return self.commanded_tick

    def stop_tick(self) -> int:
        return self.repulsion_tick

    def closing(self) -> list[Out]:
        return []


class RealtimeAgent:
    """Realtime: repulsion and command on the agent's own timer (``agent_rate``), from the
    newest state, sensing and r_k its links have delivered (with a channel model each is
    held for its drawn delay first, or lost). With the neighbour channel, each state that
    comes in is also robot j's message on the (i, j) link, for every j: decided per link,
    held, and kept per link when delivered (a :class:`NeighbourTable`)."""

    def __init__(self, agent: Agent) -> None:
        self.agent = agent
        config = agent.config
        network = network_model(config.scenario)
        self.links = RealtimeLinks.of(
            network,
            config.speed,
            agent.keys,
            agent.member,
            channels_of(WIRING),
            agent.robot,
            agent.clock,
        )
        self._period = 1.0 / (config.agent_rate * config.speed)
        self._next = 0.0
        self._take: dict[str, Callable[[Any], None]] = {
            "state": self._take_state,
            "sensing": self._take_sensing,
            "rk": self._take_rk,
            HeardState.kind: self._take_neighbour,
        }
        self.decisions: NeighbourDecisions | None = None
        self.table: NeighbourTable | None = None
        if network.neighbours_modelled:  # before any message: the initial conditions
            robots = config.scenario.robots
            p0 = np.array(robots.positions, dtype=float)
            v0 = np.array(robots.velocities or [(0.0, 0.0)] * agent.n, dtype=float)
            self.decisions = NeighbourDecisions(network, agent.robot)
            self.table = NeighbourTable(network, agent.robot, p0, v0)

    def _deliver(self, deliveries: list[Delivery[Any]]) -> list[Out]:
        for delivery in deliveries:
            message = delivery.message
            self._take[message.kind](message)
        return self.links.reports()

    def on_state(self, state: State) -> list[Out]:
        heard = [] if self.decisions is None else self.links.hear(state, self.decisions)
        return self._deliver([*heard, *self.links.arrive(state, f"state:{self.agent.robot}")])

    def on_sensing(self, sensing: Sensing) -> list[Out]:
        return self._deliver(self.links.arrive(sensing, f"sensing:{sensing.robot}"))

    def on_rk(self, rk: Rk) -> list[Out]:
        return self._deliver(self.links.arrive(rk, f"rk:{self.agent.robot}"))

    def _take_state(self, state: State) -> None:
        agent = self.agent
        if state.lost.size and agent.robot in state.lost.tolist():
            if agent.started and not _older(state, agent.state):
                # the world gave up on it (gone, or stalled): no command from what it held
                # then; it declares its token again and waits for a state that names it
                agent.found_lost()
                agent.state = None
            return  # the world brakes this robot; it waits for a state that names it
        if not state.coordinator:
            agent.hold.lost_notice = False  # the world knows: from here on its flag rules
        if _older(state, agent.state):
            return  # jitter released an older state after a newer one: keep the newer
        agent.state = state
        agent.started = True
        if not agent.senses_in(state) and not _older(state, agent.sensing):
            agent.sensing = agent.implied_sensing(state)

    def _take_sensing(self, sensing: Sensing) -> None:
        if not _older(sensing, self.agent.sensing):
            self.agent.sensing = sensing

    def _take_neighbour(self, heard: HeardState) -> None:
        assert self.table is not None  # only its neighbour links deliver these
        self.table.offer(heard)

    def _take_rk(self, rk: Rk) -> None:
        # resumed at the next timer, if the world counts on the coordinator too
        if not _older(rk, self.agent.rk):
            self.agent.rk = rk
            self.agent.rk_at = time.monotonic()

    def on_coordinator_lost(self) -> list[Out]:
        return []  # the next timer holds r_k

    def on_router(self, link: RouterLink) -> None:
        pass  # the timer holds r_k after RK_HOLD_S without one, whatever the cause

    def on_thaw(self, now: float) -> None:
        pass  # the agent's rk_at is waited from the thaw

    def release_at(self) -> float | None:
        return self.links.release_at()

    def on_release(self, now: float) -> list[Out]:
        return self._deliver(self.links.release())

    def deadline(self) -> float | None:
        if self.agent.state is None:
            return None
        if self._next == 0.0:
            self._next = time.monotonic()
        return self._next

    def on_timer(self, now: float) -> list[Out]:
        """Act on the latest data at the agent's own rate."""
        self._next = max(self._next + self._period, now - self._period)
        agent = self.agent
        state, sensing = agent.state, agent.sensing
        if state is None or sensing is None:
            return []
        tick, t = state.header.tick, state.header.t
        view = view_of(state, sensing, tick, 0.0, compensate=False)
        repulsion = agent.repulse(view)
        adaptation, events = self._adaptation(now, state)
        neighbours = None
        if self.table is not None:  # their newest states, judged at its own state's tick
            hold = self.table.hold(tick)
            neighbours = NeighbourView(hold.p, hold.v, hold.heard)
        u = agent.command(view, repulsion, adaptation, neighbours)
        return [
            *events,
            agent.repulsion_out(tick, t, repulsion, state.sensed.size),
            agent.command_out(tick, t, u),
        ]

    def _adaptation(self, now: float, state: State) -> tuple[Adaptation, list[Out]]:
        agent = self.agent
        rk = agent.rk
        # Lost: its token went, or the world's state says so (which resets lost_notice);
        # either may come first, the world's notice passing the same 0.5 s router-loss
        # check as the agent's own (docs/reliability.md, "Router lost").
        told = agent.hold.lost_notice or not state.coordinator
        if rk is not None and (told or now - agent.rk_at > RK_HOLD_S):
            # from the last r_k, however the loss was learnt: so every agent falls back at
            # the same moment, whether its own notice or the world's state came first
            return agent.held_adaptation(now, agent.rk_at)
        # A fresh r_k and a state that counts on the coordinator: resumed. Not on the r_k
        # alone: a restarted coordinator's first r_k comes before the world readmits it,
        # and the next state (still without it) would start a second hold.
        events = agent.resumed()
        # no r_k yet: eq. 19 with nothing sensed, i.e. r_0^alpha
        return (agent.unsensed if rk is None else adaptation_of(rk)), events

    def event_tick(self) -> int:
        # realtime has no repulsion tick of its own: the event is at the state it acts on
        return -1 if self.agent.state is None else self.agent.state.header.tick

    def handled_tick(self) -> int | None:
        return None  # no tick is owed in realtime

    def stop_tick(self) -> int:
        return 0

    def closing(self) -> list[Out]:
        return self.links.close()
