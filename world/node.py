"""``swarm world``: the world process. It owns eq. 1, the movers and the obstacle sensing.

It drives :class:`swarm.equations.world_model.WorldModel` exactly as the reference loop does
(observe, then advance with every robot's command) and publishes what each robot may know:
the shared state and target to all, each robot's sensed obstacles to that robot only, the
obstacles' truth to the recorder. It also serves the run's configuration and the robot slots,
holds the start barrier, and ends the run with the end-of-run handshake (docs/protocol.md).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np

from swarm.channel.model import network_model, rk_omitted
from swarm.channel.realtime import RealtimeLinks
from swarm.channel.receiver import Arrival, Delivery, Direct, LinkName, LockstepReceiver, Receiver
from swarm.config.run import RunConfig
from swarm.equations.dynamics import braking
from swarm.equations.world_model import WorldModel
from swarm.transport.events import Inbound, Presence, Request, RouterLink
from swarm.transport.loop import Logic, NodeFailure, Rejected, say, tally_after
from swarm.transport.stall import COMMAND_STALL_S, RK_STALL_S
from swarm.transport.wiring import Handler, Input, Key, Output, Wiring, channels_of, handlers_of
from swarm.wire.control import NO_FREE_SLOT, progress_line
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, RECORDER, ROUTER, WORLD, agent_name
from swarm.wire.messages import (
    COMPLETE,
    INTERRUPTED,
    KINDS,
    Command,
    End,
    Fault,
    Header,
    Net,
    Obstacles,
    Out,
    Reason,
    Rk,
    Sensing,
    State,
    Tally,
)
from world.messages import world_messages

WIRING = Wiring(
    member=WORLD,
    inputs=(
        Input(Key("commands"), Command, "on_command", channel="command"),
        Input(Key("tally", "member", RECORDER), Tally, "on_tally"),
        # only to see the coordinator make progress: one that does not is stalled
        Input(Key("rk"), Rk, "on_rk"),
    ),
    outputs=(
        Output(Key("state"), State),
        Output(Key("sensing", "robot"), Sensing),
        Output(Key("obstacles"), Obstacles),
        Output(Key("end"), End),
        Output(Key("tally", "member"), Tally),
        Output(Key("net", "member"), Net),
        Output(Key("fault", "member"), Fault),
    ),
    serves=(Key("config"), Key("slots")),
)

RECORDER_GRACE_S = 2.0  # wall seconds for the recorder's tally to arrive after it left
PROGRESS_PERIOD_S = 0.5  # wall seconds between progress lines for the launcher
# Realtime: a robot whose last command is older than this (wall seconds, and at least
# COMMAND_PERIODS of its agent's periods: a slow --agent-rate is not a fault; its data stopped,
# say with the router away) brakes instead of holding that command, with the speed decaying
# as swarm.equations.dynamics.braking says (docs/reliability.md, "Router lost").
COMMAND_TIMEOUT_S = 1.0
COMMAND_PERIODS = 3
# Realtime: how long the world runs before it judges whether the machine keeps the requested
# speed, and below what share of it it says so in one line (issue 29: the run goes on, late).
PACE_JUDGED_AFTER_S = 1.0
PACE_WARN_BELOW = 0.5


@dataclass
class Pace:
    """How far behind the wall-clock schedule a realtime world runs: tick k is due at
    start + k dt / speed; it is late when it starts more than one tick period after that."""

    period: float  # wall seconds per tick at the requested speed
    started: float = 0.0  # monotonic time of tick 0
    ticks: int = 0  # ticks started
    late: int = 0
    max_lag: float = 0.0
    last: float = 0.0  # monotonic time the last tick started
    judged: bool = False

    def tick(self, now: float, due: float) -> None:
        lag = now - due
        self.ticks += 1
        self.late += lag > self.period
        self.max_lag = max(self.max_lag, lag)
        self.last = now

    def achieved_speed(self, requested: float) -> float:
        """The speed reached: sim time run over the wall time it took (the requested speed
        before there is anything to measure)."""
        wall = self.last - self.started
        if self.ticks < 2 or wall <= 0:
            return requested
        return (self.ticks - 1) * self.period * requested / wall  # period * requested = dt

    def summary(self, requested: float) -> str:
        share = 100.0 * self.late / max(self.ticks, 1)
        return (
            f"realtime: speed {self.achieved_speed(requested):.3g} reached of {requested:g} "
            f"requested; {self.late} of {self.ticks} ticks late ({share:.0f} %), "
            f"largest lag {self.max_lag:.3g} s"
        )


@dataclass
class Slots:
    """Which robot slots are claimed, and which members hold a liveliness token."""

    n: int
    claimed: set[int] = field(default_factory=set)
    alive: set[str] = field(default_factory=set)
    # claimant id -> slot: an agent whose claim timed out under load asks again with the same
    # id and gets the same slot back, instead of a second slot and an orphaned first one
    claimants: dict[str, int] = field(default_factory=dict)
    # slots whose agent left after the start: a restarted agent (or any) may claim them
    freed: set[int] = field(default_factory=set)

    def claim(self, wanted: Any, started: bool, claimant: Any = None) -> dict[str, Any] | str:
        if isinstance(claimant, str) and claimant in self.claimants:
            robot = self.claimants[claimant]
            if robot in self.claimed and (wanted is None or wanted == robot):
                return {"robot": robot}
        if wanted is None:
            free = [i for i in range(self.n) if i not in self.claimed]
            if not free and started:
                return NO_FREE_SLOT
            if not free:
                return f"all {self.n} robot slots are claimed"
            robot = free[0]
        elif isinstance(wanted, bool) or not isinstance(wanted, int):
            return f"robot id {wanted!r}: expected an integer"
        elif not 0 <= wanted < self.n:
            return f"robot id {wanted} is out of range: this run has robots 0..{self.n - 1}"
        elif wanted in self.claimed:
            return f"robot id {wanted} is already claimed by another agent"
        elif started and wanted not in self.freed:
            return NO_FREE_SLOT
        else:
            robot = wanted
        self.claimed.add(robot)
        if isinstance(claimant, str):
            self.claimants[claimant] = robot
        return {"robot": robot}

    def missing(self, recorder: bool) -> list[str]:
        out = []
        for i in range(self.n):
            name = agent_name(i)
            if name not in self.alive:
                out.append(name if i in self.claimed else f"{name} (slot not claimed)")
        if COORDINATOR not in self.alive:
            out.append(COORDINATOR)
        if recorder and RECORDER not in self.alive:
            out.append(RECORDER)
        return out

    def on_presence(self, presence: Presence, started: bool) -> None:
        if presence.alive:
            self.alive.add(presence.member)
            return
        self.alive.discard(presence.member)
        if presence.member.startswith("agent/"):
            # an agent that left frees its slot for a replacement: before the start, one
            # that takes part from tick 0; after it, one that rejoins (docs/protocol.md)
            robot = int(presence.member.split("/")[1])
            self.claimed.discard(robot)
            self.claimants = {c: r for c, r in self.claimants.items() if r != robot}
            if started:
                self.freed.add(robot)


class World(Logic):
    """Lockstep and realtime world logic; no Zenoh in here."""

    wiring = WIRING

    def __init__(
        self,
        keys: Keys,
        config: RunConfig,
        counts: Counter[str],
        clock: Callable[[], int] = time.time_ns,
        say: Callable[[str], None] = say,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self.keys, self.config, self.counts, self.clock = keys, config, counts, clock
        # what the world tells whoever runs it (the launcher shows a node's stdout)
        self.say = say
        self.monotonic = monotonic  # the pacing's clock (paced lockstep)
        scenario = config.scenario
        self.model = WorldModel(scenario)
        self.n = scenario.n_robots
        self.total = scenario.n_ticks
        self.slots = Slots(self.n)
        self.started = False
        self.ended: End | None = None
        self.recorder_tally: Tally | None = None
        self.u = np.zeros((self.n, 2))
        self.have = np.zeros(self.n, dtype=bool)
        # how many of self.have are set, counted so that a command needs no numpy reduction
        self.commands_held = 0
        self.published = 0  # ticks whose observation went out
        self.last_command = np.zeros(self.n)  # realtime: monotonic time of each robot's last u
        self._next_progress = 0.0
        self.failure: str | None = None
        # Node loss (docs/reliability.md): the robots whose agent is lost, braked by the world
        # and waited for by nobody; those whose agent is back, readmitted at the next state;
        # whether the coordinator is lost, and back. Each change applies from the next state
        # the world publishes (a loss in the middle of a tick also from that tick on).
        self.lost: set[int] = set()
        self.rejoining: set[int] = set()
        self.coordinator_lost = False
        self.coordinator_back = False
        self.lost_at: dict[str, float] = {}  # member -> monotonic time of its loss notice
        self.heard = np.zeros(self.n)  # monotonic time of each robot's last command
        self.state_at = 0.0  # monotonic time of the last state published
        # Stalls (swarm.transport.stall): since when the world waits for this tick's answers
        # (its state, or the router's return), whether its agents wait for r_k in it, the
        # newest tick of an r_k heard and when (realtime), and who was lost to a stall.
        self.waiting_since = 0.0
        self.needs_rk = False
        self.omit_rk = rk_omitted(config.mode, scenario)
        self.rk_tick = -1
        self.rk_at: float | None = None
        self.stalled_members: set[str] = set()
        self._ended_at = 0.0
        self._recorder_gone_at: float | None = None
        self._recorder_lost_at = 0.0  # monotonic time of the running recorder's loss
        # the router's loss: (tick, monotonic time, the world's silence before the notice)
        self._router_loss: tuple[int, float, float] | None = None
        self.router_lost = False  # realtime: what it sent while the router was away is lost
        # (tick it left at, tick a recorder joined again at or None): the trace's holes
        self.trace_gaps: list[tuple[int, int | None]] = []
        self.recorder_absent_at_end = False  # nobody to confirm the end: it is not waited for
        self.started_at = 0.0  # monotonic time of the first tick
        self._told_recorder_wait = False
        self.mode: WorldMode = (
            RealtimeWorld(self) if config.mode == "realtime" else LockstepWorld(self)
        )

    # -- membership and the start barrier
    def ready(self) -> bool:
        return not self.slots.missing(self.config.recorder)

    def on_presence(self, presence: Presence) -> list[Out]:
        self.slots.on_presence(presence, self.started)
        member = presence.member
        if member == RECORDER:
            return self._recorder_presence(presence)
        if self.started and self.ended is None:
            if member.startswith("agent/"):
                return self._agent_presence(int(member.split("/")[1]), presence.alive)
            if member == COORDINATOR:
                return self._coordinator_presence(presence.alive)
        return []

    # -- node loss: an agent or the coordinator lost, and back (docs/reliability.md)
    def _fault(
        self, node: str, event: str, detected: float, recovered: float, tick: int | None = None
    ) -> Out:
        """A fault event of ``tick`` (default: the tick the world is at) for the trace."""
        at = self.model.tick if tick is None else tick
        t = self.model.t - (self.model.tick - at) * self.config.scenario.sim.dt
        header = Header(at, t, WORLD, self.clock())
        if event == "rejoined":
            self.say(
                f"{node} rejoined at tick {self.model.tick}, {recovered:.2f} s after it was lost"
            )
        return (self.keys.fault(WORLD), Fault(header, node, event, detected, recovered))

    def _agent_presence(self, robot: int, alive: bool) -> list[Out]:
        if alive:
            if robot in self.lost:
                self.rejoining.add(robot)  # from the next state on
            return []
        if robot in self.lost:
            self.rejoining.discard(robot)
            return []
        return self.lose_agent(robot, "lost")

    def lose_agent(self, robot: int, event: str) -> list[Out]:
        """Robot ``robot``'s agent is lost (``event``: its token went, or it ``stalled``):
        the world brakes the robot and waits for it no more, until its token returns."""
        name, now = agent_name(robot), time.monotonic()
        self.lost.add(robot)
        self.lost_at[name] = now
        silent = max(now - self.heard[robot], 0.0)
        self._say_lost(name, event, "command", silent, "; the world brakes it")
        out = [self._fault(name, event, silent, 0.0)]
        if len(self.lost) == self.n:  # nobody controls any robot: nothing left to run
            return out + self.end(
                False, f"every agent left the run ({name} left the run at tick {self.model.tick})"
            )
        return out + self.mode.on_agent_lost(robot)

    def _say_lost(self, name: str, event: str, awaited: str, silent: float, then: str = "") -> None:
        """The line for a member lost: ``stalled`` (alive, but no ``awaited`` for ``silent``
        seconds; counted so in the end accounting), or gone; ``then`` says what follows."""
        tick = self.model.tick
        if event == "stalled":
            self.stalled_members.add(name)
            self.say(
                f"{name} stalled at tick {tick}: alive but no {awaited} for {silent:.1f} s{then}"
            )
        else:
            self.say(f"{name} left the run at tick {tick}{then}")

    def _coordinator_presence(self, alive: bool) -> list[Out]:
        if alive:
            self.coordinator_back = self.coordinator_lost
            return []
        self.coordinator_back = False
        if self.coordinator_lost:
            return []
        return self.lose_coordinator("lost")

    def lose_coordinator(self, event: str) -> list[Out]:
        """The coordinator is lost (its token went, or it ``stalled``): the next state says
        so, and the agents hold r_k, then fall back (docs/reliability.md)."""
        self.coordinator_lost = True
        now = time.monotonic()
        self.lost_at[COORDINATOR] = now
        self._say_lost(COORDINATOR, event, "r_k", now - self.waiting_since)
        # The world's proxy for the detection time is the time since its last state, to which
        # the coordinator's r_k answers (realtime: since its last r_k).
        since = self.state_at if self.rk_at is None or event != "stalled" else self.rk_at
        return [self._fault(COORDINATOR, event, max(now - since, 0.0), 0.0)]

    def on_rk(self, rk: Rk) -> list[Out]:
        """The coordinator's r_k, only as a sign of its progress (swarm.transport.stall)."""
        if rk.header.tick > self.rk_tick:
            self.rk_tick = rk.header.tick
        self.rk_at = time.monotonic()
        return []

    def _readmit(self) -> list[Out]:
        """At a tick's start, before its state: the members that are back take part again."""
        out: list[Out] = []
        now = time.monotonic()
        for robot in sorted(self.rejoining):
            self.lost.discard(robot)
            name = agent_name(robot)
            out.append(self._fault(name, "rejoined", 0.0, now - self.lost_at.get(name, now)))
            self.stalled_members.discard(name)
            self.heard[robot] = now
            self.last_command[robot] = now
            self.u[robot] = 0.0  # realtime holds u: not its first life's last command
            self.mode.on_readmitted(robot)
        self.rejoining.clear()
        if self.coordinator_back:
            self.coordinator_lost = self.coordinator_back = False
            self.stalled_members.discard(COORDINATOR)
            if self.rk_at is not None:
                self.rk_at = now  # its r_k is waited for from here
            since = now - self.lost_at.get(COORDINATOR, now)
            out.append(self._fault(COORDINATOR, "rejoined", 0.0, since))
        for robot in self.lost:  # nobody's command to wait for: the brake of advance()
            self.have[robot] = True
        self.commands_held = len(self.lost)
        return out

    def braked(self, u: np.ndarray) -> np.ndarray:
        """The commands of this tick with the lost robots' replaced by the brake."""
        if self.lost:
            rows = sorted(self.lost)
            u[rows] = braking(self.model.v[rows], self.config.scenario.robots.mass)
        return u

    def _recorder_presence(self, presence: Presence) -> list[Out]:
        """The recorder only observes: the run goes on without it, and its absence is a gap
        in the trace (``trace_gaps``). A recorder that joins during the run records from
        there on, into a file of its own (docs/reliability.md, "Recorder")."""
        if not self.started:
            return []  # before the first tick the start barrier waits for it
        tick = self.model.tick
        if self.ended is not None:
            if not presence.alive:
                # Its tally and the loss of its token reach us on different subscriptions, so
                # the token may vanish first: the tally gets RECORDER_GRACE_S before it is missed.
                self._recorder_gone_at = time.monotonic()
            return []
        if not presence.alive:
            self.trace_gaps.append((tick, None))
            self._recorder_lost_at = time.monotonic()
        elif self.trace_gaps and self.trace_gaps[-1][1] is None:
            left = self.trace_gaps[-1][0]
            self.trace_gaps[-1] = (left, tick)
            # Nobody recorded the loss when it happened: both events go to the new recorder,
            # which subscribed before its token came, so its part of the trace names the gap.
            away = time.monotonic() - self._recorder_lost_at
            return [
                self._fault(RECORDER, "lost", 0.0, 0.0, tick=left),
                self._fault(RECORDER, "rejoined", 0.0, away),
            ]
        return []

    def trace_gap(self) -> str | None:
        """What the trace misses because the recorder was gone, in words; None: nothing."""
        if not self.trace_gaps:
            return None
        parts = [
            f"the recorder left at tick {left}"
            + (" and none was back by the end" if back is None else f", one joined at tick {back}")
            for left, back in self.trace_gaps
        ]
        return "; ".join(parts)

    def on_request(self, request: Request) -> dict[str, Any] | str:
        if request.key == self.keys.config():
            # "started": a node that comes up now joins a run in progress (a restart)
            return {**self.config.to_body(), "started": self.started}
        if request.key == self.keys.slots():
            body = request.body
            return self.slots.claim(body.get("robot"), self.started, body.get("claimant"))
        return super().on_request(request)

    def recorder_wait(self) -> float:
        """Wall seconds the world waits after the end for the recorder's confirmation."""
        return self.config.peer_timeout + max(self._ended_at - self.started_at, 0.0)

    def pace_summary(self) -> str | None:
        """Realtime: the speed reached, the late ticks and the largest lag, in one line."""
        mode = self.mode
        return mode.pace.summary(self.config.speed) if isinstance(mode, RealtimeWorld) else None

    def start(self, now: float) -> list[Out]:
        self.started = True
        self.started_at = now
        self.mode.start(now)
        self.last_command[:] = now
        return self.observe()

    def observe(self) -> list[Out]:
        out: list[Out] = []
        faulted = bool(self.lost or self.rejoining or self.coordinator_lost)
        if faulted:
            out = self._readmit()
        self.published += 1
        self.state_at = self.waiting_since = time.monotonic()
        truth = self.config.recorder
        if not faulted:  # the fault-free path: what it always sent
            messages = world_messages(self.keys, self.model.observe(), self.clock(), truth)
        else:
            lost = np.array(sorted(self.lost), dtype=np.int64)
            coordinator = not self.coordinator_lost
            messages = out + world_messages(
                self.keys, self.model.observe(), self.clock(), truth, lost, coordinator
            )
        state = messages[len(out)][1]
        assert isinstance(state, State)  # world_messages puts the state first
        self.needs_rk = not self.coordinator_lost and (bool(state.sensed.size) or not self.omit_rk)
        return messages

    def on_command(self, message: Command) -> list[Out]:
        if self.ended is not None:
            return []
        robot, tick = message.robot, message.header.tick
        if robot >= self.n:
            raise Rejected(f"robot {robot} is not in this run of {self.n}", Reason.SENDER)
        if self.lost and robot in self.lost:
            raise Rejected(
                f"a command from {agent_name(robot)}, lost until the next state", Reason.UNEXPECTED
            )
        if tick >= self.published:  # no state of that tick has gone out: nobody can answer it
            raise Rejected(f"command for tick {tick}, before the world published it", Reason.FUTURE)
        return self.mode.on_command(message)

    def advance(self, u: np.ndarray) -> list[Out]:
        """Eq. 1 with these commands (the lost robots' braked), then the next tick's state,
        or the end after the last tick."""
        self.model.advance(self.braked(u))
        if self.model.tick >= self.total:
            return self.end(True, COMPLETE)
        if self.mode.holds_next_state():
            return []  # paced lockstep: the mode publishes it at its time (deadline)
        return self.observe()

    def deadline(self) -> float | None:
        due, stall = self.mode.deadline(), self.stall_due()
        if stall is None:
            return due
        return stall if due is None else min(due, stall)

    def stall_due(self) -> float | None:
        """When a member that makes no progress is next judged stalled (lockstep: by the
        answers to the tick it is at; realtime judges at each tick)."""
        if not self.started or self.ended is not None or self._router_loss is not None:
            return None
        return self.mode.stall_due()

    def on_timer(self, now: float) -> list[Out]:
        stall = self.stall_due()
        if stall is None or now < stall:
            return self.mode.on_timer(now)
        out = self.mode.on_stall()  # then the mode's own timer, if it is due too
        due = self.mode.deadline()
        if due is not None and now >= due and self.ended is None:
            out += self.mode.on_timer(now)
        return out

    def release_at(self) -> float | None:
        return self.mode.release_at()

    def on_release(self, now: float) -> list[Out]:
        return self.mode.on_release(now)

    def on_thaw(self, now: float, frozen_s: float) -> None:
        """Its own freeze is nobody's stall: every answer is waited for from the thaw."""
        self.waiting_since = now
        self.rk_at = None if self.rk_at is None else now
        np.maximum(self.last_command, now, out=self.last_command)
        np.maximum(self.heard, now, out=self.heard)

    def on_router(self, link: RouterLink) -> list[Out]:
        self.router_lost = self.router_lost or self.mode.runs_without_router
        now = time.monotonic()
        if link.up:  # nobody made progress without the router: stalls are counted from here
            self.waiting_since = now
            self.rk_at = None if self.rk_at is None else now
        if not link.up:
            # detected after: the world's silence from its last command to the notice
            silent = now - float(self.heard.max()) if self.heard.any() else 0.0
            self._router_loss = (self.model.tick, now, max(silent, 0.0))
            return []
        self.mode.on_router_back(now)
        if self._router_loss is None:
            return []
        tick, _, detected = self._router_loss
        self._router_loss = None
        # Sent once every node is back (the runtime's resends went first): into the trace.
        return [
            self._fault(ROUTER, "lost", detected, 0.0, tick=tick),
            self._fault(ROUTER, "rejoined", 0.0, link.away_s),
        ]

    def stalled(self, idle: float) -> str | None:
        if self.ended is not None:
            gone = self._recorder_gone_at
            if gone is not None and time.monotonic() - gone > RECORDER_GRACE_S:
                self.finished = True  # it left without confirming: run_world reports the failure
                return None
            # An observer that fell behind (issue 29: it queues what it cannot write yet)
            # confirms once it has caught up: it gets the peer timeout plus as long as the run
            # took, while its token says it is alive.
            waited, limit = time.monotonic() - self._ended_at, self.recorder_wait()
            if waited > limit:
                return f"the recorder did not confirm the end within {limit:.0f} s"
            if waited > self.config.peer_timeout and not self._told_recorder_wait:
                self._told_recorder_wait = True
                self.say(
                    f"the recorder has not confirmed the end after {waited:.0f} s; it is "
                    f"alive, so waiting up to {limit:.0f} s for it to catch up"
                )
            return None
        if not self.started:
            return None
        return self.mode.stalled(idle)

    # -- the end of the run
    def end(self, ok: bool, reason: str) -> list[Out]:
        if self.ended is not None:
            return []
        header = Header(max(self.published - 1, 0), self.model.t, WORLD, self.clock())
        if not ok:
            self.failure = reason
        # The tally goes first (after the channel model's last decisions): the recorder
        # knows how many world messages to expect.
        reports = self.mode.closing()
        tally = tally_after(header, self.counts, reports)
        self.ended = End(header, self.published, reason, ok)
        self._ended_at = time.monotonic()
        self.recorder_absent_at_end = self.config.recorder and RECORDER not in self.slots.alive
        if not self.config.recorder:
            self.finished = True
        elif self.recorder_absent_at_end:
            # Nobody will confirm; the world still stays RECORDER_GRACE_S (stalled()), as it
            # would for a tally: leaving at once, its token could reach an agent before the end.
            self._recorder_gone_at = time.monotonic()
        return [*reports, (self.keys.tally(WORLD), tally), (self.keys.end(), self.ended)]

    def on_tally(self, tally: Tally) -> list[Out]:
        if self.ended is None:
            raise Rejected("the recorder's tally before the end of the run", Reason.UNEXPECTED)
        if tally.header.sender == RECORDER:
            self.recorder_tally = tally
            self.finished = self.ended is not None
        return []

    def on_stop(self) -> list[Out]:
        return self.end(False, INTERRUPTED)

    def progress(self, now: float) -> None:
        if now >= self._next_progress:
            self._next_progress = now + PROGRESS_PERIOD_S
            self.say(progress_line(self.model.tick, self.model.t))


