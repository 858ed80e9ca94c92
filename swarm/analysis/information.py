"""Age of information: how old the neighbour states each robot used were (``swarm analyze``'s
``age_of_information``; docs/trace-format.md, docs/latency.md "The neighbour channel").

For robot i at tick k, its **neighbours** are the robots truly within r^alpha of it (eq. 2 on
the world's positions, with the coordinator's r^alpha of tick k): the robots whose state the
control law needs. For each, robot i used the state it held of it, of send tick s: its age is
(k - s) dt. A neighbour robot i does not hear (never heard, out of ``comm_range`` since, or
staler than ``max_age``) is **missing**. Per robot: the mean, p99 and max age over every
(tick, neighbour) pair it heard, and the share of its ticks with a neighbour missing.

In lockstep the channel model is a pure function of the seed and the positions, so the
analysis replays it on the trace's positions (the neighbour links, or the state links when the
neighbour channel is not modelled: then every robot's view of all others is the state it
holds, and nothing is missing). None when the run has no active channel model, or when its
ticks are not the whole run from tick 0 (a replay needs every tick).

In realtime it is read from what the agents report: each command (its tick is the agent's own
state's, its stamp the moment it used its table) and each neighbour state its links released
to it (the agent's ``net`` decisions: the send tick, and the release as the world's stamp of
that state plus the measured latency, on the agent's clock). At each command, robot i held of
robot j the newest state released by then; its age is the world's tick at that moment (the
newest state stamped by then) minus the send tick. The tick k above is the agent's own
state's for who is a neighbour and what is stale, as the agent judged it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.netstats import kind_of, messages
from swarm.channel.model import NO_MESSAGE, NetworkModel
from swarm.channel.neighbours import NeighbourTicks, initially_known, source_and_heard
from swarm.config.channel import NEIGHBOUR
from swarm.config.errors import UserError
from swarm.config.scenario import Network
from swarm.trace.reader import RunData
from swarm.wire.members import robot_of_member
from swarm.wire.messages import Command, Net, ProtocolError, State, decode

DIGITS = 6  # as every float of the analysis
FLUSH_PAIRS = 2_000_000  # (robot, age) pairs kept before they go into the histogram


@dataclass(frozen=True)
class RobotAge:
    """One robot's age of information; None where it heard no neighbour at all."""

    robot: int
    mean_s: float | None
    p99_s: float | None
    max_s: float | None
    missing_share: float  # share of its ticks in which some neighbour was missing

    def to_json(self) -> dict[str, Any]:
        return {
            "robot": self.robot,
            "mean_s": self.mean_s,
            "p99_s": self.p99_s,
            "max_s": self.max_s,
            "missing_share": self.missing_share,
        }


@dataclass(frozen=True)
class AgeOfInformation:
    """Per robot, and over all robots (``all``: every pair of every robot; the share of
    robot-ticks with a neighbour missing)."""

    channel: str  # "neighbour": from the (i, j) links; "state": from the state robot i holds
    source: str  # "replayed": the lockstep model on the trace's positions
    robots: tuple[RobotAge, ...]
    all: RobotAge  # robot -1

    def to_json(self) -> dict[str, Any]:
        return {
            "channel": self.channel,
            "source": self.source,
            "all": self.all.to_json(),
            "robots": [r.to_json() for r in self.robots],
        }


def network_of(run: RunData) -> NetworkModel:
    """The channel model of the run the trace recorded (its resolved ``[network]`` table)."""
    net = Network.model_validate(run.config.get("network", {}))
    return NetworkModel.build(
        net.links,
        run.n_robots,
        run.dt,
        net.seed,
        net.compensate,
        net.comm_range,
        net.range_loss,
        net.max_age,
    )


