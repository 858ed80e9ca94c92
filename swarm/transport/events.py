"""What a node's loop receives: typed events, one class per kind of input."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import zenoh

from swarm.wire.messages import Message


@dataclass(frozen=True)
class Inbound:
    key: str
    message: Message
    payload: bytes
    recv_ns: int


@dataclass(frozen=True)
class Presence:
    member: str  # "world", "coordinator", "recorder", "agent/<i>"
    alive: bool


@dataclass(frozen=True)
class Request:
    """A query on one of the node's queryables; answer with :meth:`Runtime.reply`."""

    key: str
    body: dict[str, Any]
    query: zenoh.Query


@dataclass(frozen=True)
class Stop:
    signal: int


@dataclass(frozen=True)
class RouterLink:
    """The node's session lost its router (``up`` False) or has it back with every member
    that was there before (``up`` True, after ``away_s`` seconds; the runtime has resent
    this node's last message on each key by then). docs/reliability.md, "Router lost"."""

    up: bool
    away_s: float = 0.0


Event = Inbound | Presence | Request | Stop | RouterLink
