"""A grid of runs over channel models and scenario values, each judged, held against theory.

``swarm sweep`` (swarm/cli/sweep.py) is the shell; this module is the logic:

- :func:`parse_delay_list`, :func:`parse_loss_list`, :func:`parse_jitter_list`,
  :func:`parse_vary`, :func:`parse_robots`: the axes (``state=0,5,10ticks``, ``0,5,10%``,
  ``0,5ticks``, ``controller.k_iv_j=0.5,1,2``, ``4,6``);
- :func:`grid`: the points (scenario values x robots x delays x jitter x losses x seeds);
- :func:`point_result`: one point's row, judged (swarm/cli/sweep_points.py runs it);
- :func:`series` and :func:`measured_critical_delay` / :func:`measured_critical_loss`: the
  delay (or loss) axis at fixed other values, and where along it the formation first fails,
  bracketed by a judged passing value below;
- :func:`aggregates`: per point over its seeds, each metric's mean and 95 % interval and the
  share of each verdict (swarm/analysis/stats.py).

The judgement is swarm/analysis/judge.py's; the theory swarm/analysis/theory.py's.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from swarm.analysis.judge import DEFAULT_WINDOW_S, FAILURES, VERDICTS, Shape, judge, shape_from_json
from swarm.analysis.metrics import analyze
from swarm.analysis.stats import mean_interval, wilson_interval
from swarm.channel.model import ROUNDING_SLACK
from swarm.config.channel import LINK_CHANNELS
from swarm.config.scenario import ScenarioError, parse_override
from swarm.trace.reader import RunData

Mode = Literal["lockstep", "realtime"]
__all__ = ["DEFAULT_WINDOW_S", "FAILURES", "VERDICTS"]
# The metrics whose mean and 95 % interval over the seeds each aggregate carries.
METRICS = (
    "oscillation_m",
    "min_robot_distance",
    "min_obstacle_distance",
    "collisions",
    "formation_rmse",
    "time_to_target_s",
    "formation_time_s",
    "connected_formation_time_s",
    "final_target_distance",
    "rk_min",
    "window_components",
)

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
    if channel not in LINK_CHANNELS:
        raise SweepError(
            f"{flag} {text!r}: unknown channel {channel!r} ({', '.join(LINK_CHANNELS)})"
        )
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
    if sep and channel not in LINK_CHANNELS:
        raise SweepError(
            f"{flag} {text!r}: unknown channel {channel!r} ({', '.join(LINK_CHANNELS)})"
        )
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
class JitterAxis:
    """``--jitter [CHANNEL=]LIST[:DIST]``: jitter amplitudes on one channel (spec ``+-J``)."""

    channel: str
    values: tuple[float, ...]  # in ``unit``
    unit: Literal["s", "ticks"]
    distribution: str = "uniform"

    def spec(self, value: float) -> str:
        unit = "ticks" if self.unit == "ticks" else "s"
        tail = "" if self.distribution == "uniform" else f":{self.distribution}"
        return f"+-{value:.12g}{unit}{tail}"

    def seconds(self, value: float, dt: float) -> float:
        return value * dt if self.unit == "ticks" else value


def parse_jitter_list(text: str, default_channel: str) -> JitterAxis:
    """``[CHANNEL=]J1,J2,...UNIT[:uniform|normal|exp]``, e.g. ``0,5,10ticks`` or
    ``state=0,20ms:normal``: the jitter around the point's delay (docs/latency.md, Specs)."""
    body, _, dist = text.partition(":")
    distribution = dist.strip() or "uniform"
    if distribution not in ("uniform", "normal", "exp"):
        raise SweepError(
            f"--jitter {text!r}: unknown distribution {distribution!r} (uniform, normal, exp)"
        )
    key, sep, values = body.rpartition("=")
    channel = key.strip() if sep else default_channel
    try:
        axis = parse_delay_list(f"{channel}={values}")
    except SweepError as exc:
        raise SweepError(str(exc).replace("--latency", "--jitter", 1)) from None
    return JitterAxis(channel, axis.values, axis.unit, distribution)


@dataclass(frozen=True)
class VaryAxis:
    """``--vary SECTION.KEY=LIST``: any scenario value, each a TOML value (as ``--set``)."""

    key: str
    values: tuple[str, ...]  # the TOML texts, as given


def _split_values(text: str) -> list[str]:
    """Split on the commas outside brackets and quotes: ``[1,2],[3,4]`` is two values."""
    items: list[str] = []
    current: list[str] = []
    depth, quote = 0, ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append("".join(current).strip())
            current = []
            continue
        current.append(ch)
    items.append("".join(current).strip())
    return items