class _Histogram:
    """Ages in whole ticks per robot, counted exactly (for the p99), in batches."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.counts = np.zeros((n, 1), dtype=np.int64)
        self._robots: list[np.ndarray] = []
        self._ages: list[np.ndarray] = []
        self._pending = 0

    def add(self, robots: np.ndarray, ages: np.ndarray) -> None:
        self._robots.append(robots)
        self._ages.append(ages)
        self._pending += robots.size
        if self._pending >= FLUSH_PAIRS:
            self.flush()

    def flush(self) -> None:
        if not self._pending:
            return
        robots, ages = np.concatenate(self._robots), np.concatenate(self._ages)
        width = max(self.counts.shape[1], int(ages.max()) + 1)
        if width > self.counts.shape[1]:
            grown = np.zeros((self.n, width), dtype=np.int64)
            grown[:, : self.counts.shape[1]] = self.counts
            self.counts = grown
        flat = np.bincount(robots * width + ages, minlength=self.n * width)
        self.counts += flat.reshape(self.n, width)
        self._robots, self._ages, self._pending = [], [], 0


def _summary(robot: int, counts: np.ndarray, missing: float, dt: float) -> RobotAge:
    total = int(counts.sum())
    if not total:
        return RobotAge(robot, None, None, None, round(missing, DIGITS))
    ages = np.arange(counts.shape[0])
    mean = float((ages * counts).sum()) / total * dt
    # the p99 of the pairs: the smallest age with at least 99 % of them at or below it
    p99 = int(np.searchsorted(np.cumsum(counts), 0.99 * total)) * dt
    largest = int(np.flatnonzero(counts)[-1]) * dt
    return RobotAge(
        robot,
        round(mean, DIGITS),
        round(p99, DIGITS),
        round(largest, DIGITS),
        round(missing, DIGITS),
    )


def _true_neighbours(p: np.ndarray, r_alpha: float) -> np.ndarray:
    """(N, N) bool: j within r^alpha of i on the world's positions, j != i (eq. 2)."""
    diff = p[:, None] - p[None]
    near = np.sqrt((diff * diff).sum(axis=2)) <= r_alpha
    np.fill_diagonal(near, False)
    return near


@dataclass
class _Tally:
    """The (robot, age in ticks) pairs of used neighbour states, and the ticks (or
    commands) per robot with a neighbour missing, out of how many."""

    n: int
    histogram: _Histogram = field(init=False)
    missing: np.ndarray = field(init=False)
    seen: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.histogram = _Histogram(self.n)
        self.missing = np.zeros(self.n, dtype=np.int64)
        self.seen = np.zeros(self.n, dtype=np.int64)

    def add(self, rows: np.ndarray, near: np.ndarray, heard: np.ndarray, age: np.ndarray) -> None:
        """Robots ``rows`` at one tick: (n, N) true neighbours, heard, and the ages (ticks)."""
        robots, peers = np.nonzero(near & heard)
        self.histogram.add(rows[robots], np.maximum(age[robots, peers], 0))
        np.add.at(self.missing, rows, (near & ~heard).any(axis=1))
        np.add.at(self.seen, rows, 1)

    def result(self, channel: str, source: str, dt: float) -> AgeOfInformation:
        self.histogram.flush()
        counts, seen = self.histogram.counts, np.maximum(self.seen, 1)
        per_robot = tuple(
            _summary(i, counts[i], self.missing[i] / seen[i], dt) for i in range(self.n)
        )
        share = self.missing.sum() / max(int(self.seen.sum()), 1)
        return AgeOfInformation(
            channel, source, per_robot, _summary(-1, counts.sum(axis=0), share, dt)
        )


def age_of_information(run: RunData) -> AgeOfInformation | None:
    """The age of the neighbour states each robot used (module docstring), or None."""
    model = network_of(run)
    if not model.active or not run.n_ticks:
        return None
    if run.metadata.get("mode") == "realtime":
        return _reported(run, model, _read_reports(p.path for p in run.parts))
    if not np.array_equal(run.tick, np.arange(run.n_ticks)):
        return None
    return _replayed(run, model)


def _replayed(run: RunData, model: NetworkModel) -> AgeOfInformation:
    """Lockstep: the model replayed on the trace's positions, tick by tick."""
    n = run.n_robots
    rows = np.arange(n)
    tally = _Tally(n)
    neighbours = NeighbourTicks(model, rows) if model.neighbours_modelled else None
    state = model.delay_line("state", rows)
    everyone = ~np.eye(n, dtype=bool)
    for k in range(run.n_ticks):
        near = _true_neighbours(run.p[k], float(run.r_alpha[k]))
        if neighbours is None:
            source, heard = np.maximum(state.step(k), 0)[:, None].repeat(n, axis=1), everyone
        else:
            neighbours.step(k, run.p[k])
            source, heard = neighbours.source_and_heard(k)
        tally.add(rows, near, heard, k - source)
    channel = "state" if neighbours is None else "neighbour"
    return tally.result(channel, "replayed", run.dt)


@dataclass
class _Reports:
    """What a realtime trace says the agents used."""

    state_stamps: dict[int, int] = field(default_factory=dict)  # tick -> the world's stamp
    commands: dict[int, list[tuple[int, int]]] = field(default_factory=dict)  # (stamp, tick)
    # robot -> (sender, send tick, measured s) per neighbour state released to it
    released: dict[int, list[tuple[int, int, float]]] = field(default_factory=dict)


