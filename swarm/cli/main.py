# PYTHON_ARGCOMPLETE_OK
"""The ``swarm`` command line.

Each subcommand is a small ``add_*`` function that declares its arguments and a handler;
handlers import their modules lazily so ``swarm --help`` stays fast. Any user error is one
line on stderr and exit status 2; Ctrl-C is exit status 130.
"""

from __future__ import annotations

import argparse
import difflib
import faulthandler
import os
import re
import signal
import sys
from collections.abc import Callable, Sequence

from swarm.cli.args import (
    add_figure_style,
    add_live_argument,
    add_network_arguments,
    add_output,
    add_plots,
    add_run_id,
    add_scenario_arguments,
    add_verbosity,
    add_video_arguments,
    complete_latency,
    completes,
    formatter,
    positive,
    run_with,
)
from swarm.cli.nodes import NODE_COMMANDS
from swarm.config.errors import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, EXIT_USAGE, UserError
from swarm.config.scenario import (
    ScenarioError,
    builtin_names,
    builtin_path,
    builtin_text,
    load_scenario,
)

_INVALID_CHOICE = re.compile(r"invalid choice: '(?P<given>[^']*)' \(choose from (?P<valid>.*)\)")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is a single line, with the nearest valid spelling of a
    mistyped flag, command or choice."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}{self._hint(message)} (see --help)\n")

    def _hint(self, message: str) -> str:
        match = _INVALID_CHOICE.search(message)
        if match is not None:
            valid = [v.strip(" '") for v in match["valid"].split(",")]
            return _nearest(match["given"], valid)
        return ""


