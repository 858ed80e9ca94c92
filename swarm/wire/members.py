"""The members of a run: the names each node publishes under and holds a liveliness token as.

A key's owner (``swarm/<run>/<owner>/...``, docs/protocol.md) is one of these, so the router's
ACL, the membership protocol and the sender field of every header use one spelling.
"""

from __future__ import annotations

WORLD = "world"
COORDINATOR = "coordinator"
RECORDER = "recorder"
ROUTER = "router"  # holds no token; named in fault events (docs/reliability.md)


def agent_name(robot: int) -> str:
    return f"agent/{robot}"


def robot_of(member: str) -> int | None:
    """The robot of an agent's member name (``agent/3`` -> 3); None for another member."""
    prefix, sep, robot = member.partition("/")
    return int(robot) if prefix == "agent" and sep and robot.isdigit() else None
