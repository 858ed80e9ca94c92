"""``swarm sweep``: run a grid of channel models and scenario values, judge every point, and
hold the measured critical delay against the theory's.

The grid, the judgement, the statistics and the theory are in swarm/analysis/ (sweep.py,
judge.py, stats.py, theory.py); this is the shell: flags, the workers (local processes or a
Dask cluster), the progress bar, the table, the JSON, the CSV, the plots and the report.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import os
import shlex
import sys
import tempfile
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from swarm import __version__
from swarm.analysis.judge import VERDICTS
from swarm.analysis.plots import PlotStyle
from swarm.analysis.sweep import (
    METRICS,
    DelayAxis,
    GridPoint,
    JitterAxis,
    LossAxis,
    SweepConfig,
    SweepError,
    Variant,
    aggregates,
    grid,
    groups,
    measured_critical_delay,
    measured_critical_loss,
    parse_delay_list,
    parse_jitter_list,
    parse_loss_list,
    parse_robots,
    parse_vary,
    series,
    with_expected_shape,
)
from swarm.analysis.sweep_plots import write_sweep_plots
from swarm.analysis.theory import Baseline, critical_loss, default_window, predict
from swarm.cli.args import scenario_argv
from swarm.cli.sweep_points import load_group, load_point, run_baseline, run_point
from swarm.config.channel import LinkSpec, parse_spec
from swarm.config.errors import UserError
from swarm.config.scenario import ScenarioError, load_scenario
from swarm.sim.rundata import reference_run
from swarm.trace.reader import RunData, read_run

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
    "jitter_channel",
    "axes",
    "groups",
    "series",
    "loss_series",
    "aggregates",
    "command",
    "version",
)


@dataclass(frozen=True)
class Axes:
    delays: list[DelayAxis]
    loss: LossAxis | None
    jitter: JitterAxis | None
    variants: list[Variant]

    def to_json(self) -> dict[str, Any]:
        vary: dict[str, list[str]] = {}
        robots: list[int] = []
        for v in self.variants:
            for key, value in v.vary:
                vary.setdefault(key, [])
                if value not in vary[key]:
                    vary[key].append(value)
            if v.robots is not None and v.robots not in robots:
                robots.append(v.robots)
        return {
            "delays": {a.channel: {"values": list(a.values), "unit": a.unit} for a in self.delays},
            "loss": None if self.loss is None else list(self.loss.values),
            "jitter": None
            if self.jitter is None
            else {
                "values": list(self.jitter.values),
                "unit": self.jitter.unit,
                "distribution": self.jitter.distribution,
            },
            "vary": vary,
            "robots": robots,
        }


def _axes(args: argparse.Namespace) -> Axes:
    try:
        delays = [parse_delay_list(text) for text in args.latency]
        default = delays[0].channel if delays else "state"
        loss = parse_loss_list(args.loss, default) if args.loss is not None else None
        jitter = parse_jitter_list(args.jitter, default) if args.jitter is not None else None
        vary = [parse_vary(text) for text in args.vary]
        robots = parse_robots(args.robots) if args.robots is not None else ()
    except SweepError as exc:
        raise UserError(str(exc)) from None
    except ScenarioError as exc:
        raise UserError(f"--vary: {exc}") from None
    if not delays and loss is None and jitter is None and not vary and not robots:
        raise UserError(
            "--latency CHANNEL=LIST, --loss LIST, --vary KEY=LIST or --robots LIST:"
            " nothing to sweep"
        )
    keys = [axis.key for axis in vary]
    if len(set(keys)) != len(keys):
        raise UserError("--vary: a key is swept twice")
    return Axes(delays, loss, jitter, groups(vary, robots))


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


# -- the workers ---------------------------------------------------------------------------------


Submit = Callable[..., Future[Any]]


@contextmanager
def _local(jobs: int) -> Iterator[Submit]:
    if jobs == 1:

        def now(fn: Callable[..., Any], *a: Any) -> Future[Any]:
            future: Future[Any] = Future()
            future.set_result(fn(*a))
            return future

        yield now
        return
    # spawn, never fork: the parent may hold Zenoh's threads (swarm.cli.main imports the node
    # commands), and a forked child of a threaded process can deadlock.
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        try:
            yield pool.submit
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise


@contextmanager
def _cluster(address: str) -> Iterator[Submit]:
    """Tasks on a Dask distributed cluster (``dask scheduler`` / ``dask worker``)."""
    try:
        from distributed import Client
    except ImportError:
        raise UserError(
            "--scheduler needs the 'distributed' package: pip install 'swarm-formation[cluster]'"
        ) from None
    try:
        client = Client(address, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--scheduler {address}: cannot reach it ({exc})") from None
    with client:

        def submit(fn: Callable[..., Any], *a: Any) -> Future[Any]:
            # pure=False: every point is its own task even where two have equal arguments
            future = client.submit(fn, *a, pure=False)
            local: Future[Any] = Future()
            future.add_done_callback(lambda f: _settle(local, f))
            return local

        yield submit


def _settle(local: Future[Any], remote: Any) -> None:
    try:
        local.set_result(remote.result())
    except BaseException as exc:  # the task's own error, raised again in the parent
        local.set_exception(exc)


def _run_all(
    config: SweepConfig,
    axes: Axes,
    points: list[GridPoint],
    directory: str,
    submit: Submit,
    show: bool,
    warn: Callable[[Variant, Baseline], None],
) -> tuple[list[Baseline], list[dict[str, Any]]]:
    """Every group's baseline (first, so a run too short to judge is said at once), then every
    point; a progress bar over the points."""
    baselines: dict[int, Baseline] = {}
    results: list[dict[str, Any]] = []
    kinds: dict[Future[Any], tuple[str, int]] = {}
    with tqdm(total=len(points), unit="point", disable=not show) as bar:
        for g, variant in enumerate(axes.variants):
            kinds[submit(run_baseline, config, variant)] = ("baseline", g)
        for point in points:
            kinds[submit(run_point, config, point, directory)] = ("point", point.index)
        for future in as_completed(kinds):
            kind, index = kinds[future]
            if kind == "baseline":
                baselines[index] = future.result()
                warn(axes.variants[index], baselines[index])
            else:
                results.append(future.result())
                bar.update(1)
    return [baselines[g] for g in range(len(axes.variants))], sorted(
        results, key=lambda r: r["index"]
    )


# -- the result ----------------------------------------------------------------------------------


def _point_spec(config: SweepConfig, point: GridPoint, channel: str) -> tuple[Any, LinkSpec]:
    loaded = load_point(config, point)
    text = loaded.scenario.network.links.get(channel)
    return loaded.scenario, parse_spec(text) if text is not None else LinkSpec()


def _delay_series(
    config: SweepConfig,
    points: list[GridPoint],
    rows: list[dict[str, Any]],
    baselines: list[Baseline],
    dt: float,
) -> list[dict[str, Any]]:
    out = []
    for line in series(rows, "delay"):
        first = points[line[0]["index"]]
        channel = line[0]["delay_channel"]
        base = baselines[first.group_index]
        scenario, spec = _point_spec(config, first, channel)
        predicted = predict(base.formation, scenario, channel, spec, base.reason)
        measured = measured_critical_delay(line, dt)
        p_json = predicted.to_json(base.formation)
        error = None
        if measured["seconds"] is not None and p_json["seconds"]:
            error = round((measured["seconds"] - p_json["seconds"]) / p_json["seconds"], 6)
        out.append(
            {
                "group": first.group_index,
                "vary": dict(first.group.vary),
                "robots": line[0]["robots"],
                "jitter_s": line[0]["jitter_s"],
                "loss": line[0]["loss"],
                "points": [r["index"] for r in line],
                "predicted": p_json,
                "measured": measured,
                "relative_error": error,
            }
        )
    return out


def _loss_series(
    config: SweepConfig,
    points: list[GridPoint],
    rows: list[dict[str, Any]],
    baselines: list[Baseline],
) -> list[dict[str, Any]]:
    out = []
    for line in series(rows, "loss"):
        first = points[line[0]["index"]]
        channel = line[0]["loss_channel"]
        base = baselines[first.group_index]
        predicted, note = None, base.reason
        if base.formation is not None and channel in ("state", "command", "neighbour"):
            scenario, spec = _point_spec(config, first, channel)
            delay = first.latency_flags()
            ticks = round(spec.delay.ticks(scenario.sim.dt))
            predicted = critical_loss(
                base.formation,
                scenario,
                channel,
                ticks,
                LinkSpec(spec.delay, spec.jitter, spec.distribution),
            )
            note = f"the mean dynamics at {delay}" if predicted is not None else "none below 1"
        elif base.formation is not None:
            note = f"no loss on {channel} destabilises the free-space loop"
        out.append(
            {
                "group": first.group_index,
                "vary": dict(first.group.vary),
                "robots": line[0]["robots"],
                "delay_s": line[0]["delay_s"],
                "jitter_s": line[0]["jitter_s"],
                "points": [r["index"] for r in line],
                "predicted_loss": None if predicted is None else round(predicted, 6),
                "note": note,
                "measured": measured_critical_loss(line),
            }
        )
    return out


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces the sweep (its flags, canonically spelt)."""
    argv = ["swarm", "sweep", args.scenario]
    for flag, values in (("--latency", args.latency), ("--vary", args.vary), ("--set", args.set)):
        for value in values:
            argv += [flag, value]
    for flag, value in (
        ("--loss", args.loss),
        ("--jitter", args.jitter),
        ("--robots", args.robots),
        ("--duration", args.duration),
        ("--seed", args.seed),
        ("--window", args.window),
    ):
        if value is not None:
            argv += [flag, str(value)]
    argv += ["--seeds", str(args.seeds)] if args.seeds != 1 else []
    argv += ["--mode", args.mode] if args.mode != "lockstep" else []
    argv += ["--speed", str(args.speed)] if args.speed is not None else []
    return shlex.join(argv)


