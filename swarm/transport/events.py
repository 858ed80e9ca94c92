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


Event = Inbound | Presence | Request | Stop
