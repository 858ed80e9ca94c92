"""swarm.wire.messages: every message round-trips; every malformed payload is a ProtocolError.

And swarm.wire.keys: every key maps back to its kind, foreign keys to None, bad run ids are refused.
"""

from __future__ import annotations

import copy
import math
import random
from dataclasses import fields
from typing import Any

import msgpack
import numpy as np
import pytest

from swarm.wire.control import parse_progress, progress_line
from swarm.wire.keys import Keys, valid_run_id
from swarm.wire.messages import (
    KINDS,
    MAX_POSITION_M,
    SCHEMA_VERSION,
    Command,
    End,
    Fault,
    Header,
    Message,
    Net,
    Obstacles,
    ProtocolError,
    Repulsion,
    Rk,
    Sensing,
    State,
    Tally,
    decode,
    encode,
    to_wire,
)

H = Header(tick=42, t=0.42, sender="world", stamp_ns=1_700_000_000_123_456_789)
# Values chosen so that a float32 or decimal detour anywhere would change their bits.
P = np.array([[0.1, -2.0 / 3.0], [1e-300, 123456.789], [-0.0, np.pi]])
V = np.array([[1.0 / 3.0, 0.2], [-5e-324, 7.0], [2.0**16 + 1.0 / 7.0, -1.5]])  # under the bounds

SAMPLES: dict[str, Message] = {
    "state": State(H, P, V, np.array([400.0, 300.1]), np.array([0.3, -0.2]), np.array([0, 2])),
    "obstacles": Obstacles(H, P, V),
    "sensing": Sensing(H, 3, np.array([0, 4, 11]), P, V),
    "repulsion": Repulsion(Header(42, 0.42, "agent/3", 5), 3, 35.08148148148148, 2.0, 3),
    "rk": Rk(Header(42, 0.42, "coordinator", 6), 16.000000000000004, 24.0, 33.739),
    "command": Command(Header(42, 0.42, "agent/3", 7), 3, np.array([-0.96, 1e-17])),
    "end": End(H, 43, "complete", True),
    "tally": Tally(Header(42, 0.42, "agent/3", 8), {"swarm/r/agent/3/command": 43}),
    "net": Net(
        Header(42, 0.42, "agent/3", 9),
        ["state", "rk"],
        [3, 3],
        [41, 42],
        [0, 1],
        [0.0015, 0.0],
        [0.0021, -1.0],
    ),
    "fault": Fault(Header(42, 0.42, "world", 10), "agent/3", "lost", 0.012, 0.0),
}
EMPTY = {
    "state": State(
        H, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(2), np.zeros(2), np.zeros(0, np.int64)
    ),
    "obstacles": Obstacles(H, np.zeros((0, 2)), np.zeros((0, 2))),
    "sensing": Sensing(H, 0, np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2))),
    "tally": Tally(H, {}),
    "net": Net(H, [], [], [], [], [], []),
}


def assert_same_message(a: Message, b: Message) -> None:
    assert type(a) is type(b)
    assert a.header == b.header
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray), f.name
            assert x.shape == y.shape and x.tobytes() == y.astype(x.dtype).tobytes(), f.name
        else:
            assert type(x) is type(y) and x == y, f.name


def wire(kind: str) -> dict[str, Any]:
    return copy.deepcopy(to_wire(SAMPLES[kind]))


def pack(data: Any) -> bytes:
    return msgpack.packb(data, use_bin_type=True)


def rejects(kind: str, payload: bytes) -> str:
    with pytest.raises(ProtocolError) as info:
        decode(kind, payload)
    return str(info.value)


def test_a_progress_line_reads_back_and_other_lines_are_not_progress() -> None:
    assert parse_progress(progress_line(1234, 12.34)) == (1234, 12.34)
    others = ["@progress", "@progress 1", "@progress x 1.0", "progress 1 1.0", "@progress 1 2 3"]
    for line in others:
        assert parse_progress(line) is None, line


