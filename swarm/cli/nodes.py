"""The distributed subcommands: router, world, agent, coordinator, record, run, compare.

Each ``_add_*`` declares its flags; handlers import their node lazily (``swarm --help`` stays
fast). Endpoints and the run id come from flags or, for containers, from ``SWARM_CONNECT``,
``SWARM_LISTEN`` and ``SWARM_RUN``, read when the command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from swarm.cli.args import (
    add_net_arguments,
    add_network_arguments,
    add_scenario_arguments,
    add_start_timeout,
    add_timing_arguments,
    formatter,
    run_with,
)


def _add_router(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "router",
        help="a Zenoh router for the nodes (no zenohd needed)",
        description=(
            "Run a Zenoh router in a Python session; nodes connect to it as clients.\n\n"
            "examples:\n  swarm router\n  swarm router --listen tcp/0.0.0.0:7447"
        ),
        formatter_class=formatter,
    )
    add_net_arguments(parser, run=False)

    run_with(parser, "swarm.cli.router:main")


def _add_world(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "world",
        help="the world node: physics, movers, sensing, slots, start barrier",
        description=(
            "The world process: eq. 1, the target and obstacles, and each robot's sensing.\n"
            "It serves the run's configuration and robot slots and starts once every\n"
            "agent, the coordinator and the recorder are up.\n\n"
            "examples:\n"
            "  swarm world paper-fig5 --run demo --connect tcp/HOST:7447\n"
            "  SWARM_RUN=demo swarm world paper-fig5 --mode realtime --speed 10"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser)
    add_network_arguments(parser)
    add_net_arguments(parser)
    add_timing_arguments(parser)
    parser.add_argument(
        "--no-recorder",
        action="store_true",
        help="do not wait for a recorder, and send no obstacles' truth (benchmarks)",
    )

    run_with(parser, "swarm.cli.node_world:main")


def _add_agent(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "agent",
        help="one robot's controller; claims a free slot unless --id is given",
        description=(
            "One robot's controller (eqs. 8-24). Without --id it claims a free robot slot\n"
            "from the world, so N identical replicas work.\n\n"
            "examples:\n  swarm agent --run demo\n  swarm agent --run demo --id 3"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("--id", type=int, metavar="I", help="robot slot to claim")
    add_net_arguments(parser)
    add_start_timeout(parser)

    run_with(parser, "swarm.cli.node_agent:main")


def _add_coordinator(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "coordinator",
        help="computes r_k^alpha from every robot's repulsion (eq. 19)",
        description="The coordinator (eqs. 19-21).\n\nexample:\n  swarm coordinator --run demo",
        formatter_class=formatter,
    )
    add_net_arguments(parser)
    add_start_timeout(parser)

    run_with(parser, "swarm.cli.node_coordinator:main")


def _add_record(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "record",
        help="record a run's messages into an MCAP trace",
        description=(
            "Subscribe to swarm/<run>/** and write the trace (readable by swarm analyze).\n\n"
            "example:\n  swarm record --run demo -o runs/demo.mcap"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("-o", "--output", metavar="FILE.mcap", help="trace (runs/NAME.mcap)")
    add_net_arguments(parser)
    add_start_timeout(parser)

    run_with(parser, "swarm.cli.node_record:main")


def _add_run(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "run",
        help="launch router, world, coordinator, N agents and the recorder as processes",
        description=(
            "Run the distributed swarm: router, world, coordinator, one process per robot\n"
            "and the recorder, each its own OS process. Shows progress, prefixes each node's\n"
            "log lines, and ends with the analysis summary.\n\n"
            "examples:\n"
            "  swarm run paper-fig5\n"
            "  swarm run paper-fig5 --mode realtime --speed 20 -o rt.mcap\n"
            "  swarm run paper-fig5 --robots 16 --duration 60\n"
            "  swarm run paper-fig5 --latency state=5ticks+-2ticks,loss=10% --seed 7"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser)
    add_network_arguments(parser)
    parser.add_argument("-o", "--output", metavar="FILE.mcap", help="trace (runs/NAME.mcap)")
    add_timing_arguments(parser)
    parser.add_argument("--run-id", help="run id for the key namespace (NAME-<random>)")
    parser.add_argument(
        "--connect", metavar="ENDPOINT",
        help="use this running router instead of starting one",
    )  # fmt: skip
    parser.add_argument(
        "--listen", metavar="ENDPOINT",
        help="where the started router listens (tcp/127.0.0.1:<free port>)",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-analysis", action="store_true", help="skip the analysis summary")

    run_with(parser, "swarm.cli.launcher:main")


def _add_compare(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "compare",
        help="largest deviation between two traces, and the first tick they differ",
        description=(
            "Compare two run traces tick by tick: positions, velocities, commands, r_k^alpha.\n"
            "Exit status 0 if no deviation exceeds --tolerance, 1 otherwise.\n\n"
            "example:\n  swarm compare runs/a.mcap runs/b.mcap --json"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("a", metavar="A.mcap")
    parser.add_argument("b", metavar="B.mcap")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument(
        "--tolerance", type=float, default=0.0, help="deviation that still counts as equal (0)"
    )

    run_with(parser, "swarm.analysis.compare:main")


def _add_fuzz(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "fuzz",
        help="send random and adversarial messages on every key of a running swarm",
        description=(
            "Put messages every node must reject on every key of a running swarm: random\n"
            "bytes, wrong fields and types, out-of-range and non-finite values, wrong\n"
            "senders, ticks past the run, oversized payloads, unknown keys. Prints the\n"
            "messages sent per key as one JSON line (docs/reliability.md).\n\n"
            "example:\n  swarm fuzz --connect tcp/127.0.0.1:7447 --run-id demo --count 10000"
        ),
        formatter_class=formatter,
    )
    add_net_arguments(parser, run=False)
    parser.add_argument("--run-id", "--run", dest="run", metavar="RUN_ID", required=True)
    parser.add_argument("--count", type=int, default=1000, help="messages to send (1000)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    run_with(parser, "swarm.cli.fuzz:main")


NODE_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_run,
    _add_router,
    _add_world,
    _add_agent,
    _add_coordinator,
    _add_record,
    _add_compare,
    _add_fuzz,
]
