"""The wire messages as JSON (swarm.trace.wire_json): each kind's JSON against hand-written
values, valid under its own schema, and the schemas' table against the message classes."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import jsonschema
import numpy as np
import pytest

from swarm.trace.wire_json import FIELDS, schema_name, to_json, wire_schema
from swarm.wire.messages import (
    KINDS,
    Command,
    End,
    Fault,
    Header,
    Message,
    Net,
    Obstacles,
    Repulsion,
    Rk,
    Sensing,
    State,
    Tally,
    decode,
    encode,
)

H = Header(tick=7, t=0.07, sender="world", stamp_ns=1_700_000_000_123_456_789)
XY = np.array([[1.0, 2.0], [3.5, -4.25]])
MESSAGES: list[Message] = [
    State(H, XY, -XY, np.array([9.0, 8.0]), np.array([0.3, -0.2]), np.array([1])),
    State(
        H,
        XY,
        XY,
        np.zeros(2),
        np.zeros(2),
        np.array([], dtype=np.int64),
        lost=np.array([0]),
        coordinator=False,
    ),
    Obstacles(H, XY[:1], np.zeros((1, 2))),
    Sensing(H, 1, np.array([0, 3]), XY, XY),
    Repulsion(H, 1, 12.5, 2.0, 3),
    Rk(H, 18.5, 27.75, 0.4),
    Command(H, 2, np.array([0.5, -1.5])),
    End(H, 8, "complete", True),
    Tally(H, {"swarm/r/world/state": 8}, {"bad_tick": {"swarm/r/agent/0/command": 2}}),
    Net(H, ["state", "rk"], [0, 1], [6, 7], [0, 1], [0.01, 0.0], [0.012, -1.0]),
    Fault(H, "agent/1", "lost", 0.5, 0.0),
]


def test_a_state_as_json_by_hand() -> None:
    out = to_json(decode("state", encode(MESSAGES[0])))
    assert out == {
        "timestamp": {"sec": 0, "nsec": 70_000_000},
        "ver": 2,
        "tick": 7,
        "t": 0.07,
        "sender": "world",
        "stamp_ns": 1_700_000_000_123_456_789,
        "p": [{"x": 1.0, "y": 2.0}, {"x": 3.5, "y": -4.25}],
        "v": [{"x": -1.0, "y": -2.0}, {"x": -3.5, "y": 4.25}],
        "target_p": {"x": 9.0, "y": 8.0},
        "target_v": {"x": 0.3, "y": -0.2},
        "sensed": [1],
        "lost": [],
        "coordinator": True,
    }


def test_a_command_and_a_net_report_as_json_by_hand() -> None:
    command = to_json(MESSAGES[6])
    assert command["robot"] == 2 and command["u"] == {"x": 0.5, "y": -1.5}
    net = to_json(MESSAGES[9])
    assert net["channels"] == ["state", "rk"] and net["measured_s"] == [0.012, -1.0]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.kind)
def test_every_kind_validates_against_its_schema(message: Message) -> None:
    schema = wire_schema(message.kind)
    jsonschema.validators.validator_for(schema).check_schema(schema)
    decoded = decode(message.kind, encode(message))  # what the converter gets
    jsonschema.validate(to_json(decoded), schema)
    assert schema["title"] == schema_name(message.kind) == f"swarm.wire.{type(message).__name__}"


@pytest.mark.parametrize(
    ("kind", "bad"),
    [
        ("state", {"p": [{"x": 1.0}]}),
        ("command", {"u": [0.5, -1.5]}),
        ("rk", {"r_k": "18"}),
        ("state", {"extra": 1}),
        ("end", {"ver": 1}),
    ],
)
def test_the_schemas_reject_what_the_wire_would_not_carry(kind: str, bad: dict[str, Any]) -> None:
    message = next(m for m in MESSAGES if m.kind == kind)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**to_json(message), **bad}, wire_schema(kind))


def test_the_table_names_every_field_of_every_message_class() -> None:
    assert set(FIELDS) == set(KINDS)
    for kind, cls in KINDS.items():
        assert list(FIELDS[kind]) == [f.name for f in fields(cls) if f.name != "header"]