class WorldMode(Protocol):
    """What the world does with the commands in one mode of running."""

    runs_without_router: bool  # whether it goes on (and its messages are lost) without one

    def start(self, now: float) -> None: ...
    def on_command(self, message: Command) -> list[Out]: ...
    def on_agent_lost(self, robot: int) -> list[Out]: ...
    def on_readmitted(self, robot: int) -> None: ...
    def stall_due(self) -> float | None: ...
    def on_stall(self) -> list[Out]: ...
    def on_router_back(self, now: float) -> None: ...
    def holds_next_state(self) -> bool: ...
    def deadline(self) -> float | None: ...
    def on_timer(self, now: float) -> list[Out]: ...
    def release_at(self) -> float | None: ...
    def on_release(self, now: float) -> list[Out]: ...
    def stalled(self, idle: float) -> str | None: ...
    def closing(self) -> list[Out]: ...


class LockstepWorld:
    """Lockstep: advance k -> k+1 only with every robot's command of tick k (the brake for
    a lost robot's); with a channel model, on each command as its ``command`` link holds it
    at tick k (u = 0 until the first arrives)."""

    runs_without_router = False  # it waits for the router like for any input

    def __init__(self, world: World) -> None:
        self.w = world
        config = world.config
        network = network_model(config.scenario)
        self.links: Receiver[np.ndarray] = (
            LockstepReceiver(network, lambda _link: np.zeros(2)) if network.active else Direct()
        )
        # paced (--speed with lockstep: a live view at the wall clock's pace): tick k's
        # state, once complete, waits for its time on the world's own clock
        self.paced = config.paced
        self._t0 = 0.0
        self._step_period = config.scenario.sim.dt / config.speed
        self._held = False

    def start(self, now: float) -> None:
        self._t0 = now

    def _due(self) -> float:
        return self._t0 + self.w.published * self._step_period

    def holds_next_state(self) -> bool:
        self._held = self.paced and self.w.monotonic() < self._due()
        return self._held

    def on_command(self, message: Command) -> list[Out]:
        w, robot, tick = self.w, message.robot, message.header.tick
        if tick != w.model.tick:
            raise Rejected(f"command for tick {tick} during tick {w.model.tick}", Reason.STALE)
        if w.have[robot]:
            raise Rejected(
                f"a second command from {agent_name(robot)} for tick {tick}", Reason.DUPLICATE
            )
        link = LinkName("command", robot)
        [held] = self.links.arrive(Arrival(link, tick, message.u, tick))
        w.u[robot] = held.message
        w.have[robot] = True
        w.commands_held += 1
        w.heard[robot] = time.monotonic()
        return self._advance_if_complete()

    def _advance_if_complete(self) -> list[Out]:
        w = self.w
        if w.commands_held < w.n:
            return []
        u = w.u.copy()
        w.have[:] = False
        w.commands_held = 0
        return w.advance(u)

    def on_agent_lost(self, robot: int) -> list[Out]:
        w = self.w
        if not w.have[robot]:  # the command it will not send: the brake stands in for it
            w.have[robot] = True
            w.commands_held += 1
        return self._advance_if_complete()

    def on_readmitted(self, robot: int) -> None:
        pass

    def _waits_for_rk(self) -> bool:
        w = self.w
        return w.needs_rk and w.rk_tick < w.model.tick

    def stall_due(self) -> float | None:
        w = self.w
        if self._held or w.commands_held >= w.n:
            return None  # paced, its state is not out yet; or nothing is awaited
        limit = RK_STALL_S if self._waits_for_rk() else COMMAND_STALL_S
        return w.waiting_since + limit

    def on_stall(self) -> list[Out]:
        """No r_k for this tick: the coordinator stalled (the agents hold meanwhile, on
        their own clocks); else no command from some agents: each of them stalled."""
        w = self.w
        if self._waits_for_rk():
            w.needs_rk = False
            return w.lose_coordinator("stalled")
        out: list[Out] = []
        for robot in np.flatnonzero(~w.have).tolist():
            if w.ended is None and robot not in w.lost:
                out += w.lose_agent(robot, "stalled")
        return out

    def on_router_back(self, now: float) -> None:
        pass

    def deadline(self) -> float | None:
        # lockstep runs on the commands alone; paced, a held state goes out at its time
        return self._due() if self._held else None

    def on_timer(self, now: float) -> list[Out]:
        if not self._held:
            return []
        self._held = False
        return self.w.observe() if self.w.ended is None else []

    def release_at(self) -> float | None:
        return None

    def on_release(self, now: float) -> list[Out]:
        return []

    def stalled(self, idle: float) -> str | None:
        w, timeout = self.w, self.w.config.peer_timeout
        if idle <= timeout:
            return None
        missing = ", ".join(agent_name(int(i)) for i in np.flatnonzero(~w.have))
        return (
            f"tick {w.model.tick}: no command from {missing} within {timeout:g} s "
            "(an agent or the coordinator is not responding)"
        )

    def closing(self) -> list[Out]:
        return []


