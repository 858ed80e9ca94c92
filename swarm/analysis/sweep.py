"""A grid of channel-model runs, each judged from its trace, held against the theory.

``swarm sweep`` (swarm/sweep_cmd.py) is the shell; this module is the logic:

- :func:`parse_delay_list` / :func:`parse_loss_list`: ``state=0,5,10ticks`` and ``0,5,10%``;
- :func:`grid`: the points (delays x losses x seeds), each a set of ``--latency`` flags;
- :func:`point_result`: one point's row, judged from its trace (swarm/cli/sweep_points.py runs it);
- :func:`judge`: the oscillation measure and the verdict of one run (docs/latency.md,
  "Sweep results");
- :func:`predicted_critical_delay` (swarm/analysis/stability.py) and
  :func:`measured_critical_delay`.

The judgement looks at the *final window*: the last ``window_s`` seconds of the run, and of
those only the free-space ticks (no robot senses an obstacle and r_k^alpha = r_0^alpha), so
neither the obstacles nor the start-up transient are mistaken for the delay's effect.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from swarm.analysis.metrics import Analysis, analyze, tick_series
from swarm.analysis.stability import critical_delay, hexagon, rhombus
from swarm.channel.model import CHANNELS, ROUNDING_SLACK
from swarm.trace.reader import RunData

Mode = Literal["lockstep", "realtime"]

# A formation "oscillates" when its linked pair distances swing, in the final window, with a
# standard deviation above this fraction of r_0^alpha (0.5 m for Table I): a quarter of the
# +-5 % band that analyze calls "in formation". A settled formation scores ~1e-3 m; one past
# its critical delay settles into a limit cycle of metres.
OSCILLATION_FRACTION = 0.025
DEFAULT_WINDOW_S = 100.0
VERDICTS = ("ok", "oscillates", "split", "collides", "unjudged")
FAILURES = ("oscillates", "split", "collides")

_NUMBER = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_DELAY_UNITS = {"ms": (1e-3, "s"), "s": (1.0, "s"), "ticks": (1.0, "ticks"), "tick": (1.0, "ticks")}


class SweepError(ValueError):
    """A bad sweep flag; str() is one line naming the flag."""


# -- the grid ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DelayAxis:
    """One ``--latency CHANNEL=LIST``: a channel and its delays, all in one unit."""

    channel: str
    values: tuple[float, ...]  # in ``unit``
    unit: Literal["s", "ticks"]

    def seconds(self, value: float, dt: float) -> float:
        return value * dt if self.unit == "ticks" else value

    def spec(self, value: float) -> str:
        """The delay as a spec item the channel model parses (``25ticks``, ``0.05s``)."""
        return f"{value:.12g}ticks" if self.unit == "ticks" else f"{value:.12g}s"


@dataclass(frozen=True)
class LossAxis:
    """``--loss [CHANNEL=]LIST``: Bernoulli loss probabilities on one channel."""

    channel: str
    values: tuple[float, ...]  # probabilities in [0, 1]


def _split_list(text: str, flag: str) -> list[str]:
    items = [item.strip() for item in text.split(",")]
    if not text.strip() or any(not item for item in items):
        raise SweepError(f"{flag}: {text!r}: expected a comma-separated list, e.g. 0,5,10")
    return items


def parse_delay_list(text: str) -> DelayAxis:
    """``CHANNEL=V1,V2,...UNIT`` (UNIT: ms, s, ticks; it may also follow every value, the same
    each time), e.g. ``state=0,5,10,20,25,30ticks`` or ``rk=0,50,100ms``."""
    flag = "--latency"
    key, sep, body = text.partition("=")
    channel = key.strip()
    if not sep:
        raise SweepError(f"{flag} {text!r}: expected CHANNEL=LIST, e.g. state=0,5,10,25ticks")
    if channel not in CHANNELS:
        raise SweepError(f"{flag} {text!r}: unknown channel {channel!r} ({', '.join(CHANNELS)})")
    items = _split_list(body, f"{flag} {text!r}")
    unit_of_last = re.fullmatch(rf"({_NUMBER})\s*(ms|s|ticks|tick)", items[-1])
    if unit_of_last is None:
        raise SweepError(
            f"{flag} {text!r}: the list needs one unit at its end (ms, s or ticks), "
            "e.g. state=0,5,10ticks"
        )
    unit = unit_of_last.group(2)
    scale, kind = _DELAY_UNITS[unit]
    values = []
    for item in items:
        match = re.fullmatch(rf"({_NUMBER})\s*(ms|s|ticks|tick)?", item)
        if match is None:
            raise SweepError(f"{flag} {text!r}: {item!r} is not a delay (a number, unit {unit})")
        if match.group(2) is not None and _DELAY_UNITS[match.group(2)] != (scale, kind):
            raise SweepError(f"{flag} {text!r}: {item!r}: every value takes the one unit {unit}")
        values.append(float(match.group(1)) * scale)
    if len(set(values)) != len(values):
        raise SweepError(f"{flag} {text!r}: a delay is listed twice")
    return DelayAxis(channel, tuple(values), kind)  # type: ignore[arg-type]


def parse_loss_list(text: str, default_channel: str) -> LossAxis:
    """``[CHANNEL=]P1,P2,...`` with an optional ``%`` at the end (then every value is in %),
    e.g. ``0,5,10%`` or ``rk=0,0.1,0.2``. Without a channel: ``default_channel``."""
    flag = "--loss"
    key, sep, body = text.rpartition("=")
    channel = key.strip() if sep else default_channel
    if sep and channel not in CHANNELS:
        raise SweepError(f"{flag} {text!r}: unknown channel {channel!r} ({', '.join(CHANNELS)})")
    raw = body.strip()
    percent = raw.endswith("%")
    items = _split_list(raw[:-1] if percent else raw, f"{flag} {text!r}")
    values = []
    for item in items:
        item = item.removesuffix("%").strip() if percent else item
        if re.fullmatch(_NUMBER, item) is None:
            raise SweepError(f"{flag} {text!r}: {item!r} is not a probability (0.05 or 5%)")
        value = float(item) / (100.0 if percent else 1.0)
        if not 0.0 <= value <= 1.0:
            raise SweepError(f"{flag} {text!r}: {item!r} is outside 0..1 (0%..100%)")
        values.append(value)
    if len(set(values)) != len(values):
        raise SweepError(f"{flag} {text!r}: a loss is listed twice")
    return LossAxis(channel, tuple(values))


@dataclass(frozen=True)
class GridPoint:
    """One run of the grid: a delay per swept channel, a loss, a seed."""

    index: int
    delays: tuple[tuple[DelayAxis, float], ...]  # (axis, value in the axis unit)
    loss_channel: str | None
    loss: float
    seed: int

    def latency_flags(self) -> list[str]:
        """The ``--latency CHANNEL=SPEC`` values of this point (one per channel)."""
        items: dict[str, list[str]] = {}
        for axis, value in self.delays:
            items.setdefault(axis.channel, []).append(axis.spec(value))
        if self.loss_channel is not None and self.loss > 0.0:
            items.setdefault(self.loss_channel, []).append(f"loss={self.loss:.12g}")
        return [f"{channel}={','.join(parts)}" for channel, parts in items.items()]

    def label(self) -> str:
        """A file-name-safe name: ``007-state25ticks-loss0.05-seed1``."""
        delays = "-".join(f"{a.channel}{a.spec(v)}" for a, v in self.delays) or "nodelay"
        return f"{self.index:03d}-{delays}-loss{self.loss:.12g}-seed{self.seed}"


def grid(
    delays: Sequence[DelayAxis], loss: LossAxis | None, seeds: Sequence[int]
) -> list[GridPoint]:
    """Every combination, the first delay axis varying slowest, then the others, the loss,
    and the seed fastest."""
    combos: list[tuple[tuple[DelayAxis, float], ...]] = [()]
    for axis in delays:
        combos = [(*c, (axis, v)) for c in combos for v in axis.values]
    losses = loss.values if loss is not None else (0.0,)
    channel = loss.channel if loss is not None else None
    points: list[GridPoint] = []
    for combo in combos:
        for p in losses:
            for seed in seeds:
                points.append(GridPoint(len(points), combo, channel, p, seed))
    for axis in delays:  # two flags on one channel would silently merge into one spec
        if sum(a.channel == axis.channel for a in delays) > 1:
            raise SweepError(f"--latency: channel {axis.channel} is swept twice")
    return points


# -- one point -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepConfig:
    """What every point shares (picklable: it crosses into the worker processes)."""

    scenario: str
    overrides: tuple[str, ...] = ()
    robots: int | None = None
    duration: float | None = None
    mode: Mode = "lockstep"
    speed: float | None = None  # realtime only
    window_s: float = DEFAULT_WINDOW_S


def judge(run: RunData, analysis: Analysis, window_s: float) -> dict[str, Any]:
    """The oscillation measure and the verdict of one run (see the module doc).

    - ``window_ticks``: the free-space ticks among the last ``window_s`` seconds;
    - ``oscillation_m``: over the robot pairs alpha-linked at some window tick, the RMS of
      each pair distance's standard deviation in time (0 for a formation that holds its
      shape, even a compressed one; None when the window has no tick or no linked pair);
    - ``window_components``: the most alpha-graph components at a window tick;
      ``fewest_components_before``: the fewest at any tick before the window;
    - ``verdict``: ``collides`` (analyze counts a contact), else ``split`` (the window has
      more components than the run had reached before it: a formation that had come
      together is apart in free space), else ``oscillates`` (``oscillation_m`` above
      :data:`OSCILLATION_FRACTION` r_0^alpha), else ``ok``; ``unjudged`` when the window is
      empty and nothing collided.
    """
    ctrl = run.controller
    r0 = float(ctrl["r0_alpha"])
    limit = OSCILLATION_FRACTION * r0
    t = run.t
    free = run.r_k >= r0 * (1.0 - 1e-12)
    if run.sensed_count is not None:
        free &= np.maximum(run.sensed_count, 0).sum(axis=1) == 0
    start = t[-1] - window_s if run.n_ticks else 0.0
    in_window = free & (t > start - 1e-9)
    ticks = np.flatnonzero(in_window)
    series = tick_series(run, analysis.collision_radius)
    before = series.components[t <= start - 1e-9]
    window_components = int(series.components[ticks].max()) if ticks.size else None
    fewest_before = int(before.min()) if before.size else None
    oscillation = None
    if ticks.size and run.n_robots > 1:
        i, j = np.triu_indices(run.n_robots, k=1)
        p = run.p[ticks]
        d = np.hypot(*(p[:, i] - p[:, j]).transpose(2, 0, 1))  # (W, pairs)
        linked = (d <= run.r_alpha[ticks, None]).any(axis=0)
        if linked.any():
            oscillation = float(np.sqrt(np.mean(d[:, linked].std(axis=0) ** 2)))
    if analysis.collisions > 0:
        verdict = "collides"
    elif ticks.size == 0:
        verdict = "unjudged"
    elif (
        fewest_before is not None
        and window_components is not None
        and (window_components > fewest_before)
    ):
        verdict = "split"
    elif oscillation is not None and oscillation > limit:
        verdict = "oscillates"
    elif oscillation is None and window_components is not None and window_components > 1:
        verdict = "split"  # nobody is linked in the window: the formation is gone
    else:
        verdict = "ok"
    return {
        "window_s": window_s,
        "window_ticks": int(ticks.size),
        "oscillation_m": None if oscillation is None else round(oscillation, 6),
        "oscillation_limit_m": limit,
        "window_components": window_components,
        "fewest_components_before": fewest_before,
        "verdict": verdict,
    }


def point_result(config: SweepConfig, point: GridPoint, path: Path, run: RunData) -> dict[str, Any]:
    """One point's row of the sweep: its channel model, its metrics and its verdict."""
    analysis = analyze(run)
    dt = run.dt
    delays = {a.channel: a.seconds(v, dt) for a, v in point.delays}
    first = point.delays[0] if point.delays else None
    delay_s = first[0].seconds(first[1], dt) if first else 0.0
    return {
        "index": point.index,
        "delay_channel": first[0].channel if first else None,
        "delay_s": _round(delay_s),
        "delay_ticks": _ticks(delay_s, dt),
        "delays_s": {c: _round(s) for c, s in delays.items()},
        "loss_channel": point.loss_channel,
        "loss": point.loss,
        "seed": point.seed,
        "latency": point.latency_flags(),
        **analysis.to_json(),
        **judge(run, analysis, config.window_s),
        "trace": str(path),
    }