def test_every_kind_has_a_sample() -> None:
    assert set(SAMPLES) == set(KINDS)


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_round_trip_is_bit_exact(kind: str) -> None:
    message = SAMPLES[kind]
    assert message.kind == kind
    back = decode(kind, encode(message))
    assert_same_message(message, back)
    assert encode(back) == encode(message)


@pytest.mark.parametrize("kind", sorted(EMPTY))
def test_round_trip_of_empty_collections(kind: str) -> None:
    assert_same_message(EMPTY[kind], decode(kind, encode(EMPTY[kind])))


def test_header_is_on_the_wire() -> None:
    data = msgpack.unpackb(encode(SAMPLES["state"]))
    assert data["ver"] == SCHEMA_VERSION
    assert (data["tick"], data["t"], data["sender"], data["stamp_ns"]) == (
        42, 0.42, "world", 1_700_000_000_123_456_789,
    )  # fmt: skip
    assert data["v"] == V.astype("<f8").tobytes()  # the velocity, not clobbered by the version
    assert data["sensed"] == [0, 2]


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        b"\xff\xff\xff",
        b"\x92\x01",
        b"\x81\xa1",
        b"\x81\x01\x02",
        b"\x82" + b"\x00" * 3,
    ]
    + [pack(x) for x in (None, 1, 1.5, "state", [1, 2], b"raw", True)],
)
def test_garbage_is_a_protocol_error(payload: bytes) -> None:
    for kind in KINDS:
        rejects(kind, payload)


def test_trailing_bytes_and_truncation() -> None:
    good = encode(SAMPLES["state"])
    rejects("state", good + b"\x00")
    for cut in range(len(good)):
        rejects("state", good[:cut])


def test_unknown_kind() -> None:
    assert "unknown message kind" in rejects("bogus", encode(SAMPLES["rk"]))


@pytest.mark.parametrize("version", [0, 1, 3, -1, "2", 2.0, True, None, [2]])
def test_wrong_version(version: Any) -> None:
    data = wire("rk")
    data["ver"] = version
    assert "ver" in rejects("rk", pack(data))


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_missing_field(kind: str) -> None:
    for name in wire(kind):
        if name == "rejected":
            continue  # optional: traces written before it hold tallies without it
        data = wire(kind)
        del data[name]
        rejects(kind, pack(data))


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_unknown_fields(kind: str) -> None:
    for extra in ("extra", "V", "header", b"tick"):
        data = wire(kind)
        data[extra] = 1
        assert "unknown fields" in rejects(kind, pack(data))


