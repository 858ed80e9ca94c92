"""The wire messages as JSON, each kind with its JSON Schema: what ``swarm convert`` writes so
that Foxglove's Plot and Raw Messages panels decode every channel of a trace, not only the
typed ones (Foxglove has no msgpack decoder).

One table, :data:`FIELDS`, says each kind's fields and their JSON shape; the converter
(:func:`to_json`) and the schemas (:func:`wire_schema`) are both made from it, so they cannot
disagree. A vector is ``{"x": .., "y": ..}`` and an array of vectors a list of them, so a
Foxglove message path reads ``/world/state.p[2].x``. Every message also gets a ``timestamp``
(foxglove ``time``: its tick's sim time), which the Plot panel can use as its x axis.
"""

from __future__ import annotations

from dataclasses import fields
from functools import cache
from typing import Any

import numpy as np

from swarm.wire.messages import KINDS, SCHEMA_VERSION, Message

SCHEMA_PREFIX = "swarm.wire."

_TIME = {
    "type": "object",
    "title": "time",
    "description": "the tick's sim time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
    "additionalProperties": False,
}
_XY = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
    "required": ["x", "y"],
    "additionalProperties": False,
}
_COUNTS = {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0}}
# The JSON shapes a field can have, by name.
SHAPES: dict[str, dict[str, Any]] = {
    "xy": _XY,
    "xys": {"type": "array", "items": _XY},
    "int": {"type": "integer"},
    "ints": {"type": "array", "items": {"type": "integer"}},
    "number": {"type": "number"},
    "numbers": {"type": "array", "items": {"type": "number"}},
    "string": {"type": "string"},
    "strings": {"type": "array", "items": {"type": "string"}},
    "bool": {"type": "boolean"},
    "counts": _COUNTS,
    "nested_counts": {"type": "object", "additionalProperties": _COUNTS},
}
HEADER: dict[str, tuple[str, str]] = {
    "ver": ("int", "schema version of the wire messages"),
    "tick": ("int", "control tick k"),
    "t": ("number", "sim time of the tick, s"),
    "sender": ("string", "world, coordinator or agent/<i>"),
    "stamp_ns": ("int", "the sender's wall clock at send, ns since the Unix epoch"),
}
# kind -> field -> (shape, meaning); the meanings are docs/trace-format.md's "Payloads".
FIELDS: dict[str, dict[str, tuple[str, str]]] = {
    "state": {
        "p": ("xys", "robot positions at tick start, m"),
        "v": ("xys", "robot velocities, m/s"),
        "target_p": ("xy", "target position, m"),
        "target_v": ("xy", "target velocity, m/s"),
        "sensed": ("ints", "the robots that sense at least one obstacle"),
        "lost": ("ints", "the robots whose agent is lost in this tick"),
        "coordinator": ("bool", "false while the coordinator is lost"),
    },
    "obstacles": {
        "p": ("xys", "every obstacle's position, m"),
        "v": ("xys", "every obstacle's velocity, m/s"),
    },
    "sensing": {
        "robot": ("int", "robot i"),
        "ids": ("ints", "obstacles within r^beta of robot i"),
        "p": ("xys", "their positions, m"),
        "v": ("xys", "their velocities, m/s"),
    },
    "repulsion": {
        "robot": ("int", "robot i"),
        "magnitude_sum": ("number", "sum over sensed o of |F_i^o|, N (eq. 19)"),
        "count": ("number", "sum over o of c_i^o (eq. 19)"),
        "sensing": ("int", "robots that send a repulsion in this tick"),
    },
    "rk": {
        "r_k": ("number", "desired distance r_k^alpha, m (eq. 19)"),
        "r_alpha": ("number", "interaction range r^alpha, m (eq. 20)"),
        "k_d": ("number", "balance gain (eq. 21)"),
    },
    "command": {
        "robot": ("int", "robot i"),
        "u": ("xy", "control input u_i, N (eq. 8)"),
    },
    "end": {
        "ticks": ("int", "ticks published"),
        "reason": ("string", "complete, or why the run stopped early"),
        "ok": ("bool", "the run completed"),
    },
    "tally": {
        "counts": ("counts", "messages published (or recorded) per key"),
        "rejected": ("nested_counts", "reason -> key -> messages this node rejected"),
    },
    "net": {
        "channels": ("strings", "per decision: the link's channel"),
        "robots": ("ints", "the link's robot"),
        "send_ticks": ("ints", "the message's header tick"),
        "lost": ("ints", "1: the channel model dropped it"),
        "injected_s": ("numbers", "wall s the receiver held it"),
        "measured_s": ("numbers", "wall s from the sender's stamp to the release; -1: none"),
    },
    "fault": {
        "node": ("string", "the member it is about"),
        "event": ("string", "lost, rejoined, held, fallback or resumed"),
        "detected_after_s": ("number", "wall s from the last message to the loss notice"),
        "recovered_after_s": ("number", "wall s from the loss to this recovery"),
    },
}


def schema_name(kind: str) -> str:
    """``swarm.wire.State`` for ``state``: the schema's name in the converted file."""
    return SCHEMA_PREFIX + KINDS[kind].__name__


@cache
def wire_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of a converted ``kind`` message."""
    body = {**HEADER, **FIELDS[kind]}
    properties: dict[str, Any] = {"timestamp": _TIME}
    for name, (shape, meaning) in body.items():
        properties[name] = {**SHAPES[shape], "description": meaning}
    properties["ver"] = {**properties["ver"], "const": SCHEMA_VERSION}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": schema_name(kind),
        "description": f"the wire message {kind!r} (docs/trace-format.md, Payloads) as JSON",
        "type": "object",
        "properties": properties,
        "required": ["timestamp", *body],
        "additionalProperties": False,
    }


def _value(shape: str, value: Any) -> Any:
    if shape == "xys":
        return [{"x": x, "y": y} for x, y in np.asarray(value).reshape(-1, 2).tolist()]
    if shape == "xy":
        x, y = np.asarray(value).reshape(2).tolist()
        return {"x": x, "y": y}
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def to_json(message: Message) -> dict[str, Any]:
    """A decoded (so validated) message as the JSON object its schema describes."""
    h = message.header
    ns = max(0, round(h.t * 1e9))
    out: dict[str, Any] = {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "ver": SCHEMA_VERSION,
        "tick": h.tick,
        "t": h.t,
        "sender": h.sender,
        "stamp_ns": h.stamp_ns,
    }
    shapes = FIELDS[message.kind]
    for name in (f.name for f in fields(message) if f.name != "header"):
        out[name] = _value(shapes[name][0], getattr(message, name))
    return out
