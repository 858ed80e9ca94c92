"""The channel model at a receiver: one interface, one implementation per mode.

A node that models a link hands every message it gets on that link to a :class:`Receiver`
as an :class:`Arrival` (link, send tick, message, when it came in) and gets back the
:class:`Delivery` of what the link has brought by then, in the receiver's own clock:

- :class:`LockstepReceiver`: the clock is the tick. The arrival of tick k steps the link's
  :class:`~swarm.channel.model.DelayLine` to k and delivers what the link holds at k: the
  newest message that has arrived by then (tick 0's, or another initial value, before any).
  The node's barrier still counts the raw arrival of tick k; only the value it then works
  from is the delivered one.
- :class:`~swarm.channel.realtime.RealtimeReceiver`: the clock is wall time. An arrival is
  decided (lost, or held for its drawn delay) and delivered when it is due.
- :class:`Direct`: no channel model (or a perfect one): every arrival is delivered at once.

A node keeps, per link, the newest delivered message by send tick (:class:`Latest`).
Which links a node models follows from its wiring: each input names the channel its messages
ride (``Input.channel``), and the link's robot is the message's robot, or the receiving
robot's for a message that names none (the state, r_k).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from swarm.channel.model import NO_MESSAGE, Inbox, NetworkModel

T = TypeVar("T")


@dataclass(frozen=True)
class LinkName:
    """One link of the channel model: a channel and the robot it carries messages of or to."""

    channel: str
    robot: int


@dataclass(frozen=True)
class Arrival(Generic[T]):
    """A message as it reaches its receiver.

    ``at`` is the receiver's clock when it came in: the tick (lockstep) or wall nanoseconds
    (realtime). ``stream`` names the sender's key: the messages one key carries in one tick
    are numbered for the draws (a realtime agent may publish twice for one state), so the
    state and sensing of one tick, on two keys, get the same decision. ``stamp_ns`` is the
    sender's wall stamp, for the latency measured at the delivery (realtime).
    """

    link: LinkName
    send_tick: int
    message: T
    at: int
    stream: str = ""
    stamp_ns: int = 0


@dataclass(frozen=True)
class Delivery(Generic[T]):
    """What a link hands to the node: a message and its send tick (``NO_MESSAGE``: nothing
    has arrived yet, and the message is the link's initial value)."""

    link: LinkName
    send_tick: int
    message: T


class Receiver(Protocol[T]):
    """The receiving end of a node's modelled links (one per node, all its links)."""

    def arrive(self, arrival: Arrival[T]) -> list[Delivery[T]]:
        """Take a message in; return what is delivered now."""
        ...

    def release(self, now: int) -> list[Delivery[T]]:
        """What falls due by ``now`` (the receiver's clock) of what it held."""
        ...

    def next_due(self) -> int | None:
        """When the next held message falls due (the receiver's clock); None: nothing held."""
        ...


class Direct(Generic[T]):
    """No channel model: every message is delivered as it arrives."""

    def arrive(self, arrival: Arrival[T]) -> list[Delivery[T]]:
        return [Delivery(arrival.link, arrival.send_tick, arrival.message)]

    def release(self, now: int) -> list[Delivery[T]]:
        return []

    def next_due(self) -> int | None:
        return None


@dataclass
class LockstepReceiver(Generic[T]):
    """Lockstep: per link, the value it holds at each tick (one arrival per link and tick,
    in tick order). ``initial(link)`` is what a link holds before anything has arrived
    (:data:`~swarm.channel.model.FIRST_MESSAGE`: tick 0's message, known to every robot)."""

    model: NetworkModel
    initial: Callable[[LinkName], T]
    _inboxes: dict[LinkName, Inbox] = field(init=False, default_factory=dict)

    def arrive(self, arrival: Arrival[T]) -> list[Delivery[T]]:
        link = arrival.link
        inbox = self._inboxes.get(link)
        if inbox is None:
            inbox = self._inboxes[link] = self.model.inbox(
                link.channel, link.robot, self.initial(link)
            )
        held, message = inbox.receive(arrival.send_tick, arrival.message)
        return [Delivery(link, held, message)]

    def release(self, now: int) -> list[Delivery[T]]:
        return []  # everything is delivered at the arrival of its link's tick

    def next_due(self) -> int | None:
        return None


@dataclass
class Latest(Generic[T]):
    """The newest message delivered on one link, by send tick (``initial`` before any)."""

    message: T
    send_tick: int = NO_MESSAGE

    def offer(self, delivery: Delivery[T]) -> bool:
        """Keep ``delivery`` if it is not older than what is held; whether it was kept."""
        if delivery.send_tick < self.send_tick:
            return False  # jitter released an older message after a newer one
        self.message, self.send_tick = delivery.message, delivery.send_tick
        return True
