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
import orjson

from swarm.config.scenario import Scenario
from swarm.trace.graph import (
    distance_matrix,
    link_components,
    nearest_obstacle,
    pair_distances,
    pair_indices,
    upper_mask,
)

FRAME_ID = "world"
SUMMARY_TOPIC, ROBOTS_TOPIC, LOG_TOPIC = "/swarm/summary", "/viz/robots", "/log"
SUMMARY_SCHEMA, POSES_SCHEMA, LOG_SCHEMA = (
    "swarm.TickSummary", "foxglove.PosesInFrame", "foxglove.Log"
)  # fmt: skip
FRAMES_TOPIC, FRAMES_SCHEMA = "/tf", "foxglove.FrameTransforms"
SCHEMA_OF_TOPIC = {
    SUMMARY_TOPIC: SUMMARY_SCHEMA,
    ROBOTS_TOPIC: POSES_SCHEMA,
    LOG_TOPIC: LOG_SCHEMA,
    FRAMES_TOPIC: FRAMES_SCHEMA,
}
SWARM_FRAME = "swarm"  # at the robots' centroid, axes as world's: the 3D view follows it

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
    return _poses(t, p[:, 0].tolist(), p[:, 1].tolist(), np.sin(half_yaw).tolist(),
                  np.cos(half_yaw).tolist())  # fmt: skip


def _poses(
    t: float, x: list[float], y: list[float], qz: list[float], qw: list[float]
) -> dict[str, Any]:
    return {
        "timestamp": stamp(round(t * 1e9)),
        "frame_id": FRAME_ID,
        "poses": [
            {
                "position": {"x": x, "y": y, "z": 0.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw},
            }
            for x, y, qz, qw in zip(x, y, qz, qw, strict=True)
        ],
    }


@dataclass(frozen=True)
class TicksView:
    """A block of B consecutive ticks' :class:`TickView` fields, stacked on a first axis."""

    tick: np.ndarray  # (B,) int
    t: np.ndarray  # (B,) s
    p: np.ndarray  # (B, N, 2)
    v: np.ndarray  # (B, N, 2)
    u: np.ndarray  # (B, N, 2)
    sensed: np.ndarray  # (B, N) int
    obstacle_p: np.ndarray  # (B, M, 2)
    target_p: np.ndarray  # (B, 2)
    r_k: np.ndarray  # (B,)
    r_alpha: np.ndarray  # (B,)
    k_d: np.ndarray  # (B,)

    def rows(self, first: int, stop: int) -> TicksView:
        """Ticks ``first`` to ``stop`` (excluded) of the block."""
        cut = slice(first, stop)
        return TicksView(
            self.tick[cut], self.t[cut], self.p[cut], self.v[cut], self.u[cut],
            self.sensed[cut], self.obstacle_p[cut], self.target_p[cut], self.r_k[cut],
            self.r_alpha[cut], self.k_d[cut],
        )  # fmt: skip


def block_poses(view: TicksView) -> list[dict[str, Any]]:
    """:func:`robot_poses` of each tick of ``view``, its numpy calls made once per block."""
    p, v = view.p, view.v
    half_yaw = np.arctan2(v[..., 1], v[..., 0]) / 2.0
    columns = (p[..., 0].tolist(), p[..., 1].tolist(), np.sin(half_yaw).tolist(),
               np.cos(half_yaw).tolist())  # fmt: skip
    return [_poses(t, *rows) for t, *rows in zip(view.t.tolist(), *columns, strict=True)]


SUMMARY_BLOCK_PAIRS = 1 << 15  # robot pairs a block's summaries take at once: in cache


_POSE = (b'{"position":{"x":', b',"y":', b',"z":0.0},"orientation":{"x":0.0,"y":0.0,"z":',
         b',"w":', b"}},")  # fmt: skip


def block_poses_json(view: TicksView) -> list[bytes]:
    """``orjson.dumps`` of each :func:`block_poses` dict, byte for byte, without building
    the dicts: the numbers are formatted by one ``orjson`` call for the whole block (the
    same shortest round-trip form), and each tick's text is joined from a template. At
    N = 100 the 500 dicts of a tick's poses cost more than all else in them."""
    p, v = view.p, view.v
    n = p.shape[1]
    half_yaw = np.arctan2(v[..., 1], v[..., 0]) / 2.0
    numbers = np.stack([p[..., 0], p[..., 1], np.sin(half_yaw), np.cos(half_yaw)], axis=1)
    texts = orjson.dumps(numbers.reshape(-1), option=orjson.OPT_SERIALIZE_NUMPY)[1:-1]
    values = texts.split(b",")
    parts: list[bytes] = [_POSE[0], b"", _POSE[1], b"", _POSE[2], b"", _POSE[3], b"", _POSE[4]]
    parts *= n
    parts[-1] = b"}}"
    frame = orjson.dumps(FRAME_ID)
    out = []
    for k, t in enumerate(view.t.tolist()):
        base = 4 * n * k
        for field in range(4):
            first = base + field * n
            parts[2 * field + 1 :: 9] = values[first : first + n]
        t_ns = max(0, round(t * 1e9))
        head = b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":%b,"poses":[' % (
            t_ns // 1_000_000_000, t_ns % 1_000_000_000, frame,
        )  # fmt: skip
        out.append(b"".join((head, *parts, b"]}")))
    return out