def parse_vary(text: str) -> VaryAxis:
    """``controller.k_iv_j=0.5,1,2`` or ``robots.positions=[[0,0],[22,0]],[[0,0],[30,0]]``."""
    key, sep, body = text.partition("=")
    items = _split_values(body) if sep else []
    if not sep or not body.strip() or any(not item for item in items):
        raise SweepError(
            f"--vary {text!r}: expected SECTION.KEY=LIST, e.g. controller.k_iv_j=0.5,1,2"
        )
    for item in items:
        try:
            parse_override(f"{key}={item}")  # a key the scenario lacks is its error, at load
        except ScenarioError as exc:
            raise SweepError(f"--vary {text!r}: {exc.reason}") from None
    if len(set(items)) != len(items):
        raise SweepError(f"--vary {text!r}: a value is listed twice")
    return VaryAxis(key.strip(), tuple(items))


def parse_robots(text: str) -> tuple[int, ...]:
    """``--robots 4,6,8``: robot counts (the scenario scaled as ``--robots N`` does)."""
    items = _split_list(text, f"--robots {text!r}")
    if any(re.fullmatch(r"[0-9]+", item) is None for item in items):
        raise SweepError(f"--robots {text!r}: expected robot counts, e.g. 4,6,8")
    values = tuple(int(item) for item in items)
    if len(set(values)) != len(values):
        raise SweepError(f"--robots {text!r}: a count is listed twice")
    return values


@dataclass(frozen=True)
class Variant:
    """The scenario values of a group of points: ``--vary`` values and a robot count (the
    undelayed baseline, the formation and the prediction are per group)."""

    vary: tuple[tuple[str, str], ...] = ()  # (SECTION.KEY, TOML value)
    robots: int | None = None

    def overrides(self) -> tuple[str, ...]:
        return tuple(f"{key}={value}" for key, value in self.vary)

    def to_json(self) -> dict[str, Any]:
        return {"vary": dict(self.vary), "robots": self.robots}

    def label(self) -> str:
        parts = [f"{k.rsplit('.', 1)[-1]}{v}" for k, v in self.vary]
        parts += [] if self.robots is None else [f"n{self.robots}"]
        return re.sub(r"[^A-Za-z0-9_.+-]", "_", "-".join(parts))


@dataclass(frozen=True)
class GridPoint:
    """One run of the grid: scenario values, a delay per swept channel, jitter, loss, seed."""

    index: int
    delays: tuple[tuple[DelayAxis, float], ...]  # (axis, value in the axis unit)
    loss_channel: str | None
    loss: float
    seed: int
    group: Variant = Variant()
    group_index: int = 0
    jitter: tuple[JitterAxis, float] | None = None

    def latency_flags(self) -> list[str]:
        """The ``--latency CHANNEL=SPEC`` values of this point (one per channel)."""
        items: dict[str, list[str]] = {}
        for axis, value in self.delays:
            items.setdefault(axis.channel, []).append(axis.spec(value))
        if self.jitter is not None and self.jitter[1] > 0.0:
            jitter, amount = self.jitter
            parts = items.setdefault(jitter.channel, ["0ticks"])
            parts[0] += jitter.spec(amount)
        if self.loss_channel is not None and self.loss > 0.0:
            items.setdefault(self.loss_channel, []).append(f"loss={self.loss:.12g}")
        return [f"{channel}={','.join(parts)}" for channel, parts in items.items()]

    def label(self) -> str:
        """A file-name-safe name: ``007-state25ticks-loss0.05-seed1``."""
        delays = "-".join(f"{a.channel}{a.spec(v)}" for a, v in self.delays) or "nodelay"
        group = self.group.label()
        jitter = "" if self.jitter is None else f"-jitter{self.jitter[1]:.12g}"
        return (
            f"{self.index:03d}{'-' + group if group else ''}-{delays}{jitter}"
            f"-loss{self.loss:.12g}-seed{self.seed}"
        )


def groups(vary: Sequence[VaryAxis] = (), robots: Sequence[int] = ()) -> list[Variant]:
    """Every combination of the scenario values, the first ``--vary`` slowest."""
    combos: list[tuple[tuple[str, str], ...]] = [()]
    for axis in vary:
        combos = [(*c, (axis.key, v)) for c in combos for v in axis.values]
    counts: Sequence[int | None] = tuple(robots) or (None,)
    return [Variant(combo, n) for combo in combos for n in counts]


