"""``swarm sweep``: run a grid of channel models in parallel and judge every point.

The grid, the judgement and the theory are in swarm/sweep.py; this is the shell: flags,
workers, the progress bar, the table, the JSON and the plots.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shlex
import sys
import tempfile
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tqdm import tqdm

from swarm.analysis.plots import PlotStyle
from swarm.analysis.sweep import (
    DelayAxis,
    GridPoint,
    LossAxis,
    SweepConfig,
    SweepError,
    grid,
    measured_critical_delay,
    measured_critical_loss,
    parse_delay_list,
    parse_loss_list,
    predicted_critical_delay,
)
from swarm.analysis.sweep_plots import write_sweep_plots
from swarm.cli.args import scenario_argv
from swarm.cli.sweep_points import run_point
from swarm.config.errors import UserError
from swarm.config.scenario import load_scenario, with_network_flags

# The keys of ``swarm sweep --json`` (docs/latency.md, "Sweep results"); a test holds them.
JSON_KEYS = (
    "scenario",
    "mode",
    "duration_s",
    "dt",
    "compensate",
    "delay_channel",
    "loss_channel",
    "seeds",
    "window_s",
    "points",
    "predicted_critical_delay",
    "measured_critical_delay",
    "measured_critical_loss",
)


def _axes(args: argparse.Namespace) -> tuple[list[DelayAxis], LossAxis | None]:
    try:
        delays = [parse_delay_list(text) for text in args.latency]
        default = delays[0].channel if delays else "state"
        loss = parse_loss_list(args.loss, default) if args.loss is not None else None
    except SweepError as exc:
        raise UserError(str(exc)) from None
    if not delays and loss is None:
        raise UserError("--latency CHANNEL=LIST or --loss LIST: nothing to sweep")
    return delays, loss


@contextmanager
def _directory(out: str | None) -> Iterator[str]:
    if out is None:
        with tempfile.TemporaryDirectory(prefix="swarm-sweep-") as tmp:
            yield tmp
        return
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--output {out}: {exc.strerror or exc}") from None
    yield str(path)


def _run_all(
    config: SweepConfig, points: list[GridPoint], directory: str, jobs: int, show: bool
) -> list[dict[str, Any]]:
    results: list[dict[str, Any]] = []
    with tqdm(total=len(points), unit="run", disable=not show) as bar:
        if jobs == 1:
            for point in points:
                results.append(run_point(config, point, directory))
                bar.update(1)
        else:
            # spawn, never fork: the parent may hold Zenoh's threads (swarm.cli.main imports the
            # node commands), and a forked child of a threaded process can deadlock.
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(jobs, mp_context=context) as pool:
                futures: list[Future[dict[str, Any]]] = [
                    pool.submit(run_point, config, point, directory) for point in points
                ]
                try:
                    for future in as_completed(futures):
                        results.append(future.result())
                        bar.update(1)
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
    return sorted(results, key=lambda r: r["index"])


def sweep(args: argparse.Namespace) -> dict[str, Any]:
    """Everything ``swarm sweep`` prints, as one JSON-ready dict (keys: :data:`JSON_KEYS`)."""
    delays, loss = _axes(args)
    if args.seeds < 1:
        raise UserError(f"--seeds {args.seeds}: expected at least 1")
    if args.window is not None and not args.window > 0.0:
        raise UserError(f"--window {args.window}: expected a positive number of seconds")
    if args.jobs is not None and args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: expected at least 1")
    loaded = load_scenario(args.scenario, args.set, args.robots, args.duration)
    scenario = loaded.scenario
    base = scenario.network.seed if args.seed is None else args.seed
    points = grid(delays, loss, [base + k for k in range(args.seeds)])
    for point in points:  # every point's flags are valid before a worker starts
        with_network_flags(loaded, point.latency_flags(), point.seed)
    window = args.window if args.window is not None else min(100.0, scenario.sim.duration / 2)
    config = SweepConfig(args.scenario, tuple(args.set), args.robots, args.duration, args.mode,
                         args.speed, window)  # fmt: skip
    default_jobs = (os.cpu_count() or 1) if args.mode == "lockstep" else 1
    jobs = min(args.jobs or default_jobs, len(points))
    show = not (args.no_progress or args.quiet) and sys.stderr.isatty()
    with _directory(args.out) as directory:
        try:
            results = _run_all(config, points, directory, jobs, show)
        except SweepError as exc:
            raise UserError(str(exc)) from None
    if args.out is None:
        for r in results:
            r["trace"] = None  # the temporary directory is gone
    dt = scenario.sim.dt
    predicted = predicted_critical_delay(scenario, delays[0].channel if delays else None)
    return {
        "scenario": scenario.meta.name,
        "mode": args.mode,
        "duration_s": scenario.sim.duration,
        "dt": dt,
        "compensate": scenario.network.compensate,
        "delay_channel": delays[0].channel if delays else None,
        "loss_channel": loss.channel if loss else None,
        "seeds": [base + k for k in range(args.seeds)],
        "window_s": window,
        "points": results,
        "predicted_critical_delay": predicted,
        "measured_critical_delay": measured_critical_delay(results, dt),
        "measured_critical_loss": measured_critical_loss(results),
    }


def _f(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def table_lines(result: dict[str, Any]) -> list[str]:
    """The human table: one row per grid point, then theory and measurement."""
    channel = result["delay_channel"] or "-"
    head = (
        f"{'delay s':>8} {'ticks':>5} {'loss':>5} {'seed':>4} {'min rr m':>8} {'min ro m':>8}"
        f" {'coll':>4} {'rmse m':>6} {'target s':>8} {'osc m':>7}  verdict"
    )
    lines = [
        f"sweep {result['scenario']} ({result['mode']}, {result['duration_s']:g} s,"
        f" delay on {channel}, loss on {result['loss_channel'] or '-'},"
        f" compensate {str(result['compensate']).lower()}, final window {result['window_s']:g} s)",
        head,
    ]
    for p in result["points"]:
        lines.append(
            f"{p['delay_s']:>8.3f} {p['delay_ticks']:>5d} {p['loss'] * 100:>4.0f}% {p['seed']:>4d}"
            f" {_f(p['min_robot_distance']):>8} {_f(p['min_obstacle_distance']):>8}"
            f" {p['collisions']:>4d} {_f(p['formation_rmse']):>6} {_f(p['time_to_target_s'], 1):>8}"
            f" {_f(p['oscillation_m'], 3):>7}  {p['verdict']}"
        )
    pred, meas = result["predicted_critical_delay"], result["measured_critical_delay"]
    if pred["seconds"] is not None:
        lines.append(
            f"predicted critical delay ({channel}, {pred['formation']}, r_k {pred['r_k']:g}):"
            f" {pred['seconds']:.4f} s continuous; lockstep {pred['sampled_ticks']:.2f} ticks,"
            f" first unstable tick {pred['first_unstable_tick']}"
        )
    else:
        lines.append(f"predicted critical delay: none ({pred['note']})")
    if meas["seconds"] is not None:
        below = meas["largest_passing_below"]
        lines.append(
            f"measured critical delay: {meas['seconds']:.4f} s = {meas['ticks']} ticks"
            f" ({', '.join(meas['verdicts'])}); largest passing delay below it:"
            f" {'none swept' if below is None else f'{below:.4f} s'}"
        )
    else:
        lines.append(f"measured critical delay: none ({meas['note']})")
    crit_loss = result["measured_critical_loss"]
    if result["loss_channel"] is not None:
        lines.append(
            f"measured critical loss: {crit_loss['note'] or ''}"
            if crit_loss["loss"] is None
            else f"measured critical loss: {crit_loss['loss'] * 100:g}%"
            f" ({', '.join(crit_loss['verdicts'])})"
        )
    return lines


def run_sweep(args: argparse.Namespace) -> int:
    result = sweep(args)
    if args.plots:
        try:
            style = PlotStyle(args.format, not args.no_title)
            written = write_sweep_plots(result, args.plots, style)
        except OSError as exc:
            raise UserError(f"--plots {args.plots}: {exc.strerror or exc}") from None
        if not args.quiet:
            print("plots: " + ", ".join(str(p) for p in written), file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=2))
    elif not args.quiet:
        print("\n".join(table_lines(result)))
    if args.verbose:  # with --json on stderr: stdout stays the document
        print("\n".join(rerun_lines(result, args)), file=sys.stderr if args.json else sys.stdout)
    return 0


def rerun_lines(result: dict[str, Any], args: argparse.Namespace) -> list[str]:
    """The command that reruns each point alone (``-v``): the reference for a lockstep
    sweep (it equals a lockstep run bit for bit), ``swarm run`` for a realtime one."""
    lines = ["rerun a point alone:"]
    for point in result["points"]:
        flags = scenario_argv(
            args.scenario, args.set, args.robots, args.duration, point["latency"], point["seed"]
        )
        if args.mode == "realtime":
            command = ["swarm", "run", *flags, "--mode=realtime"]
            command += [f"--speed={args.speed!r}"] if args.speed is not None else []
        else:
            command = ["swarm", "simulate", *flags]
        lines.append(f"  {point['index']:>3}: {shlex.join(command)}")
    return lines
