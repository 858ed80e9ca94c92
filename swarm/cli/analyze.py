"""``swarm analyze``: the metrics of a trace, as a summary, as JSON, or as plots."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from swarm.analysis.metrics import analyze
from swarm.config.errors import UserError
from swarm.trace.reader import read_run


def _s(x: float | None, unit: str = "s") -> str:
    return "never" if x is None else f"{x:.2f} {unit}"


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} m"


def _spans(spans: list[list[float]]) -> str:
    return ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in spans) if spans else "none"


def summary_lines(a: dict[str, Any]) -> list[str]:
    """A short human summary of an :func:`swarm.analysis.metrics.analyze` dict."""
    return [
        f"run {a['run_id']} ({a['scenario']}): {a['robots']} robots, {a['obstacles']} obstacles,"
        f" {a['ticks']} ticks, {a['duration_s']:.1f} s",
        f"  formation reached     {_s(a['formation_time_s'])}"
        f" (every robot linked {_s(a['connected_formation_time_s'])};"
        f" first obstacle sensed {_s(a['first_obstacle_sensed_s'])})",
        f"  formation rmse        {_m(a['formation_rmse'])}",
        f"  r_k^alpha min         {_m(a['rk_min'])} (final {_m(a['final_rk'])})",
        f"  shrunk                {_spans(a['shrink_intervals'])}",
        f"  split                 {_spans(a['split_intervals'])}",
        f"  components            max {a['max_components']}, final {a['final_components']}",
        f"  min robot distance    {_m(a['min_robot_distance'])}"
        f" at {_s(a['min_robot_distance_time_s'])}",
        f"  min obstacle distance {_m(a['min_obstacle_distance'])}"
        f" at {_s(a['min_obstacle_distance_time_s'])}",
        f"  collisions            {a['collisions']} (robot-robot {a['robot_collisions']},"
        f" robot-obstacle {a['obstacle_collisions']}; radius {a['collision_radius']:g} m)",
        f"  reached target        {_s(a['time_to_target_s'])}"
        f" (final distance {_m(a['final_target_distance'])})",
    ]


def run_analyze(args: argparse.Namespace) -> int:
    path = Path(args.trace)
    if not path.is_file():
        raise UserError(f"{path}: {'not a file' if path.exists() else 'no such file'}")
    run = read_run(path, commands=False)
    result = analyze(run)
    from swarm.analysis.netstats import latency_stats

    result["latency"] = latency_stats(path)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print("\n".join(summary_lines(result)))
        if run.incomplete_ticks or run.invalid_messages or run.missing:
            print(
                f"  trace gaps            {run.incomplete_ticks} incomplete ticks dropped,"
                f" {run.invalid_messages} invalid messages, missing {run.missing or 'none'}"
            )
    if args.plots:
        from swarm.analysis.plots import write_plots

        try:
            written = write_plots(run, result, Path(args.plots))
        except OSError as exc:
            raise UserError(f"{args.plots}: {exc.strerror or exc}") from None
        # With --json, stdout is exactly the JSON document, so the file list goes to stderr.
        for file in written:
            print(f"plot: {file}", file=sys.stderr if args.json else sys.stdout)
    return 0