def _round(x: float) -> float:
    return round(float(x), 9)


def _ticks(seconds: float, dt: float) -> int:
    """A delay in whole ticks, rounded as the channel model rounds (swarm/channel/model.py)."""
    return math.floor(seconds / dt + 0.5 + ROUNDING_SLACK)


# -- theory and measurement -------------------------------------------------------------------


def reference_formation(n_robots: int, r_k: float) -> tuple[str, np.ndarray] | None:
    """The equilibrium a free formation of ``n_robots`` settles in, where we know it."""
    if n_robots == 2:
        return "pair", np.array([[0.0, 0.0], [r_k, 0.0]])
    if n_robots == 3:
        h = r_k * math.sqrt(3.0) / 2.0
        return "triangle", np.array([[0.0, 0.0], [r_k, 0.0], [r_k / 2.0, h]])
    if n_robots == 4:
        return "rhombus", rhombus(r_k)
    if n_robots == 7:
        return "hexagon", hexagon(r_k)
    return None


def predicted_critical_delay(scenario: Any, channel: str | None) -> dict[str, Any]:
    """:func:`~swarm.analysis.stability.critical_delay` of the swept channel (r_0^alpha, far).

    Keys: ``channel``, ``formation``, ``r_k``, ``seconds`` (continuous tau_c), ``ticks``
    (tau_c / dt), ``sampled_ticks`` (the lockstep loop's margin, a real number),
    ``first_unstable_tick`` (lockstep), ``omega`` (rad/s), ``note``. Numbers are None when
    there is no prediction (the note says why) or no critical delay (rk, repulsion).
    """
    ctrl, dt, n = scenario.controller, scenario.sim.dt, scenario.n_robots
    r_k = ctrl.r0_alpha
    out: dict[str, Any] = {
        "channel": channel,
        "formation": None,
        "r_k": r_k,
        "seconds": None,
        "ticks": None,
        "sampled_ticks": None,
        "first_unstable_tick": None,
        "omega": None,
        "note": "",
    }
    if channel is None:
        out["note"] = "no delay is swept"
        return out
    if channel == "repulsion":
        out["note"] = "repulsion only matters near obstacles: no free-space prediction"
        return out
    formation = reference_formation(n, r_k)
    if formation is None:
        out["note"] = f"no reference formation for {n} robots (2, 3, 4 and 7 have one)"
        return out
    name, positions = formation
    out["formation"] = name
    mass = scenario.robots.mass
    result = critical_delay(ctrl, positions, r_k, channel, dt, "far", mass)  # type: ignore[arg-type]
    if math.isinf(result.delay_s):
        out["note"] = f"r_k is constant in free space: no delay on {channel} destabilises"
        return out
    out.update(
        seconds=round(result.delay_s, 6),
        ticks=round(result.ticks, 4),
        sampled_ticks=round(result.sampled_ticks, 4),
        first_unstable_tick=result.first_unstable_tick,
        omega=round(result.omega, 6),
    )
    return out


