"""``swarm agent``: one robot's controller (agent.node) as its own process."""

from __future__ import annotations

import argparse
from dataclasses import replace

from agent.node import WIRING, Agent
from swarm.channel.inject import Injector
from swarm.channel.model import network_model
from swarm.cli.args import endpoints_from_args, environment, run_from_args
from swarm.config.errors import EXIT_OK, UserError
from swarm.transport.endpoints import CONNECT_TIMEOUT_S
from swarm.transport.loop import NodeFailure, drive, fetch_config, node_main, subscribe, wait_for
from swarm.transport.runtime import Runtime, log
from swarm.wire.members import agent_name

CLAIM_QUERY_S = 2.0  # one slot-claim query; repeated until --start-timeout


def claim_slot(rt: Runtime, wanted: int | None, timeout: float) -> int:
    # The session id makes a repeated claim (after a late answer) return the same slot.
    body = {"robot": wanted, "claimant": str(rt.session.info.zid())}
    answer = wait_for(
        rt, lambda: rt.query(rt.keys.slots(), body, CLAIM_QUERY_S), timeout, "the slot claim"
    )
    robot = answer.get("robot")
    if isinstance(robot, bool) or not isinstance(robot, int) or robot < 0:
        raise NodeFailure(f"the world answered the slot claim with {answer!r}")
    return robot


def run_agent(rt: Runtime, wanted: int | None, start_timeout: float) -> int:
    # Shared keys first, so the subscriptions are in place before the token says "up".
    subscribe(rt, WIRING, None)
    rt.watch_members()
    config = fetch_config(rt, start_timeout)
    robot = claim_slot(rt, wanted, start_timeout)
    if robot >= config.scenario.n_robots:
        raise NodeFailure(f"slot {robot} is outside the run's {config.scenario.n_robots} robots")
    rt.member = agent_name(robot)
    subscribe(rt, WIRING, config, robot)
    network = network_model(config.scenario)
    if config.mode == "realtime" and network.active:
        channels = frozenset({"state", "rk"})
        rt.use_channel_model(Injector(rt.keys, rt.member, network, config.speed, channels, robot))
    rt.announce()
    log(rt.member, f"claimed robot slot {robot} of {config.scenario.n_robots}")
    agent = Agent(robot, rt.keys, config, rt.counters.sent)
    drive(rt, agent)
    log(rt.member, f"done; {rt.rejected_summary()}")
    return EXIT_OK


def main(args: argparse.Namespace) -> int:
    env = environment()
    if args.id is not None and args.id < 0:
        raise UserError(f"--id {args.id}: robot ids start at 0")
    net = replace(
        endpoints_from_args(args, env), connect_timeout=min(args.start_timeout, CONNECT_TIMEOUT_S)
    )
    keys = run_from_args(args, env)
    member = "agent" if args.id is None else agent_name(args.id)
    with Runtime(net, keys, member) as rt:
        return node_main(member, lambda: run_agent(rt, args.id, args.start_timeout))