def _warner(args: argparse.Namespace, full_duration: float, show: bool) -> Any:
    """Says, as soon as a group's baseline is in, that its points cannot be judged."""

    def warn(variant: Variant, base: Baseline) -> None:
        if base.formation is not None or args.quiet:
            return
        where = variant.label() or args.scenario
        short = args.duration is not None and args.duration < full_duration
        hint = f" (the scenario runs {full_duration:g} s)" if short else ""
        flag = f"--duration {args.duration:g} s{hint}: " if short else ""
        text = (
            f"swarm sweep: warning: {where}: {flag}the undelayed run gives no formation to judge"
            f" against: {base.reason.removeprefix('the undelayed run is ')}; its points will be"
            " unjudged"
        )
        tqdm.write(text, file=sys.stderr) if show else print(text, file=sys.stderr)

    return warn


def _check(args: argparse.Namespace) -> None:
    if args.seeds < 1:
        raise UserError(f"--seeds {args.seeds}: expected at least 1")
    if args.window is not None and not args.window > 0.0:
        raise UserError(f"--window {args.window}: expected a positive number of seconds")
    if args.jobs is not None and args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: expected at least 1")
    if args.scheduler is not None and args.mode != "lockstep":
        raise UserError(
            "--scheduler: only --mode lockstep runs on a cluster (a realtime point"
            " starts its own nodes)"
        )