def parse(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """``parser.parse_args``, but flags no command knows are reported by the command (its
    ``prog`` and usage), with the nearest flag it does know."""
    args, extras = parser.parse_known_args(argv)
    if extras:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        command = sub.choices.get(getattr(args, "command", ""), parser)
        flags = [o for a in command._actions for o in a.option_strings if o.startswith("--")]
        first = next((e.split("=", 1)[0] for e in extras if e.startswith("-")), "")
        command.error(f"unrecognized arguments: {' '.join(extras)}{_nearest(first, flags)}")
    return args


def _nearest(given: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(given, valid, n=1, cutoff=0.6) if given else []
    return f"; did you mean {close[0]}?" if close else ""


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios",
        description=(
            "List the built-in scenarios, one line each, or print one's TOML (a start for\n"
            "your own; every key: docs/scenarios.md).\n\n"
            "examples:\n  swarm scenarios\n  swarm scenarios --show paper-fig5 > my.toml"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("--show", metavar="NAME", help="print the built-in scenario NAME's TOML")

    def handler(args: argparse.Namespace) -> int:
        if args.show is not None:
            print(builtin_text(args.show), end="")
            return 0

        for name in builtin_names():
            if args.quiet:  # names only: for scripts (for name in $(swarm scenarios -q))
                print(name)
                continue
            scenario = load_scenario(name).scenario
            print(
                f"{name:<22} {scenario.n_robots:>3} robots  {len(scenario.obstacles):>3} obstacles"
                f"  {scenario.sim.duration:>6.0f} s  {scenario.meta.description}"
            )
            if args.verbose:
                print(f"{'':<22} {builtin_path(name)}")
        return 0

    parser.set_defaults(handler=handler)


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "simulate",
        help="single-process reference run, written as an MCAP trace",
        description=(
            "Run the whole swarm in one process: the exact reference the distributed\n"
            "processes are checked against. Writes an MCAP trace and prints a summary.\n\n"
            "examples:\n"
            "  swarm simulate paper-fig5\n"
            "  swarm simulate paper-fig7 -o fig7.mcap --duration 300\n"
            "  swarm simulate my.toml --robots 16 --set controller.c=0.5\n"
            "  swarm simulate paper-fig5 --latency state=50ms+-10ms,loss=2% --seed 3\n"
            "  swarm simulate paper-fig5 --live --speed 10      # watch it in Foxglove"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser)
    add_network_arguments(parser)
    add_output(parser, "FILE.mcap", "trace file (runs/NAME.mcap)")
    add_run_id(parser, "run id: the key namespace swarm/RUN_ID/** (NAME-<random>)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_live_argument(parser)
    parser.add_argument(
        "--speed",
        type=positive,
        metavar="X",
        help="at most X sim seconds per wall second, e.g. 1 to watch a --live view at the "
        "wall clock's pace (default: as fast as it can)",
    )
    add_video_arguments(parser)

    run_with(parser, "swarm.cli.simulate:run_simulate")


def _add_distributed(sub: argparse._SubParsersAction) -> None:
    for add in NODE_COMMANDS:
        add(sub)


def _add_analyze(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "analyze",
        help="metrics of a trace: formation time, distances, shrink/split, target",
        description=(
            "Read an MCAP trace (from swarm simulate or the recorder) and print its metrics:\n"
            "formation time, minimum distances, collisions, shrink and split intervals,\n"
            "components, time to target (definitions: docs/trace-format.md).\n\n"
            "examples:\n"
            "  swarm analyze runs/paper-fig5.mcap\n"
            "  swarm analyze runs/paper-fig5.mcap --json\n"
            "  swarm analyze runs/paper-fig5.mcap runs/paper-fig5.part2.mcap\n"
            "  swarm analyze runs/paper-fig5.mcap --plots plots/\n"
            "  swarm analyze runs/paper-fig5.mcap --video fig5.mp4 --video-speed 20"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("trace", metavar="FILE.mcap", help="the trace to analyse")
    parser.add_argument(
        "more",
        metavar="PART.mcap",
        nargs="*",
        default=[],  # without it, argparse 3.11 lists PART.mcap as required when FILE is missing
        help="later parts of the same run (a restarted recorder's files), joined with it",
    )
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    add_plots(parser, "write trajectories, size and distances (.png, or --format) to DIR")
    add_figure_style(parser)
    add_video_arguments(parser)

    run_with(parser, "swarm.cli.analyze:run_analyze")


def _add_convert(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "convert",
        help="a copy of a trace with every wire channel as JSON, for Foxglove's plots",
        description=(
            "Copy a trace with every msgpack wire channel (/world/state, /agent/3/command,\n"
            "...) re-encoded as JSON with a JSON Schema, so Foxglove's Plot and Raw Messages\n"
            "panels decode each one (/world/state.p[2].x); the typed channels, metadata and\n"
            "attachments are copied as they are (docs/trace-format.md, 'JSON copy').\n\n"
            "examples:\n"
            "  swarm convert runs/paper-fig5.mcap              # -> runs/paper-fig5.json.mcap\n"
            "  swarm convert runs/paper-fig5.mcap -o fig5-json.mcap"
        ),
        formatter_class=formatter,
    )
    parser.add_argument("trace", metavar="TRACE.mcap", help="the trace to convert")
    add_output(parser, "OUT.mcap", "the JSON copy (TRACE.json.mcap beside the trace)")

    run_with(parser, "swarm.cli.convert:run_convert")


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "sweep",
        help="a grid of delays/losses/scenario values, each run judged, against the theory",
        description=(
            "Run a scenario over a grid (scenario values x robot counts x delays x jitter x\n"
            "losses x seeds), in parallel or on a Dask cluster, judge every run (analyze's\n"
            "metrics, an oscillation measure, a verdict with its reason) and hold the measured\n"
            "critical delay against the one the linearised controller predicts for the\n"
            "formation the undelayed run settles into (docs/latency.md, 'Sweep results').\n\n"
            "LIST: comma-separated values; delays and jitter take one unit at the end (ms, s,\n"
            "ticks), losses an optional % at the end. --loss and --jitter apply to the channel\n"
            "of the first --latency flag (state if there is none) unless they name one.\n\n"
            "examples:\n"
            "  swarm sweep paper-fig5 --latency state=0,10,20,24,25,30ticks --plots sweep/\n"
            "  swarm sweep paper-fig5 --robots 6 --latency state=0,15,20,25ticks --json\n"
            "  swarm sweep paper-fig5 --vary controller.k_iv_j=0.5,1,2 \\\n"
            "      --latency state=15,20,25,30ticks --seeds 3 --csv out.csv --report report/\n"
            "  swarm sweep paper-fig5 --latency state=20ticks --loss 0,50,80,90% --seeds 3\n"
            "  swarm sweep paper-fig5 --latency state=0,25ticks --scheduler tcp://127.0.0.1:8786"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser, robots_list=True)
    latency = parser.add_argument(
        "--latency",
        action="append",
        default=[],
        metavar="CHANNEL=LIST",
        help="delays to sweep on a channel, e.g. state=0,5,10,25ticks or rk=0,50,100ms; "
        "the first flag is the delay axis, more flags add grid dimensions",
    )
    completes(latency, complete_latency)
    parser.add_argument(
        "--loss", metavar="[CHANNEL=]LIST", help="Bernoulli losses to sweep, e.g. 0,5,10%%"
    )
    parser.add_argument(
        "--jitter",
        metavar="[CHANNEL=]LIST[:DIST]",
        help="jitter around each delay, e.g. 0,5,10ticks or 0,20ms:normal (uniform, normal, exp)",
    )
    parser.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="SECTION.KEY=LIST",
        help="a scenario value to sweep, e.g. controller.k_iv_j=0.5,1,2 (TOML values, as --set); "
        "repeatable",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="K",
        help="seeds per point (1); with K > 1 each point gets means and 95%% intervals",
    )
    parser.add_argument(
        "--seed", type=int, metavar="S", help="the first seed (network.seed); then S+1, ..."
    )
    parser.add_argument(
        "--mode", choices=("lockstep", "realtime"), default="lockstep",
        help="the runs' time mode, as swarm run's --mode (lockstep)",
    )  # fmt: skip
    parser.add_argument("--speed", type=float, help="realtime: sim s per wall s (swarm run's)")
    parser.add_argument(
        "--window",
        type=float,
        metavar="S",
        help="judge the free-space ticks of the last S seconds (100, at most half the run)",
    )
    parser.add_argument("--jobs", type=int, metavar="J", help="parallel runs (CPU count)")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the points as tasks on a Dask cluster (dask scheduler / dask worker), "
        "e.g. tcp://127.0.0.1:8786; lockstep only",
    )
    add_output(parser, "DIR", "keep each point's trace in DIR", dest="out")
    parser.add_argument("--out", dest="out", metavar="DIR", help=argparse.SUPPRESS)
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument(
        "--csv", metavar="FILE", help="write one row per point (seeds aggregated) to FILE"
    )
    parser.add_argument(
        "--report",
        metavar="DIR",
        help="write DIR/index.html: a self-contained page of the question, the grid, the "
        "figures, the table and the command that reproduces it",
    )
    add_plots(
        parser, "write DIR/sweep.png (or --format); a path ending in .png, .pdf or .svg is "
        "the figure itself", metavar="DIR|FILE.png",
    )  # fmt: skip
    add_figure_style(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")

    run_with(parser, "swarm.cli.sweep:run_sweep")


def _add_theory(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "theory",
        help="the predicted critical delay per channel, for the formation a scenario settles in",
        description=(
            "Run the scenario without any channel model (the reference, in memory), judge its\n"
            "final window, polish the formation it settles into to an exact equilibrium, and\n"
            "print per channel the critical delay of the linearised loop: continuous, in\n"
            "lockstep ticks, the frequency of the mode that goes unstable (docs/latency.md,\n"
            "'Theory for any swarm'). --latency CHANNEL=SPEC adds that channel's jitter and\n"
            "loss (the mean dynamics of the age of information) and the critical loss rate.\n\n"
            "examples:\n"
            "  swarm theory paper-fig5\n"
            "  swarm theory paper-fig5 --robots 6 --channel state --plots theory/\n"
            "  swarm theory paper-fig5 --latency state=15ticks,loss=20%% --json"
        ),
        formatter_class=formatter,
    )
    add_scenario_arguments(parser)
    parser.add_argument(
        "--channel",
        action="append",
        choices=("state", "neighbour", "command", "rk", "repulsion"),
        help="the channels to predict (every channel); repeatable",
    )
    parser.add_argument(
        "--latency",
        action="append",
        default=[],
        metavar="CHANNEL=SPEC",
        help="a channel's jitter and loss for the prediction (its delay is what is predicted), "
        "e.g. state=10ticks+-5ticks,loss=10%%; repeatable",
    )
    parser.add_argument(
        "--window",
        type=float,
        metavar="S",
        help="judge the undelayed run's last S seconds (100, at most half the run)",
    )
    parser.add_argument("--json", action="store_true", help="print the prediction as JSON")
    add_plots(parser, "write the formation and each channel's critical mode to DIR")
    add_figure_style(parser)

    run_with(parser, "swarm.cli.theory:run_theory")


def _add_completion(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "completion",
        help="print the shell code that completes swarm's commands and flags",
        description=(
            "Print the shell code for tab completion (argcomplete); load it from your shell's\n"
            "start-up file. The same as `register-python-argcomplete swarm`.\n\n"
            "examples:\n"
            '  eval "$(swarm completion bash)"      # in ~/.bashrc\n'
            "  swarm completion zsh > ~/.zfunc/_swarm"
        ),
        formatter_class=formatter,
    )
    parser.add_argument(
        "shell", nargs="?", default="bash", choices=("bash", "zsh", "fish", "tcsh"),
        help="the shell (bash)",
    )  # fmt: skip

    def handler(args: argparse.Namespace) -> int:
        import argcomplete

        print(argcomplete.shellcode(["swarm"], shell=args.shell), end="")
        return 0

    parser.set_defaults(handler=handler)


# The subcommands, in the order `swarm --help` lists them.
COMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_scenarios,
    _add_simulate,
    _add_analyze,
    _add_convert,
    _add_sweep,
    _add_theory,
    _add_distributed,
    _add_completion,
)


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as package_version

    try:
        return package_version("swarm-formation")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="swarm",
        description=(
            "Distributed adaptive formation control (Dang & Horn) over Eclipse Zenoh.\n\n"
            "examples:\n"
            "  swarm scenarios                  list the built-in scenarios\n"
            "  swarm simulate paper-fig5        single-process reference run\n"
            "  swarm analyze runs/paper-fig5.mcap --plots plots/"
        ),
        formatter_class=formatter,
    )
    parser.add_argument(
        "--version", action="version", version=f"swarm {version()}", help="print the version"
    )
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=_Parser)
    for add in COMMANDS:
        add(sub)
    for name, command in sub.choices.items():  # the flags every command shares
        add_verbosity(command, name)
        command.set_defaults(command=name)
    return parser


def entry() -> int:
    """The ``swarm`` command and ``python -m swarm.cli`` (each node's process): :func:`main`
    with ``kill -USR1 <pid>`` printing every thread's Python stack to stderr while the
    process goes on, how a stalled node or launcher is looked into (docs/reliability.md).
    Not in :func:`main`, which tests call in-process with a captured stderr."""
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    return main()


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    if "_ARGCOMPLETE" in os.environ:  # the shell asks for completions (swarm completion)
        import argcomplete

        argcomplete.autocomplete(parser)
    args = parse(parser, argv)
    if not hasattr(args, "handler"):
        parser.print_help()
        return EXIT_USAGE
    try:
        status = int(args.handler(args))
        sys.stdout.flush()  # a closed pipe fails here, inside the handling below
        return status
    except (ScenarioError, UserError) as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        if not args.quiet:  # -q: the exit status (130) says it
            print("swarm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # `swarm analyze --json | head`: the reader left; say nothing more and exit quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
