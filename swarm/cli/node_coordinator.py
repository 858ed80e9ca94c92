"""``swarm coordinator``: eqs. 19-21 (coordinator.node) as its own process."""

from __future__ import annotations

import argparse
from dataclasses import replace

from coordinator.node import WIRING, Coordinator
from swarm.cli.args import endpoints_from_args, environment, run_from_args
from swarm.cli.node_output import node_session
from swarm.cli.verbosity import errors_only
from swarm.config.errors import EXIT_OK
from swarm.transport.endpoints import CONNECT_TIMEOUT_S
from swarm.transport.loop import drive, fetch_run, node_main, subscribe
from swarm.transport.runtime import Runtime, log
from swarm.wire.members import COORDINATOR


def run_coordinator(rt: Runtime, start_timeout: float) -> int:
    subscribe(rt, WIRING, None)
    rt.watch_members()
    config, joining = fetch_run(rt, start_timeout)
    subscribe(rt, WIRING, config)
    rt.announce()
    joins = ", joining the run in progress" if joining else ""
    log(COORDINATOR, f"up for {config.scenario.n_robots} robots ({config.mode}{joins})")
    drive(rt, Coordinator(rt.keys, config, rt.counters.sent, joining=joining))
    log(COORDINATOR, f"done; {rt.rejected_summary()}")
    return EXIT_OK


def main(args: argparse.Namespace) -> int:
    env = environment()
    net = replace(
        endpoints_from_args(args, env),
        connect_timeout=min(args.start_timeout, CONNECT_TIMEOUT_S),
        identity=COORDINATOR,
    )
    keys = run_from_args(args, env)
    with (
        errors_only(args.quiet),
        Runtime(net, keys, COORDINATOR) as rt,
        node_session(args.verbose, rt, net),
    ):
        return node_main(COORDINATOR, lambda: run_coordinator(rt, args.start_timeout))
