"""The channel model in realtime, at the receiver (docs/latency.md, "Realtime injection").

:class:`RealtimeReceiver` is the realtime implementation of
:class:`~swarm.channel.receiver.Receiver`: for the q-th message of a tick on a stream it asks
the run's :class:`~swarm.channel.model.NetworkModel` ``decide(send_tick, q)``; a lost message is
dropped, a delivered one is held for ``delay_s / speed`` wall seconds (the injected delay is
sim time, like the rates) in a :class:`HeldMessages` heap, then delivered. A perfect link
passes straight through, undecided. Every decision is logged for the ``<member>/net`` reports
(:class:`NetLog`). :class:`RealtimeLinks` is what a node's realtime mode holds: the receiver,
its log and the clocks, with the node's inputs mapped to their links.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from swarm.channel.model import Link, NetworkModel
from swarm.channel.neighbours import HeardState, NeighbourDecisions
from swarm.channel.receiver import Arrival, Delivery, LinkName
from swarm.config.channel import NEIGHBOUR
from swarm.wire.keys import Keys
from swarm.wire.messages import Header, Message, Net, Out, State

BATCH = 256  # decisions per net message: keeps the message count ~1/256 of the data's
NO_MEASUREMENT = -1.0


@dataclass(frozen=True)
class Decision:
    """What the model decided for one message: lost, or held ``delay_ns`` wall nanoseconds."""

    link: LinkName
    send_tick: int
    lost: bool
    delay_ns: int


@dataclass(frozen=True)
class Held:
    """A message the model delays: what it delivers, what was decided, the sender's stamp."""

    delivery: Delivery[Any]
    decision: Decision
    stamp_ns: int


@dataclass
class HeldMessages:
    """Messages held until they fall due: a heap of (due, arrival order, held message)."""

    _heap: list[tuple[int, int, Held]] = field(default_factory=list)
    _order: int = 0

    def hold(self, due: int, held: Held) -> None:
        self._order += 1  # equal due times leave in arrival order
        heapq.heappush(self._heap, (due, self._order, held))

    def next_due(self) -> int | None:
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now: int) -> Held | None:
        """The earliest held message if it is due by ``now``, else None."""
        if not self._heap or self._heap[0][0] > now:
            return None
        return heapq.heappop(self._heap)[2]

    def drain(self) -> list[Held]:
        """Everything still held, in due order; nothing is held after."""
        out = [held for _, _, held in sorted(self._heap, key=lambda entry: entry[:2])]
        self._heap.clear()
        return out

    def __len__(self) -> int:
        return len(self._heap)


@dataclass
class NetLog:
    """The decisions not yet reported, as rows of the ``net`` message."""

    keys: Keys
    member: str
    _rows: list[tuple[str, int, int, int, float, float]] = field(default_factory=list)

    def record(self, decision: Decision, measured_s: float) -> None:
        lost = decision.lost
        injected = 0.0 if lost else decision.delay_ns / 1e9
        link = decision.link
        self._rows.append(
            (link.channel, link.robot, decision.send_tick, int(lost), injected, measured_s)
        )

    def full(self) -> bool:
        return len(self._rows) >= BATCH

    def report(self, stamp_ns: int) -> list[Out]:
        """The pending decisions as net messages of at most BATCH entries each."""
        out: list[Out] = []
        key = self.keys.net(self.member)
        for start in range(0, len(self._rows), BATCH):
            rows = self._rows[start : start + BATCH]
            columns = [list(c) for c in zip(*rows, strict=True)]
            header = Header(max(columns[2]), 0.0, self.member, stamp_ns)
            out.append((key, Net(header, *columns)))
        self._rows = []
        return out


