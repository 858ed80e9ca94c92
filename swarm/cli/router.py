"""``swarm router``: a Zenoh router in a Python session, so a run needs no zenohd.

With ``--secure DIR`` it listens on mutual TLS only and enforces the run's ACL (one subject
per certificate, default deny; docs/security.md), so it needs the run id and N; every denied
attempt is a TRACE line of its log (on stdout)."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import zenoh

from swarm.cli.args import endpoints_from_args, environment
from swarm.cli.verbosity import errors_only
from swarm.config.errors import EXIT_INTERRUPTED, UserError
from swarm.transport.endpoints import ENV_RUN, Endpoints
from swarm.transport.security import ACL_LOG_FILTER, router_acl, tls_endpoint
from swarm.transport.session import open_session
from swarm.wire.keys import valid_run_id

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
ENV_ROBOTS = "SWARM_ROBOTS"


def secure_acl(args: argparse.Namespace, env: Mapping[str, str]) -> tuple[str, dict[str, Any]]:
    """The run id and ACL of ``--run-id`` (``SWARM_RUN``) with ``--robots`` (``SWARM_ROBOTS``)
    agents."""
    run = args.run_id or env.get(ENV_RUN)
    robots = args.robots if args.robots is not None else env.get(ENV_ROBOTS)
    if not run or robots is None:
        raise UserError(
            f"swarm router --secure builds the run's ACL: pass --run-id ID and --robots N "
            f"(or set {ENV_RUN} and {ENV_ROBOTS})"
        )
    if not valid_run_id(run):
        raise UserError(f"run id {run!r}: use 1-64 characters of [A-Za-z0-9_-]")
    try:
        n = int(robots)
    except ValueError:
        raise UserError(f"{ENV_ROBOTS}={robots!r}: not a number of robots") from None
    if n < 1:
        raise UserError(f"--robots {n}: a run has at least one robot")
    return run, router_acl(run, n)


def main(args: argparse.Namespace) -> int:
    # SIGINT and SIGTERM blocked before Zenoh starts its threads (they inherit the mask) and
    # taken with sigwait: with signal.pause() a signal that the kernel hands to a Zenoh
    # thread left the main thread paused for good (seen once: a router outliving a benchmark).
    stops = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    env = environment()
    net = replace(endpoints_from_args(args, env, mode="router"), identity="router")
    if not net.listen:
        net = replace(net, listen=(DEFAULT_LISTEN,))
    # never to itself (SWARM_CONNECT, set for a run's every node, names this router)
    net = replace(net, connect=tuple(e for e in net.connect if e not in net.listen))
    if args.log_denials and net.secure is None:
        raise UserError("--log-denials: only with --secure DIR")
    acl = None
    listening, profile = list(net.listen), ""
    if net.secure is not None:
        run, acl = secure_acl(args, env)
        profile = f" (secure profile: mTLS, the ACL of run {run})"
        # Zenoh's ACL decisions are TRACE events, one per message: only on request, since
        # formatting them costs a third of the run's throughput (docs/security.md).
        zenoh.init_log_from_env_or(ACL_LOG_FILTER if args.log_denials else "warn")
        try:
            listening = [tls_endpoint(e) for e in net.listen]
        except ValueError as exc:
            raise UserError(str(exc)) from None
    with errors_only(args.quiet):
        session = open_session(net, acl)
        try:
            print(
                f"router listening on {', '.join(listening)}{profile}", file=sys.stderr, flush=True
            )
            if args.verbose:
                for line in _details(net, acl):
                    print(line, file=sys.stderr, flush=True)
            received = signal.sigwait(stops)
        finally:
            session.close()
    return EXIT_INTERRUPTED if received == signal.SIGINT else 0


def _details(net: Endpoints, acl: dict[str, Any] | None) -> list[str]:
    """``-v``: the routers it meshes with, and the ACL it enforces."""
    lines = [f"router connects to {', '.join(net.connect) or 'no other router'}"]
    if acl is not None:
        lines.append(
            f"router ACL: default {acl['default_permission']}, {len(acl['rules'])} rules, "
            f"{len(acl['subjects'])} subjects (one per certificate), "
            f"{len(acl['policies'])} policies"
        )
    return lines