def measured_critical_delay(points: Sequence[dict[str, Any]], dt: float) -> dict[str, Any]:
    """The smallest swept delay (first ``--latency`` axis) at which a point fails.

    Only the points at the lowest swept loss count, so a loss sweep does not pass for a delay
    effect; every seed and every other axis value does (one failing seed is a failure).
    Keys: ``seconds``, ``ticks``, ``verdicts`` (of the failing points at that delay),
    ``largest_passing_below`` (seconds: the largest swept delay below it, all points ok),
    ``note``.
    """
    out: dict[str, Any] = {"seconds": None, "ticks": None, "verdicts": [],
                           "largest_passing_below": None, "note": ""}  # fmt: skip
    if not points or points[0]["delay_channel"] is None:
        out["note"] = "no delay is swept"
        return out
    lowest = min(p["loss"] for p in points)
    by_delay: dict[float, list[dict[str, Any]]] = {}
    for p in points:
        if p["loss"] == lowest:
            by_delay.setdefault(p["delay_s"], []).append(p)
    passing = None
    for delay in sorted(by_delay):
        failed = sorted({p["verdict"] for p in by_delay[delay] if p["verdict"] in FAILURES})
        if failed:
            out.update(seconds=delay, ticks=_ticks(delay, dt), verdicts=failed,
                       largest_passing_below=passing)  # fmt: skip
            return out
        passing = delay
    out["note"] = "no swept delay failed"
    out["largest_passing_below"] = passing
    return out


def measured_critical_loss(points: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The smallest swept loss at which a point fails, at the smallest swept delay."""
    out: dict[str, Any] = {"loss": None, "verdicts": [], "note": ""}
    if not points or points[0]["loss_channel"] is None:
        out["note"] = "no loss is swept"
        return out
    lowest = min(p["delay_s"] for p in points)
    for loss in sorted({p["loss"] for p in points}):
        at = [p for p in points if p["loss"] == loss and p["delay_s"] == lowest]
        failed = sorted({p["verdict"] for p in at if p["verdict"] in FAILURES})
        if failed:
            out.update(loss=loss, verdicts=failed)
            return out
    out["note"] = "no swept loss failed"
    return out
