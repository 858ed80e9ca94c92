"""Wiring as data: which keys each node reads and writes, with which message type and handler.

Each node module declares one :class:`Wiring`. The Zenoh runtime subscribes from it
(:func:`phase_keys`), :class:`~swarm.transport.loop.Logic` dispatches by it, the in-process
composition routes by it, and a test checks docs/protocol.md's key table against it, so they
cannot disagree.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from swarm.config.channel import CHANNELS
from swarm.config.run import RunConfig
from swarm.transport.events import Inbound
from swarm.wire.keys import Keys
from swarm.wire.messages import KINDS, Message, Out

Handler = Callable[[Inbound], list[Out]]


@dataclass(frozen=True)
class Key:
    """A key of docs/protocol.md: the :class:`~swarm.wire.keys.Keys` method that builds it,
    and what that method takes: nothing, the node's robot, or the node's member name."""

    builder: str
    of: Literal["run", "robot", "member"] = "run"
    member: str | None = None  # ``of="member"``: this member's key, not the node's own

    def build(self, keys: Keys, robot: int | None = None, member: str = "") -> str:
        build: Callable[..., str] = getattr(keys, self.builder)
        if self.of == "run":
            return build()
        if self.of == "member":
            return build(self.member or member)
        if robot is None:
            raise ValueError(f"key {self.builder}: a per-robot key needs the node's robot")
        return build(robot)

    def pattern(self, member: str) -> str:
        """The key as docs/protocol.md writes it: ``<run>`` and ``<i>`` for the variables."""
        robot: Any = "<i>"  # the builders format the robot with f"{robot}"
        return self.build(Keys("RUN"), robot, member).replace("swarm/RUN/", "swarm/<run>/", 1)


def always(_config: RunConfig) -> bool:
    return True


@dataclass(frozen=True)
class Input:
    """One subscription: a key, the message type it carries, the handler that takes it.

    ``handler`` names a method of the node's logic, called with the typed message; with
    ``whole`` it gets the whole :class:`~swarm.transport.events.Inbound` instead (the recorder
    keeps payloads and receive times). ``when`` says whether a run's configuration needs the
    subscription at all (it is then made once the node has the configuration). ``channel``
    names the channel of the channel model its messages ride (swarm/config/channel.py
    ``CHANNELS``; docs/latency.md), None for a message the model leaves alone: the node's
    receiver models exactly the links of these channels (:func:`channels_of`).
    """

    key: Key
    message: type[Message] | None  # None: any kind (the recorder's swarm/<run>/**)
    handler: str
    whole: bool = False
    when: Callable[[RunConfig], bool] = always
    subscribe: bool = True  # False: the key is covered by another input's subscription
    channel: str | None = None


@dataclass(frozen=True)
class Output:
    """One key a node publishes on, with the message type it sends there."""

    key: Key
    message: type[Message]


@dataclass(frozen=True)
class Wiring:
    """A node's whole interface: what it reads, what it writes, what it answers."""

    member: str  # "world", "coordinator", "recorder" or "agent/<i>"
    inputs: tuple[Input, ...]
    outputs: tuple[Output, ...]
    serves: tuple[Key, ...] = ()  # queryables


def channels_of(wiring: Wiring) -> dict[str, str]:
    """Message kind -> the channel it rides, for the inputs of ``wiring`` that name one."""
    out: dict[str, str] = {}
    for item in wiring.inputs:
        if item.channel is not None:
            if item.channel not in CHANNELS or item.message is None:
                raise ValueError(f"{wiring.member}: {item.handler} on channel {item.channel!r}")
            out[item.message.kind] = item.channel
    return out


def phase_keys(
    wiring: Wiring, keys: Keys, config: RunConfig | None, robot: int | None = None
) -> list[str]:
    """The key expressions to subscribe in one phase of a node's start. Before the node has
    the run's configuration (``config`` None): the inputs every run needs that need no robot,
    so they are in place before anything is sent. After: its robot's own inputs, and those
    that this run's configuration asks for."""
    out = []
    for item in wiring.inputs:
        later = item.when is not always or item.key.of == "robot"  # needs the config or robot
        wanted = not later if config is None else later and item.when(config)
        if item.subscribe and wanted:
            out.append(item.key.build(keys, robot, wiring.member))
    return out


def handlers_of(logic: object, wiring: Wiring) -> dict[str, Handler]:
    """Message kind -> the handler of ``logic`` that the wiring names for it. A typed handler
    gets the message; a ``whole`` one the Inbound. A later input overrides an earlier one for
    its kind (the recorder's End and Tally inputs refine its any-kind input)."""
    out: dict[str, Handler] = {}
    for item in wiring.inputs:
        method = getattr(logic, item.handler)
        handler: Handler = method if item.whole else _typed(method)
        for kind in KINDS if item.message is None else (item.message.kind,):
            out[kind] = handler
    return out


def _typed(method: Callable[[Any], list[Out]]) -> Handler:
    def handler(event: Inbound) -> list[Out]:
        return method(event.message)

    return handler


def matches(key_expr: str, key: str) -> bool:
    """Whether a concrete ``key`` falls under ``key_expr`` (``*``: one chunk, ``**``: any
    number of chunks), as Zenoh matches the subscriptions made from a wiring."""
    return _match(key_expr.split("/"), key.split("/"))


def _match(pattern: list[str], chunks: list[str]) -> bool:
    if not pattern:
        return not chunks
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    return bool(chunks) and head in ("*", chunks[0]) and _match(rest, chunks[1:])


def subscribes(wiring: Wiring, keys: Keys, config: RunConfig, robot: int | None, key: str) -> bool:
    """Whether a node wired so (with its robot, in this run) receives a message on ``key``."""
    expressions = phase_keys(wiring, keys, None, robot) + phase_keys(wiring, keys, config, robot)
    return any(matches(expression, key) for expression in expressions)
