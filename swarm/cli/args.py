"""Every flag group of the command line, defined once, and what the flags turn into.

The node commands, ``swarm run`` and ``swarm sweep`` all take their shared flags from here,
and :func:`node_argv` is the one place that turns a run's settings back into a node's argv.
Endpoints and the run id also come from ``SWARM_CONNECT``, ``SWARM_LISTEN`` and ``SWARM_RUN``
(for containers), read when a command runs, never at import time.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import secrets
import sys
from collections.abc import Mapping, Sequence

from swarm.config.errors import UserError
from swarm.config.scenario import LoadedScenario, load_scenario, with_network_flags
from swarm.transport.endpoints import (
    DEFAULT_ROUTER,
    ENV_CONNECT,
    ENV_LISTEN,
    ENV_LOWLATENCY,
    ENV_ROUTER_TIMEOUT,
    ENV_RUN,
    ENV_SECURE_DIR,
    ROUTER_TIMEOUT_S,
    Endpoints,
)
from swarm.wire.keys import Keys, valid_run_id

START_TIMEOUT_S = 60.0
PEER_TIMEOUT_S = 10.0


def environment() -> Mapping[str, str]:
    """The process environment; read only in a command's handler, never at import time."""
    return os.environ


def formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32)


def run_with(parser: argparse.ArgumentParser, target: str) -> None:
    """Make ``target`` (``module:function``, called with the parsed args) the subcommand's
    handler; the module is imported only when that subcommand runs, so ``swarm --help`` and
    the light commands start without numpy, zenoh or mcap."""
    module, _, function = target.partition(":")

    def handler(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module), function)(args)

    parser.set_defaults(handler=handler)


def add_scenario_arguments(parser: argparse.ArgumentParser, robots_list: bool = False) -> None:
    """The scenario and its overrides; ``robots_list``: ``--robots`` takes a list (a sweep
    axis, parsed by the command) instead of one count."""
    parser.add_argument("scenario", help="a built-in scenario name or a path to a TOML file")
    parser.add_argument("--duration", type=float, metavar="S", help="override sim.duration")
    if robots_list:
        parser.add_argument(
            "--robots",
            metavar="LIST",
            help="robot counts to sweep, e.g. 4,6,8 (each scales the scenario as --robots N does)",
        )
    else:
        parser.add_argument(
            "--robots", type=int, metavar="N", help="scale the scenario to N robots"
        )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override any scenario value (VALUE is TOML); repeatable",
    )


def add_network_arguments(parser: argparse.ArgumentParser) -> None:
    """``--latency`` and ``--seed``: the channel model (docs/latency.md), for every command
    that runs a scenario."""
    parser.add_argument(
        "--latency",
        action="append",
        default=[],
        metavar="CHANNEL=SPEC",
        help=(
            "delay/jitter/loss/blackouts on a channel (state, repulsion, rk, command, "
            "neighbour; CHANNEL@N for robot N, neighbour@I:J for robot I's view of robot J), "
            "e.g. state=50ms+-10ms,loss=2%%  rk=3ticks  command=20ms+-5ms:normal  "
            "state=loss=ge:0.05/0.5  neighbour=25ticks,blackout=0.05/s:2s; replaces that key "
            "of [network]; repeatable"
        ),
    )
    parser.add_argument(
        "--seed", type=int, metavar="S", help="seed of the channel model's draws (network.seed)"
    )


def scenario_from_args(args: argparse.Namespace) -> LoadedScenario:
    """The scenario that the flags of :func:`add_scenario_arguments` and
    :func:`add_network_arguments` describe; raises ScenarioError naming the bad flag."""
    loaded = load_scenario(args.scenario, args.set, args.robots, args.duration)
    return with_network_flags(loaded, args.latency, args.seed)


def default_run_id(name: str) -> str:
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in name)[:40] or "run"
    return f"{safe}-{secrets.token_hex(3)}"


def run_id_from_args(args: argparse.Namespace, loaded: LoadedScenario) -> str:
    """``--run-id``, or a fresh one named after the scenario."""

    run_id = args.run_id or default_run_id(loaded.scenario.meta.name)
    if not valid_run_id(run_id):
        raise UserError(f"--run-id {run_id!r}: use 1-64 characters of [A-Za-z0-9_-]")
    return run_id