def grid(
    delays: Sequence[DelayAxis],
    loss: LossAxis | None,
    seeds: Sequence[int],
    *,
    jitter: JitterAxis | None = None,
    scenarios: Sequence[Variant] = (Variant(),),
) -> list[GridPoint]:
    """Every combination: the scenario values slowest, then the first delay axis, the
    others, the jitter, the loss, and the seed fastest."""
    for axis in delays:  # two flags on one channel would silently merge into one spec
        if sum(a.channel == axis.channel for a in delays) > 1:
            raise SweepError(f"--latency: channel {axis.channel} is swept twice")
    combos: list[tuple[tuple[DelayAxis, float], ...]] = [()]
    for axis in delays:
        combos = [(*c, (axis, v)) for c in combos for v in axis.values]
    losses = loss.values if loss is not None else (0.0,)
    channel = loss.channel if loss is not None else None
    jitters: Sequence[tuple[JitterAxis, float] | None] = (
        [(jitter, v) for v in jitter.values] if jitter is not None else [None]
    )
    points: list[GridPoint] = []
    for g, group in enumerate(scenarios):
        for combo in combos:
            for j in jitters:
                for p in losses:
                    for seed in seeds:
                        points.append(GridPoint(len(points), combo, channel, p, seed, group, g, j))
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
    keep_traces: bool = True  # lockstep: write each trace (-o DIR, --report), else in memory


def point_result(
    config: SweepConfig, point: GridPoint, path: Path | None, run: RunData
) -> dict[str, Any]:
    """One point's row of the sweep: its channel model, its metrics and its verdict (judged
    without the expected shape: the parent applies it, :func:`with_expected_shape`)."""
    analysis = analyze(run)
    dt = run.dt
    delays = {a.channel: a.seconds(v, dt) for a, v in point.delays}
    first = point.delays[0] if point.delays else None
    delay_s = first[0].seconds(first[1], dt) if first else 0.0
    jitter = point.jitter
    return {
        "index": point.index,
        "group": point.group_index,
        "vary": dict(point.group.vary),
        "delay_channel": first[0].channel if first else None,
        "delay_s": _round(delay_s),
        "delay_ticks": _ticks(delay_s, dt),
        "delays_s": {c: _round(s) for c, s in delays.items()},
        "jitter_channel": None if jitter is None else jitter[0].channel,
        "jitter_s": 0.0 if jitter is None else _round(jitter[0].seconds(jitter[1], dt)),
        "loss_channel": point.loss_channel,
        "loss": point.loss,
        "seed": point.seed,
        "latency": point.latency_flags(),
        **analysis.to_json(),
        **judge(run, analysis, config.window_s).to_json(),
        "trace": None if path is None else str(path),
    }


def with_expected_shape(row: dict[str, Any], expected: Shape | None) -> dict[str, Any]:
    """The row judged against the formation the prediction assumes (a judge.Shape): a point
    that would pass (``ok``, or ``unjudged`` as not settled) in another shape is
    ``unjudged``, as :func:`swarm.analysis.judge.judge` with ``expected`` would say."""
    shape = row["window_shape"]
    if expected is None or shape is None:
        return row
    settling = row["verdict"] == "unjudged" and row["reason"].startswith("not settled")
    if row["verdict"] != "ok" and not settling:
        return row
    got = shape_from_json(shape)
    if got.matches(expected):
        return row
    another = (
        f"another shape: the window holds {got.describe()}; the prediction linearises"
        f" {expected.describe()}"
    )
    reason = (
        row["reason"].replace("not settled", another, 1)
        if settling
        else f"{another}, at rest: a formation the prediction is not for"
    )
    return {**row, "verdict": "unjudged", "reason": reason}


def _round(x: float) -> float:
    return round(float(x), 9)


def _ticks(seconds: float, dt: float) -> int:
    """A delay in whole ticks, rounded as the channel model rounds (swarm/channel/model.py)."""
    return math.floor(seconds / dt + 0.5 + ROUNDING_SLACK)


# -- series, measurement, statistics --------------------------------------------------------------

# What fixes a series along the delay axis: everything but the delay and the seed.
_DELAY_SERIES_KEYS = ("group", "jitter_s", "loss")
_LOSS_SERIES_KEYS = ("group", "jitter_s", "delay_s")


def _other_delays(point: dict[str, Any]) -> tuple[tuple[str, float], ...]:
    return tuple(
        sorted((c, s) for c, s in point["delays_s"].items() if c != point["delay_channel"])
    )


def series(points: Sequence[dict[str, Any]], along: str = "delay") -> list[list[dict[str, Any]]]:
    """The points grouped by everything but the ``delay`` (or ``loss``) and the seed, in
    grid order: each list is one line along that axis."""
    keys = _DELAY_SERIES_KEYS if along == "delay" else _LOSS_SERIES_KEYS
    lines: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for p in points:
        lines.setdefault((*(p[k] for k in keys), _other_delays(p)), []).append(p)
    return list(lines.values())


def _status(points: Sequence[dict[str, Any]]) -> str:
    """fail if any seed fails, pass if every seed is ok, else unjudged."""
    verdicts = {p["verdict"] for p in points}
    if verdicts & set(FAILURES):
        return "fail"
    return "pass" if verdicts == {"ok"} else "unjudged"


