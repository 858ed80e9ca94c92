"""``swarm compare A.mcap B.mcap``: how far two runs are apart, and from which tick.

Runs are aligned by tick (the header's tick, not the file order). For positions,
velocities, commands and r_k^alpha it reports the largest absolute deviation over the common
ticks and the first tick whose deviation exceeds the tolerance (0: any difference at all),
and says why two runs differ when the deviations alone do not: different tick ranges,
robot counts or scenarios.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from swarm.config.errors import UserError
from swarm.trace.reader import RunData, read_run

EXIT_SAME = 0
EXIT_DIFFERENT = 1


@dataclass(frozen=True)
class Deviation:
    max: float  # largest absolute deviation over the common ticks (NaN vs number: inf)
    first_tick: int | None  # first tick whose deviation exceeds the tolerance
    at_tick: int | None  # tick of the largest deviation


@dataclass(frozen=True)
class Comparison:
    ticks_a: int
    ticks_b: int
    common_ticks: int
    robots_a: int
    robots_b: int
    position: Deviation
    velocity: Deviation
    command: Deviation
    r_k: Deviation
    reasons: tuple[str, ...] = ()  # why the runs differ beyond the deviations (or may)

    @property
    def fields(self) -> dict[str, Deviation]:
        return {
            "position": self.position,
            "velocity": self.velocity,
            "command": self.command,
            "r_k": self.r_k,
        }

    def same(self, tolerance: float) -> bool:
        lengths = self.ticks_a == self.ticks_b == self.common_ticks
        robots = self.robots_a == self.robots_b
        return lengths and robots and all(d.max <= tolerance for d in self.fields.values())


def _deviation(ticks: np.ndarray, a: np.ndarray, b: np.ndarray, tolerance: float) -> Deviation:
    if ticks.size == 0:
        return Deviation(0.0, None, None)
    diff = np.abs(a - b).reshape(ticks.size, -1)
    # A value present in one run and missing (NaN) in the other is an infinite deviation.
    one_missing = np.isnan(a).reshape(ticks.size, -1) ^ np.isnan(b).reshape(ticks.size, -1)
    diff = np.where(one_missing, np.inf, np.nan_to_num(diff, nan=0.0))
    per_tick = diff.max(axis=1) if diff.shape[1] else np.zeros(ticks.size)
    worst = int(np.argmax(per_tick))
    over = np.flatnonzero(per_tick > tolerance)
    first = int(ticks[over[0]]) if over.size else None
    return Deviation(float(per_tick[worst]), first, int(ticks[worst]))


def compare_runs(a: RunData, b: RunData, tolerance: float = 0.0) -> Comparison:
    common, ia, ib = np.intersect1d(a.tick, b.tick, return_indices=True)
    n_a, n_b = a.p.shape[1], b.p.shape[1]

    def dev(x: np.ndarray | None, y: np.ndarray | None) -> Deviation:
        if x is None or y is None or x.shape[1:] != y.shape[1:]:
            return Deviation(float("nan"), None, None)  # not comparable: see the reasons
        return _deviation(common, x[ia], y[ib], tolerance)

    return Comparison(
        int(a.tick.size),
        int(b.tick.size),
        int(common.size),
        n_a,
        n_b,
        dev(a.p, b.p),
        dev(a.v, b.v),
        dev(a.u, b.u),
        dev(a.r_k, b.r_k),
        differences(a, b, common.size),
    )


def _span(ticks: np.ndarray) -> str:
    return f"{int(ticks[0])}-{int(ticks[-1])}" if ticks.size else "none"


def _flat(config: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(config, dict):
        out: dict[str, Any] = {}
        for key, value in config.items():
            out.update(_flat(value, f"{prefix}{key}."))
        return out
    return {prefix.rstrip("."): config}


MAX_KEYS = 4  # scenario keys named in a reason; the rest are counted


def differences(a: RunData, b: RunData, common: int) -> tuple[str, ...]:
    """Why runs ``a`` and ``b`` differ (or may) beyond their deviations: tick ranges,
    robot counts, scenarios; one sentence each."""
    reasons = []
    n_a, n_b = a.p.shape[1], b.p.shape[1]
    if n_a != n_b:
        reasons.append(
            f"robot counts differ ({n_a} and {n_b}): positions, velocities and commands "
            "cannot be compared"
        )
    if a.tick.size != b.tick.size or a.tick.size != common:
        reasons.append(
            f"tick ranges differ: A {_span(a.tick)} ({a.tick.size} ticks), B {_span(b.tick)}"
            f" ({b.tick.size} ticks); {common} in common, compared"
        )
    fa, fb = _flat(a.config), _flat(b.config)
    changed = sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))
    if changed:
        named = ", ".join(f"{k} {fa.get(k)!r} vs {fb.get(k)!r}" for k in changed[:MAX_KEYS])
        more = f" and {len(changed) - MAX_KEYS} more" if len(changed) > MAX_KEYS else ""
        reasons.append(f"scenarios differ: {named}{more}")
    return tuple(reasons)


def _json_safe(value: Any) -> Any:
    """JSON has no Infinity or NaN: a deviation that is not a number becomes null (a
    value missing in one run, or not comparable; ``reasons`` says which)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def report(comparison: Comparison, tolerance: float) -> str:
    c = comparison
    lines = [
        f"ticks: {c.ticks_a} and {c.ticks_b}, {c.common_ticks} in common; robots: {c.robots_a}"
        + ("" if c.robots_a == c.robots_b else f" and {c.robots_b}")
    ]
    for name, d in c.fields.items():
        first = "never" if d.first_tick is None else f"tick {d.first_tick}"
        where = "" if d.at_tick is None else f" (at tick {d.at_tick})"
        if math.isnan(d.max):
            lines.append(f"  {name:<9} not compared")
            continue
        size = "a value missing in one run" if math.isinf(d.max) else f"{d.max:.3e}"
        lines.append(f"  {name:<9} max |deviation| {size}{where}; first differs: {first}")
    lines += [f"  why: {reason}" for reason in c.reasons]
    verdict = "identical" if c.same(0.0) else ("equal" if c.same(tolerance) else "different")
    suffix = f" within {tolerance:g}" if verdict == "equal" else ""
    lines.append(f"runs are {verdict}{suffix}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    if not args.tolerance >= 0:
        raise UserError("--tolerance must be >= 0")
    a, b = read_run(args.a), read_run(args.b)
    comparison = compare_runs(a, b, args.tolerance)
    if args.json:
        body = asdict(comparison)
        body["same"] = comparison.same(args.tolerance)
        body["tolerance"] = args.tolerance
        print(json.dumps(_json_safe(body), indent=2, allow_nan=False))
    elif not args.quiet:  # -q: the exit status says it, as cmp -s
        print(report(comparison, args.tolerance))
    if args.verbose:  # where each trace comes from; stderr when stdout is the document
        for name, run in ((args.a, a), (args.b, b)):
            m = run.metadata
            print(
                f"{name}: scenario {m.get('scenario')}, run {m.get('run_id')}, "
                f"{m.get('producer')}, {m.get('mode', 'lockstep')}",
                file=sys.stderr if args.json else sys.stdout,
            )
    return EXIT_SAME if comparison.same(args.tolerance) else EXIT_DIFFERENT
