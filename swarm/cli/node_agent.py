"""``swarm agent``: one robot's controller (agent.node) as its own process."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from agent.node import WIRING, Agent
from swarm.cli.args import endpoints_from_args, environment, run_from_args
from swarm.cli.node_output import node_session
from swarm.cli.verbosity import errors_only
from swarm.config.errors import EXIT_OK, UserError
from swarm.transport.endpoints import CONNECT_TIMEOUT_S, ENV_SECURE_DIR
from swarm.transport.loop import NodeFailure, drive, fetch_run, node_main, subscribe, wait_for
from swarm.transport.runtime import Runtime, log
from swarm.transport.security import robot_of_common_name
from swarm.wire.control import NO_FREE_SLOT
from swarm.wire.members import agent_name

CLAIM_QUERY_S = 2.0  # one slot-claim query; repeated until --start-timeout


def claim_slot(rt: Runtime, wanted: int | None, timeout: float, joining: bool = False) -> int:
    # The session id makes a repeated claim (after a late answer) return the same slot.
    body = {"robot": wanted, "claimant": str(rt.session.info.zid())}

    def ask() -> dict[str, Any] | str | None:
        answer = rt.query(rt.keys.slots(), body, CLAIM_QUERY_S)
        if joining and answer == NO_FREE_SLOT:
            return None  # a restart: the world frees the slot once it sees the old one gone
        return answer

    answer = wait_for(rt, ask, timeout, "the slot claim")
    robot = answer.get("robot")
    if isinstance(robot, bool) or not isinstance(robot, int) or robot < 0:
        raise NodeFailure(f"the world answered the slot claim with {answer!r}")
    return robot


def run_agent(rt: Runtime, wanted: int | None, start_timeout: float) -> int:
    # Shared keys first, so the subscriptions are in place before the token says "up".
    subscribe(rt, WIRING, None)
    rt.watch_members()
    config, joining = fetch_run(rt, start_timeout)
    robot = claim_slot(rt, wanted, start_timeout, joining)
    if robot >= config.scenario.n_robots:
        raise NodeFailure(f"slot {robot} is outside the run's {config.scenario.n_robots} robots")
    rt.member = agent_name(robot)
    subscribe(rt, WIRING, config, robot)
    rt.announce()
    joins = " (joining the run in progress)" if joining else ""
    log(rt.member, f"claimed robot slot {robot} of {config.scenario.n_robots}{joins}")
    agent = Agent(robot, rt.keys, config, rt.counters.sent, joining=joining)
    drive(rt, agent)
    log(rt.member, f"done; {rt.rejected_summary()}")
    return EXIT_OK


def robot_of_certificate(secure: str, cert: str | None, wanted: int | None) -> int:
    """Under the secure profile, the robot this agent is: its certificate's (``--cert
    agent-3`` or ``DIR/agent-3.pem``; without --cert, ``agent-<--id>``, else the one agent
    certificate in DIR). The router lets ``agent-i`` publish for robot i only, so a --id
    that disagrees is a usage error."""
    if cert is None and wanted is not None:
        return wanted
    if cert is None:
        found = sorted(
            p.name.removesuffix(".pem")
            for p in Path(secure).glob("agent-*.pem")
            if not p.name.endswith("-key.pem")
        )
        if len(found) != 1:
            raise UserError(
                f"--secure {secure}: {len(found)} agent certificates there; pass "
                "--cert agent-<i> (or --id I)"
            )
        cert = found[0]
    name = Path(cert).name.removesuffix(".pem")
    robot = robot_of_common_name(name)
    if robot is None:
        raise UserError(f"--cert {cert}: not an agent's certificate (agent-<i>)")
    if wanted is not None and wanted != robot:
        raise UserError(
            f"--id {wanted} disagrees with the certificate {name}: under --secure a robot's "
            "id is its certificate's"
        )
    return robot


def main(args: argparse.Namespace) -> int:
    env = environment()
    if args.id is not None and args.id < 0:
        raise UserError(f"--id {args.id}: robot ids start at 0")
    net = replace(
        endpoints_from_args(args, env), connect_timeout=min(args.start_timeout, CONNECT_TIMEOUT_S)
    )
    wanted = args.id
    if net.secure is not None:
        wanted = robot_of_certificate(net.secure, args.cert, args.id)
    elif args.cert is not None:
        raise UserError(f"--cert {args.cert}: only with --secure DIR (or {ENV_SECURE_DIR})")
    keys = run_from_args(args, env)
    member = "agent" if wanted is None else agent_name(wanted)
    net = replace(net, identity=member)
    with (
        errors_only(args.quiet),
        Runtime(net, keys, member) as rt,
        node_session(args.verbose, rt, net),
    ):
        return node_main(member, lambda: run_agent(rt, wanted, args.start_timeout))