@dataclass
class RealtimeReceiver:
    """Realtime: each message decided as it arrives, held for its delay, then delivered.

    Clock: wall nanoseconds (the senders' stamps are on it, so the measured latency at the
    delivery is the delivery's time minus the stamp)."""

    model: NetworkModel
    speed: float
    log: NetLog
    closed: bool = False  # after the node's tally: nothing more is decided or reported
    _held: HeldMessages = field(default_factory=HeldMessages)
    _links: dict[LinkName, tuple[Link, int]] = field(default_factory=dict)
    _sequence: dict[str, tuple[int, int]] = field(default_factory=dict)  # stream -> (tick, q)

    def _decide(self, arrival: Arrival[Any]) -> Decision | None:
        """The model's decision, or None for a message that passes undecided."""
        tick, stream = arrival.send_tick, arrival.stream
        last_tick, q = self._sequence.get(stream, (-1, -1))
        q = q + 1 if tick == last_tick else 0
        self._sequence[stream] = (tick, q)
        name = arrival.link
        link, stepped = self._links.get(name, (None, -1))
        if link is None or tick < stepped:
            # The chains are a pure function of the draws, so a fresh link that steps up
            # to an older tick decides exactly as the first would have.
            link = self.model.link(name.channel, [name.robot])
        self._links[name] = (link, max(stepped, tick))
        if link.perfect:
            return None  # a perfect link passes straight through, undecided and unreported
        d = link.decide(tick, q)
        delay_ns = round(float(d.delay_s[0]) / self.speed * 1e9)
        return Decision(name, tick, bool(d.lost[0]), delay_ns)

    def arrive(self, arrival: Arrival[Any]) -> list[Delivery[Any]]:
        return self.take(arrival, None if self.closed else self._decide(arrival))

    def take(self, arrival: Arrival[Any], decision: Decision | None) -> list[Delivery[Any]]:
        """An arrival with its decision (made here, or for a block of links by the caller:
        the neighbour links); None: delivered now, unreported."""
        delivery = Delivery(arrival.link, arrival.send_tick, arrival.message)
        if decision is None:
            return [delivery]
        if decision.lost:
            self.log.record(decision, NO_MEASUREMENT)
            return []
        self._held.hold(arrival.at + decision.delay_ns, Held(delivery, decision, arrival.stamp_ns))
        return []

    def release(self, now: int) -> list[Delivery[Any]]:
        out: list[Delivery[Any]] = []
        while (held := self._held.pop_due(now)) is not None:
            self.log.record(held.decision, (now - held.stamp_ns) / 1e9)
            out.append(held.delivery)
        return out

    def next_due(self) -> int | None:
        return self._held.next_due()

    def close(self) -> None:
        """The node's tally is next: what is still held is never delivered (measured -1)."""
        for held in self._held.drain():
            self.log.record(held.decision, NO_MEASUREMENT)
        self.closed = True


@dataclass
class RealtimeLinks:
    """A realtime node's modelled inputs: the message kinds its wiring puts on a channel,
    the receiver they go through, and the net reports of its decisions.

    ``robot``: the receiving robot (an agent's), the link of a message that names no robot
    (the state and r_k); other messages ride the link of the robot they carry.
    """

    receiver: RealtimeReceiver
    channels: Mapping[str, str]  # message kind -> the channel it rides
    robot: int | None = None
    clock: Callable[[], int] = time.time_ns

    @staticmethod
    def of(
        model: NetworkModel,
        speed: float,
        keys: Keys,
        member: str,
        channels: Mapping[str, str],
        robot: int | None = None,
        clock: Callable[[], int] = time.time_ns,
    ) -> RealtimeLinks:
        receiver = RealtimeReceiver(model, speed, NetLog(keys, member))
        return RealtimeLinks(receiver, channels, robot, clock)

    def link_of(self, message: Message) -> LinkName | None:
        channel = self.channels.get(message.kind)
        robot = getattr(message, "robot", self.robot)
        if channel is None or robot is None:
            return None
        return LinkName(channel, int(robot))

    def arrive(self, message: Message, stream: str) -> list[Delivery[Any]]:
        """A message as it comes in: what is delivered now (all of it, off the model)."""
        link = self.link_of(message)
        if link is None:
            return [Delivery(LinkName("", -1), message.header.tick, message)]
        header = message.header
        arrival = Arrival(link, header.tick, message, self.clock(), stream, header.stamp_ns)
        return self.receiver.arrive(arrival)

    def release(self) -> list[Delivery[Any]]:
        return self.receiver.release(self.clock())

    def hear(self, state: State, decisions: NeighbourDecisions) -> list[Delivery[Any]]:
        """The neighbour links into this robot (docs/latency.md, "The neighbour channel"):
        robot j's part of the world's state, per link lost or held for its drawn delay.
        Every link is decided and reported, a perfect one too: the analysis reads the age of
        the neighbour states each robot used from these reports."""
        receiver = self.receiver
        if receiver.closed:
            return []
        tick, now = state.header.tick, self.clock()
        decided = decisions.decide(tick, state.p)
        out: list[Delivery[Any]] = []
        senders, lost_ones = decisions.sender.tolist(), decided.lost.tolist()
        for sender, lost, delay_s in zip(senders, lost_ones, decided.delay_s.tolist(), strict=True):
            link = LinkName(NEIGHBOUR, sender)
            heard = HeardState(sender, tick, state.p[sender], state.v[sender])
            decision = Decision(link, tick, lost, round(delay_s / receiver.speed * 1e9))
            arrival = Arrival(link, tick, heard, now, stamp_ns=state.header.stamp_ns)
            out.extend(receiver.take(arrival, decision))
        return out

    def release_at(self) -> float | None:
        """The monotonic time the next held message falls due, or None."""
        due = self.receiver.next_due()
        if due is None:
            return None
        return time.monotonic() + (due - self.clock()) / 1e9

    def reports(self) -> list[Out]:
        """A full batch of decisions as net messages (none before BATCH)."""
        log = self.receiver.log
        return log.report(self.clock()) if log.full() else []

    def close(self) -> list[Out]:
        """Before the node's tally: every decision reported, the held ones as never released."""
        self.receiver.close()
        return self.receiver.log.report(self.clock())
