"""Hypothesis strategies: random scenarios and random channel models (every channel, the
neighbour channel's per-link specs, ranges and staleness, blackouts).

Shared by the in-process differential tests (tests/unit/test_differential.py) and the smaller set
of the same cases run through real processes (tests/system/test_differential_processes.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from hypothesis import assume
from hypothesis import strategies as st

from swarm.config.channel import CHANNELS
from swarm.config.scenario import LoadedScenario, ScenarioError, validate_scenario

DT = 0.01


def _coordinate(low: float, high: float) -> st.SearchStrategy[float]:
    # whole centimetres: shrinks to readable cases, and the equations see every kind of value
    return st.integers(round(low * 100), round(high * 100)).map(lambda c: c / 100.0)


def _point(low: float, high: float) -> st.SearchStrategy[list[float]]:
    return st.lists(_coordinate(low, high), min_size=2, max_size=2)


@st.composite
def _obstacle(draw: st.DrawFn, low: float, high: float, duration: float) -> dict[str, Any]:
    motion = draw(st.sampled_from(["stationary", "moving", "waypoints"]))
    if motion == "stationary":
        return {"position": draw(_point(low, high))}
    if motion == "moving":
        return {"position": draw(_point(low, high)), "velocity": draw(_point(-3.0, 3.0))}
    count = draw(st.integers(2, 4))
    times = sorted(draw(st.lists(_coordinate(0.0, duration * 1.5), min_size=count,
                                 max_size=count, unique=True)))  # fmt: skip
    return {"waypoints": [[t, *draw(_point(low, high))] for t in times]}


@st.composite
def scenario_data(draw: st.DrawFn) -> dict[str, Any]:
    """A scenario: 2-12 robots in a cluster that links or not, 0-8 obstacles (stationary,
    moving, on waypoints) around it that some robots sense, a target near or far, and a
    duration of a few dozen to a few hundred ticks."""
    n = draw(st.integers(2, 12))
    spacing = draw(st.sampled_from([4.0, 12.0, 25.0]))  # links at 12 and 25 m, crowds at 4
    columns = math.ceil(math.sqrt(n))
    side = spacing * columns
    # a jittered grid: never two robots within the collision radius, yet any layout shape
    offsets = draw(st.lists(_point(-spacing / 3, spacing / 3), min_size=n, max_size=n))
    positions = [
        [spacing * (i % columns) + dx, spacing * (i // columns) + dy]
        for i, (dx, dy) in enumerate(offsets)
    ]
    ticks = draw(st.integers(5, 150))
    duration = round(ticks * DT, 10)
    r_beta = draw(st.sampled_from([10.0, 30.0, 60.0]))
    reach = side + r_beta
    obstacles = draw(st.lists(_obstacle(-reach, reach, duration), max_size=8))
    far = draw(st.booleans())
    target_box = (200.0, 400.0) if far else (-20.0, side + 20.0)
    data: dict[str, Any] = {
        "meta": {"name": "random"},
        "sim": {"dt": DT, "duration": duration},
        "controller": {"r_beta": r_beta},
        "robots": {"positions": positions},
        "obstacles": obstacles,
        "target": {"position": draw(_point(*target_box)), "velocity": draw(_point(-1.0, 1.0))},
    }
    if draw(st.booleans()):
        data["robots"]["velocities"] = draw(st.lists(_point(-2.0, 2.0), min_size=n, max_size=n))
    return data


def _blackout(draw: st.DrawFn) -> str:
    """Outages a run of a few dozen ticks sees: up to 5 per second, 1-40 ticks long."""
    rate = draw(st.sampled_from(["0.5/s", "2/s", "5/s", "0.02/tick"]))
    duration = draw(st.sampled_from(["1tick", "5ticks", "40ticks", "30ms", "0.2s"]))
    length = draw(st.sampled_from(["", ":exp", ":fixed"]))
    return f"blackout={rate}:{duration}{length}"


def _spec(draw: st.DrawFn) -> str:
    """One link spec of the grammar in swarm/config/channel.py."""
    items = []
    delay = draw(st.integers(0, 30))
    unit = draw(st.sampled_from(["ticks", "ms"]))
    base = f"{delay}ticks" if unit == "ticks" else f"{delay * 10}ms"
    if draw(st.booleans()):
        jitter = draw(st.integers(1, 10))
        distribution = draw(st.sampled_from(["", ":uniform", ":normal", ":exp"]))
        items.append(f"{base}+-{jitter}ticks{distribution}")
    elif delay:
        items.append(base)
    loss = draw(st.sampled_from(["none", "bernoulli", "ge"]))
    if loss == "bernoulli":
        items.append(f"loss={draw(st.integers(1, 60))}%")
    elif loss == "ge":
        p_gb, p_bg = draw(st.integers(1, 30)), draw(st.integers(5, 80))
        items.append(f"loss=ge:{p_gb}%/{p_bg}%")
    if draw(st.integers(0, 3)) == 0:
        items.append(_blackout(draw))
    return ",".join(items) or "none"


def _neighbour_links(draw: st.DrawFn, n_robots: int) -> dict[str, Any]:
    """The neighbour channel: its spec for every link, for the links into some robots and for
    some pairs (each more specific key winning), and the range rules and staleness."""
    out: dict[str, Any] = {}
    if draw(st.booleans()):
        out["neighbour"] = _spec(draw)
    for _ in range(draw(st.integers(0, 2))):
        out[f"neighbour@{draw(st.integers(0, n_robots - 1))}"] = _spec(draw)
    for _ in range(draw(st.integers(0, 2))):
        i, j = draw(st.lists(st.integers(0, n_robots - 1), min_size=2, max_size=2, unique=True))
        out[f"neighbour@{i}:{j}"] = _spec(draw)
    if draw(st.booleans()):  # the drawn clusters are 4-25 m apart: some pairs out of range
        out["comm_range"] = float(draw(st.sampled_from([8, 15, 30, 60])))
    loss = draw(st.sampled_from(["", "linear:5:40", "linear:0m:20m", "logdistance:20:2.5:4"]))
    if loss:
        out["range_loss"] = loss
    if draw(st.booleans()):
        out["max_age"] = draw(st.sampled_from([0.01, 0.05, 0.2]))
    if not out:  # the channel on, perfect: neighbours from the links, state for the rest
        out["neighbour"] = "none"
    return out


Neighbour = Literal["never", "sometimes", "always"]


@st.composite
def network_data(draw: st.DrawFn, n_robots: int, neighbour: Neighbour = "never") -> dict[str, Any]:
    """A ``[network]`` table: some channels delayed, jittered, lossy and blacked out, some
    robots with their own spec, compensation on or off, a seed; the neighbour channel too
    (per-link specs, ranges, staleness) in half the cases (``sometimes``) or all."""
    links: dict[str, Any] = {}
    for channel in draw(st.lists(st.sampled_from(CHANNELS), unique=True, max_size=4)):
        links[channel] = _spec(draw)
    for _ in range(draw(st.integers(0, 2))):
        channel = draw(st.sampled_from(CHANNELS))
        links[f"{channel}@{draw(st.integers(0, n_robots - 1))}"] = _spec(draw)
    if neighbour == "always" or (neighbour == "sometimes" and draw(st.booleans())):
        links.update(_neighbour_links(draw, n_robots))
    return {
        **links,
        "seed": draw(st.integers(0, 2**31 - 1)),
        "compensate": draw(st.booleans()),
    }


@dataclass(frozen=True)
class Case:
    """One differential case: a validated scenario (with its channel model)."""

    loaded: LoadedScenario
    data: dict[str, Any]


@st.composite
def cases(draw: st.DrawFn, network: bool = True, neighbour: Neighbour = "sometimes") -> Case:
    data = draw(scenario_data())
    if network:
        n = len(data["robots"]["positions"])
        data["network"] = draw(network_data(n, neighbour))
    try:
        scenario = validate_scenario(data, "random")
    except ScenarioError:
        assume(False)  # e.g. a robot started inside an obstacle: not a case
        raise
    return Case(LoadedScenario(scenario, "random", repr(data)), data)
