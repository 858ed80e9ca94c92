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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm.channel.model import NetworkModel
from swarm.channel.neighbours import NeighbourTicks
from swarm.config.scenario import Network
from swarm.trace.reader import RunData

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
        return {"robot": self.robot, "mean_s": self.mean_s, "p99_s": self.p99_s,
                "max_s": self.max_s, "missing_share": self.missing_share}  # fmt: skip


@dataclass(frozen=True)
class AgeOfInformation:
    """Per robot, and over all robots (``all``: every pair of every robot; the share of
    robot-ticks with a neighbour missing)."""

    channel: str  # "neighbour": from the (i, j) links; "state": from the state robot i holds
    source: str  # "replayed": the lockstep model on the trace's positions
    robots: tuple[RobotAge, ...]
    all: RobotAge  # robot -1

    def to_json(self) -> dict[str, Any]:
        return {"channel": self.channel, "source": self.source, "all": self.all.to_json(),
                "robots": [r.to_json() for r in self.robots]}  # fmt: skip


def network_of(run: RunData) -> NetworkModel:
    """The channel model of the run the trace recorded (its resolved ``[network]`` table)."""
    net = Network.model_validate(run.config.get("network", {}))
    return NetworkModel.build(
        net.links, run.n_robots, run.dt, net.seed, net.compensate,
        net.comm_range, net.range_loss, net.max_age,
    )  # fmt: skip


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
    return RobotAge(robot, round(mean, DIGITS), round(p99, DIGITS), round(largest, DIGITS),
                    round(missing, DIGITS))  # fmt: skip


def _true_neighbours(p: np.ndarray, r_alpha: float) -> np.ndarray:
    """(N, N) bool: j within r^alpha of i on the world's positions, j != i (eq. 2)."""
    diff = p[:, None] - p[None]
    near = np.sqrt((diff * diff).sum(axis=2)) <= r_alpha
    np.fill_diagonal(near, False)
    return near


def age_of_information(run: RunData) -> AgeOfInformation | None:
    """The age of the neighbour states each robot used (module docstring), or None."""
    model = network_of(run)
    whole = run.n_ticks > 0 and np.array_equal(run.tick, np.arange(run.n_ticks))
    if not model.active or not whole or run.metadata.get("mode") == "realtime":
        return None
    n = run.n_robots
    rows = np.arange(n)
    histogram = _Histogram(n)
    missing = np.zeros(n, dtype=np.int64)
    neighbours = NeighbourTicks(model, rows) if model.neighbours_modelled else None
    state = model.delay_line("state", rows)
    for k in range(run.n_ticks):
        near = _true_neighbours(run.p[k], float(run.r_alpha[k]))
        if neighbours is None:
            source = np.maximum(state.step(k), 0)[:, None].repeat(n, axis=1)
            heard = ~np.eye(n, dtype=bool)
        else:
            neighbours.step(k, run.p[k])
            source, heard = neighbours.source_and_heard(k)
        used = near & heard
        robots, peers = np.nonzero(used)
        histogram.add(robots, k - source[robots, peers])
        missing += (near & ~heard).any(axis=1)
    histogram.flush()
    dt, ticks = run.dt, run.n_ticks
    per_robot = tuple(_summary(i, histogram.counts[i], missing[i] / ticks, dt) for i in range(n))
    everyone = _summary(-1, histogram.counts.sum(axis=0), missing.sum() / (ticks * n), dt)
    channel = "state" if neighbours is None else "neighbour"
    return AgeOfInformation(channel, "replayed", per_robot, everyone)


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
