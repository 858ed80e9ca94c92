"""``swarm simulate``: the reference loop wired to a trace file and a progress bar."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from swarm.analysis.information import age_of_information, information_line
from swarm.analysis.metrics import analyze
from swarm.analysis.summary import summary_lines
from swarm.cli.args import check_video_path, live_address, run_id_from_args, scenario_from_args
from swarm.cli.verbosity import channel_lines
from swarm.cli.video import film, video_line
from swarm.config.errors import UserError
from swarm.config.scenario import LoadedScenario
from swarm.sim.record import reference_trace
from swarm.trace.layout import live_line
from swarm.trace.live import LiveView
from swarm.trace.reader import read_run
from swarm.wire.keys import Keys

PROGRESS_EVERY = 1000  # ticks between progress-bar updates; tqdm per tick costs ~1 us


@contextmanager
def _stop_between_ticks() -> Iterator[threading.Event]:
    """SIGINT/SIGTERM set an event instead of raising mid-write.

    A KeyboardInterrupt raised inside the MCAP writer can leave half a record in the file,
    which the summary written on close then follows: a corrupt trace. The loop checks the
    event between ticks, so the file always ends with whole ticks and a valid summary.
    """
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextmanager
def _closing(live: LiveView | None) -> Iterator[None]:
    try:
        yield
    finally:
        if live is not None:
            live.close()


def _run(
    args: argparse.Namespace,
    loaded: LoadedScenario,
    keys: Keys,
    output: Path,
    live: LiveView | None,
    stop: threading.Event,
) -> int:
    """The reference loop with its progress bar, paced to ``--speed`` if given; the ticks."""
    total = loaded.scenario.n_ticks
    show = not (args.no_progress or args.quiet) and sys.stderr.isatty()
    period = None if args.speed is None else loaded.scenario.sim.dt / args.speed
    start = time.monotonic()
    with tqdm(total=total, unit="tick", disable=not show, unit_scale=True) as bar:

        def on_tick(ticks: int) -> None:
            if ticks % PROGRESS_EVERY == 0:
                bar.update(PROGRESS_EVERY)
            if period is not None:  # an event's wait: Ctrl-C ends it at once
                stop.wait(pace_wait(ticks, period, start, time.monotonic()))

        try:
            ticks = reference_trace(
                loaded, output, keys.run, on_tick=on_tick, should_stop=stop.is_set, live=live
            )
        except OSError as exc:
            raise UserError(f"{output}: {exc.strerror or exc}") from None
        bar.update(ticks % PROGRESS_EVERY)
    return ticks


def settings_line(loaded: LoadedScenario, keys: Keys, output: Path) -> str:
    """What ``-v`` says before the run: the scenario as resolved, the run id, the trace."""
    scenario = loaded.scenario
    network = scenario.network.model_dump(exclude_defaults=True)
    return (
        f"swarm simulate: {scenario.meta.name} ({loaded.source}): {scenario.n_robots} robots, "
        f"{len(scenario.obstacles)} obstacles, {scenario.n_ticks} ticks of dt = "
        f"{scenario.sim.dt:g} s ({scenario.sim.integrator}); channel model "
        f"{network or 'none'}; run {keys.run}; trace {output}"
    )


def pace_wait(ticks: int, period: float, start: float, now: float) -> float:
    """Seconds to wait after ``ticks`` ticks so that a run paced to one tick per ``period``
    wall seconds, started at ``start``, is never ahead of the clock; 0 if it is behind."""
    return max(0.0, start + ticks * period - now)


def run_simulate(args: argparse.Namespace) -> int:
    check_video_path(args)
    loaded = scenario_from_args(args)
    scenario = loaded.scenario
    keys = Keys(run_id_from_args(args, loaded))
    output = Path(args.output or f"runs/{scenario.meta.name}.mcap")
    started = time.perf_counter()
    live = LiveView(*live_address(args.live)) if args.live else None
    if live is not None and not args.quiet:
        print(live_line(live.url, lockstep=True, speed=args.speed), file=sys.stderr)
    if args.verbose:
        print(settings_line(loaded, keys, output), file=sys.stderr)
    with _closing(live), _stop_between_ticks() as stop:
        ticks = _run(args, loaded, keys, output, live, stop)
    if stop.is_set():
        if not args.quiet:
            print(f"stopped after {ticks} ticks; trace: {output}", file=sys.stderr)
        raise KeyboardInterrupt
    wall = time.perf_counter() - started
    if args.quiet:
        if args.video:
            film(read_run(output, commands=False), args)
        return 0
    print(
        f"simulated {scenario.meta.name}: {scenario.n_robots} robots, {ticks} ticks "
        f"({ticks * scenario.sim.dt:.1f} s sim) in {wall:.1f} s wall "
        f"({ticks / max(wall, 1e-9):,.0f} ticks/s)\ntrace: {output}"
    )
    # Reading the closed file back also proves it is a valid, complete trace.
    run = read_run(output, commands=False)
    information = information_line(age_of_information(run))
    extra = [information] if information else []
    print("\n".join([*summary_lines(analyze(run), run), *extra]))
    if args.verbose:
        print("\n".join(channel_lines(run.channel_counts)))
    if args.video:
        print(video_line(film(run, args)))
    return 0
