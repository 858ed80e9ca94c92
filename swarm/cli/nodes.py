"""The distributed subcommands: router, world, agent, coordinator, record, run, compare.

Each ``_add_*`` declares its flags; handlers import their node lazily (``swarm --help`` stays
fast). Endpoints and the run id come from flags or, for containers, from ``SWARM_CONNECT``,
``SWARM_LISTEN`` and ``SWARM_RUN``, read when the command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from swarm.cli.args import (
    add_figure_style,
    add_lowlatency,
    add_net_arguments,
    add_network_arguments,
    add_output,
    add_plots,
    add_run_id,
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
    add_net_arguments(parser, run=False, router=True)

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
            "  swarm world paper-fig5 --run-id demo --connect tcp/HOST:7447\n"
            "  SWARM_RUN=demo swarm world paper-fig5 --mode realtime --speed 10"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser)
    add_network_arguments(parser)
    add_net_arguments(parser)
    add_timing_arguments(parser)
    parser.add_argument(
        "--progress-lines", action="store_true",
        help="print machine-readable progress lines (@progress TICK T) on stdout, for "
        "a launcher (swarm run passes it)",
    )  # fmt: skip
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
            "examples:\n  swarm agent --run-id demo\n  swarm agent --run-id demo --id 3"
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
        description="The coordinator (eqs. 19-21).\n\nexample:\n  swarm coordinator --run-id demo",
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
            "example:\n  swarm record --run-id demo -o runs/demo.mcap"
        ),
        formatter_class=formatter,
    )
    add_output(parser, "FILE.mcap", "trace (runs/NAME.mcap)")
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
            "  swarm run paper-fig5 --plots runs/paper-fig5-plots\n"
            "  swarm run paper-fig5 --mode realtime --speed 20 -o rt.mcap\n"
            "  swarm run paper-fig5 --robots 16 --duration 60\n"
            "  swarm run paper-fig5 --latency state=5ticks+-2ticks,loss=10% --seed 7"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser)
    add_network_arguments(parser)
    add_output(parser, "FILE.mcap", "trace (runs/NAME.mcap)")
    add_timing_arguments(parser)
    add_run_id(parser, "run id: the key namespace swarm/RUN_ID/** (NAME-<random>)")
    parser.add_argument(
        "--connect", metavar="ENDPOINT",
        help="use this running router instead of starting one",
    )  # fmt: skip
    parser.add_argument(
        "--listen", metavar="ENDPOINT",
        help="where the started router listens (tcp/127.0.0.1:<free port>)",
    )  # fmt: skip
    add_lowlatency(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-analysis", action="store_true", help="skip the analysis summary")
    add_plots(parser, "analyse the trace and write its figures (as swarm analyze --plots) to DIR")
    add_figure_style(parser)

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
    parser.add_argument("a", metavar="A.mcap", help="the first trace")
    parser.add_argument("b", metavar="B.mcap", help="the second trace")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument(
        "--tolerance", type=float, default=0.0, help="deviation that still counts as equal (0)"
    )

    run_with(parser, "swarm.analysis.compare:main")


NODE_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_run,
    _add_router,
    _add_world,
    _add_agent,
    _add_coordinator,
    _add_record,
    _add_compare,
]
