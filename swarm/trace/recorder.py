"""``swarm record``: subscribes to a run's keys and writes its MCAP trace.

Payloads are written as received (after validation), with the sender's ``stamp_ns`` as
publish time. The log time is the receive time in realtime, so a realtime trace shows each
message's latency, and the sim time of the message's tick (its header ``t``) in lockstep, so
a lockstep trace has the timeline of ``swarm simulate`` (docs/trace-format.md).
The foxglove scene is drawn every ``trace.scene_period`` from the state, obstacles and
r_k it has received, as ``swarm simulate`` draws it.

End-of-run handshake (docs/protocol.md): the world publishes its tally and ``world/end``; each
agent and the coordinator answer ``end`` with their tally. The recorder finishes once every
member that is still alive has sent its tally and every tallied channel holds exactly as many
messages as were sent; it then publishes its own tally, which the world waits for.
"""

from __future__ import annotations

import queue
import time
from collections import Counter
from collections.abc import Callable

import numpy as np

from swarm.channel.model import rk_omitted
from swarm.config.run import RunConfig
from swarm.equations.adaptation import Adaptation, unsensed
from swarm.equations.dynamics import braking
from swarm.trace.plottable import (
    LOG_TOPIC,
    ROBOTS_TOPIC,
    SUMMARY_TOPIC,
    Constants,
    TickView,
    frame_transforms,
    log_entry,
    log_level,
    parse_log_line,
    robot_poses,
    tick_summary,
)
from swarm.trace.scene import scene_update
from swarm.trace.writer import PART_METADATA_NAME, TraceWriter, sim_ns
from swarm.transport.events import Inbound, Presence, RouterLink
from swarm.transport.loop import Logic, NodeFailure, Rejected
from swarm.transport.queues import get_within
from swarm.transport.wiring import Input, Key, Output, Wiring
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, RECORDER, WORLD, agent_name
from swarm.wire.messages import (
    DATA_KINDS,
    Command,
    End,
    Fault,
    Header,
    Obstacles,
    Out,
    Reason,
    Rk,
    Sensing,
    State,
    Tally,
    end_problem,
)

WIRING = Wiring(
    member=RECORDER,
    inputs=(
        Input(Key("all"), None, "on_data", whole=True),
        # delivered by the subscription above; dispatched to their own handlers
        Input(Key("end"), End, "on_end", subscribe=False),
        Input(Key("all"), Tally, "on_tally", subscribe=False),
    ),
    outputs=(Output(Key("tally", "member"), Tally),),
)


MAX_PENDING_TICKS = 256  # lockstep ticks awaiting a message before their summary


class TickParts:
    """The messages of one lockstep tick that its summary needs, gathered in any order."""

    def __init__(self, n: int, mass: float) -> None:
        self.n, self.mass = n, mass
        self.state: State | None = None
        self.obstacles: Obstacles | None = None
        self.rk: Rk | None = None
        self.sensing: dict[int, int] = {}
        self.u: dict[int, np.ndarray] = {}

    def add(self, message: object) -> None:
        """Keep what the summary needs of one of the tick's messages; ignore the rest."""
        if isinstance(message, State):
            self.state = message
        elif isinstance(message, Obstacles):
            self.obstacles = message
        elif isinstance(message, Rk):
            self.rk = message
        elif isinstance(message, Sensing):
            self.sensing[message.robot] = message.ids.shape[0]
        elif isinstance(message, Command):
            self.u[message.robot] = message.u

    def view(self, omit_rk: bool, nothing: Adaptation) -> TickView | None:
        """The tick's :class:`TickView`, or None while a message is still missing."""
        state, obstacles, rk = self.state, self.obstacles, self.rk
        if state is None or obstacles is None:
            return None
        if state.lost.size:  # no command comes from a lost robot: the world braked it
            lost = state.lost.tolist()
            for i, u in zip(lost, braking(state.v[lost], self.mass), strict=True):
                self.u[i] = u
        if len(self.u) < self.n:
            return None
        sensed = state.sensed.tolist()
        if any(i not in self.sensing for i in sensed):
            return None
        if rk is not None:
            r_k, r_alpha, k_d = rk.r_k, rk.r_alpha, rk.k_d
        elif omit_rk and not sensed:
            r_k, r_alpha, k_d = nothing.r_k, nothing.r_alpha, nothing.k_d  # no rk is sent
        else:
            return None
        counts = np.zeros(self.n, dtype=np.int64)
        for i in sensed:
            counts[i] = self.sensing[i]
        u = np.stack([self.u[i] for i in range(self.n)])
        h = state.header
        return TickView(h.tick, h.t, state.p, state.v, u, counts, obstacles.p, state.target_p,
                        r_k, r_alpha, k_d)  # fmt: skip


