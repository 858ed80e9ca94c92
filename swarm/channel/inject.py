"""Realtime channel model at the receiver (docs/latency.md "Realtime injection").

Each receiving node asks the run's :class:`swarm.channel.model.NetworkModel` about every data
message of its configured links: ``decide(send_tick, q)`` for the q-th message of that tick
on the link. A lost message is dropped; a delivered one is held for ``delay_s / speed`` wall
seconds (the injected delay is sim time, like the rates) on the runtime's timer heap, then
handed to the node logic. Every decision is reported on ``<member>/net`` in batches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swarm.channel.model import Link, NetworkModel
from swarm.wire.keys import Keys
from swarm.wire.messages import Header, Net

BATCH = 256  # decisions per net message: keeps the message count ~1/256 of the data's
NO_MEASUREMENT = -1.0


@dataclass(frozen=True)
class Decision:
    channel: str
    robot: int
    send_tick: int
    lost: bool
    delay_ns: int  # wall nanoseconds the receiver holds it


@dataclass
class Injector:
    """One receiver's links: which keys it models, their decisions, and the pending report."""

    keys: Keys
    member: str
    model: NetworkModel
    speed: float
    channels: frozenset[str]  # link channels this receiver models: state, rk, repulsion, command
    robot: int | None = None  # an agent's own robot (state, sensing and rk carry no robot key)
    closed: bool = False  # after this node's tally: nothing more is decided or reported
    _links: dict[tuple[str, int], tuple[Link, int]] = field(default_factory=dict)
    _sequence: dict[str, tuple[int, int]] = field(default_factory=dict)  # key -> (tick, q)
    _batch: list[tuple[str, int, int, int, float, float]] = field(default_factory=list)

    def channel_of(self, kind: str, key: str) -> tuple[str, int] | None:
        """(link channel, robot) of a data message, or None if no modelled link carries it."""
        channel = "state" if kind == "sensing" else kind
        if channel not in self.channels:
            return None
        if channel in ("repulsion", "command"):
            robot = key[len(self.keys.prefix) + 1 :].split("/")[1]
            return channel, int(robot)
        return (channel, self.robot) if self.robot is not None else None

    def decide(self, kind: str, key: str, tick: int) -> Decision | None:
        link_of = self.channel_of(kind, key)
        if link_of is None or self.closed:
            return None
        channel, robot = link_of
        last_tick, q = self._sequence.get(key, (-1, -1))
        q = q + 1 if tick == last_tick else 0
        self._sequence[key] = (tick, q)
        link, stepped = self._links.get(link_of, (None, -1))
        if link is None or tick < stepped:
            # The chains are a pure function of the draws, so a fresh link that steps up
            # to an older tick decides exactly as the first would have.
            link = self.model.link(channel, [robot])
        self._links[link_of] = (link, max(stepped, tick))
        if link.perfect:
            return None  # a perfect link passes straight through, undecided and unreported
        d = link.decide(tick, q)
        delay_ns = round(float(d.delay_s[0]) / self.speed * 1e9)
        return Decision(channel, robot, tick, bool(d.lost[0]), delay_ns)

    def record(self, decision: Decision, measured_s: float) -> None:
        lost = decision.lost
        injected = 0.0 if lost else decision.delay_ns / 1e9
        self._batch.append(
            (decision.channel, decision.robot, decision.send_tick, int(lost), injected, measured_s)
        )

    def full(self) -> bool:
        return len(self._batch) >= BATCH

    def report(self, stamp_ns: int) -> list[tuple[str, Net]]:
        """The pending decisions as net messages of at most BATCH entries each."""
        out = []
        key = self.keys.net(self.member)
        for start in range(0, len(self._batch), BATCH):
            rows = self._batch[start : start + BATCH]
            columns = [list(c) for c in zip(*rows, strict=True)]
            header = Header(max(columns[2]), 0.0, self.member, stamp_ns)
            out.append((key, Net(header, *columns)))
        self._batch = []
        return out
