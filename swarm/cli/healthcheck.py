"""``swarm healthcheck MEMBER``: is a node up? For container health checks.

A node is healthy when its liveliness token ``swarm/<run>/alive/<member>`` (docs/protocol.md)
is up; the router is healthy when a client session to it opens. Exit status 0 healthy, 1 not,
2 usage. Endpoint and run id as for the nodes: ``--connect`` / ``SWARM_CONNECT`` and the run
id flag / ``SWARM_RUN``. ``SWARM_LISTEN`` is ignored, so the check can run inside the
router's container (whose ``SWARM_LISTEN`` is the router's own port).

``agent/*`` is healthy when any agent's token is up: identical replicas claim their slot at
run time, and a token does not say whose session declared it.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from swarm.cli.args import endpoints_from_args, environment, run_from_args
from swarm.config.errors import UserError
from swarm.transport.endpoints import Endpoints
from swarm.transport.session import open_session
from swarm.wire.keys import Keys
from swarm.wire.members import COORDINATOR, RECORDER, WORLD, agent_name

ROUTER = "router"
ANY_AGENT = "agent/*"
MEMBERS = f"{ROUTER}, {WORLD}, {COORDINATOR}, {RECORDER}, agent/I or {ANY_AGENT} (any agent)"


def token_key(member: str, keys: Keys) -> str:
    """The key expression of ``member``'s liveliness token; UserError if no such member."""
    if member in (WORLD, COORDINATOR, RECORDER):
        return keys.alive(member)
    if member == ANY_AGENT:
        return keys.alive_agents()
    robot = member.removeprefix("agent/")
    if member.startswith("agent/") and robot.isascii() and robot.isdigit():
        return keys.alive(agent_name(int(robot)))
    raise UserError(f"healthcheck: unknown member {member!r}; expected {MEMBERS}")


def check(member: str, net: Endpoints, keys: Keys | None, timeout: float) -> tuple[bool, str]:
    """(healthy, what was found), within about ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    key = None if member == ROUTER or keys is None else token_key(member, keys)
    where = ", ".join(net.connect)
    # A client that tries to reach its router for the whole timeout.
    net = dataclasses.replace(net, mode="client", connect_timeout=timeout)
    try:
        session = open_session(net)
    except UserError as exc:
        return False, str(exc)
    try:
        if key is None:
            return True, f"router at {where} accepts sessions"
        remaining = max(0.1, deadline - time.monotonic())
        found = sorted(
            str(reply.ok.key_expr)
            for reply in session.liveliness().get(key, timeout=remaining)
            if reply.ok is not None
        )
    finally:
        session.close()
    if found:
        members = [keys.member_of_alive(name) or name for name in found] if keys else found
        return True, f"up: {', '.join(members)}"
    return False, f"no liveliness token {key} at {where}"


def main(args: argparse.Namespace) -> int:
    env = environment()
    member: str = args.member
    keys = None if member == ROUTER else run_from_args(args, env)
    if keys is not None:
        token_key(member, keys)  # a usage error before any session
    net = endpoints_from_args(args, env)
    # Only an explicit --listen: the environment's SWARM_LISTEN is a node's, not the check's.
    net = dataclasses.replace(net, listen=tuple(args.listen or ()))
    started = time.monotonic()
    healthy, what = check(member, net, keys, args.timeout)
    if args.quiet:  # the exit status says it
        return 0 if healthy else 1
    print(f"healthcheck {member}: {what}", file=sys.stdout if healthy else sys.stderr, flush=True)
    if args.verbose:
        where = ", ".join(net.connect) or "-"
        token = "" if keys is None else f", token {token_key(member, keys)}"
        print(
            f"healthcheck {member}: looked at {where}{token}; "
            f"{time.monotonic() - started:.2f} s of at most {args.timeout:g} s"
        )
    return 0 if healthy else 1