def sweep(args: argparse.Namespace) -> dict[str, Any]:
    """Everything ``swarm sweep`` prints, as one JSON-ready dict (keys: :data:`JSON_KEYS`)."""
    _check(args)
    axes = _axes(args)
    loaded = load_scenario(args.scenario, args.set, None, args.duration)
    scenario = loaded.scenario
    base_seed = scenario.network.seed if args.seed is None else args.seed
    seeds = [base_seed + k for k in range(args.seeds)]
    points = grid(axes.delays, axes.loss, seeds, jitter=axes.jitter, scenarios=axes.variants)
    window = args.window if args.window is not None else default_window(scenario)
    keep = args.out is not None or args.mode == "realtime"
    config = SweepConfig(
        args.scenario, tuple(args.set), None, args.duration, args.mode, args.speed, window, keep
    )
    for variant in axes.variants:  # every point's flags are valid before a worker starts
        load_group(config, variant)
    for point in points:
        load_point(config, point)
    default_jobs = (os.cpu_count() or 1) if args.mode == "lockstep" else 1
    jobs = min(args.jobs or default_jobs, len(points) + len(axes.variants))
    show = not (args.no_progress or args.quiet) and sys.stderr.isatty()
    full = load_scenario(args.scenario, args.set).scenario.sim.duration
    with _directory(args.out) as directory:
        backend = _cluster(args.scheduler) if args.scheduler else _local(jobs)
        try:
            with backend as submit:
                baselines, rows = _run_all(
                    config, axes, points, directory, submit, show, _warner(args, full, show)
                )
        except SweepError as exc:
            raise UserError(str(exc)) from None
        rows = [with_expected_shape(r, _shape(baselines[r["group"]])) for r in rows]
        result = _result(args, config, axes, scenario, seeds, points, rows, baselines)
        if args.report is not None:
            _report(args, config, points, result)
    if args.out is None:
        for r in result["points"]:
            r["trace"] = None  # the temporary directory is gone
    return result