def add_run_id(parser: argparse.ArgumentParser, help: str) -> None:
    """``--run-id``: the key namespace; ``--run`` is its hidden, older spelling."""
    parser.add_argument("--run-id", metavar="RUN_ID", help=help)
    parser.add_argument("--run", dest="run_id", metavar="RUN_ID", help=argparse.SUPPRESS)


def add_output(
    parser: argparse.ArgumentParser, metavar: str, help: str, dest: str = "output"
) -> None:
    """``-o/--output``: where a command writes its result."""
    parser.add_argument("-o", "--output", dest=dest, metavar=metavar, help=help)


def add_plots(parser: argparse.ArgumentParser, help: str, metavar: str = "DIR") -> None:
    """``--plots DIR``: where a command writes its figures."""
    parser.add_argument("--plots", metavar=metavar, help=help)


def add_figure_style(parser: argparse.ArgumentParser) -> None:
    """``--format`` and ``--no-title``: how ``--plots`` writes the figures."""
    parser.add_argument(
        "--format", choices=("png", "pdf", "svg"), default="png",
        help="the figures' file format (png)",
    )  # fmt: skip
    parser.add_argument(
        "--no-title", action="store_true", help="figures without titles (for a caption)"
    )


def add_verbosity(parser: argparse.ArgumentParser) -> None:
    """``-q/--quiet`` and ``-v/--verbose``, on every command (``swarm`` adds them)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "-q", "--quiet", action="store_true",
        help="no progress bar and no summary: only errors (and what --json asks for)",
    )  # fmt: skip
    group.add_argument(
        "-v", "--verbose", action="store_true",
        help="more detail (swarm run: each node's command line, the progress as lines)",
    )  # fmt: skip


def add_lowlatency(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--lowlatency",
        action="store_true",
        help="Zenoh's low-latency transport; every node of a run must agree "
        f"(env {ENV_LOWLATENCY}=1)",
    )


def add_net_arguments(
    parser: argparse.ArgumentParser, *, run: bool = True, router: bool = False
) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=(
            "another router to mesh with, e.g. tcp/HOST:7447 (env "
            f"{ENV_CONNECT}, comma-separated); repeatable"
            if router
            else f"router endpoint, e.g. tcp/HOST:7447 (env {ENV_CONNECT}, comma-separated; "
            f"default {DEFAULT_ROUTER}); repeatable"
        ),
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on (env {ENV_LISTEN}); repeatable",
    )
    add_lowlatency(parser)
    if not router:
        add_router_timeout(parser)
    if run:
        add_run_id(parser, f"run id: the key namespace swarm/RUN_ID/** (env {ENV_RUN})")
    add_secure_argument(parser)


def add_router_timeout(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--router-timeout", type=positive, metavar="S",
        help="seconds a running node waits for its lost router to come back, then fails "
        f"(env {ENV_ROUTER_TIMEOUT}; {ROUTER_TIMEOUT_S:g})",
    )  # fmt: skip


def add_secure_argument(parser: argparse.ArgumentParser, *, run: bool = False) -> None:
    """``--secure DIR``: the secure profile (mTLS and the router's ACL, docs/security.md).
    ``run``: ``swarm run``'s form, where DIR is optional (certificates made for the run)."""
    if run:
        parser.add_argument(
            "--secure", nargs="?", const="", metavar="DIR",
            help="the secure profile: mTLS, a router ACL per node; certificates from DIR "
            "(swarm certs), else made for this run in a temporary directory",
        )  # fmt: skip
        return
    parser.add_argument(
        "--secure", metavar="DIR",
        help=f"the secure profile: mTLS with this node's certificate from DIR (env "
        f"{ENV_SECURE_DIR}; made by swarm certs)",
    )  # fmt: skip


def _split(value: str | None) -> tuple[str, ...]:
    return tuple(part.strip() for part in (value or "").split(",") if part.strip())


def endpoints_from_args(
    args: argparse.Namespace, env: Mapping[str, str], mode: str = "client"
) -> Endpoints:
    connect = tuple(args.connect or ()) or _split(env.get(ENV_CONNECT))
    listen = tuple(args.listen or ()) or _split(env.get(ENV_LISTEN))
    if mode == "client" and not connect:
        connect = (DEFAULT_ROUTER,)
    # Off by default: it cannot fragment, so a message over one 64 KiB batch (a large realtime
    # net report) would be lost; measurements in docs/protocol.md, "QoS".
    lowlatency = args.lowlatency or env.get(ENV_LOWLATENCY, "0") in ("1", "true")
    for endpoint in connect + listen:
        if "/" not in endpoint:
            raise UserError(f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/HOST:7447")
    secure = args.secure or env.get(ENV_SECURE_DIR) or None
    router_timeout = getattr(args, "router_timeout", None)
    if router_timeout is None:
        try:
            router_timeout = positive(env.get(ENV_ROUTER_TIMEOUT, repr(ROUTER_TIMEOUT_S)))
        except argparse.ArgumentTypeError as exc:
            raise UserError(f"{ENV_ROUTER_TIMEOUT}: {exc}") from None
    return Endpoints(
        mode, connect, listen, lowlatency, secure=secure, router_timeout=router_timeout
    )


def run_from_args(args: argparse.Namespace, env: Mapping[str, str]) -> Keys:
    run = args.run_id or env.get(ENV_RUN)
    if not run:
        raise UserError(f"no run id: pass --run-id RUN_ID or set {ENV_RUN}")
    if not valid_run_id(run):
        raise UserError(f"run id {run!r}: use 1-64 characters of [A-Za-z0-9_-]")
    return Keys(run)


LIVE_DEFAULT = "127.0.0.1:8765"


def add_live_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live", nargs="?", const=LIVE_DEFAULT, metavar="HOST:PORT",
        help=f"serve the scene, summary and logs to Foxglove over WebSocket ({LIVE_DEFAULT})",
    )  # fmt: skip


def live_address(value: str) -> tuple[str, int]:
    """``HOST:PORT`` of ``--live``; a bad one is a UserError."""
    host, _, port = value.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise UserError(f"--live {value!r}: expected HOST:PORT, e.g. {LIVE_DEFAULT}")
    return host, int(port)


def positive(text: str) -> float:
    """A flag's number of seconds, Hz or ratio: finite and > 0 (NaN, inf, 0 and -1 would
    make a wait that never ends or never starts)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive finite number")
    return value


def add_start_timeout(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--start-timeout", type=positive, default=START_TIMEOUT_S, metavar="S",
        help=f"seconds to wait for the world at the start ({START_TIMEOUT_S:g})",
    )  # fmt: skip


def add_timing_arguments(parser: argparse.ArgumentParser) -> None:
    """The run's time mode and timeouts: ``swarm world`` and ``swarm run`` take the same."""
    parser.add_argument(
        "--mode", choices=("lockstep", "realtime"), default="lockstep",
        help="lockstep: every tick waits for every node; realtime: the wall clock (lockstep)",
    )  # fmt: skip
    parser.add_argument(
        "--speed", type=positive, default=1.0, help="realtime: sim seconds per wall second (1)"
    )
    parser.add_argument(
        "--agent-rate",
        type=positive,
        metavar="HZ",
        help="realtime: agent rate, Hz of sim time (1/dt)",
    )
    parser.add_argument(
        "--coordinator-rate", type=positive, metavar="HZ", help="realtime: coordinator rate (1/dt)"
    )
    parser.add_argument(
        "--start-timeout", type=positive, default=START_TIMEOUT_S, metavar="S",
        help=f"seconds to wait for every member at the start ({START_TIMEOUT_S:g})",
    )  # fmt: skip
    parser.add_argument(
        "--peer-timeout", type=positive, default=PEER_TIMEOUT_S, metavar="S",
        help="seconds a running node waits for a silent peer before it stops the run "
        f"({PEER_TIMEOUT_S:g})",
    )  # fmt: skip


def node_argv(*args: str) -> list[str]:
    """The argv of a ``swarm`` subcommand as its own process (the launcher's nodes, a
    realtime sweep's runs)."""
    return [sys.executable, "-m", "swarm.cli", *args]


def scenario_argv(
    scenario: str,
    overrides: Sequence[str] = (),
    robots: int | None = None,
    duration: float | None = None,
    latency: Sequence[str] = (),
    seed: int | None = None,
) -> list[str]:
    """The flags of :func:`add_scenario_arguments` and :func:`add_network_arguments` that
    give a child process the same scenario (``repr`` keeps every float's bits)."""
    out = [scenario, *(f"--set={s}" for s in overrides)]
    if robots is not None:
        out.append(f"--robots={robots}")
    if duration is not None:
        out.append(f"--duration={duration!r}")
    out.extend(f"--latency={flag}" for flag in latency)
    if seed is not None:
        out.append(f"--seed={seed}")
    return out