def block_summaries(view: TicksView, constants: Constants) -> list[dict[str, Any]]:
    """:func:`tick_summary` of each tick of ``view``, equal to it value for value: every
    elementwise step and every min runs on many ticks at once; the sums whose rounding
    depends on their length (the mean link distance) run per tick, as there, and a tick's
    components are solved only when its link pattern differs from the tick before."""
    b, n = view.p.shape[:2]
    step = max(1, SUMMARY_BLOCK_PAIRS // (n * n))
    out: list[dict[str, Any]] = []
    for first in range(0, b, step):
        out.extend(_summaries(view.rows(first, first + step), constants))
    return out


def _summaries(view: TicksView, constants: Constants) -> list[dict[str, Any]]:
    p = view.p
    b, n = p.shape[:2]
    pairs = pair_distances(p)  # (B, P), row-major i < j: the order of d[linked] per tick
    d = distance_matrix(p, pairs)
    nearest = d.min(axis=2) if n > 1 else np.full((b, n), np.inf)
    linked = pairs <= view.r_alpha[:, None]
    links = np.count_nonzero(linked, axis=1).tolist()
    changed = np.ones(b, dtype=bool)
    changed[1:] = (linked[1:] != linked[:-1]).any(axis=1)
    upper = pair_indices(n)[2]
    components: list[int] = []
    for k, new in enumerate(changed.tolist()):
        if new:
            adjacency = np.zeros((n, n), dtype=bool)
            adjacency.flat[upper] = linked[k]
            components.append(link_components(adjacency))
        else:
            components.append(components[-1])
    near_o: np.ndarray | None = None
    if view.obstacle_p.shape[1]:
        to_o = p[:, :, None, :] - view.obstacle_p[:, None, :, :]
        near_o = np.hypot(to_o[..., 0], to_o[..., 1]).min(axis=2)
    centroid = p.sum(axis=1) / n - view.target_p
    nearest_rows = (nearest.tolist() if np.isfinite(nearest).all()
                    else [_finite_or_none(row) for row in nearest])  # fmt: skip
    min_robot = nearest.min(axis=1).tolist() if n > 1 else [None] * b
    near_o_rows = [None] * b if near_o is None else near_o.tolist()
    min_o = [None] * b if near_o is None else near_o.min(axis=1).tolist()
    u = np.hypot(view.u[..., 0], view.u[..., 1]).tolist()
    columns = (p[..., 0].tolist(), p[..., 1].tolist(), view.v[..., 0].tolist(),
               view.v[..., 1].tolist(), u, view.sensed.astype(int).tolist())  # fmt: skip
    out = []
    for k, (tick, t, r_k, r_alpha, k_d, cx, cy) in enumerate(
        zip(view.tick.tolist(), view.t.tolist(), view.r_k.tolist(), view.r_alpha.tolist(),
            view.k_d.tolist(), centroid[:, 0].tolist(), centroid[:, 1].tolist(), strict=True)
    ):  # fmt: skip
        count = links[k]
        out.append({
            "timestamp": stamp(round(t * 1e9)),
            "tick": tick,
            "t": t,
            "r_k": r_k,
            "r_alpha": r_alpha,
            "k_d": k_d,
            "r0_alpha": constants.r0_alpha,
            "r1_alpha": constants.r1_alpha,
            "collision_radius": constants.collision_radius,
            "links": count,
            "components": components[k],
            "mean_link_distance": float(pairs[k][linked[k]].sum()) / count if count else None,
            "min_robot_distance": min_robot[k],
            "min_obstacle_distance": min_o[k],
            "target_distance": math.hypot(cx, cy),
            "robots": {
                "x": columns[0][k],
                "y": columns[1][k],
                "vx": columns[2][k],
                "vy": columns[3][k],
                "u": columns[4][k],
                "sensed": columns[5][k],
                "nearest_robot": nearest_rows[k],
                "nearest_obstacle": near_o_rows[k],
            },
        })  # fmt: skip
    return out


def robot_frame(i: int) -> str:
    """The frame that rides on robot i (``robot_3``), heading along its velocity."""
    return f"robot_{i}"


def frame_transforms(t: float, p: np.ndarray, v: np.ndarray) -> dict[str, Any]:
    """The ``foxglove.FrameTransforms`` of one instant: ``world`` -> ``swarm`` at the
    centroid (no rotation: the view turns with nothing), and ``world`` -> ``robot_i`` at each
    robot, yawed along its velocity (a robot at rest faces +x). A 3D panel whose display
    frame is one of them follows it."""
    when = stamp(round(t * 1e9))
    cx, cy = (p.sum(axis=0) / p.shape[0]).tolist()
    half_yaw = np.arctan2(v[:, 1], v[:, 0]) / 2.0
    identity = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    transforms = [_transform(when, SWARM_FRAME, cx, cy, identity)]
    columns = (p[:, 0].tolist(), p[:, 1].tolist(), np.sin(half_yaw), np.cos(half_yaw))
    for i, (x, y, qz, qw) in enumerate(zip(*columns, strict=True)):
        rotation = {"x": 0.0, "y": 0.0, "z": float(qz), "w": float(qw)}
        transforms.append(_transform(when, robot_frame(i), x, y, rotation))
    return {"transforms": transforms}


def _transform(
    when: dict[str, int], child: str, x: float, y: float, rotation: dict[str, float]
) -> dict[str, Any]:
    return {
        "timestamp": when,
        "parent_frame_id": FRAME_ID,
        "child_frame_id": child,
        "translation": {"x": x, "y": y, "z": 0.0},
        "rotation": rotation,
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
