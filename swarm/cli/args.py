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
from collections.abc import Callable, Mapping, Sequence

from swarm.config.channel import LINK_CHANNELS
from swarm.config.errors import UserError
from swarm.config.scenario import (
    LoadedScenario,
    builtin_names,
    load_scenario,
    with_network_flags,
)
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


def completes(action: argparse.Action, completer: Callable[..., list[str]]) -> None:
    """Tab completion for ``action``: argcomplete reads the action's ``completer``."""
    vars(action)["completer"] = completer


def complete_scenario(prefix: str, **_: object) -> list[str]:
    """Tab completion of a scenario: the built-in names, and the TOML files and folders
    that start with ``prefix`` (argcomplete calls it)."""
    names = [name for name in builtin_names() if name.startswith(prefix)]
    folder, _slash, start = prefix.rpartition("/")
    try:
        entries = sorted(os.scandir(folder or "."), key=lambda e: e.name)
    except OSError:
        entries = []
    for entry in entries:
        if not entry.name.startswith(start) or entry.name.startswith("."):
            continue
        path = f"{folder}/{entry.name}" if folder else entry.name
        if entry.is_dir():
            names.append(path + "/")
        elif entry.name.endswith(".toml"):
            names.append(path)
    return names


def complete_latency(prefix: str, **_: object) -> list[str]:
    """Tab completion of ``--latency``: a channel (``state=``, ``rk@``...), not a file."""
    options = [f"{channel}{sep}" for channel in LINK_CHANNELS for sep in ("=", "@")]
    return [option for option in options if option.startswith(prefix)]


def add_scenario_arguments(parser: argparse.ArgumentParser, robots_list: bool = False) -> None:
    """The scenario and its overrides; ``robots_list``: ``--robots`` takes a list (a sweep
    axis, parsed by the command) instead of one count."""
    scenario = parser.add_argument(
        "scenario", help="a built-in scenario name or a path to a TOML file"
    )
    completes(scenario, complete_scenario)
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
    latency = parser.add_argument(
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
    completes(latency, complete_latency)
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


def video_size(text: str) -> tuple[int, int]:
    """``--video-size WxH``: even pixel counts from 64 to 7680 (H.264's chroma is halved)."""
    width, _, height = text.lower().partition("x")
    if not (width.isdigit() and height.isdigit()):
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 960x540")
    size = (int(width), int(height))
    if not all(64 <= side <= 7680 for side in size):
        raise argparse.ArgumentTypeError(f"{text!r}: each side from 64 to 7680 pixels")
    return size


def add_video_arguments(parser: argparse.ArgumentParser) -> None:
    """``--video`` and how it is filmed (``swarm.analysis.video``): analyze, simulate, run."""
    group = parser.add_argument_group("video")
    group.add_argument(
        "--video",
        metavar="FILE.mp4|FILE.gif",
        help="film the run: robots, alpha-links, trails, obstacles with r^beta, the target, "
        "t and r_k^alpha (ffmpeg from the imageio-ffmpeg package)",
    )
    group.add_argument(
        "--fps", type=positive, default=25.0, metavar="N", help="video frames per second (25)"
    )
    group.add_argument(
        "--video-speed",
        type=positive,
        metavar="X",
        help="sim seconds per video second (the whole run in 20 s of video)",
    )
    group.add_argument(
        "--video-size",
        type=video_size,
        default=(960, 540),
        metavar="WxH",
        help="frame size in pixels (960x540)",
    )
    group.add_argument(
        "--video-view",
        choices=("follow", "whole"),
        default="follow",
        help="follow: the camera on the swarm's centroid, the field in an inset; "
        "whole: the whole field (follow)",
    )


def check_video_path(args: argparse.Namespace) -> None:
    """A bad ``--video`` file name fails before anything runs (one line, status 2)."""
    video = getattr(args, "video", None)
    if video is not None and not video.lower().endswith((".mp4", ".gif")):
        raise UserError(f"--video {video}: the file must end in .mp4 or .gif")


_NODE_QUIET = "only errors (one line each); the exit status says the rest"
_NODE_VERBOSE = (
    "also the session (endpoints, run, profile) at the start and the messages sent and "
    "received per key at the end"
)
# The one -q/-v contract (docs/cli.md, "Output"): what each command leaves out with -q and
# adds with -v, as its --help says it. Errors are always one line on stderr, status 2.
VERBOSITY: dict[str, tuple[str, str]] = {
    "scenarios": ("only the names, one a line", "also each scenario's file"),
    "simulate": (
        "nothing but errors: no progress bar, no summary",
        "also the run's settings before it starts, and the trace's messages per channel",
    ),
    "analyze": (
        "nothing but errors and the --json document: no summary, no notes",
        "also the trace's messages per channel",
    ),
    "convert": ("nothing but errors", "also each channel with its schema and messages"),
    "sweep": (
        "nothing but errors and the --json document: no progress bar, no table",
        "also the command that reruns each point alone",
    ),
    "theory": (
        "nothing but errors and the --json document: no table, no plots line",
        "also the scenario as resolved before the undelayed run starts",
    ),
    "run": (
        "nothing but errors, with a failing node's last lines",
        "also each node's command line and its -v lines; the progress as lines",
    ),
    "router": (_NODE_QUIET, "also the endpoints it connects to and the ACL's rules"),
    "world": (_NODE_QUIET, _NODE_VERBOSE),
    "agent": (_NODE_QUIET, _NODE_VERBOSE),
    "coordinator": (_NODE_QUIET, _NODE_VERBOSE),
    "record": (_NODE_QUIET, _NODE_VERBOSE),
    "compare": (
        "nothing but errors and the --json document: the exit status says (0 equal, 1 different)",
        "also each trace's scenario, run id and producer",
    ),
    "healthcheck": (
        "nothing: the exit status says (0 up, 1 not)",
        "also where it looked and how long the check took",
    ),
    "certs": ("nothing but errors", "also each file written"),
    "fuzz": ("nothing but errors: no report", "also the messages sent per key, a line each"),
    "completion": ("the shell code only (as without it)", "the shell code only (as without it)"),
}


def add_verbosity(parser: argparse.ArgumentParser, command: str) -> None:
    """``-q/--quiet`` and ``-v/--verbose``, on every command (``swarm`` adds them), with the
    command's row of :data:`VERBOSITY` as their help."""
    quiet, verbose = VERBOSITY[command]
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-q", "--quiet", action="store_true", help=quiet)
    group.add_argument("-v", "--verbose", action="store_true", help=verbose)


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
        "--speed",
        type=positive,
        metavar="X",
        help="realtime: sim seconds per wall second (1); lockstep: at most that, e.g. 1 to "
        "watch a live view at the wall clock's pace (default: as fast as it can)",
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


def paced_speed(speed: float | None, dt: float, peer_timeout: float) -> None:
    """A lockstep ``--speed`` must leave a tick's wait well inside the peers' patience:
    a node gives up on a peer silent for ``--peer-timeout``."""
    if speed is not None and dt / speed > peer_timeout / 2:
        raise UserError(
            f"--speed {speed:g}: one tick of {dt:g} s would take {dt / speed:g} s of wall "
            f"time, more than half of --peer-timeout ({peer_timeout:g} s)"
        )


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
