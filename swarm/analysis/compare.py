"""``swarm compare A.mcap B.mcap``: how far two runs are apart, and from which tick.

Runs are aligned by tick (the header's tick, not the file order). For positions,
velocities, commands and r_k^alpha it reports the largest absolute deviation over the common
ticks and the first tick whose deviation exceeds the tolerance (0: any difference at all).
"""

from __future__ import annotations

import argparse
import json
import math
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
        return lengths and all(d.max <= tolerance for d in self.fields.values())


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
    if n_a != n_b:
        raise UserError(f"the runs have different robot counts ({n_a} and {n_b})")

    def dev(x: np.ndarray | None, y: np.ndarray | None) -> Deviation:
        if x is None or y is None:
            return Deviation(float("nan"), None, None)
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
    )


def report(comparison: Comparison, tolerance: float) -> str:
    c = comparison
    lines = [
        f"ticks: {c.ticks_a} and {c.ticks_b}, {c.common_ticks} in common; robots: {c.robots_a}"
    ]
    for name, d in c.fields.items():
        first = "never" if d.first_tick is None else f"tick {d.first_tick}"
        where = "" if d.at_tick is None else f" (at tick {d.at_tick})"
        lines.append(f"  {name:<9} max |deviation| {d.max:.3e}{where}; first differs: {first}")
    verdict = "identical" if c.same(0.0) else ("equal" if c.same(tolerance) else "different")
    suffix = f" within {tolerance:g}" if verdict == "equal" else ""
    lines.append(f"runs are {verdict}{suffix}")
    return "\n".join(lines)


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return "missing_in_one" if value > 0 else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def main(args: argparse.Namespace) -> int:
    if not args.tolerance >= 0:
        raise UserError("--tolerance must be >= 0")
    comparison = compare_runs(read_run(args.a), read_run(args.b), args.tolerance)
    if args.json:
        body = asdict(comparison)
        body["same"] = comparison.same(args.tolerance)
        body["tolerance"] = args.tolerance
        # JSON has no infinity: a value present in one run only (an infinite deviation) is
        # "missing_in_one" (strict JSON parsers refused the bare Infinity, issue 14)
        print(json.dumps(_finite(body), indent=2, allow_nan=False))
    else:
        print(report(comparison, args.tolerance))
    return EXIT_SAME if comparison.same(args.tolerance) else EXIT_DIFFERENT