JOIN_SETTLE_S = 1.0  # wall s a joining recorder takes messages of a key in any order
EVERY_TICK_KINDS = ("state", "obstacles", "command")  # sent once every tick, lockstep
MAX_TICKED_KEYS = 65536  # keys of a run: 6N + 8 at most, and the runtime's own cap on routes
TALLY_GRACE_S = 2.0  # wall seconds a departed member's tally may still take to arrive


class Recorder(Logic):
    wiring = WIRING

    def __init__(
        self,
        keys: Keys,
        config: RunConfig,
        writer: TraceWriter,
        clock: Callable[[], int] = time.time_ns,
        logs: queue.SimpleQueue[str | None] | None = None,
        part: int | None = None,
    ) -> None:
        """``logs``: the nodes' log lines (``"<wall ns> <node> <text>"``, forwarded by the
        launcher; None at their end), written to the ``/log`` channel as they come.
        ``part``: the part number this file is if it joins the run under way (2 if None)."""
        super().__init__()
        self.part = part
        self.first_seen = False  # a data message has been recorded
        # (part, tick of the first message) once it turned out to join a run under way
        self.continuation: tuple[int, int] | None = None
        self.first_tick: dict[str, int] = {}  # a continuation: the first tick recorded per key
        self.settled_at = 0.0  # a continuation: when its keys' order is checked again
        self.logs = logs
        self.logs_ended = logs is None
        self.last_t = 0.0  # the latest sim time seen: where a log line goes on the sim timeline
        self.keys, self.config, self.writer, self.clock = keys, config, writer, clock
        scenario = config.scenario
        self.members = [WORLD, COORDINATOR, *(agent_name(i) for i in range(scenario.n_robots))]
        self.alive: set[str] = set()
        # member -> monotonic time its token went away: its tally, sent before it exits, comes
        # on another subscription and may arrive after that, so it is awaited TALLY_GRACE_S
        self.gone_at: dict[str, float] = {}
        self.waited: set[str] = set()  # members whose grace is over
        # Realtime goes on while the router is away: what was sent then is lost, not late
        # (lockstep resends it: no shortfall is forgiven there).
        self.router_lost = False
        self.last_tick: dict[str, int] = {}  # lockstep: the last tick recorded per key
        self.tallies: dict[str, Tally] = {}
        self.end: End | None = None
        self.end_seen_at = 0.0
        self.state: State | None = None
        self.obstacles: Obstacles | None = None
        self.rk: Rk | None = None
        self.lockstep = config.mode == "lockstep"
        self.omit_rk = rk_omitted(config.mode, scenario)
        self.unsensed = unsensed(scenario.controller)
        self.unsensed_r_alpha = self.unsensed.r_alpha
        self.scene_tick = -1  # lockstep: the last tick drawn
        self.scene_every = max(1, round(scenario.trace.scene_period / scenario.sim.dt))
        self.next_scene_t = 0.0
        self.scenes = 0
        self.problem: str | None = None
        self.constants = Constants.of(scenario)
        self.parts: dict[int, TickParts] = {}  # lockstep: the ticks whose summary is pending
        # members lost during the run (a Fault "lost"): their keys skip ticks, and a
        # restarted one's tally counts only what its new process sent (docs/reliability.md)
        self.faulted: set[str] = set()
        # of those, the ones lost to a stall: the same process takes up again, and what it
        # sent while it was cut off (its session dropped, its ticks gone) is lost, not missing
        self.stalled_members: set[str] = set()
        self.last_u = np.zeros((scenario.n_robots, 2))  # realtime: each robot's latest u
        self.last_sensed = np.zeros(scenario.n_robots, dtype=np.int64)
        self.summaries = 0

    # -- data
    def _check_tick(self, key: str, kind: str, tick: int) -> None:
        """Lockstep: one publisher's ticks on one key only increase, and by exactly one on the
        keys sent every tick (state, obstacles, each command). Across publishers nothing is
        ordered (a congested link delays the state behind an agent's command), so each key
        is judged on its own. A message that fits is recorded; a forged one that fits too
        (the right sender and the next tick) is impersonation, for an ACL to stop."""
        last = self.last_tick.get(key)
        if self.continuation is not None and time.monotonic() < self.settled_at:
            self._joining_tick(key, tick, last)
            return
        if last is None:
            if self.continuation is not None:  # it joined under way: any tick starts a key
                if len(self.first_tick) < MAX_TICKED_KEYS:
                    self.first_tick[key] = tick
                last = tick - 1
            else:
                last = -1
        every_tick = kind in EVERY_TICK_KINDS
        if every_tick and self.faulted and self.keys.owner_of(key) in self.faulted:
            every_tick = False  # a lost robot's commands stop, and resume at its rejoin
        if tick <= last:
            raise Rejected(f"tick {tick} after tick {last}", Reason.STALE)
        if every_tick and tick != last + 1:
            raise Rejected(f"tick {tick} after tick {last}", Reason.FUTURE)
        if len(self.last_tick) < MAX_TICKED_KEYS or key in self.last_tick:
            self.last_tick[key] = tick

    def _joining_tick(self, key: str, tick: int, last: int | None) -> None:
        """A recorder that joins under way gets, for a moment, the messages that waited
        while it started after newer ones that came straight in: for JOIN_SETTLE_S each key
        keeps the ticks it gets in any order (the reader aligns by tick), from the lowest."""
        if len(self.last_tick) >= MAX_TICKED_KEYS and key not in self.last_tick:
            return
        self.last_tick[key] = tick if last is None else max(last, tick)
        self.first_tick[key] = min(self.first_tick.get(key, tick), tick)

    def _first_data(self, tick: int) -> None:
        """The first data message tells whether this recorder saw the run start: a tick past
        0 means it joined a run under way (restarted, or started by hand), and its file is a
        later part of the run's trace, marked so in a ``swarm.part`` metadata record."""
        self.first_seen = True
        if tick == 0:
            return
        part = 2 if self.part is None else self.part
        self.continuation = (part, tick)
        self.settled_at = time.monotonic() + JOIN_SETTLE_S
        self.writer.add_metadata(
            PART_METADATA_NAME,
            {"run_id": self.keys.run, "part": str(part), "first_tick": str(tick),
             "continuation": "true"},
        )  # fmt: skip

    def on_data(self, event: Inbound) -> list[Out]:
        message = event.message
        header = message.header
        self.last_t = max(self.last_t, header.t)
        log_ns = sim_ns(header.t) if self.lockstep else event.recv_ns
        self.drain_logs()
        if not self.first_seen and message.kind in DATA_KINDS:
            self._first_data(header.tick)
        if self.lockstep and message.kind in DATA_KINDS:
            self._check_tick(event.key, message.kind, header.tick)
        self.writer.write_raw(event.key, event.payload, header.stamp_ns, log_ns)
        self.writer.flush_if_due()
        if isinstance(message, Fault) and message.event in ("lost", "stalled"):
            self.faulted.add(message.node)
            if message.event == "stalled":
                self.stalled_members.add(message.node)
        if isinstance(message, State):
            self.state = message
            if not self.lockstep and message.header.t >= self.next_scene_t:
                rk = self.rk
                self._scene(message, self.unsensed_r_alpha if rk is None else rk.r_alpha)
        elif isinstance(message, Obstacles):
            self.obstacles = message
        elif isinstance(message, Rk):
            self.rk = message
        if self.lockstep and isinstance(message, State | Obstacles | Rk):
            self._lockstep_scene()
        if self.lockstep:
            self._lockstep_summary(message)
        else:
            self._realtime_summary(message, event.recv_ns)
        return self._check()

    def _lockstep_summary(self, message: object) -> None:
        """A tick's summary once its state, obstacles, r_k, sensing and N commands are in."""
        if not isinstance(message, State | Obstacles | Rk | Sensing | Command):
            return
        tick = message.header.tick
        parts = self.parts.get(tick)
        if parts is None:
            scenario = self.config.scenario
            parts = self.parts[tick] = TickParts(scenario.n_robots, scenario.robots.mass)
            if len(self.parts) > MAX_PENDING_TICKS:  # a tick that lost a message: give it up
                del self.parts[min(self.parts)]
        parts.add(message)
        view = parts.view(self.omit_rk, self.unsensed)
        if view is not None:
            del self.parts[tick]
            assert parts.state is not None
            self._write_summary(view, parts.state.header.stamp_ns, sim_ns(view.t))

    def _realtime_summary(self, message: object, recv_ns: int) -> None:
        """On each state, with the latest r_k, commands and sensing counts received."""
        if isinstance(message, Command) and 0 <= message.robot < self.last_u.shape[0]:
            self.last_u[message.robot] = message.u
        elif isinstance(message, Sensing) and 0 <= message.robot < self.last_sensed.shape[0]:
            self.last_sensed[message.robot] = message.ids.shape[0]
        elif isinstance(message, State) and self.obstacles is not None:
            rk = self.rk
            r_k, r_alpha, k_d = (
                (self.unsensed.r_k, self.unsensed.r_alpha, self.unsensed.k_d)
                if rk is None
                else (rk.r_k, rk.r_alpha, rk.k_d)
            )
            sensed = np.zeros_like(self.last_sensed)
            listed = message.sensed[message.sensed < sensed.shape[0]]
            sensed[listed] = self.last_sensed[listed]
            h = message.header
            view = TickView(h.tick, h.t, message.p, message.v, self.last_u.copy(), sensed,
                            self.obstacles.p, message.target_p, r_k, r_alpha, k_d)  # fmt: skip
            self._write_summary(view, h.stamp_ns, recv_ns)

    def _write_summary(self, view: TickView, publish_ns: int, log_ns: int) -> None:
        summary = tick_summary(view, self.constants)
        self.writer.write_json(SUMMARY_TOPIC, summary, publish_ns, log_ns)
        self.writer.write_json(
            ROBOTS_TOPIC, robot_poses(view.t, view.p, view.v), publish_ns, log_ns
        )
        self.summaries += 1

    def _lockstep_scene(self) -> None:
        """The scene of tick k needs its state, obstacles and r_k, in whatever order."""
        state, rk = self.state, self.rk
        if state is None:
            return
        tick = state.header.tick
        if tick % self.scene_every or tick == self.scene_tick:
            return
        if rk is not None and rk.header.tick == tick:
            r_alpha = rk.r_alpha
        elif self.omit_rk and not state.sensed.size:
            r_alpha = self.unsensed_r_alpha  # no rk is sent for this tick
        else:
            return  # r_k of this tick is on its way
        if self._scene(state, r_alpha):
            self.scene_tick = tick

    def _scene(self, state: State, r_alpha: float) -> bool:
        obstacles, ctrl = self.obstacles, self.config.scenario.controller
        if obstacles is None or (self.lockstep and obstacles.header.tick != state.header.tick):
            return False
        scene = scene_update(
            state.header.t, state.p, r_alpha, obstacles.p, ctrl.r_beta, state.target_p, ctrl.r_tau
        )
        log_ns = sim_ns(state.header.t) if self.lockstep else None
        frames = frame_transforms(state.header.t, state.p, state.v)
        self.writer.write_scene(scene, state.header.stamp_ns, log_ns, frames)
        self.scenes += 1
        self.next_scene_t = state.header.t + self.config.scenario.trace.scene_period - 1e-9
        return True

    # -- the nodes' log lines
    def note(self, name: str, text: str, wall_ns: int | None = None) -> None:
        """One log line into the ``/log`` channel: at the latest sim time seen (lockstep) or
        its wall time (realtime); ``publish_time`` is its wall time."""
        wall = self.clock() if wall_ns is None else wall_ns
        log_ns = sim_ns(self.last_t) if self.lockstep else wall
        entry = log_entry(log_ns, log_level(text), name, text)
        self.writer.write_json(LOG_TOPIC, entry, wall, log_ns)

    def drain_logs(self, wait_s: float = 0.0) -> None:
        """Write the log lines received so far; with ``wait_s``, wait that long for their end."""
        if self.logs is None or self.logs_ended:
            return
        deadline = time.monotonic() + wait_s
        while True:
            try:
                raw = get_within(self.logs, deadline - time.monotonic())
            except queue.Empty:
                return
            if raw is None:
                self.logs_ended = True
                return
            line = parse_log_line(raw)
            if line is not None:
                self.note(line[1], line[2], line[0])

    # -- the end-of-run handshake
    def on_end(self, end: End) -> list[Out]:
        if self.end is not None:
            raise Rejected("a second end of the run", Reason.DUPLICATE)
        handled = -1 if self.state is None else self.state.header.tick
        problem = end_problem(end, self.config.scenario.n_ticks, handled)
        if problem is not None:
            raise Rejected(problem, Reason.INCONSISTENT)
        self.end = end
        self.end_seen_at = time.monotonic()
        return self._check()

    def on_tally(self, tally: Tally) -> list[Out]:
        sender = tally.header.sender
        if sender != RECORDER:
            if sender in self.tallies:
                raise Rejected(f"a second tally of {sender}", Reason.DUPLICATE)
            self.tallies[sender] = tally
            if tally.rejected:  # what that node rejected goes into the trace (swarm analyze)
                self.writer.write(self.keys.tally(sender), tally)
        return self._check()

    def on_presence(self, presence: Presence) -> list[Out]:
        if presence.alive:
            self.alive.add(presence.member)
        else:
            self.alive.discard(presence.member)
            self.gone_at[presence.member] = time.monotonic()
            if presence.member == WORLD and self.end is None and self.writer.counts:
                raise NodeFailure("the world left the run without ending it")
        return self._check()

    def on_router(self, link: RouterLink) -> list[Out]:
        self.router_lost = self.router_lost or self.config.mode == "realtime"
        return self._check()

    def lost_with_router(self) -> int:
        """Realtime: how many data messages were sent but never arrived (a router loss)."""
        if not self.router_lost:
            return 0
        return sum(max(sent - self.writer.counts.get(key, 0), 0)
                   for tally in self.tallies.values() for key, sent in tally.counts.items()
                   if self.keys.kind_of(key) in DATA_KINDS)  # fmt: skip

    def shortfall(self) -> list[str]:
        """What the recorder still lacks: tallies of live members, then messages."""
        if self.end is None:
            return ["world/end"]
        now = time.monotonic()
        out = [
            f"tally of {m}"
            for m in self.members
            if m not in self.tallies
            and (m in self.alive or now - self.gone_at.get(m, -TALLY_GRACE_S) < TALLY_GRACE_S)
        ]
        for tally in self.tallies.values():
            for key, sent in sorted(tally.counts.items()):
                if self.keys.kind_of(key) in DATA_KINDS:
                    got = self.writer.counts.get(key, 0)
                    expected = self._expected(key, sent)
                    owner = self.keys.owner_of(key)
                    restarted = owner in self.faulted
                    lost_with_router = self.router_lost and got < sent
                    cut_off = owner in self.stalled_members and got < sent
                    excused = lost_with_router or cut_off or (restarted and got > sent)
                    if expected is not None and got != expected and not excused:
                        out.append(f"{key}: sent {sent}, recorded {got}")
        return out

    def _expected(self, key: str, sent: int) -> int | None:
        """How many of ``sent`` messages on ``key`` this recorder should hold: all of them,
        or, joined under way, the sent-every-tick ones from the key's first tick it recorded
        (lockstep); the others cannot be told (None)."""
        if self.continuation is None:
            return sent
        first = self.first_tick.get(key)
        if self.lockstep and first is not None and self.keys.kind_of(key) in EVERY_TICK_KINDS:
            return sent - first
        return None

    def _check(self) -> list[Out]:
        if self.finished or self.end is None or self.shortfall():
            return []
        return self._finish()

    def _finish(self) -> list[Out]:
        self.finished = True
        end = self.end
        tick, t = (end.header.tick, end.header.t) if end else (0, 0.0)
        header = Header(tick, t, RECORDER, self.clock())
        data = {k: n for k, n in self.writer.counts.items() if self.keys.kind_of(k) in DATA_KINDS}
        return [(self.keys.tally(RECORDER), Tally(header, data))]

    def deadline(self) -> float | None:
        """After the end: when the wait for the tally of a member that just left is over."""
        if self.end is None or self.finished:
            return None
        due = [t + TALLY_GRACE_S for m, t in self.gone_at.items()
               if m not in self.tallies and m not in self.waited]  # fmt: skip
        return min(due) if due else None

    def on_timer(self, now: float) -> list[Out]:
        self.waited |= {m for m, t in self.gone_at.items() if now >= t + TALLY_GRACE_S}
        return self._check()

    def stalled(self, idle: float) -> str | None:
        # After the end, the tallies are awaited while messages still come: a recorder that
        # fell behind (issue 29: it queues what it has not written yet) is still catching up.
        since_end = time.monotonic() - self.end_seen_at
        if self.end is not None and min(since_end, idle) > self.config.peer_timeout:
            return "after the end of the run still missing: " + "; ".join(self.shortfall()[:8])
        return None


def summary(counts: dict[str, int], keys: Keys) -> str:
    by_kind: Counter[str] = Counter()
    channels: Counter[str] = Counter()
    for key, n in counts.items():
        kind = keys.kind_of(key) or "unknown"
        by_kind[kind] += n
        channels[kind] += 1
    parts = ", ".join(
        f"{kind} {by_kind[kind]}" + (f" ({channels[kind]} channels)" if channels[kind] > 1 else "")
        for kind in sorted(by_kind)
    )
    return f"recorded {sum(counts.values())} messages on {len(counts)} channels: {parts}"
