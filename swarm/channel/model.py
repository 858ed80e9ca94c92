"""The channel model: per-link delay, jitter, loss and blackouts, drawn from the seed, applied at
the receiver.

Five channel classes carry the closed loop (docs/latency.md, "The channel model"):

- ``state``: world -> agent i, the broadcast state and robot i's sensing (one decision for both,
  so an agent's state and sensing always come from the same tick); with the neighbour channel
  modelled, only what the world tells robot i: its own state, the target, its sensing;
- ``repulsion``: agent i -> coordinator;
- ``rk``: coordinator -> agent i;
- ``command``: agent i -> world;
- ``neighbour``: robot j -> robot i, p_j and v_j, one link per ordered pair (i, j), which also
  ends at ``comm_range`` and may lose by distance (swarm/channel/neighbours.py holds them).

A link is one (channel, robot) pair, or for the neighbour channel one (receiver, sender) pair
with the id :func:`neighbour_link_id`. For every message sent on a link at tick ``s`` the model
decides, as a pure function of (seed, channel, link, s), whether it is lost and after how many
ticks it arrives. The receiver holds the newest message (by send tick) that has arrived; until
the first one arrives it holds the initial value. Nothing here keeps shared generator state,
so the single-process reference (all robots in one array) and a robot's own process (its row)
draw exactly the same bits.

Nothing in this module imports Zenoh, the scenario or the world: it is tick bookkeeping.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from swarm.config.channel import (
    CHANNEL_IDS,
    CHANNELS,
    NEIGHBOUR,
    PERFECT,
    ROUNDING_SLACK,
    Bernoulli,
    Blackout,
    Distribution,
    GilbertElliott,
    LinearRangeLoss,
    LinkSpec,
    RangeLoss,
    SpecError,
    parse_link_key,
    parse_range_loss,
    parse_spec,
)
from swarm.config.scenario import Scenario

NO_MESSAGE = -1  # a held "send tick" meaning: nothing has arrived yet, the initial value holds


# -- counter-based random numbers ------------------------------------------------------------

_MASK = (1 << 64) - 1
_GAMMA = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB


def _mix(x: int) -> int:
    """splitmix64 on a Python int (exact, mod 2**64)."""
    z = (x + _GAMMA) & _MASK
    z = ((z ^ (z >> 30)) * _M1) & _MASK
    z = ((z ^ (z >> 27)) * _M2) & _MASK
    return z ^ (z >> 31)


def _mix_array(x: np.ndarray) -> np.ndarray:
    """splitmix64 on a uint64 array; numpy's uint64 arithmetic wraps mod 2**64, like _mix."""
    z = x + np.uint64(_GAMMA)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(_M1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(_M2)
    return z ^ (z >> np.uint64(31))


def uniforms(seed: int, channel: int, robots: np.ndarray, tick: int, draw: int) -> np.ndarray:
    """U[0, 1) per robot, a pure function of (seed, channel, robot, tick, draw).

    The key is hashed in Python ints; only the last step runs over the robots, elementwise
    in integers, so any block of robots (all of them, or one) gets the same bits per robot.
    """
    key = _mix(_mix(_mix(_mix(seed & _MASK) ^ channel) ^ (tick & _MASK)) ^ draw)
    bits = _mix_array(np.uint64(key) ^ np.asarray(robots, dtype=np.uint64))
    return (bits >> np.uint64(11)).astype(np.float64) * (2.0**-53)


# Draw indices per (link, tick). The chain step is per tick; the rest per message, so that a
# realtime sender publishing several messages in one tick gets a fresh draw per message. The
# later terms take indices far above the message draws, so that adding them moved no draw.
DRAW_CHAIN = 0
DRAWS_PER_MESSAGE = 3  # loss, jitter 1, jitter 2
DRAW_RANGE = 1 << 40  # + the message's sequence: the distance-dependent loss
DRAW_BLACKOUT_ONSET = 1 << 41  # per tick of an up link: does an outage begin?
DRAW_BLACKOUT_LENGTH = (1 << 41) + 1  # per outage: how long it lasts


def _message_draw(sequence: int, which: int) -> int:
    return 1 + DRAWS_PER_MESSAGE * sequence + which


def neighbour_link_id(receiver: np.ndarray, sender: np.ndarray) -> np.ndarray:
    """The id of link (i, j), robot i hearing robot j, in the draws' key: (i << 32) | j.

    It does not depend on the number of robots, and no robot channel's id (a robot) can be
    one: those are < 2**32 and live under another channel id anyway."""
    i = np.asarray(receiver, dtype=np.uint64)
    j = np.asarray(sender, dtype=np.uint64)
    return cast(np.ndarray, (i << np.uint64(32)) | j)


def link_distances(p: np.ndarray, receiver: np.ndarray, sender: np.ndarray) -> np.ndarray:
    """||p_i - p_j|| per link (i, j), from IEEE basic operations only, so a receiver's own
    links and all links of the reference get the same bits."""
    diff = p[receiver] - p[sender]
    square = diff * diff
    return cast(np.ndarray, np.sqrt(square[:, 0] + square[:, 1]))


def range_loss_probability(rule: RangeLoss, distance: np.ndarray) -> np.ndarray:
    """P(a message is lost) at each sending distance (network.range_loss, docs/latency.md).

    The log-distance model's log10 and erf go through ``math`` one element at a time, as
    the jitter's transcendental functions do (a block of links = one link, bit for bit)."""
    if isinstance(rule, LinearRangeLoss):
        span = rule.end - rule.start
        return cast(np.ndarray, np.clip((distance - rule.start) / span, 0.0, 1.0))
    scale = 10.0 * rule.exponent / (rule.sigma_db * math.sqrt(2.0))
    return np.array(
        [
            0.0 if d <= 0.0 else 0.5 * (1.0 + math.erf(scale * math.log10(d / rule.d50)))
            for d in distance.tolist()
        ],
        dtype=float,
    )


def blackout_ticks(blackout: Blackout, u: np.ndarray, dt: float) -> np.ndarray:
    """How many ticks each outage that begins lasts (at least one): the mean duration, or an
    exponential draw with that mean, rounded to the nearest tick."""
    mean = blackout.duration.ticks(dt)
    if blackout.length == "fixed":
        ticks = np.full(u.shape[0], mean)
    else:
        ticks = np.array([-mean * math.log(1.0 - a) for a in u.tolist()], dtype=float)
    return cast(np.ndarray, np.maximum(ticks_of(ticks), 1))


def _standard_jitter(distribution: Distribution, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """The jitter in units of J: uniform on [-1, 1], standard normal, or Exp(1).

    log and cos go through ``math`` element by element: numpy's vector transcendental
    loops may round differently from its scalar ones, which would break the bit identity
    between a block of robots and one row. (Only IEEE basic operations go through numpy.)
    """
    if distribution == "uniform":
        return 2.0 * u1 - 1.0
    if distribution == "exp":
        return np.array([-math.log(1.0 - a) for a in u1.tolist()], dtype=float)
    radius = [math.sqrt(-2.0 * math.log(1.0 - a)) for a in u1.tolist()]
    return np.array(
        [r * math.cos(2.0 * math.pi * b) for r, b in zip(radius, u2.tolist(), strict=True)],
        dtype=float,
    )


def ticks_of(delay: np.ndarray) -> np.ndarray:
    """Delays in (fractional) ticks -> whole ticks: nearest, half up, never negative."""
    return cast(
        np.ndarray, np.floor(np.maximum(delay, 0.0) + (0.5 + ROUNDING_SLACK)).astype(np.int64)
    )


# -- the model of a run ------------------------------------------------------------------------


@dataclass(frozen=True)
class Decisions:
    """What happens to the messages sent on a block of links at one tick."""

    lost: np.ndarray  # (n,) bool
    delay_ticks: np.ndarray  # (n,) int64: lockstep, arrival tick = send tick + this
    delay_s: np.ndarray  # (n,) float: the same delay in seconds (ticks * dt): realtime


@dataclass(frozen=True)
class NeighbourSpecs:
    """The neighbour channel's spec of each link (i, j): ``neighbour@I:J`` if given, else
    ``neighbour@I``, else ``neighbour`` (the most specific key wins), else a perfect link."""

    default: LinkSpec = PERFECT
    into: Mapping[int, LinkSpec] = field(default_factory=dict)  # neighbour@I
    pairs: Mapping[tuple[int, int], LinkSpec] = field(default_factory=dict)  # neighbour@I:J
    configured: bool = False  # some neighbour key was given

    def spec(self, receiver: int, sender: int) -> LinkSpec:
        pair = self.pairs.get((receiver, sender))
        if pair is not None:
            return pair
        return self.into.get(receiver, self.default)


def _neighbour_specs(links: Mapping[str, str], n_robots: int) -> NeighbourSpecs:
    default, into, pairs, configured = PERFECT, {}, {}, False
    for key, text in links.items():
        link = parse_link_key(key)
        if link.channel != NEIGHBOUR:
            continue
        configured = True
        spec = parse_spec(text)
        if link.robot is None:
            default = spec
        elif link.peer is None:
            into[link.robot] = spec
        else:
            pairs[(link.robot, link.peer)] = spec
    return NeighbourSpecs(default, into, pairs, configured)


@dataclass(frozen=True)
class NetworkModel:
    """The channel model of a run: a spec per (channel, robot) and per neighbour link (i, j),
    the neighbour channel's range rules and staleness, the seed and the tick length."""

    seed: int
    dt: float
    n_robots: int
    compensate: bool
    specs: Mapping[str, tuple[LinkSpec, ...]]  # robot channel -> one spec per robot
    neighbour: NeighbourSpecs = NeighbourSpecs()
    comm_range: float | None = None  # m: beyond it at the sending tick, robot i hears nothing
    range_loss: RangeLoss | None = None
    max_age: float | None = None  # s: a neighbour state held longer is no neighbour

    @staticmethod
    def build(
        links: Mapping[str, str],
        n_robots: int,
        dt: float,
        seed: int = 0,
        compensate: bool = False,
        comm_range: float | None = None,
        range_loss: str | None = None,
        max_age: float | None = None,
    ) -> NetworkModel:
        """From ``{"state": "50ms", "state@3": "5ticks", "neighbour@1:0": "2ticks", ...}``;
        a robot's key replaces the channel's spec for that robot."""
        specs = {c: [PERFECT] * n_robots for c in CHANNELS}
        ordered = sorted(links.items(), key=lambda item: "@" in item[0])  # channels first
        for key, text in ordered:
            link = parse_link_key(key)
            spec = parse_spec(text)
            for robot in link.robots:
                if robot >= n_robots:
                    raise SpecError(f"{key}: robot {robot} is not in this run of {n_robots} robots")
            if link.channel == NEIGHBOUR:
                continue
            if link.robot is None:
                specs[link.channel] = [spec] * n_robots
            else:
                specs[link.channel][link.robot] = spec
        return NetworkModel(
            seed, dt, n_robots, compensate, {c: tuple(s) for c, s in specs.items()},
            _neighbour_specs(links, n_robots), comm_range,
            None if range_loss is None else parse_range_loss(range_loss), max_age,
        )  # fmt: skip

    @property
    def neighbours_modelled(self) -> bool:
        """Whether robot i's view of robot j comes from the (i, j) link (any neighbour key,
        comm_range, range_loss or max_age); otherwise from the state robot i holds."""
        return self.neighbour.configured or any(
            rule is not None for rule in (self.comm_range, self.range_loss, self.max_age)
        )

    @property
    def ranged(self) -> bool:
        """Whether neighbour messages are decided on their sending distance."""
        return self.comm_range is not None or self.range_loss is not None

    @property
    def max_age_ticks(self) -> int | None:
        """The oldest age, in whole ticks, a neighbour state may have and still count:
        age * dt <= max_age, i.e. age <= floor(max_age / dt) (with the rounding slack)."""
        if self.max_age is None:
            return None
        return math.floor(self.max_age / self.dt + ROUNDING_SLACK)

    @property
    def active(self) -> bool:
        """False when every link is perfect, nothing is compensated and the neighbour channel
        is not modelled: the fast path."""
        return (
            self.compensate
            or self.neighbours_modelled
            or any(not s.perfect for c in CHANNELS for s in self.specs[c])
        )

    def link(self, channel: str, robots: Sequence[int] | np.ndarray) -> Link:
        ids = np.asarray(robots, dtype=np.int64)
        specs = self.specs[channel]
        return Link(self, channel, ids, tuple(specs[r] for r in ids.tolist()))

    def neighbour_link(self, receivers: np.ndarray, senders: np.ndarray) -> Link:
        """The links (receivers[k], senders[k]) of the neighbour channel, as one block."""
        specs = tuple(
            self.neighbour.spec(i, j)
            for i, j in zip(receivers.tolist(), senders.tolist(), strict=True)
        )
        return Link(self, NEIGHBOUR, neighbour_link_id(receivers, senders), specs, self.ranged)

    def delay_line(self, channel: str, robots: Sequence[int] | np.ndarray) -> DelayLine:
        return DelayLine(self.link(channel, robots))

    def inbox(self, channel: str, robot: int, initial: Any) -> Inbox:
        return Inbox(self.delay_line(channel, [robot]), initial)


def network_model(scenario: Scenario) -> NetworkModel:
    """The channel model of a scenario's ``[network]`` table."""
    net = scenario.network
    return NetworkModel.build(
        net.links, scenario.n_robots, scenario.sim.dt, net.seed, net.compensate,
        net.comm_range, net.range_loss, net.max_age,
    )  # fmt: skip


def rk_omitted(mode: str, scenario: Scenario) -> bool:
    """Whether the coordinator leaves out r_k for a tick in which no robot senses anything.

    Lockstep without a channel model: r_k is then eq. 19 with an empty sum
    (:func:`swarm.equations.adaptation.unsensed`), and the state message already says so. With a
    channel model the coordinator's held repulsion can be older than the tick, so r_k goes
    every tick; in realtime it goes on the coordinator's timer."""
    return mode == "lockstep" and not network_model(scenario).active


def _groups(specs: Iterable[LinkSpec]) -> list[tuple[LinkSpec, np.ndarray]]:
    """Positions of equal specs, so each distinct spec is drawn for once per tick."""
    positions: dict[LinkSpec, list[int]] = {}
    for position, spec in enumerate(specs):
        positions.setdefault(spec, []).append(position)
    return [(spec, np.array(rows, dtype=np.int64)) for spec, rows in positions.items()]


@dataclass
class Link:
    """The decisions for one channel and a block of its links, tick by tick.

    The only state is each link's Gilbert-Elliott chain and blackout, which are stepped
    through every tick up to the one asked for; they depend on nothing but the draws, so any
    block computes them identically.
    """

    model: NetworkModel
    channel: str
    ids: np.ndarray  # (n,) the links' ids in the draws: a robot, or neighbour_link_id(i, j)
    specs: tuple[LinkSpec, ...]  # (n,) one per link
    ranged: bool = False  # the neighbour channel's range rules apply: decide needs distances
    _bad: np.ndarray = field(init=False)
    _down_until: np.ndarray = field(init=False)  # per link: down while the tick is below it
    _tick: int = field(init=False, default=-1)  # the last tick the chains were stepped to
    _groups: list[tuple[LinkSpec, np.ndarray]] = field(init=False)
    _chained: list[tuple[GilbertElliott, np.ndarray]] = field(init=False)
    _blacked: list[tuple[Blackout, np.ndarray]] = field(init=False)

    def __post_init__(self) -> None:
        self._bad = np.zeros(self.ids.shape[0], dtype=bool)
        self._down_until = np.zeros(self.ids.shape[0], dtype=np.int64)
        self._groups = _groups(self.specs)
        self._chained = [
            (spec.loss, rows)
            for spec, rows in self._groups
            if isinstance(spec.loss, GilbertElliott)
        ]
        self._blacked = [
            (spec.blackout, rows) for spec, rows in self._groups if spec.blackout is not None
        ]

    @property
    def perfect(self) -> bool:
        return not self.ranged and all(spec.perfect for spec, _ in self._groups)

    def _uniforms(self, rows: np.ndarray, tick: int, draw: int) -> np.ndarray:
        channel = CHANNEL_IDS[self.channel]
        return uniforms(self.model.seed, channel, self.ids[rows], tick, draw)

    def _step_chains(self, tick: int) -> None:
        if tick < self._tick:
            raise ValueError(f"{self.channel}: tick {tick} is before tick {self._tick}")
        stateful = self._chained or self._blacked
        for t in range(self._tick + 1, tick + 1) if stateful else ():
            for loss, rows in self._chained:
                u = self._uniforms(rows, t, DRAW_CHAIN)
                bad = self._bad[rows]
                self._bad[rows] = np.where(bad, u >= loss.p_bg, u < loss.p_gb)
            for blackout, rows in self._blacked:
                self._step_blackout(blackout, rows, t)
        self._tick = max(self._tick, tick)

    def _step_blackout(self, blackout: Blackout, rows: np.ndarray, tick: int) -> None:
        """An up link's outage begins at ``tick`` with the onset probability; it then drops
        the messages of ``tick`` up to ``tick + length - 1``."""
        u = self._uniforms(rows, tick, DRAW_BLACKOUT_ONSET)
        begins = rows[(self._down_until[rows] <= tick) & (u < blackout.onset_probability(
            self.model.dt))]  # fmt: skip
        if begins.size:
            length = blackout_ticks(
                blackout, self._uniforms(begins, tick, DRAW_BLACKOUT_LENGTH), self.model.dt
            )
            self._down_until[begins] = tick + length

    def _out_of_range(self, tick: int, sequence: int, distance: np.ndarray | None) -> np.ndarray:
        """The neighbour messages the sending distance loses: beyond comm_range, or drawn
        lost with the range loss's probability at that distance."""
        model = self.model
        if distance is None:
            raise ValueError("neighbour links decide on the distance at the sending tick")
        out = np.zeros(self.ids.shape[0], dtype=bool)
        if model.comm_range is not None:
            out |= distance > model.comm_range
        if model.range_loss is not None:
            rows = np.arange(self.ids.shape[0])
            u = self._uniforms(rows, tick, DRAW_RANGE + sequence)
            out |= u < range_loss_probability(model.range_loss, distance)
        return out

    def decide(self, tick: int, sequence: int = 0, distance: np.ndarray | None = None) -> Decisions:
        """For the messages sent at ``tick`` (the ``sequence``-th on each link in that tick);
        ``distance``: each neighbour link's length at that tick, if the link is ranged.

        Ticks may repeat but never go back (the loss chains only move forward).
        """
        self._step_chains(tick)
        n = self.ids.shape[0]
        lost = np.zeros(n, dtype=bool)
        delay_ticks = np.zeros(n, dtype=np.int64)
        delay_s = np.zeros(n)
        dt = self.model.dt
        for spec, rows in self._groups:
            if spec.perfect:
                continue
            if spec.loss is not None:
                u = self._uniforms(rows, tick, _message_draw(sequence, 0))
                if isinstance(spec.loss, Bernoulli):
                    lost[rows] = u < spec.loss.p
                else:
                    bad = self._bad[rows]
                    lost[rows] = u < np.where(bad, spec.loss.loss_bad, spec.loss.loss_good)
            base_ticks, base_s = spec.delay.ticks(dt), spec.delay.seconds(dt)
            if spec.has_jitter:
                z = _standard_jitter(
                    spec.distribution,
                    self._uniforms(rows, tick, _message_draw(sequence, 1)),
                    self._uniforms(rows, tick, _message_draw(sequence, 2)),
                )
                delay_ticks[rows] = ticks_of(base_ticks + spec.jitter.ticks(dt) * z)
                delay_s[rows] = np.maximum(base_s + spec.jitter.seconds(dt) * z, 0.0)
            else:
                delay_ticks[rows] = ticks_of(np.full(rows.shape[0], base_ticks))
                delay_s[rows] = base_s
            if spec.blackout is not None:
                lost[rows] |= self._down_until[rows] > tick
        if self.ranged:
            lost |= self._out_of_range(tick, sequence, distance)
        return Decisions(lost, delay_ticks, delay_s)


@dataclass
class DelayLine:
    """The receiving end of a block of links in lockstep: which send tick each one holds.

    Call :meth:`step` once per tick, in order: it decides the messages sent at that tick,
    delivers everything that has arrived by then, and returns, per link, the newest send
    tick received so far (``NO_MESSAGE`` before the first arrival). A late message older
    than the held one is ignored, and a lost one never arrives: the receiver keeps the
    last value it had.
    """

    link: Link
    held: np.ndarray = field(init=False)
    last: Decisions | None = field(init=False, default=None)  # the decisions of the last step
    _pending: dict[int, np.ndarray] = field(init=False, default_factory=dict)
    _next: int = field(init=False, default=0)
    _perfect: bool = field(init=False)

    def __post_init__(self) -> None:
        self.held = np.full(self.link.ids.shape[0], NO_MESSAGE, dtype=np.int64)
        self._perfect = self.link.perfect

    def step(self, tick: int, distance: np.ndarray | None = None) -> np.ndarray:
        """``distance``: each link's length at ``tick`` (ranged neighbour links only)."""
        if tick != self._next:
            raise ValueError(f"{self.link.channel}: step {tick} after step {self._next - 1}")
        self._next = tick + 1
        if self._perfect:
            self.held[:] = tick
            return self.held
        decisions = self.last = self.link.decide(tick, distance=distance)
        arrival = tick + decisions.delay_ticks
        sent = ~decisions.lost
        for at in np.unique(arrival[sent]).tolist():
            slot = self._pending.get(at)
            if slot is None:
                slot = self._pending[at] = np.full(self.held.shape[0], NO_MESSAGE, np.int64)
            # This tick's message is the newest sent so far on every link.
            slot[sent & (arrival == at)] = tick
        arrived = self._pending.pop(tick, None)
        if arrived is not None:
            np.maximum(self.held, arrived, out=self.held)
        return self.held

    def oldest_needed(self) -> int:
        """The oldest send tick still held or in flight and newer than what is held."""
        held = self.held[self.held >= 0]
        in_flight = self.oldest_in_flight()
        return min(in_flight, int(held.min())) if held.size else in_flight

    def oldest_in_flight(self) -> int:
        """The oldest send tick still in flight and newer than what its link holds (the next
        tick if none): what a receiver that keeps each link's held value must still keep."""
        candidates = [self._next]
        for slot in self._pending.values():
            newer = slot > self.held
            if newer.any():
                candidates.append(int(slot[newer].min()))
        return min(candidates)


class _FirstMessage:
    def __repr__(self) -> str:
        return "FIRST_MESSAGE"


# As an Inbox's ``initial``: the tick-0 message stands in until one arrives (the state channel:
# the initial conditions are known to every robot).
FIRST_MESSAGE: Any = _FirstMessage()


@dataclass
class Inbox:
    """One link's receiver for a node: feed it each tick's message, read what it holds.

    ``initial`` is the value held before anything has arrived (``FIRST_MESSAGE``: the payload
    of tick 0, whether or not it arrived). Payloads are kept only while they can still be
    delivered.
    """

    line: DelayLine
    initial: Any
    _store: dict[int, Any] = field(init=False, default_factory=dict)

    def receive(self, tick: int, payload: Any) -> tuple[int, Any]:
        """The message of ``tick`` came in (lockstep): -> (held send tick, held payload)."""
        if tick == 0 and self.initial is FIRST_MESSAGE:
            self.initial = payload
        self._store[tick] = payload
        held = int(self.line.step(tick)[0])
        oldest = self.line.oldest_needed()
        for old in [t for t in self._store if t < oldest]:
            del self._store[old]
        return held, self.initial if held == NO_MESSAGE else self._store[held]


def predict_positions(p: np.ndarray, v: np.ndarray, age_s: float | np.ndarray) -> np.ndarray:
    """Compensation: a position known ``age_s`` seconds ago, carried forward at its velocity.

    ``age_s`` is ``(tick - source_tick) * dt``, one number or one per position (the
    neighbour links' ages); every holder computes it the same way.
    """
    return cast(np.ndarray, p + v * age_s)