def _shape(base: Baseline) -> Any:
    return None if base.formation is None else base.formation.shape


def _result(
    args: argparse.Namespace,
    config: SweepConfig,
    axes: Axes,
    scenario: Any,
    seeds: list[int],
    points: list[GridPoint],
    rows: list[dict[str, Any]],
    baselines: list[Baseline],
) -> dict[str, Any]:
    dt = scenario.sim.dt
    delay_channel = axes.delays[0].channel if axes.delays else None
    delay_series = _delay_series(config, points, rows, baselines, dt) if axes.delays else []
    loss_series = (
        _loss_series(config, points, rows, baselines)
        if axes.loss is not None and len(axes.loss.values) > 1
        else []
    )
    if delay_series:
        predicted, measured = delay_series[0]["predicted"], delay_series[0]["measured"]
    else:
        why = baselines[0].reason or "no delay is swept"
        predicted = predict(None, scenario, "state", None, why).to_json(None)
        predicted.update(channel=None, note="no delay is swept")
        measured = measured_critical_delay(rows, dt)
    return {
        "scenario": scenario.meta.name,
        "mode": args.mode,
        "duration_s": scenario.sim.duration,
        "dt": dt,
        "compensate": scenario.network.compensate,
        "delay_channel": delay_channel,
        "loss_channel": axes.loss.channel if axes.loss else None,
        "seeds": seeds,
        "window_s": config.window_s,
        "points": rows,
        "predicted_critical_delay": predicted,
        "measured_critical_delay": measured,
        "measured_critical_loss": (
            loss_series[0]["measured"] if loss_series else measured_critical_loss(rows)
        ),
        "jitter_channel": axes.jitter.channel if axes.jitter else None,
        "axes": axes.to_json(),
        "groups": [
            {"index": g, **v.to_json(), "baseline": b.to_json()}
            for g, (v, b) in enumerate(zip(axes.variants, baselines, strict=True))
        ],
        "series": delay_series,
        "loss_series": loss_series,
        "aggregates": aggregates(rows),
        "command": _command(args),
        "version": __version__,
    }