class RealtimeWorld:
    """Realtime: integrate on the wall clock, each tick with the newest command each robot's
    link has delivered (a robot whose commands stopped brakes)."""

    runs_without_router = True  # what it sends while the router is away is lost

    def __init__(self, world: World) -> None:
        self.w = world
        config = world.config
        self.links = RealtimeLinks.of(
            network_model(config.scenario),
            config.speed,
            world.keys,
            WORLD,
            channels_of(WIRING),
            clock=world.clock,
        )
        self.command_tick = np.zeros(world.n, dtype=np.int64)  # the tick of each held u
        self._t0 = 0.0
        self._step_period = config.scenario.sim.dt / config.speed
        self.pace = Pace(self._step_period)
        agent_period = 1.0 / (config.agent_rate * config.speed)  # wall s between commands
        self.command_timeout = max(COMMAND_TIMEOUT_S, COMMAND_PERIODS * agent_period)

    def start(self, now: float) -> None:
        self._t0 = self.pace.started = now

    def holds_next_state(self) -> bool:
        return False  # the wall clock, not the commands, says when the next tick comes

    def on_command(self, message: Command) -> list[Out]:
        return self._deliver(self.links.arrive(message, f"command:{message.robot}"))

    def _deliver(self, deliveries: list[Delivery[Any]]) -> list[Out]:
        w = self.w
        for delivery in deliveries:
            message: Command = delivery.message
            robot, tick = message.robot, message.header.tick
            if w.ended is not None or robot in w.lost:
                continue  # held past the end, or past its robot's loss: braked meanwhile
            if tick < self.command_tick[robot]:
                continue  # a jittered older command released after a newer one
            self.command_tick[robot] = tick
            w.u[robot] = message.u
            w.last_command[robot] = w.heard[robot] = time.monotonic()
        return self.links.reports()

    def on_agent_lost(self, robot: int) -> list[Out]:
        return []  # braked from the next step on; nothing waits for its command

    def on_readmitted(self, robot: int) -> None:
        # what it sent before the world readmitted it was computed from what it held then
        self.command_tick[robot] = self.w.model.tick

    def stall_due(self) -> float | None:
        return None  # judged at each tick (on_timer), from each robot's last command

    def on_stall(self) -> list[Out]:
        return []

    def _stalls(self, now: float, stale: np.ndarray) -> list[Out]:
        """The agents whose commands stopped COMMAND_STALL_S ago, and a coordinator whose
        r_k did RK_STALL_S ago, while their tokens say they are alive: stalled."""
        w, out = self.w, list[Out]()
        if w._router_loss is not None:
            return out  # nobody is heard while the router is away
        if w.rk_at is not None and not w.coordinator_lost and now - w.rk_at > RK_STALL_S:
            out += w.lose_coordinator("stalled")
        if stale.any():
            for robot in np.flatnonzero(w.last_command < now - COMMAND_STALL_S).tolist():
                if w.ended is None and robot not in w.lost:
                    out += w.lose_agent(robot, "stalled")
        return out

    def on_router_back(self, now: float) -> None:
        # the silence of the agents is counted from here (they brake until then)
        w = self.w
        w.last_command[:] = np.maximum(w.last_command, now - self.command_timeout)

    def deadline(self) -> float | None:
        w = self.w
        if not w.started or w.ended is not None:
            return None
        return self._t0 + w.published * self._step_period

    def on_timer(self, now: float) -> list[Out]:
        w = self.w
        self._keep_pace(now)
        stale = w.last_command < now - self.command_timeout
        out = self._stalls(now, stale)
        if stale.any():
            w.u[stale] = braking(w.model.v[stale], w.config.scenario.robots.mass)
        if w.ended is not None:
            return out  # every agent stalled: the run has ended
        return out + w.advance(w.u.copy())

    def _keep_pace(self, now: float) -> None:
        """Count this tick's lag; once, early on, say in one line that the machine cannot
        keep the requested speed. The run goes on late: nothing waits for the clock."""
        pace, speed = self.pace, self.w.config.speed
        pace.tick(now, cast(float, self.deadline()))
        if pace.judged or now - pace.started < PACE_JUDGED_AFTER_S:
            return
        pace.judged = True
        reached = pace.achieved_speed(speed)
        if reached < PACE_WARN_BELOW * speed:
            self.w.say(
                f"warning: this machine keeps about speed {reached:.3g}, not the {speed:g} "
                f"requested ({pace.ticks} ticks in the first {now - pace.started:.1f} s): the "
                "run goes on late, and its summary says how late"
            )

    def release_at(self) -> float | None:
        return self.links.release_at()

    def on_release(self, now: float) -> list[Out]:
        return self._deliver(self.links.release())

    def stalled(self, idle: float) -> str | None:
        w, timeout = self.w, self.w.config.peer_timeout
        silent = w.last_command < time.monotonic() - timeout
        if w.lost:
            silent[sorted(w.lost)] = False  # braked by the world: nothing to wait for
        if w.published * self._step_period > timeout and silent.any():
            names = ", ".join(agent_name(int(i)) for i in np.flatnonzero(silent))
            return f"no command from {names} for {timeout:g} s"
        return None

    def closing(self) -> list[Out]:
        return self.links.close()