def _read_reports(paths: Iterable[str | Path]) -> _Reports:
    reports = _Reports()
    for path in paths:
        try:
            with Path(path).open("rb") as f:
                for _, channel, message in messages(f):
                    _take(reports, kind_of(channel.topic), message.data)
        except OSError as exc:
            raise UserError(f"{path}: {exc.strerror or exc}") from None
    return reports


def _take(reports: _Reports, kind: str | None, data: bytes) -> None:
    if kind not in ("state", "command", "net"):
        return
    try:
        message = decode(kind, data)
    except ProtocolError:
        return  # counted as invalid by the reader
    if isinstance(message, State):
        reports.state_stamps.setdefault(message.header.tick, message.header.stamp_ns)
    elif isinstance(message, Command):
        entry = (message.header.stamp_ns, message.header.tick)
        reports.commands.setdefault(message.robot, []).append(entry)
    elif isinstance(message, Net):
        receiver = robot_of_member(message.header.sender)
        if receiver is None:
            return
        rows = zip(
            message.channels,
            message.robots,
            message.send_ticks,
            message.lost,
            message.measured_s,
            strict=True,
        )
        mine = reports.released.setdefault(receiver, [])
        mine.extend(
            (j, s, measured)
            for c, j, s, lost, measured in rows
            if c == NEIGHBOUR and not lost and measured >= 0.0
        )


def _reported(run: RunData, model: NetworkModel, reports: _Reports) -> AgeOfInformation | None:
    """Realtime: at each command of each agent, the neighbour states its links had released."""
    if not reports.state_stamps:
        return None
    stamp_ticks = sorted(reports.state_stamps.items(), key=lambda item: item[1])
    stamps = np.array([stamp for _, stamp in stamp_ticks], dtype=np.int64)
    world_ticks = np.maximum.accumulate(np.array([tick for tick, _ in stamp_ticks]))
    index_of = {int(t): k for k, t in enumerate(run.tick.tolist())}
    p0 = np.array(run.config["robots"]["positions"], dtype=float)
    tally = _Tally(run.n_robots)
    for robot, commands in sorted(reports.commands.items()):
        releases = sorted(
            (reports.state_stamps[s] + round(measured * 1e9), j, s)
            for j, s, measured in reports.released.get(robot, [])
            if s in reports.state_stamps
        )
        _robot_commands(
            run, model, robot, sorted(commands), releases, stamps, world_ticks, index_of, p0, tally
        )
    channel = NEIGHBOUR if model.neighbours_modelled else "state"
    return tally.result(channel, "reported", run.dt)


def _robot_commands(
    run: RunData,
    model: NetworkModel,
    robot: int,
    commands: list[tuple[int, int]],
    releases: list[tuple[int, int, int]],
    stamps: np.ndarray,
    world_ticks: np.ndarray,
    index_of: dict[int, int],
    p0: np.ndarray,
    tally: _Tally,
) -> None:
    rows = np.array([robot])
    n = run.n_robots
    held = np.full((1, n), NO_MESSAGE, dtype=np.int64)
    known = initially_known(model, rows, p0)
    others = (np.arange(n) != robot)[None]
    released = 0
    for stamp, tick in commands:
        k = index_of.get(tick)
        at = int(np.searchsorted(stamps, stamp, side="right")) - 1
        if k is None or at < 0:
            continue  # a tick the trace does not hold, or a command before any state
        while released < len(releases) and releases[released][0] <= stamp:
            _, j, s = releases[released]
            held[0, j] = max(held[0, j], s)
            released += 1
        now = int(world_ticks[at])
        if model.neighbours_modelled:
            source, heard = source_and_heard(model, held, known, tick, rows)
        else:
            source, heard = np.full((1, n), tick), others
        near = _true_neighbours(run.p[k], float(run.r_alpha[k]))[rows]
        tally.add(rows, near, heard, now - source)


def information_line(aoi: AgeOfInformation | None) -> str | None:
    """The summary's line of it, when the channel model is active."""
    if aoi is None:
        return None
    a = aoi.all

    def s(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f} s"

    return (
        f"  neighbour info age    mean {s(a.mean_s)}, p99 {s(a.p99_s)}, max {s(a.max_s)}"
        f" (the {aoi.channel} channel, {aoi.source}); a neighbour missing in"
        f" {100 * a.missing_share:.1f} % of robot-ticks"
    )
