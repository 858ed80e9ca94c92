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


def robot_of_member(member: str) -> int | None:
    """The robot of an agent's member name (``agent/<i>``), or None for any other member."""
    prefix, _, robot = member.partition("/")
    if prefix != "agent" or not (robot.isascii() and robot.isdigit()):
        return None
    return int(robot)