class StartBarrier(Logic):
    """The world before its first tick, run by :func:`drive`: it serves the config and slot
    queries until every member is alive, or fails naming who is not."""

    def __init__(self, world: World, timeout: float) -> None:
        super().__init__()
        self.world, self.timeout = world, timeout
        self.until = time.monotonic() + timeout
        self.finished = world.ready()

    def handlers(self) -> dict[str, Handler]:
        return {kind: self.too_early for kind in KINDS}

    @staticmethod
    def too_early(event: Inbound) -> list[Out]:
        raise Rejected("received before the start barrier", Reason.UNEXPECTED)

    def on_presence(self, presence: Presence) -> list[Out]:
        self.world.on_presence(presence)
        self.finished = self.world.ready()
        return []

    def on_request(self, request: Request) -> dict[str, Any] | str:
        return self.world.on_request(request)

    def deadline(self) -> float | None:
        return self.until

    def on_timer(self, now: float) -> list[Out]:
        missing = ", ".join(self.world.slots.missing(self.world.config.recorder))
        raise NodeFailure(f"start barrier timed out after {self.timeout:g} s; missing: {missing}")


def _dropped(_event: Inbound) -> list[Out]:
    return []


class RecorderConfirmation(Logic):
    """After an interrupted run: the recorder's tally, for a few seconds at most."""

    def __init__(self, world: World) -> None:
        super().__init__()
        self.world = world
        self.until = time.monotonic() + min(world.config.peer_timeout, 5.0)
        self.finished = (
            not world.config.recorder
            or world.recorder_tally is not None
            or world.recorder_absent_at_end
        )

    def handlers(self) -> dict[str, Handler]:
        # Of the world's inputs only the tally counts now; the commands and repulsions still
        # in flight when the run was stopped are expected, and dropped without a word.
        out: dict[str, Handler] = {kind: _dropped for kind in handlers_of(self.world, WIRING)}
        out["tally"] = self._tally
        return out

    def _tally(self, event: Inbound) -> list[Out]:
        assert isinstance(event.message, Tally)  # the wiring routes only tallies here
        return self.on_tally(event.message)

    def on_tally(self, tally: Tally) -> list[Out]:
        self.world.on_tally(tally)
        self.finished = self.world.recorder_tally is not None
        return []

    def deadline(self) -> float | None:
        return self.until

    def on_timer(self, now: float) -> list[Out]:
        self.finished = True
        return []
