"""``swarm theory``: the critical delay per channel, for the formation a scenario settles in.

The logic is swarm/analysis/theory.py (baseline, formation, prediction); this prints it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from swarm.analysis.plots import PlotStyle
from swarm.analysis.stability import CriticalDelay
from swarm.analysis.theory import Baseline, Formation, baseline, critical_loss, predict
from swarm.analysis.theory_plots import write_theory_plots
from swarm.config.channel import LinkSpec, parse_spec
from swarm.config.errors import UserError
from swarm.config.scenario import Scenario, load_scenario, with_network_flags

CHANNEL_ORDER = ("state", "neighbour", "command", "rk", "repulsion")


def _spec(scenario: Scenario, channel: str, given: set[str]) -> LinkSpec | None:
    text = scenario.network.links.get(channel) if channel in given else None
    return parse_spec(text) if text is not None else None


def _critical_loss(
    formation: Formation | None, scenario: Scenario, channel: str, spec: LinkSpec | None
) -> float | None:
    if formation is None or spec is None or spec.loss is None:
        return None
    if channel not in ("state", "command", "neighbour"):
        return None
    ticks = round(spec.delay.ticks(scenario.sim.dt))
    plain = LinkSpec(spec.delay, spec.jitter, spec.distribution)
    return critical_loss(formation, scenario, channel, ticks, plain)


def theory(args: argparse.Namespace) -> tuple[dict[str, Any], Baseline, dict[str, CriticalDelay]]:
    """The document of ``swarm theory --json``, the baseline and each channel's result."""
    if args.window is not None and not args.window > 0.0:
        raise UserError(f"--window {args.window}: expected a positive number of seconds")
    loaded = load_scenario(args.scenario, args.set, args.robots, args.duration)
    loaded = with_network_flags(loaded, args.latency)
    scenario = loaded.scenario
    if args.verbose:  # on stderr: with --json, stdout stays the document
        print(
            f"swarm theory: {scenario.meta.name} ({loaded.source}): {scenario.n_robots} robots, "
            f"{len(scenario.obstacles)} obstacles, {scenario.n_ticks} ticks of dt = "
            f"{scenario.sim.dt:g} s, run without a channel model",
            file=sys.stderr,
        )
    given = {text.partition("=")[0].strip() for text in args.latency}
    base = baseline(loaded, args.window)
    channels = args.channel or list(CHANNEL_ORDER)
    predictions: dict[str, Any] = {}
    results: dict[str, CriticalDelay] = {}
    for channel in CHANNEL_ORDER:
        if channel not in channels:
            continue
        spec = _spec(scenario, channel, given)
        prediction = predict(base.formation, scenario, channel, spec, base.reason)
        document = prediction.to_json(base.formation)
        document["spec"] = None if spec is None else scenario.network.links[channel]
        loss = _critical_loss(base.formation, scenario, channel, spec)
        document["critical_loss"] = None if loss is None else round(loss, 6)
        predictions[channel] = document
        if prediction.result is not None:
            results[channel] = prediction.result
    document = {
        "scenario": scenario.meta.name,
        "robots": scenario.n_robots,
        "duration_s": scenario.sim.duration,
        "dt": scenario.sim.dt,
        "baseline": base.to_json(),
        "predictions": predictions,
    }
    return document, base, results


def _line(channel: str, p: dict[str, Any], result: CriticalDelay | None) -> str:
    name = f"  {channel:<10}"
    if p["seconds"] is None:
        return f"{name}none: {p['note']}"
    hz = p["omega"] / (2.0 * math.pi)
    age = (
        f"; jitter and loss add {p['excess_age_ticks']:.2f} ticks of mean age" if p["spec"] else ""
    )
    loss = ""
    if p["critical_loss"] is not None:
        loss = f"; critical loss at its delay {p['critical_loss'] * 100:.1f}%"
    return (
        f"{name}{p['seconds']:.4f} s continuous ({p['ticks']:.2f} ticks); lockstep"
        f" {p['sampled_ticks']:.2f} ticks, first unstable tick {p['first_unstable_tick']};"
        f" the mode at {p['omega']:.3f} rad/s ({hz:.3f} Hz), stiffness {p['mode_stiffness']:.3g}"
        f" s^-2, damping {p['mode_damping']:.3g} s^-1{age}{loss}"
    )


def text_lines(
    document: dict[str, Any], base: Baseline, results: dict[str, CriticalDelay]
) -> list[str]:
    lines = [
        f"theory {document['scenario']} ({document['robots']} robots; the undelayed run of"
        f" {document['duration_s']:g} s judged over its final window)",
        f"  undelayed run {base.judgement.verdict}: {base.judgement.reason}",
    ]
    f = base.formation
    if f is None:
        lines.append(f"  formation  none: {base.reason}")
    else:
        zone = "astride r^tau"
        if f.near_target.all() or not f.near_target.any():
            zone = "inside r^tau of the target" if f.near_target.all() else "far from the target"
        lines.append(
            f"  formation  {f.name}: {f.shape.describe()}, taken at t = {f.time_s:g} s, {zone},"
            f" r_k {f.r_k:g} m; the polish to equilibrium moved it {f.shift_m:.3g} m"
        )
    for channel, p in document["predictions"].items():
        lines.append(_line(channel, p, results.get(channel)))
    return lines


def run_theory(args: argparse.Namespace) -> int:
    document, base, results = theory(args)
    if args.plots and base.formation is not None:
        try:
            style = PlotStyle(args.format, not args.no_title)
            written = write_theory_plots(base.formation, results, Path(args.plots), style)
        except OSError as exc:
            raise UserError(f"--plots {args.plots}: {exc.strerror or exc}") from None
        if not args.quiet:
            print("plots: " + ", ".join(str(p) for p in written), file=sys.stderr)
    elif args.plots and not args.quiet:
        print(f"swarm theory: no formation to draw ({base.reason})", file=sys.stderr)
    if args.json:
        print(json.dumps(document, indent=2))
    elif not args.quiet:
        print("\n".join(text_lines(document, base, results)))
    return 0