def _report(
    args: argparse.Namespace, config: SweepConfig, points: list[GridPoint], result: dict[str, Any]
) -> None:
    from swarm.analysis.report import write_report

    def run_of(row: dict[str, Any]) -> RunData | None:
        """The edge points' runs: the trace if kept, else the reference again (lockstep is
        deterministic: the same run)."""
        if row["trace"] is not None and Path(row["trace"]).exists():
            return read_run(row["trace"], commands=False)
        if config.mode != "lockstep":
            return None
        return reference_run(load_point(config, points[row["index"]]), f"sweep-{row['index']:03d}")

    try:
        path = write_report(result, Path(args.report), run_of)
    except OSError as exc:
        raise UserError(f"--report {args.report}: {exc.strerror or exc}") from None
    if not args.quiet:
        print(f"report: {path}", file=sys.stderr)


# -- output --------------------------------------------------------------------------------------


def _f(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _group_text(row: dict[str, Any]) -> str:
    vary = " ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in row["vary"].items())
    return f"{vary} n={row['robots']}".strip()


def table_lines(result: dict[str, Any]) -> list[str]:
    """The human table: one row per run, the seeds' statistics, then theory and measurement."""
    channel = result["delay_channel"] or "-"
    varied = bool(result["axes"]["vary"] or result["axes"]["robots"])
    jitter = result["jitter_channel"] is not None
    head = (
        f"{'delay s':>8} {'ticks':>5}{' jitter s' if jitter else ''} {'loss':>5} {'seed':>4}"
        f" {'min rr m':>8} {'min ro m':>8} {'coll':>4} {'rmse m':>6} {'target s':>8}"
        f" {'osc m':>7}  verdict{'  (group)' if varied else ''}"
    )
    lines = [
        f"sweep {result['scenario']} ({result['mode']}, {result['duration_s']:g} s,"
        f" delay on {channel}, loss on {result['loss_channel'] or '-'},"
        f" compensate {str(result['compensate']).lower()}, final window {result['window_s']:g} s)",
        head,
    ]
    reasons: dict[str, list[int]] = {}
    for p in result["points"]:
        jitter_cell = f" {p['jitter_s']:>8.3f}" if jitter else ""
        group_cell = f"  ({_group_text(p)})" if varied else ""
        lines.append(
            f"{p['delay_s']:>8.3f} {p['delay_ticks']:>5d}{jitter_cell} {p['loss'] * 100:>4.0f}%"
            f" {p['seed']:>4d} {_f(p['min_robot_distance']):>8} {_f(p['min_obstacle_distance']):>8}"
            f" {p['collisions']:>4d} {_f(p['formation_rmse']):>6} {_f(p['time_to_target_s'], 1):>8}"
            f" {_f(p['oscillation_m'], 3):>7}  {p['verdict']}{group_cell}"
        )
        if p["verdict"] == "unjudged":
            reasons.setdefault(p["reason"], []).append(p["index"])
    for reason, indices in reasons.items():
        lines.append(f"unjudged ({len(indices)} runs): {reason}")
    if len(result["seeds"]) > 1:
        lines += _aggregate_lines(result)
    lines += _theory_lines(result)
    return lines


def _aggregate_lines(result: dict[str, Any]) -> list[str]:
    lines = [f"over {len(result['seeds'])} seeds: mean [95 % interval]"]
    for a in result["aggregates"]:
        osc = a["metrics"]["oscillation_m"]
        rr = a["metrics"]["min_robot_distance"]
        shares = ", ".join(f"{v} {s['share']:.0%}" for v, s in a["verdicts"].items())
        interval = "" if osc["low"] is None else f" [{osc['low']:.3f}, {osc['high']:.3f}]"
        jitter = f" jitter {a['jitter_s']:.3f} s" if a["jitter_s"] else ""
        group = " " + _group_text(a) if a["vary"] or a["robots"] else ""
        lines.append(
            f"  {a['delay_s']:.3f} s loss {a['loss'] * 100:.0f}%{jitter}{group}:"
            f" osc {_f(osc['mean'], 3)}{interval} m, min rr {_f(rr['mean'])} m; {shares}"
        )
    return lines


def _theory_lines(result: dict[str, Any]) -> list[str]:
    lines = []
    for s in result["series"] or [None]:
        pred = s["predicted"] if s else result["predicted_critical_delay"]
        meas = s["measured"] if s else result["measured_critical_delay"]
        where = ""
        if s and (len(result["series"]) > 1):
            where = f" [{_group_text(s)}, loss {s['loss'] * 100:g}%, jitter {s['jitter_s']:g} s]"
        if pred["seconds"] is not None:
            age = pred["excess_age_ticks"]
            extra = f", excess age {age:.2f} ticks" if age else ""
            lines.append(
                f"predicted critical delay{where} ({pred['channel']}, {pred['formation']},"
                f" r_k {pred['r_k']:g}{extra}): {pred['seconds']:.4f} s continuous; lockstep"
                f" {pred['sampled_ticks']:.2f} ticks, first unstable tick"
                f" {pred['first_unstable_tick']}"
            )
        else:
            lines.append(f"predicted critical delay{where}: none ({pred['note']})")
        lines.append(_measured_line(meas, where))
    for s in result["loss_series"]:
        meas = s["measured"]
        pred = "none" if s["predicted_loss"] is None else f"{s['predicted_loss'] * 100:.1f}%"
        got = meas["note"] if meas["loss"] is None else f"{meas['loss'] * 100:g}%"
        lines.append(
            f"critical loss at {s['delay_s']:g} s delay: predicted {pred} ({s['note']});"
            f" measured {got}"
        )
    return lines


def _measured_line(meas: dict[str, Any], where: str) -> str:
    if meas["seconds"] is None:
        return f"measured critical delay{where}: none ({meas['note']})"
    below = meas["largest_passing_below"]
    return (
        f"measured critical delay{where}: {meas['seconds']:.4f} s = {meas['ticks']} ticks"
        f" ({', '.join(meas['verdicts'])}); largest passing delay below it:"
        f" {'none swept' if below is None else f'{below:.4f} s'}"
    )


def write_csv(result: dict[str, Any], path: Path) -> None:
    """One row per grid point (its seeds aggregated): the axes, the verdict shares, and each
    metric's mean and 95 % interval."""
    vary_keys = list(result["axes"]["vary"])
    header = [
        *vary_keys,
        "robots",
        "delay_channel",
        "delay_s",
        "delay_ticks",
        "jitter_s",
        "loss",
        "seeds",
    ]
    header += [f"share_{v}" for v in VERDICTS]
    for name in METRICS:
        header += [f"{name}_mean", f"{name}_ci_low", f"{name}_ci_high", f"{name}_n"]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for a in result["aggregates"]:
            row: list[Any] = [a["vary"].get(k, "") for k in vary_keys]
            row += [
                a["robots"],
                a["delay_channel"] or "",
                a["delay_s"],
                a["delay_ticks"],
                a["jitter_s"],
                a["loss"],
                len(a["seeds"]),
            ]
            row += [a["verdicts"].get(v, {}).get("share", 0.0) for v in VERDICTS]
            for name in METRICS:
                m = a["metrics"][name]
                row += ["" if m[k] is None else m[k] for k in ("mean", "low", "high")] + [m["n"]]
            writer.writerow(row)


def run_sweep(args: argparse.Namespace) -> int:
    result = sweep(args)
    if args.csv:
        try:
            write_csv(result, Path(args.csv))
        except OSError as exc:
            raise UserError(f"--csv {args.csv}: {exc.strerror or exc}") from None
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
        # a point's own grid values: its --vary settings and its --robots count
        overrides = [*args.set, *(f"{key}={value}" for key, value in point["vary"].items())]
        flags = scenario_argv(
            args.scenario,
            overrides,
            point["robots"],
            args.duration,
            point["latency"],
            point["seed"],
        )
        if args.mode == "realtime":
            command = ["swarm", "run", *flags, "--mode=realtime"]
            command += [f"--speed={args.speed!r}"] if args.speed is not None else []
        else:
            command = ["swarm", "simulate", *flags]
        lines.append(f"  {point['index']:>3}: {shlex.join(command)}")
    return lines
