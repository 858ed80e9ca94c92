"""One robot's controller (eqs. 8-24) as node logic; ``swarm agent`` runs it as its own process.

It knows what the paper's robot knows: the shared state and target, the obstacles it senses
(from the world, on its own key, sent only in ticks where it senses one: the state's
``sensed`` list says which) and the coordinator's r_k^alpha (implied by that list when nobody
senses anything, see ``swarm.channel.model.rk_omitted``). Its two steps call
:func:`agent.controller.repulsion_step` and :func:`agent.controller.command_step` on its own
row, the same functions the reference calls on all rows, so lockstep is bit-identical.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np

from agent.controller import command_step, repulsion_step
from agent.forces import ObstacleForce
from agent.messages import command_message, repulsion_message
from coordinator.adaptation import Adaptation, balance_gain, interaction_range, unsensed
from swarm.channel.model import FIRST_MESSAGE, Inbox, network_model, predict_positions, rk_omitted
from swarm.config.run import RunConfig
from swarm.transport.events import Presence
from swarm.transport.loop import Logic, NodeFailure, Rejected
from swarm.transport.wiring import Input, Key, Output, Wiring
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
        Input(Key("state"), State, "on_state"),
        Input(Key("rk"), Rk, "on_rk"),
        Input(Key("end"), End, "on_end"),
        Input(Key("sensing", "robot"), Sensing, "on_sensing"),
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
    """Robot ``robot``'s controller. Lockstep: repulsion on (state, sensing) of tick k, then
    the command on r_k of tick k. Realtime: both on a timer, from the latest data."""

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
        # joining: this agent came up in a run in progress (a restart); it takes up at the
        # first state that does not list it as lost, whatever its tick (docs/protocol.md)
        self.joining = joining
        self.joined_at = 0  # the tick it took up at: what is older belongs to its first life
        self.hold = RkHold()
        self.rk_at = 0.0  # monotonic time of the last r_k taken
        self.no_rk_tick = -1  # the last tick commanded without the coordinator
        self.robot, self.keys, self.config, self.counts, self.clock = (
            robot, keys, config, counts, clock,
        )  # fmt: skip
        self.ctrl = config.scenario.controller
        self.n = config.scenario.n_robots
        self.n_obstacles = len(config.scenario.obstacles)
        self.total = config.scenario.n_ticks
        self.rows = slice(robot, robot + 1)
        self.state: State | None = None
        self.sensing: Sensing | None = None
        self.rk: Rk | None = None
        self.repulsion: ObstacleForce | None = None
        self.repulsion_tick = -1  # the tick self.repulsion belongs to
        self.commanded_tick = -1
        self.realtime = config.mode == "realtime"
        self.omit_rk = rk_omitted(config.mode, config.scenario)
        self.unsensed = unsensed(self.ctrl)  # r_k of a tick in which nothing is sensed
        self.senses = False  # whether this robot senses something in the state it holds
        self._period = 1.0 / (config.agent_rate * config.speed)
        self._next = 0.0
        self.started = False
        # The channel model (docs/latency.md), lockstep only: this robot's receiving ends of
        # the state (with its sensing) and r_k links. None: the fast path, no model at all.
        network = network_model(config.scenario)
        self.state_in: Inbox | None = None
        self.rk_in: Inbox | None = None
        self.compensate = network.compensate
        self.view: View | None = None  # the view of self.repulsion_tick
        # What a tick in which this robot senses nothing gives, built once: most ticks are
        # such ticks, and each numpy call costs a robot process microseconds. Eq. 9 over the
        # empty set is 0 whatever p_i, so repulsion_step's one evaluation serves every tick.
        empty = np.zeros((0, 2))
        self.no_obstacle = (np.zeros(0, dtype=np.int64), empty, empty)
        self.no_repulsion = repulsion_step(
            np.zeros((1, 2)), np.zeros((1, 2)), empty, empty, np.ones((1, 0)), self.ctrl
        )
        if network.active and not self.realtime:
            self.state_in = network.inbox("state", robot, FIRST_MESSAGE)
            self.rk_in = network.inbox("rk", robot, self.unsensed)

    # -- the two steps, on this robot's row of what it holds (a View)
    def _repulse(self, view: View) -> ObstacleForce:
        if not view.sensed_p.shape[0]:
            return self.no_repulsion
        i = self.robot
        ones = np.ones((1, view.sensed_p.shape[0]))
        return repulsion_step(
            view.p[i : i + 1], view.v[i : i + 1], view.sensed_p, view.sensed_v, ones, self.ctrl
        )

    def _command(self, view: View, repulsion: ObstacleForce, adaptation: Adaptation) -> np.ndarray:
        u = command_step(
            self.rows, view.p, view.v, view.target_p, view.target_v, repulsion, adaptation,
            self.ctrl,
        )  # fmt: skip
        return cast(np.ndarray, u[0])

    # -- what a message must agree with before it can act (docs/reliability.md)
    def _lockstep_tick(self, tick: int, what: str) -> None:
        """Lockstep: the only tick this robot can use is the one it has not commanded yet
        (the world publishes tick k + 1 only after every command of tick k)."""
        due = self.commanded_tick + 1
        if tick < due:
            raise Rejected(f"{what} of tick {tick}: this robot is at tick {due}", Reason.STALE)
        if tick > due:
            raise Rejected(f"{what} of tick {tick}: this robot is at tick {due}", Reason.FUTURE)

    def _check_state(self, state: State) -> None:
        if state.p.shape[0] != self.n:
            raise Rejected(f"a state of {state.p.shape[0]} robots in a run of {self.n}",
                           Reason.INCONSISTENT)  # fmt: skip
        if not self.realtime:
            self._lockstep_tick(state.header.tick, "state")
            held = self.state
            if held is not None and held.header.tick == state.header.tick:
                raise Rejected(f"a second state of tick {state.header.tick}", Reason.DUPLICATE)

    def _check_rk(self, rk: Rk) -> None:
        self._check_rk_values(rk)
        if not self.realtime:
            self._lockstep_tick(rk.header.tick, "rk")

    def _check_rk_values(self, rk: Rk) -> None:
        # eqs. 20-21 follow from r_k alone: a coordinator's r_alpha and k_d are exactly these
        if rk.r_alpha != interaction_range(rk.r_k, self.ctrl) or rk.k_d != balance_gain(
            rk.r_k, self.ctrl
        ):
            raise Rejected(f"r_alpha, k_d do not follow from r_k = {rk.r_k:g} (eqs. 20-21)",
                           Reason.INCONSISTENT)  # fmt: skip

    # -- handlers
    def on_state(self, state: State) -> list[Out]:
        if state.lost.size and self.robot in state.lost.tolist():
            if state.p.shape[0] != self.n:
                raise Rejected(f"a state of {state.p.shape[0]} robots in a run of {self.n}",
                               Reason.INCONSISTENT)  # fmt: skip
            if self.started and not self.realtime:  # the world gave up on it: start over
                self._lockstep_tick(state.header.tick, "state")  # the real next state only
                self.started, self.joining = False, True
            return []  # the world brakes this robot; it waits for a state that names it
        if not self.realtime and state.header.tick < self.joined_at:
            return []  # queued before it took up, handled after (the runtime's backlog)
        if self.joining and not self.started and not self.realtime:
            tick = state.header.tick  # take up here: the world waits for this tick's command
            self.commanded_tick = self.repulsion_tick = tick - 1
            self.joined_at = tick
            if self.sensing is not None and self.sensing.header.tick != tick:
                self.sensing = None  # kept while it waited: only this tick's counts
            self.joining = False
        self._check_state(state)
        if not state.coordinator:
            self.hold.lost_notice = False  # the world knows: from here on its flag rules
        if self.realtime and _older(state, self.state):
            return []  # jitter released an older state after a newer one: keep the newer
        self.state = state
        self.started = True
        sensed = state.sensed
        # a list's `in`, not numpy's ==: one numpy call instead of two, each costly here
        self.senses = bool(sensed.size) and self.robot in sensed.tolist()
        if not self.senses and not _older(state, self.sensing):
            # the sensing the state implies for a robot it does not list: no message comes
            self.sensing = Sensing(state.header, self.robot, *self.no_obstacle)
        return [] if self.realtime else self._lockstep_repulsion()

    def _waiting_to_join(self) -> bool:
        """A restarted agent before the state it takes up at: what it gets is not its yet."""
        return self.joining and not self.started

    def on_sensing(self, sensing: Sensing) -> list[Out]:
        m = self.n_obstacles
        if sensing.ids.size and int(sensing.ids[-1]) >= m:  # ascending: the last is the largest
            raise Rejected(f"sensing of obstacle {int(sensing.ids[-1])} in a run of {m}",
                           Reason.INCONSISTENT)  # fmt: skip
        if not self.realtime and self._waiting_to_join():
            # The state it takes up at may reach it after this (one comes from the runtime's
            # backlog, the other straight from Zenoh): kept, the newest, until then.
            if not _older(sensing, self.sensing):
                self.sensing = sensing
            return []
        if not self.realtime and sensing.header.tick < self.joined_at:
            return []
        if not self.realtime:
            self._lockstep_tick(sensing.header.tick, "sensing")
        if self.realtime and _older(sensing, self.sensing):
            return []
        self.sensing = sensing
        return [] if self.realtime else self._lockstep_repulsion()

    def _lockstep_repulsion(self) -> list[Out]:
        state, sensing = self.state, self.sensing
        if state is None or sensing is None or state.header.tick != sensing.header.tick:
            return []  # the other half of tick k is on its way
        tick = state.header.tick
        if tick <= self.repulsion_tick:
            return []
        if self.state_in is None:
            self.view = view_of(state, sensing, tick, 0.0, compensate=False)
        else:
            # The pair of tick k goes in; the pair this robot holds comes out. The outgoing
            # repulsion still carries tick k and its t.
            _, (held_state, held_sensing) = self.state_in.receive(tick, (state, sensing))
            dt = self.config.scenario.sim.dt
            self.view = view_of(held_state, held_sensing, tick, dt, self.compensate)
        self.repulsion = self._repulse(self.view)
        self.repulsion_tick = tick
        out: list[Out] = []
        if self.state_in is not None:
            # With a channel model the repulsion is eq. 9 on the held (older) sensing, not on
            # tick k's: tick k's `sensed` list cannot tell the coordinator whose is (0, 0), so
            # every robot sends one, every tick.
            out.append(repulsion_message(self.keys, tick, state.header.t, self.robot,
                                         self.repulsion, 0, self.n, self.clock()))  # fmt: skip
        elif self.senses:  # a robot that senses nothing has (0, 0), as the coordinator knows
            out.append(repulsion_message(self.keys, tick, state.header.t, self.robot,
                                         self.repulsion, 0, state.sensed.size,
                                         self.clock()))  # fmt: skip
        if self.omit_rk and not state.sensed.size:
            out.extend(self._lockstep_command(self.unsensed, tick))
        elif not state.coordinator or self.hold.lost_notice:
            out.extend(self._without_coordinator(state))
        elif self.rk is not None and self.rk.header.tick == tick:
            out.extend(self._lockstep_command(self._adaptation(self.rk), tick))
        return out

    # -- the coordinator lost: hold the last r_k, then fall back (RK_HOLD_S)
    def _fault_event(self, event: str, detected: float, recovered: float) -> Out:
        # realtime has no repulsion tick of its own: the event is at the state it acts on
        tick = self.state.header.tick if self.realtime and self.state else self.repulsion_tick
        header = Header(max(tick, 0), self._t(), agent_name(self.robot), self.clock())
        fault = Fault(header, COORDINATOR, event, max(detected, 0.0), max(recovered, 0.0))
        return (self.keys.fault(agent_name(self.robot)), fault)

    def _t(self) -> float:
        return 0.0 if self.state is None else self.state.header.t

    def _held_adaptation(
        self, now: float, since: float | None = None
    ) -> tuple[Adaptation, list[Out]]:
        """The r_k to use without the coordinator at ``now`` (sim or monotonic seconds), for
        a hold that starts now, or at ``since`` (realtime: when the last r_k came)."""
        hold, out = self.hold, []
        wall = time.monotonic()
        if hold.held_since_t is None:
            hold.held_since_t = now if since is None else since
            hold.held_since_wall = wall
            out.append(self._fault_event("held", wall - self.rk_at if self.rk_at else 0.0, 0.0))
        if self.rk is None or now - hold.held_since_t >= RK_HOLD_S:
            if not hold.fallen_back:
                hold.fallen_back = True
                out.append(self._fault_event("fallback", 0.0, 0.0))
            return self.unsensed, out
        return self._adaptation(self.rk), out

    def _resumed(self) -> list[Out]:
        if self.hold.held_since_t is None:
            return []
        since = time.monotonic() - self.hold.held_since_wall
        self.hold = RkHold()
        return [self._fault_event("resumed", 0.0, since)]

    def _without_coordinator(self, state: State) -> list[Out]:
        adaptation, out = self._held_adaptation(state.header.t)
        tick = state.header.tick
        commanded = self._lockstep_command(adaptation, tick, held=True)
        if commanded:
            self.no_rk_tick = tick
        return out + commanded

    @staticmethod
    def _adaptation(rk: Rk) -> Adaptation:
        return Adaptation(rk.r_k, rk.r_alpha, rk.k_d)

    def on_rk(self, rk: Rk) -> list[Out]:
        if not self.realtime and self._waiting_to_join():
            self._check_rk_values(rk)
            if not _older(rk, self.rk):  # as a sensing: kept until the state it takes up at
                self.rk = rk
            return []
        tick = rk.header.tick
        if not self.realtime and (tick == self.no_rk_tick or tick < self.joined_at):
            return []  # of a tick commanded without the coordinator, or before this one joined
        self._check_rk(rk)
        if self.realtime and _older(rk, self.rk):
            return []
        self.rk = rk
        self.rk_at = time.monotonic()
        if self.realtime:
            return []  # resumed at the next timer, if the world counts on the coordinator too
        return self._lockstep_command(self._adaptation(rk), rk.header.tick)

    def _lockstep_command(self, adaptation: Adaptation, tick: int, held: bool = False) -> list[Out]:
        state = self.state
        if state is None or self.repulsion is None:
            return []
        if tick != self.repulsion_tick or tick <= self.commanded_tick:
            return []  # the repulsion of this tick is still to come, or it was commanded
        if self.rk_in is not None:
            _, adaptation = self.rk_in.receive(tick, adaptation)
        assert self.view is not None  # set with self.repulsion in _lockstep_repulsion
        u = self._command(self.view, self.repulsion, adaptation)
        self.commanded_tick = tick
        out = [] if held else self._resumed_if_waited(state)
        out.append(command_message(self.keys, tick, state.header.t, self.robot, u, self.clock()))
        return out

    def _resumed_if_waited(self, state: State) -> list[Out]:
        """A command on the coordinator's r_k after a hold: control by r_k has resumed."""
        if self.hold.held_since_t is None or not state.coordinator or self.hold.lost_notice:
            return []
        return self._resumed()

    # -- realtime: act on the latest data at the agent's own rate
    def deadline(self) -> float | None:
        if not self.realtime or self.state is None:
            return None
        if self._next == 0.0:
            self._next = time.monotonic()
        return self._next

    def on_timer(self, now: float) -> list[Out]:
        self._next = max(self._next + self._period, now - self._period)
        state, sensing = self.state, self.sensing
        if state is None or sensing is None:
            return []
        tick, t = state.header.tick, state.header.t
        view = view_of(state, sensing, tick, 0.0, compensate=False)
        repulsion = self._repulse(view)
        rk = self.rk
        # no r_k yet: eq. 19 with nothing sensed, i.e. r_0^alpha
        adaptation = self.unsensed if rk is None else self._adaptation(rk)
        events: list[Out] = []
        # Lost: its token went, or the world's state says so (which resets lost_notice);
        # either may come first, the world's notice passing the same 0.5 s router-loss
        # check as the agent's own (docs/reliability.md, "Router lost").
        told = self.hold.lost_notice or not state.coordinator
        if rk is not None and (told or now - self.rk_at > RK_HOLD_S):
            # from the last r_k, however the loss was learnt: so every agent falls back at
            # the same moment, whether its own notice or the world's state came first
            since = self.rk_at
            adaptation, events = self._held_adaptation(now, since)
        else:
            # A fresh r_k and a state that counts on the coordinator: resumed. Not on the r_k
            # alone: a restarted coordinator's first r_k comes before the world readmits it,
            # and the next state (still without it) would start a second hold.
            events = self._resumed()
        u = self._command(view, repulsion, adaptation)
        stamp = self.clock()
        return [
            *events,
            repulsion_message(
                self.keys, tick, t, self.robot, repulsion, 0, state.sensed.size, stamp
            ),
            command_message(self.keys, tick, t, self.robot, u, stamp),
        ]

    # -- the end of the run
    def on_end(self, end: End) -> list[Out]:
        problem = end_problem(end, self.total, None if self.realtime else self.commanded_tick)
        if problem is not None:
            raise Rejected(problem, Reason.INCONSISTENT)
        self.finished = True
        header = Header(end.header.tick, end.header.t, agent_name(self.robot), self.clock())
        return [(self.keys.tally(agent_name(self.robot)), Tally(header, dict(self.counts)))]

    def on_presence(self, presence: Presence) -> list[Out]:
        # the world's token goes only when the world exits: the run is over, started or not
        if presence.member == WORLD and not presence.alive:
            raise NodeFailure("the world left the run without ending it")
        if presence.member == COORDINATOR and self.started:
            # Lost: stop waiting now, for the r_k of this tick too (the state that says so
            # comes only with the next tick). Back: the world's next state says when.
            self.hold.lost_notice = not presence.alive
            state = self.state
            waiting = (
                state is not None
                and self.repulsion_tick == state.header.tick
                and self.commanded_tick < state.header.tick
            )
            if not presence.alive and not self.realtime and waiting:
                assert state is not None
                return self._without_coordinator(state)
        return []

    def on_stop(self) -> list[Out]:
        header = Header(max(self.repulsion_tick, 0), 0.0, agent_name(self.robot), self.clock())
        return [(self.keys.tally(agent_name(self.robot)), Tally(header, dict(self.counts)))]

    def stalled(self, idle: float) -> str | None:
        if self.started and idle > self.config.peer_timeout:
            return f"no data from the world or the coordinator for {self.config.peer_timeout:g} s"
        return None
