"""The ``foxglove.SceneUpdate`` drawn into every trace, for Foxglove's 3D panel.

The schema is Foxglove's own JSON Schema (``schemas/foxglove.SceneUpdate.json``, the
``jsonschema`` export of the ``@foxglove/schemas`` package 2.1.0, generated from
foxglove/foxglove-sdk), kept as data and registered with the channel.

Timestamps: Foxglove plays a file by each message's ``log_time`` (wall clock, like every other
channel of the trace); the entity ``timestamp`` carries the *sim* time ``t``. Foxglove uses an
entity timestamp only to look up transforms between its ``frame_id`` and the display frame;
everything here is drawn in the one fixed frame ``world`` and no transforms are published, so
that lookup is the identity at any time and the sim time can ride along for readers.

Every update carries the same few entity ids with ``lifetime`` zero, so each one replaces the
previous one instead of piling up.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

FRAME_ID = "world"
SCHEMA_RESOURCE = "schemas/foxglove.SceneUpdate.json"

# Foxglove's enum foxglove.LineType
LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2

# Drawing sizes (m): large enough to see in a field hundreds of metres wide.
ROBOT_DIAMETER = 3.0
OBSTACLE_DIAMETER = 5.0
TARGET_DIAMETER = 5.0
LINK_THICKNESS = 0.6
RING_THICKNESS = 0.4
RING_SEGMENTS = 64

ROBOT_COLOR = {"r": 0.12, "g": 0.47, "b": 0.71, "a": 1.0}
LINK_COLOR = {"r": 0.35, "g": 0.35, "b": 0.35, "a": 0.9}
OBSTACLE_COLOR = {"r": 0.84, "g": 0.15, "b": 0.16, "a": 1.0}
OBSTACLE_RING_COLOR = {"r": 0.84, "g": 0.15, "b": 0.16, "a": 0.45}
TARGET_COLOR = {"r": 0.17, "g": 0.63, "b": 0.17, "a": 1.0}
TARGET_RING_COLOR = {"r": 0.17, "g": 0.63, "b": 0.17, "a": 0.6}
TEXT_COLOR = {"r": 0.1, "g": 0.1, "b": 0.1, "a": 1.0}

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}
_ZERO_DURATION = {"sec": 0, "nsec": 0}


def _load_schema() -> dict[str, Any]:
    text = resources.files("swarm.trace").joinpath(SCHEMA_RESOURCE).read_text(encoding="utf-8")
    return json.loads(text)


SCENE_UPDATE_JSONSCHEMA: dict[str, Any] = _load_schema()


def _time(t: float) -> dict[str, int]:
    ns = max(0, round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _points(xy: np.ndarray, z: float = 0.0) -> list[dict[str, float]]:
    # Millimetres are plenty for drawing and keep the JSON (and the file) small.
    rounded = np.round(np.asarray(xy, dtype=float).reshape(-1, 2), 3)
    return [{"x": x, "y": y, "z": z} for x, y in rounded.tolist()]


def _pose(x: float, y: float, z: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _IDENTITY}


def _spheres(xy: np.ndarray, diameter: float, color: dict[str, float]) -> list[dict[str, Any]]:
    size = {"x": diameter, "y": diameter, "z": diameter}
    return [
        {"pose": _pose(x, y), "size": size, "color": color}
        for x, y in np.asarray(xy, dtype=float).reshape(-1, 2).tolist()
    ]


def _line_list(segments: np.ndarray, thickness: float, color: dict[str, float]) -> dict[str, Any]:
    """One LINE_LIST primitive from (S, 2, 2) segment end points."""
    return {
        "type": LINE_LIST,
        "pose": _ORIGIN_POSE,
        "thickness": thickness,
        "scale_invariant": False,
        "points": _points(segments.reshape(-1, 2)),
        "color": color,
        "colors": [],
        "indices": [],
    }


def _entity(t: float, entity_id: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": _time(t),
        "frame_id": FRAME_ID,
        "id": entity_id,
        "lifetime": _ZERO_DURATION,
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    entity.update(primitives)
    return entity


def neighbour_pairs(p: np.ndarray, r_alpha: float) -> np.ndarray:
    """(L, 2) index pairs i < j with ||p_i - p_j|| <= r_alpha."""
    i, j = np.triu_indices(p.shape[0], k=1)
    d = np.hypot(*(p[i] - p[j]).T)
    keep = d <= r_alpha
    return np.stack([i[keep], j[keep]], axis=1)


def ring_segments(centres: np.ndarray, radius: float, n: int = RING_SEGMENTS) -> np.ndarray:
    """(len(centres) * n, 2, 2) chord end points of a circle of ``radius`` around each centre."""
    angle = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(angle), np.sin(angle)], axis=1)  # (n+1, 2)
    circle = np.asarray(centres, dtype=float).reshape(-1, 1, 2) + radius * unit  # (C, n+1, 2)
    return np.stack([circle[:, :-1], circle[:, 1:]], axis=2).reshape(-1, 2, 2)


@lru_cache(maxsize=8)
def _ring_lines(centres: bytes, radius: float, color: str) -> dict[str, Any]:
    """The LINE_LIST of the rings around ``centres`` (float64 [x, y] bytes), kept while the
    centres stay: a scene's 64-chord rings were most of its cost, and obstacles often stand
    still. The dict is shared between scenes, which only serialise it."""
    xy = np.frombuffer(centres, dtype=float).reshape(-1, 2)
    colors = {"obstacle": OBSTACLE_RING_COLOR, "target": TARGET_RING_COLOR}
    return _line_list(ring_segments(xy, radius), RING_THICKNESS, colors[color])


def scene_update(
    t: float,
    p: np.ndarray,
    r_alpha: float,
    obstacle_p: np.ndarray,
    r_beta: float,
    target_p: np.ndarray,
    r_tau: float,
) -> dict[str, Any]:
    """One SceneUpdate: robots, their alpha-links, obstacles with r^beta, the target with r^tau."""
    p = np.asarray(p, dtype=float)
    obstacle_p = np.asarray(obstacle_p, dtype=float).reshape(-1, 2)
    target = np.asarray(target_p, dtype=float).reshape(2)
    pairs = neighbour_pairs(p, r_alpha)
    links = p[pairs] if len(pairs) else np.zeros((0, 2, 2))
    cx, cy = p.mean(axis=0).tolist()
    label = f"t = {t:.1f} s   r^alpha = {r_alpha:.2f} m   links = {len(pairs)}"
    entities = [
        _entity(t, "robots", spheres=_spheres(p, ROBOT_DIAMETER, ROBOT_COLOR)),
        _entity(t, "links", lines=[_line_list(links, LINK_THICKNESS, LINK_COLOR)]),
        _entity(
            t,
            "obstacles",
            spheres=_spheres(obstacle_p, OBSTACLE_DIAMETER, OBSTACLE_COLOR),
            lines=[_ring_lines(obstacle_p.tobytes(), r_beta, "obstacle")],
        ),
        _entity(
            t,
            "target",
            spheres=_spheres(target, TARGET_DIAMETER, TARGET_COLOR),
            lines=[_ring_lines(target.tobytes(), r_tau, "target")],
        ),
        _entity(
            t,
            "label",
            texts=[
                {
                    "pose": _pose(cx, cy, 4.0),
                    "billboard": True,
                    "font_size": 14.0,
                    "scale_invariant": True,
                    "color": TEXT_COLOR,
                    "text": label,
                }
            ],
        ),
    ]
    return {"deletions": [], "entities": entities}
