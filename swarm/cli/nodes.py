"""The distributed subcommands: router, world, agent, coordinator, record, run, compare,
healthcheck.

Each ``_add_*`` declares its flags; handlers import their node lazily (``swarm --help`` stays
fast). Endpoints and the run id come from flags or, for containers, from ``SWARM_CONNECT``,
``SWARM_LISTEN`` and ``SWARM_RUN``, read when the command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from swarm.cli.args import (
    add_figure_style,
    add_live_argument,
    add_lowlatency,
    add_net_arguments,
    add_network_arguments,
    add_output,
    add_plots,
    add_router_timeout,
    add_run_id,
    add_scenario_arguments,
    add_secure_argument,
    add_start_timeout,
    add_timing_arguments,
    add_video_arguments,
    formatter,
    run_with,
)


def _add_router(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "router",
        help="a Zenoh router for the nodes (no zenohd needed)",
        description=(
            "Run a Zenoh router in a Python session; nodes connect to it as clients.\n\n"
            "examples:\n  swarm router\n  swarm router --listen tcp/0.0.0.0:7447\n"
            "  swarm router --secure certs --run-id demo --robots 4"
        ),
        formatter_class=formatter,
    )
    add_net_arguments(parser, run=False, router=True)
    add_run_id(parser, "with --secure: the run the ACL is for (env SWARM_RUN)")
    parser.add_argument(
        "--robots", type=int, metavar="N", help="with --secure: its agents (env SWARM_ROBOTS)"
    )
    parser.add_argument(
        "--log-denials", action="store_true",
        help="with --secure: log the ACL's decisions (Zenoh TRACE; costs throughput)",
    )  # fmt: skip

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
    parser.add_argument(
        "--cert", metavar="NAME",
        help="with --secure: this robot's certificate (agent-3 or DIR/agent-3.pem), which "
        "is its id (default agent-<--id>, or the one agent certificate in DIR)",
    )  # fmt: skip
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
    parser.add_argument(
        "--log-stdin",
        action="store_true",
        help="write the node log lines read on stdin (NS NODE TEXT, from swarm run) to /log",
    )
    parser.add_argument(
        "--part",
        type=int,
        metavar="N",
        help="the part number of this file if it joins a run under way (default 2; swarm run "
        "sets it when it restarts a recorder)",
    )
    add_live_argument(parser)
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
            "  swarm run paper-fig5 --plots runs/paper-fig5-plots --video fig5.mp4\n"
            "  swarm run paper-fig5 --mode realtime --speed 20 -o rt.mcap\n"
            "  swarm run paper-fig5 --robots 16 --duration 60\n"
            "  swarm run paper-fig5 --latency state=5ticks+-2ticks,loss=10% --seed 7\n"
            "  swarm run paper-fig5 --secure"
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
    add_secure_argument(parser, run=True)
    parser.add_argument(
        "--log-denials", action="store_true",
        help="with --secure: the router logs every access the ACL denies (costs throughput)",
    )  # fmt: skip
    add_lowlatency(parser)
    add_router_timeout(parser)
    parser.add_argument(
        "--restart", choices=("on-failure", "never"), default="on-failure",
        help="restart an agent, the coordinator or the recorder that dies during the run "
             "(on-failure: a non-zero exit or a signal; the router is restarted either way; "
             "docs/reliability.md)",
    )  # fmt: skip
    parser.add_argument(
        "--max-restarts", type=int, default=3, metavar="N",
        help="restarts per node at most (3)",
    )  # fmt: skip
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-analysis", action="store_true", help="skip the analysis summary")
    add_plots(parser, "analyse the trace and write its figures (as swarm analyze --plots) to DIR")
    add_figure_style(parser)
    add_live_argument(parser)
    add_video_arguments(parser)

    run_with(parser, "swarm.cli.launcher:main")


def _add_certs(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "certs",
        help="make the development CA and every node's certificate (the secure profile)",
        description=(
            "Write ca.pem, ca-key.pem and, per node (world, coordinator, recorder, router,\n"
            "agent-0 ... agent-{N-1}), NAME.pem and NAME-key.pem (mode 0600) into DIR. An\n"
            "existing CA in DIR is reused, so running it again rotates the node keys.\n"
            "See docs/security.md.\n\n"
            "examples:\n  swarm certs certs --robots 4\n"
            "  swarm certs certs --robots 4 --san router --san 10.0.0.7"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("dir", metavar="DIR", help="where the files go (made if missing)")
    parser.add_argument("--robots", type=int, required=True, metavar="N", help="agents")
    parser.add_argument("--days", type=int, default=90, help="node certificates' lifetime (90)")
    parser.add_argument(
        "--san", action="append", default=[], metavar="NAME",
        help="a DNS name or IP the router is reached by besides loopback; repeatable",
    )  # fmt: skip
    parser.add_argument("--new-ca", action="store_true", help="a new CA even if DIR has one")
    parser.add_argument(
        "--only", action="append", metavar="CN",
        help="re-issue only this node's certificate (e.g. agent-3); repeatable",
    )  # fmt: skip

    run_with(parser, "swarm.cli.certs:main")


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


def _add_healthcheck(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "healthcheck",
        help="exit 0 if a node's liveliness token is up (router: if it accepts a session)",
        description=(
            "Is a node of the run up? Exit status 0 if its liveliness token is up (the\n"
            "router: if a client session to it opens), 1 if not within --timeout. For\n"
            "container health checks (deploy/docker-compose.yml).\n\n"
            "examples:\n"
            "  swarm healthcheck router --connect tcp/127.0.0.1:7447\n"
            "  SWARM_RUN=demo swarm healthcheck world\n"
            "  SWARM_RUN=demo swarm healthcheck 'agent/*'      # any agent"
        ),
        formatter_class=formatter,
    )
    parser.add_argument(
        "member", help="router, world, coordinator, recorder, agent/I or agent/* (any agent)"
    )
    add_net_arguments(parser)
    parser.add_argument(
        "--timeout", type=float, default=3.0, metavar="S",
        help="seconds to wait for the session and the token (3)",
    )  # fmt: skip

    run_with(parser, "swarm.cli.healthcheck:main")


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
    add_net_arguments(parser)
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
    _add_healthcheck,
    _add_certs,
    _add_fuzz,
]