def _bracket(by_value: dict[float, list[dict[str, Any]]], what: str) -> dict[str, Any]:
    """The first failing value with a judged passing value right below it."""
    out: dict[str, Any] = {"value": None, "verdicts": [], "largest_passing_below": None, "note": ""}
    below: tuple[float, str] | None = None
    for value in sorted(by_value):
        status = _status(by_value[value])
        if status == "fail":
            out["verdicts"] = sorted({p["verdict"] for p in by_value[value]} & set(FAILURES))
            if below is None:
                out["note"] = (
                    f"the smallest swept {what} already fails: the critical {what} "
                    "is below it (not bracketed)"
                )
            elif below[1] != "pass":
                out["note"] = f"the {what} below the first failure is unjudged: not bracketed"
            else:
                out.update(value=value, largest_passing_below=below[0])
            out["first_failure"] = value
            return out
        below = (value, status)
        if status == "pass":
            out["largest_passing_below"] = value
    judged = any(_status(v) == "pass" for v in by_value.values())
    out["note"] = f"no swept {what} failed" if judged else f"no swept {what} could be judged"
    return out


def measured_critical_delay(points: Sequence[dict[str, Any]], dt: float) -> dict[str, Any]:
    """The smallest swept delay of one series (or of the points at their lowest loss) at
    which a point fails, bracketed: the swept delay right below it must pass (every seed
    ``ok``); otherwise ``seconds`` is null and the note says why.

    Keys: ``seconds``, ``ticks``, ``verdicts`` (of the failing points at that delay),
    ``largest_passing_below`` (s), ``first_failure_s``, ``note``.
    """
    out: dict[str, Any] = {
        "seconds": None,
        "ticks": None,
        "verdicts": [],
        "largest_passing_below": None,
        "first_failure_s": None,
        "note": "",
    }
    if not points or points[0]["delay_channel"] is None:
        out["note"] = "no delay is swept"
        return out
    lowest = min(p["loss"] for p in points)
    by_delay: dict[float, list[dict[str, Any]]] = {}
    for p in points:
        if p["loss"] == lowest:
            by_delay.setdefault(p["delay_s"], []).append(p)
    found = _bracket(by_delay, "delay")
    value = found["value"]
    out.update(
        seconds=value,
        ticks=None if value is None else _ticks(value, dt),
        verdicts=found["verdicts"],
        largest_passing_below=found["largest_passing_below"],
        first_failure_s=found.get("first_failure"),
        note=found["note"],
    )
    return out


def measured_critical_loss(points: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The smallest swept loss at which a point fails (at the smallest swept delay, or along
    one loss series), bracketed as the delay is."""
    out: dict[str, Any] = {"loss": None, "verdicts": [], "largest_passing_below": None, "note": ""}
    if not points or points[0]["loss_channel"] is None:
        out["note"] = "no loss is swept"
        return out
    lowest = min(p["delay_s"] for p in points)
    by_loss: dict[float, list[dict[str, Any]]] = {}
    for p in points:
        if p["delay_s"] == lowest:
            by_loss.setdefault(p["loss"], []).append(p)
    found = _bracket(by_loss, "loss")
    out.update(
        loss=found["value"],
        verdicts=found["verdicts"],
        largest_passing_below=found["largest_passing_below"],
        note=found["note"],
    )
    return out


def aggregates(points: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per grid point over its seeds: the mean and 95 % interval of each of
    :data:`METRICS` (Student's t; over the seeds where the metric is not null) and the share
    of each verdict with its 95 % Wilson interval."""
    by_point: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for p in points:
        key = (p["group"], p["delay_s"], _other_delays(p), p["jitter_s"], p["loss"])
        by_point.setdefault(key, []).append(p)
    out = []
    for runs in by_point.values():
        first = runs[0]
        n = len(runs)
        shares = {}
        for verdict in VERDICTS:
            k = sum(r["verdict"] == verdict for r in runs)
            if k:
                share_low, share_high = wilson_interval(k, n)
                shares[verdict] = {"share": k / n, "low": share_low, "high": share_high}
        metrics = {}
        for name in METRICS:
            values = [float(r[name]) for r in runs if r[name] is not None]
            mean, low, high = mean_interval(values)
            metrics[name] = {"n": len(values), "mean": mean, "low": low, "high": high}
        out.append(
            {
                "points": [r["index"] for r in runs],
                "group": first["group"],
                "vary": first["vary"],
                "robots": first["robots"],
                "delay_channel": first["delay_channel"],
                "delay_s": first["delay_s"],
                "delay_ticks": first["delay_ticks"],
                "delays_s": first["delays_s"],
                "jitter_s": first["jitter_s"],
                "loss": first["loss"],
                "seeds": [r["seed"] for r in runs],
                "verdicts": shares,
                "metrics": metrics,
            }
        )
    return out