# A value of each wrong type for each field; every one of them must be refused.
NOT_A_NUMBER: list[Any] = ["1.0", b"1", None, [], {}, True, False, [1.0]]
NOT_AN_INT: list[Any] = [*NOT_A_NUMBER, 1.0, 1.5]
# Vectors are float64 bytes, 16 per [x, y]; lists (the schema 1 layout) are refused too.
PAIR = np.array([1.0, 2.0]).tobytes()
NOT_VECTORS: list[Any] = [
    None, "[[1, 2]]", 1.0, {}, [1.0, 2.0], [[1.0, 2.0]], PAIR[:8], PAIR + PAIR[:8], PAIR[:-1],
    bytearray(PAIR).decode("latin-1"),
]  # fmt: skip
NOT_A_VECTOR: list[Any] = [
    None, [], [1.0, 2.0], b"", PAIR[:8], PAIR + PAIR, PAIR[:-1], "xy", {"x": 1},
]  # fmt: skip
WRONG: dict[str, list[Any]] = {
    "tick": NOT_AN_INT,
    "stamp_ns": NOT_AN_INT,
    "t": NOT_A_NUMBER,
    "sender": [None, "", "x" * 65, 1, b"world", ["world"]],
    "p": NOT_VECTORS,
    "v": NOT_VECTORS,
    "target_p": NOT_A_VECTOR,
    "target_v": NOT_A_VECTOR,
    "u": NOT_A_VECTOR,
    "robot": NOT_AN_INT,
    "ids": [None, 1, [1.0, 2.0, 3.0], [True, 1, 2], ["0", 1, 2], [0, 1], [0, 1, 2, 3]],
    # the sample state has 3 robots
    "sensed": [None, 1, PAIR, [1.0], [True], ["0"], [2, 1], [0, 0], [-1], [3], [0, 1, 2, 3]],
    "magnitude_sum": NOT_A_NUMBER,
    "count": NOT_A_NUMBER,
    "r_k": NOT_A_NUMBER,
    "r_alpha": NOT_A_NUMBER,
    "k_d": NOT_A_NUMBER,
    "ticks": NOT_AN_INT,
    "reason": [None, 1, b"complete", "x" * 1001, ["complete"]],
    "ok": [1, 0, "true", None, 1.0],
    "channels": [None, "state", ["state", "x"], ["state"]],
    "robots": [None, 3, [3, -1], [3, True], [3]],
    "send_ticks": [None, [41, 1.0], [41, "42"], [41]],
    "lost": [None, [0, True], [0, 2], [0, 1.0], [0]],
    "injected_s": [None, [0.1, -1.0], [0.1, float("nan")], [0.1, True], [0.1]],
    "measured_s": [None, [0.1, float("inf")], [0.1, None], [0.1]],
    "sensing": NOT_AN_INT,
    "counts": [None, [], {"k": -1}, {"k": True}, {"k": 1.0}, {"k": "1"}, {"k": None}],
    "rejected": [
        None,
        [],
        {"future": 1},
        {"future": {"k": -1}},
        {"future": {"k": True}},
        {1: {"k": 1}},
    ],
    "node": [None, 3, "", "x" * 65],
    "event": [None, 1, "exploded"],
    "detected_after_s": NOT_A_NUMBER,
    "recovered_after_s": NOT_A_NUMBER,
}


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_wrong_types(kind: str) -> None:
    for name in wire(kind):
        if name == "ver":
            continue  # test_wrong_version
        for value in WRONG[name]:
            data = wire(kind)
            data[name] = value
            rejects(kind, pack(data))


