"""The typed JSON channels of a trace, beside the msgpack record of the wire: what Foxglove's
Plot, 3D and Log panels decode without a msgpack decoder (docs/trace-format.md).

- ``/swarm/summary`` (``swarm.TickSummary``, this project's JSON Schema): one per tick, every
  quantity ``swarm analyze`` plots (r_k^alpha, r^alpha, k_d, the alpha-graph's links and
  components, the closest robot and obstacle distances, each robot's position, velocity,
  |u|, sensed count and nearest distances);
- ``/viz/robots`` (``foxglove.PosesInFrame``): one per tick, each robot's pose in frame
  ``world``, heading along its velocity;
- ``/log`` (``foxglove.Log``): the nodes' log lines.

Pure functions from numpy arrays to JSON-ready dicts; the writers (``swarm.sim.tracing``, the
recorder) decide when. Distances and components come from :mod:`swarm.trace.graph`, the
helpers the analysis uses.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np

from swarm.config.scenario import Scenario
from swarm.trace.graph import distance_matrix, link_components, nearest_obstacle, upper_mask

FRAME_ID = "world"
SUMMARY_TOPIC, ROBOTS_TOPIC, LOG_TOPIC = "/swarm/summary", "/viz/robots", "/log"
SUMMARY_SCHEMA, POSES_SCHEMA, LOG_SCHEMA = (
    "swarm.TickSummary", "foxglove.PosesInFrame", "foxglove.Log"
)  # fmt: skip
SCHEMA_OF_TOPIC = {SUMMARY_TOPIC: SUMMARY_SCHEMA, ROBOTS_TOPIC: POSES_SCHEMA, LOG_TOPIC: LOG_SCHEMA}

# foxglove.LogLevel
LOG_INFO, LOG_WARNING, LOG_ERROR = 2, 3, 4


@cache
def json_schema(name: str) -> dict[str, Any]:
    """A schema of ``swarm/trace/schemas/`` by name: Foxglove's own JSON Schemas (the
    ``jsonschema`` export of the ``@foxglove/schemas`` npm package 2.1.0) and this project's."""
    text = resources.files("swarm.trace").joinpath(f"schemas/{name}.json").read_text("utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


def stamp(t_ns: int) -> dict[str, int]:
    """A foxglove ``time`` of ``t_ns`` ns."""
    t_ns = max(0, t_ns)
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


@dataclass(frozen=True)
class Constants:
    """The scenario's constants that the summary carries, so Foxglove can plot them as lines."""

    r0_alpha: float
    r1_alpha: float
    collision_radius: float

    @classmethod
    def of(cls, scenario: Scenario) -> Constants:
        ctrl = scenario.controller
        return cls(ctrl.r0_alpha, ctrl.r1_alpha, scenario.world.collision_radius)


@dataclass(frozen=True)
class TickView:
    """What the summary of one tick is made of (the state of tick k and what followed it)."""

    tick: int
    t: float
    p: np.ndarray  # (N, 2) m
    v: np.ndarray  # (N, 2) m/s
    u: np.ndarray  # (N, 2) N, the commands of the tick
    sensed: np.ndarray  # (N,) int, obstacles each robot sensed
    obstacle_p: np.ndarray  # (M, 2) m
    target_p: np.ndarray  # (2,) m
    r_k: float
    r_alpha: float
    k_d: float


def _finite_or_none(values: np.ndarray) -> list[float | None]:
    return [x if math.isfinite(x) else None for x in values.tolist()]


def tick_summary(view: TickView, constants: Constants) -> dict[str, Any]:
    """The ``swarm.TickSummary`` of one tick."""
    p = view.p
    n = p.shape[0]
    d = distance_matrix(p)
    nearest = d.min(axis=1) if n > 1 else np.full(n, np.inf)
    linked = (d <= view.r_alpha) & upper_mask(n)
    links = int(np.count_nonzero(linked))
    near_o = nearest_obstacle(p, view.obstacle_p)
    # sums, not numpy's mean: a tenth of its cost on a few robots
    centroid = p.sum(axis=0) / n - view.target_p
    return {
        "timestamp": stamp(round(view.t * 1e9)),
        "tick": view.tick,
        "t": view.t,
        "r_k": view.r_k,
        "r_alpha": view.r_alpha,
        "k_d": view.k_d,
        "r0_alpha": constants.r0_alpha,
        "r1_alpha": constants.r1_alpha,
        "collision_radius": constants.collision_radius,
        "links": links,
        "components": link_components(linked),
        "mean_link_distance": float(d[linked].sum()) / links if links else None,
        "min_robot_distance": float(nearest.min()) if n > 1 else None,
        "min_obstacle_distance": None if near_o is None else float(near_o.min()),
        "target_distance": math.hypot(float(centroid[0]), float(centroid[1])),
        "robots": {
            "x": p[:, 0].tolist(),
            "y": p[:, 1].tolist(),
            "vx": view.v[:, 0].tolist(),
            "vy": view.v[:, 1].tolist(),
            "u": np.hypot(view.u[:, 0], view.u[:, 1]).tolist(),
            "sensed": view.sensed.astype(int).tolist(),
            "nearest_robot": _finite_or_none(nearest),
            "nearest_obstacle": None if near_o is None else near_o.tolist(),
        },
    }


def robot_poses(t: float, p: np.ndarray, v: np.ndarray) -> dict[str, Any]:
    """The ``foxglove.PosesInFrame`` of the robots: positions, heading along the velocity
    (yaw about z; a robot at rest faces +x)."""
    half_yaw = np.arctan2(v[:, 1], v[:, 0]) / 2.0
    rows = zip(p[:, 0].tolist(), p[:, 1].tolist(), np.sin(half_yaw).tolist(),
               np.cos(half_yaw).tolist(), strict=True)  # fmt: skip
    return {
        "timestamp": stamp(round(t * 1e9)),
        "frame_id": FRAME_ID,
        "poses": [
            {
                "position": {"x": x, "y": y, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw},
            }
            for x, y, qz, qw in rows
        ],
    }


def log_entry(t_ns: int, level: int, name: str, message: str) -> dict[str, Any]:
    """A ``foxglove.Log`` line of node ``name`` (``world``, ``agent/3``, ``launcher``...)."""
    return {
        "timestamp": stamp(t_ns),
        "level": level,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }


def parse_log_line(raw: str) -> tuple[int, str, str] | None:
    """``"<wall ns> <node> <text>"``, one node log line as the launcher forwards it to the
    recorder (docs/protocol.md, "Node logs"); None if it is not one."""
    parts = raw.rstrip("\n").split(" ", 2)
    if len(parts) < 2 or not parts[0].isdigit() or not parts[1]:
        return None
    return int(parts[0]), parts[1], parts[2] if len(parts) > 2 else ""


def log_level(text: str) -> int:
    """A node line's level: its one-line errors (``error: ...``) are ERROR, the rest INFO."""
    head = text.lstrip().lower()
    if head.startswith(("error", "fatal")) or " error: " in head:
        return LOG_ERROR
    if head.startswith(("warning", "interrupted", "stopped by")):
        return LOG_WARNING
    return LOG_INFO