@pytest.mark.parametrize("element", ["1.0", b"1", True, None, [1.0], {}])
@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_wrong_element_types_inside_vectors(kind: str, element: Any) -> None:
    # One element of one row, so every shape still matches: only the type is wrong.
    for name, value in wire(kind).items():
        if name in ("ver", "counts") or not isinstance(value, list) or not value:
            continue
        for row in range(len(value)):
            data = wire(kind)
            if isinstance(value[0], list):
                data[name][row][1] = element
            else:
                data[name][row] = element
            rejects(kind, pack(data))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_non_finite_numbers(kind: str, bad: float) -> None:
    for name, value in wire(kind).items():
        if isinstance(value, float):
            data = wire(kind)
            data[name] = bad
            rejects(kind, pack(data))
        elif isinstance(value, bytes):  # every float64 of every vector in turn
            for at in range(len(value) // 8):
                floats = np.frombuffer(value, "<f8").copy()
                floats[at] = bad
                data = wire(kind)
                data[name] = floats.tobytes()
                assert "not finite" in rejects(kind, pack(data))


def test_finiteness_over_random_bit_patterns() -> None:
    # NaNs with any payload and sign, both infinities, and finite values whose top byte is
    # 0x7f or 0xff like theirs (|x| >= 2^1009), which the decoder's byte scan hands on to the
    # exact check: each is accepted exactly when numpy calls it finite.
    rng = np.random.default_rng(7)
    patterns = rng.integers(0, 2**64, size=3000, dtype=np.uint64)
    patterns[::2] |= np.uint64(0x7FF0 << 48)  # every exponent bit set: not finite
    patterns[1::4] |= np.uint64(0x7F00 << 48)  # top byte 0x7f or 0xff, mostly finite
    values = patterns.view("<f8")
    assert 0 < np.isfinite(values[1::4]).sum() < values[1::4].size
    for value in values:
        floats = np.frombuffer(wire("state")["p"], "<f8").copy()
        floats[1] = value
        data = wire("state")
        data["p"] = floats.tobytes()
        if np.isfinite(value) and abs(value) <= MAX_POSITION_M:
            assert decode("state", pack(data)).p[0, 1] == value
        elif np.isfinite(value):
            assert "beyond" in rejects("state", pack(data))
        else:
            assert "not finite" in rejects("state", pack(data))


def test_mismatched_shapes() -> None:
    # v has one row fewer than p: a State or Obstacles for a different N.
    for kind in ("state", "obstacles"):
        data = wire(kind)
        data["v"] = data["v"][:-16]
        assert "rows" in rejects(kind, pack(data))
    # Sensing: 3 ids but 2 positions.
    data = wire("sensing")
    data["p"] = data["p"][:32]
    assert "rows" in rejects("sensing", pack(data))


@pytest.mark.parametrize(("kind", "name"), [("rk", "tick"), ("rk", "stamp_ns"),
                                            ("command", "robot"), ("sensing", "robot"),
                                            ("end", "ticks"), ("repulsion", "robot")])  # fmt: skip
def test_negative_integers(kind: str, name: str) -> None:
    data = wire(kind)
    data[name] = -1
    assert name in rejects(kind, pack(data))


def test_negative_and_oversized_sensing_ids() -> None:
    for ids in ([0, -1, 2], [0, 1, 2**63], [0, 1, 2**64 - 1]):
        data = wire("sensing")
        data["ids"] = ids
        assert "ids" in rejects("sensing", pack(data))


@pytest.mark.parametrize("name", ["tick", "stamp_ns", "robot"])
def test_bool_is_not_an_int(name: str) -> None:
    # True == 1 and isinstance(True, int) in Python; on the wire a boolean is a boolean.
    data = wire("command")
    data[name] = True
    assert name in rejects("command", pack(data))


def test_ints_where_floats_are_expected_are_accepted() -> None:
    # msgpack encodes 3.0 from other languages as the integer 3 sometimes; that is a number.
    data = wire("rk")
    data["r_k"], data["t"] = 16, 0
    message = decode("rk", pack(data))
    assert message.r_k == 16.0 and type(message.r_k) is float and message.header.t == 0.0


def _random_value(rng: random.Random, depth: int = 0) -> Any:
    choice = rng.randrange(12 if depth < 3 else 8)
    if choice == 0:
        return None
    if choice == 1:
        return rng.choice([True, False])
    if choice == 2:
        return rng.choice([0, 1, -1, 2**63 - 1, 2**64 - 1, -(2**63), rng.randrange(-100, 100)])
    if choice == 3:
        return rng.choice([0.0, -0.0, 1.5, math.nan, math.inf, -math.inf, 1e308, 5e-324])
    if choice == 4:
        return rng.choice(["", "world", "x" * 70, "\u00e9\u2603", "ver"])
    if choice == 5:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(5)))
    if choice == 6:
        return msgpack.ExtType(rng.randrange(128), b"\x00\x01")
    if choice == 7:
        return rng.random()
    if choice in (8, 9):
        return [_random_value(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {rng.choice(["p", "v", "tick", "ids", "x"]): _random_value(rng, depth + 1)}


def _decode_or_protocol_error(kind: str, payload: bytes) -> Message | None:
    try:
        message = decode(kind, payload)
    except ProtocolError:
        return None
    # Anything accepted is a proper message that survives its own round trip.
    assert type(message) is KINDS[kind]
    assert_same_message(message, decode(kind, encode(message)))
    return message


def test_fuzz_decode_only_raises_protocol_error() -> None:
    rng = random.Random(20251213)
    accepted = 0
    for _ in range(3000):
        kind = rng.choice(sorted(SAMPLES))
        good = encode(SAMPLES[kind])
        mode = rng.randrange(4)
        if mode == 0:  # flip, drop or insert a few bytes of a valid payload
            payload = bytearray(good)
            for _ in range(rng.randrange(1, 4)):
                at = rng.randrange(len(payload))
                op = rng.randrange(3)
                if op == 0:
                    payload[at] = rng.randrange(256)
                elif op == 1:
                    del payload[at]
                else:
                    payload.insert(at, rng.randrange(256))
            payload = bytes(payload)
        elif mode == 1:  # replace one field by a random value
            data = wire(kind)
            data[rng.choice(sorted(data))] = _random_value(rng)
            payload = pack(data)
        elif mode == 2:  # a random structure
            payload = pack(_random_value(rng))
        else:  # random bytes
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
        # Decoded as its own kind and as another one.
        for as_kind in (kind, rng.choice(sorted(SAMPLES))):
            accepted += _decode_or_protocol_error(as_kind, payload) is not None
    # Byte flips in float mantissas stay valid; so some, but not most, get through.
    assert 0 < accepted < 3000


# --- swarm.wire.keys ---------------------------------------------------------------------------


def test_kind_of_every_key() -> None:
    keys = Keys("run-1")
    expected = {
        keys.state(): "state",
        keys.obstacles(): "obstacles",
        keys.sensing(0): "sensing",
        keys.sensing(99): "sensing",
        keys.repulsion(7): "repulsion",
        keys.rk(): "rk",
        keys.command(12): "command",
        keys.scene(): "scene",
        keys.end(): "end",
        keys.tally("world"): "tally",
        keys.tally("coordinator"): "tally",
        keys.tally("recorder"): "tally",
        keys.tally("agent/3"): "tally",
        keys.net("world"): "net",
        keys.net("coordinator"): "net",
        keys.net("agent/3"): "net",
        keys.fault("world"): "fault",
        keys.fault("agent/3"): "fault",
    }
    for key, kind in expected.items():
        assert key.startswith("swarm/run-1/"), key
        assert keys.kind_of(key) == kind, key
    # Every message kind has a key (scene is the recorder's JSON channel, not a message).
    assert set(expected.values()) - {"scene"} == set(KINDS)


@pytest.mark.parametrize(
    "key",
    [
        "swarm/other/world/state",  # another run
        "swarm/run-10/world/state",  # a run whose id extends ours
        "swarm/run-1",
        "swarm/run-1/",
        "elsewhere/run-1/world/state",
        "swarm/run-1/world/state/extra",
        "swarm/run-1/world/sensing",
        "swarm/run-1/world/sensing/x",
        "swarm/run-1/world/sensing/-1",
        "swarm/run-1/world/sensing/\u00b2",  # str.isdigit() says yes; int() says no
        "swarm/run-1/agent/007/command",  # no builder writes a leading zero
        "swarm/run-1/agent/3/unknown",
        "swarm/run-1/agent/command",
        "swarm/run-1/coordinator/rk/0",
        "swarm/run-1/robot/tally",
        "swarm/run-1/alive/world",
        "swarm/run-1/world/config",
    ],
)
def test_foreign_keys(key: str) -> None:
    assert Keys("run-1").kind_of(key) is None


@pytest.mark.parametrize(
    "run", ["", "a/b", "a*", "**", "a b", "x" * 65, "\u00e9", "abc\n", "a$", "a.b", "swarm/x"]
)
def test_invalid_run_ids(run: str) -> None:
    assert not valid_run_id(run)
    with pytest.raises(ValueError, match="run id"):
        Keys(run)


@pytest.mark.parametrize("run", ["a", "x" * 64, "paper-fig5-a1b2c3", "Run_2"])
def test_valid_run_ids(run: str) -> None:
    assert valid_run_id(run)
    assert Keys(run).all() == f"swarm/{run}/**"


@pytest.mark.parametrize(
    ("kind", "field", "value"),
    [
        ("repulsion", "count", -1.0),
        ("rk", "r_alpha", 0.0),
        ("rk", "r_alpha", -15.0),
        ("command", "t", -0.01),
    ],
)
def test_values_no_honest_node_can_send_are_rejected(kind: str, field: str, value: float) -> None:
    data = to_wire(SAMPLES[kind])
    data[field] = value
    with pytest.raises(ProtocolError, match=field):
        decode(kind, msgpack.packb(data))
