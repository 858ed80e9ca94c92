"""Typed, versioned messages and their msgpack codec: the one validation layer.

Every payload, on Zenoh or in a trace, is a msgpack map with the header fields
``ver`` (schema version), ``tick``, ``t`` (sim time, s), ``sender`` and ``stamp_ns`` (sender's
wall clock at send, ns since the Unix epoch), plus the fields of its kind. A vector, or an
array of them, is a msgpack ``bin`` of little-endian float64 ``x0 y0 x1 y1 ...`` in metres, m/s
or N: bit for bit, and ~25x cheaper to encode and decode than lists of floats (measured for a
100-robot state; docs/performance.md).

:func:`decode` checks everything a hostile or broken peer could get wrong (type, shape,
finiteness, version) and raises :class:`ProtocolError`; nodes count those and go on.
The full field list is in docs/protocol.md.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from typing import Any, ClassVar, cast

import msgpack
import numpy as np

# 2: vectors as float64 bin; State.sensed, and the messages it lets the lockstep protocol omit
SCHEMA_VERSION = 2
FLOAT64 = np.dtype("<f8")
_PAIR = struct.Struct("<2d")  # one FLOAT64 [x, y]
NO_ROBOTS = np.zeros(0, dtype=np.int64)
NO_ROBOTS.flags.writeable = False


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected kind."""


@dataclass(frozen=True)
class Header:
    tick: int
    t: float
    sender: str
    stamp_ns: int


@dataclass(frozen=True)
class State:
    """world -> all: every robot's state and the target (shared, as in the paper)."""

    kind: ClassVar[str] = "state"
    header: Header
    p: np.ndarray  # (N, 2) m
    v: np.ndarray  # (N, 2) m/s
    target_p: np.ndarray  # (2,) m
    target_v: np.ndarray  # (2,) m/s
    # (S,) int64, ascending: the robots that sense at least one obstacle this tick. Only they
    # get a sensing message (and, in lockstep, send a repulsion); every other robot senses
    # nothing, which this list says once instead of N messages saying it (docs/protocol.md).
    sensed: np.ndarray


@dataclass(frozen=True)
class Obstacles:
    """world -> recorder: every obstacle's true position and velocity."""

    kind: ClassVar[str] = "obstacles"
    header: Header
    p: np.ndarray  # (M, 2)
    v: np.ndarray  # (M, 2)


@dataclass(frozen=True)
class Sensing:
    """world -> agent i: the obstacles robot i senses within r^beta, in obstacle order."""

    kind: ClassVar[str] = "sensing"
    header: Header
    robot: int
    ids: np.ndarray  # (K,) int obstacle indices
    p: np.ndarray  # (K, 2)
    v: np.ndarray  # (K, 2)


@dataclass(frozen=True)
class Repulsion:
    """agent i -> coordinator: the inputs of eq. 19 for robot i."""

    kind: ClassVar[str] = "repulsion"
    header: Header
    robot: int
    magnitude_sum: float  # sum over sensed o of ||F_i^o||
    count: float  # sum over o of c_i^o
    # how many robots sense an obstacle in this tick (len(State.sensed)): in lockstep the
    # coordinator waits for that many repulsions without reading the state
    sensing: int


@dataclass(frozen=True)
class Rk:
    """coordinator -> agents: eqs. 19-21 for this tick."""

    kind: ClassVar[str] = "rk"
    header: Header
    r_k: float
    r_alpha: float
    k_d: float


@dataclass(frozen=True)
class Command:
    """agent i -> world: u_i of eq. 8."""

    kind: ClassVar[str] = "command"
    header: Header
    robot: int
    u: np.ndarray  # (2,)


@dataclass(frozen=True)
class End:
    """world -> all: the run is over; ``header.tick`` is the last tick the world published."""

    kind: ClassVar[str] = "end"
    header: Header
    ticks: int  # ticks published (0 .. ticks-1)
    reason: str  # "complete", or why the run stopped early
    ok: bool


@dataclass(frozen=True)
class Tally:
    """node -> recorder (and recorder -> world): messages published (or recorded) per key."""

    kind: ClassVar[str] = "tally"
    header: Header
    counts: dict[str, int]


@dataclass(frozen=True)
class Net:
    """receiver -> recorder: what the channel model decided for each message it received
    (realtime only; docs/latency.md). Parallel lists, one entry per message."""

    kind: ClassVar[str] = "net"
    header: Header
    channels: list[str]  # the link's channel: state, rk, repulsion, command
    robots: list[int]  # the link's robot
    send_ticks: list[int]  # the message's header tick
    lost: list[int]  # 1 if the model dropped it, else 0
    injected_s: list[float]  # wall seconds the receiver held it (delay_s / speed); 0 if lost
    # wall seconds from the sender's stamp to the release to the node logic; -1 if lost or
    # not released before the end of the run (no measurement)
    measured_s: list[float]


NET_CHANNELS = ("state", "rk", "repulsion", "command")
MAX_NET_BATCH = 4096

Message = State | Obstacles | Sensing | Repulsion | Rk | Command | End | Tally | Net
Out = tuple[str, Message]  # a message and the key it goes on: what node logic returns
KINDS: dict[str, type[Message]] = {
    cls.kind: cls for cls in (State, Obstacles, Sensing, Repulsion, Rk, Command, End, Tally, Net)
}
DATA_KINDS = frozenset(("state", "obstacles", "sensing", "repulsion", "rk", "command", "net"))
# The version key is ``ver``, not ``v``: ``v`` is the velocity field of State, Obstacles, Sensing.
# Sensing ids become int64; a larger msgpack uint64 would overflow numpy, not fail validation.
_MAX_ID = 2**63 - 1
_HEADER_FIELDS = ("ver", "tick", "t", "sender", "stamp_ns")
# Field names per class, computed once: dataclasses.fields() per message was a third of the
# encoding cost on the trace-writing path.
_BODY_FIELDS: dict[type, tuple[str, ...]] = {
    cls: tuple(f.name for f in fields(cls) if f.name != "header") for cls in KINDS.values()
}
_EXPECTED_FIELDS: dict[type, frozenset[str]] = {
    cls: frozenset(_HEADER_FIELDS) | frozenset(names) for cls, names in _BODY_FIELDS.items()
}


def to_wire(message: Message) -> dict[str, Any]:
    h = message.header
    out: dict[str, Any] = {
        "ver": SCHEMA_VERSION,
        "tick": h.tick,
        "t": h.t,
        "sender": h.sender,
        "stamp_ns": h.stamp_ns,
    }
    for name in _BODY_FIELDS[type(message)]:
        value = getattr(message, name)
        if isinstance(value, np.ndarray):
            kind = value.dtype.kind
            value = value.astype(FLOAT64, copy=False).tobytes() if kind == "f" else value.tolist()
        out[name] = value
    return out


def encode(message: Message) -> bytes:
    return cast(bytes, msgpack.packb(to_wire(message), use_bin_type=True))


def _float(data: dict[str, Any], name: str) -> float:
    value = data.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{name}: expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise ProtocolError(f"{name}: not finite")
    return float(value)


def _nonnegative(data: dict[str, Any], name: str) -> float:
    """Sim time and counts: a negative one can only be forged or broken."""
    value = _float(data, name)
    if value < 0.0:
        raise ProtocolError(f"{name}: {value} < 0")
    return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _int(data: dict[str, Any], name: str, minimum: int = 0) -> int:
    value = data.get(name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"{name}: expected an integer, got {type(value).__name__}")
    if value < minimum:
        raise ProtocolError(f"{name}: {value} < {minimum}")
    return value


SAME = -1  # expected rows of a vector field: as many as the first field has


def _float_bytes(data: dict[str, Any], name: str) -> bytes:
    """A vector field's raw payload: float64 bytes, a whole number of [x, y] rows."""
    value = data.get(name)
    if not isinstance(value, bytes) or len(value) % 16:
        raise ProtocolError(f"{name}: expected float64 bytes, 16 per [x, y]")
    return value


def _maybe_not_finite(raw: bytes) -> bool:
    """False when every little-endian float64 in ``raw`` is surely finite.

    A NaN or an infinity has all 11 exponent bits set, so the top byte of its 8 is 0x7f or
    0xff. No finite value in a valid message comes near 2^1009, where that byte starts, so
    this byte scan (C-level, no numpy) decides almost every message; a hit is settled by
    numpy. It replaced numpy's check on every state; with the shared empty sensed array it
    took ~15 us off a robot process's ~90 us decode (measured in place, docs/performance.md).
    """
    top = raw[7::8]
    return b"\x7f" in top or b"\xff" in top


def _pairs(data: dict[str, Any], *fields: tuple[str, int | None]) -> list[np.ndarray]:
    """The (rows, 2) float64 arrays of ``fields``, each ``(name, expected rows)`` with None
    for any number and SAME for the first field's. One finiteness check covers them all: a
    numpy call costs microseconds in a node, and a state has four vector fields."""
    raw: list[bytes] = []
    rows: list[int] = []
    for name, expected in fields:
        value = _float_bytes(data, name)
        n = len(value) // 16
        want = rows[0] if expected == SAME else expected
        if want is not None and n != want:
            raise ProtocolError(f"{name}: expected {want} rows, got {n}")
        raw.append(value)
        rows.append(n)
    joined = b"".join(raw)
    floats = np.frombuffer(joined, dtype=FLOAT64).reshape(-1, 2)  # read-only
    if _maybe_not_finite(joined) and not np.isfinite(floats).all():
        bad = next(name for (name, _), b in zip(fields, raw, strict=True)
                   if not np.isfinite(np.frombuffer(b, dtype=FLOAT64)).all())  # fmt: skip
        raise ProtocolError(f"{bad}: not finite")
    out, at = [], 0
    for n in rows:
        out.append(floats[at : at + n])
        at += n
    return out


def _vector(data: dict[str, Any], name: str) -> np.ndarray:
    """One [x, y] float64 pair, checked in Python: the world decodes N of these per tick,
    and two math.isfinite calls cost less than numpy's finiteness check on one row."""
    value = _float_bytes(data, name)
    if len(value) != 16:
        raise ProtocolError(f"{name}: expected one [x, y] row, got {len(value) // 16}")
    x, y = _PAIR.unpack(value)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ProtocolError(f"{name}: not finite")
    return np.frombuffer(value, dtype=FLOAT64)  # read-only


def _robot_set(data: dict[str, Any], name: str, n: int) -> np.ndarray:
    """Distinct robot indices below ``n``, ascending."""
    value = data.get(name)
    if not isinstance(value, list) or (value and not set(map(type, value)) <= {int}):
        raise ProtocolError(f"{name}: expected a list of robot indices")
    if value and not (value[0] >= 0 and value[-1] < n and all(map(int.__lt__, value, value[1:]))):
        raise ProtocolError(f"{name}: expected distinct robot indices in 0..{n - 1}, ascending")
    return np.array(value, dtype=np.int64) if value else NO_ROBOTS


def _header(data: dict[str, Any]) -> Header:
    version = data.get("ver")
    # type() is int: True and 1.0 both compare equal to 1.
    if type(version) is not int or version != SCHEMA_VERSION:
        raise ProtocolError(f"ver: schema version {version!r}, expected {SCHEMA_VERSION}")
    sender = data.get("sender")
    if not isinstance(sender, str) or not sender or len(sender) > 64:
        raise ProtocolError("sender: expected a non-empty string of at most 64 characters")
    return Header(_int(data, "tick"), _nonnegative(data, "t"), sender, _int(data, "stamp_ns"))


def from_wire(kind: str, data: Any) -> Message:
    if not isinstance(data, dict):
        raise ProtocolError(f"expected a map, got {type(data).__name__}")
    cls = KINDS.get(kind)
    if cls is None:
        raise ProtocolError(f"unknown message kind {kind!r}")
    unknown = data.keys() - _EXPECTED_FIELDS[cls]
    if unknown:
        raise ProtocolError(f"unknown fields {sorted(map(str, unknown))}")
    header = _header(data)
    if cls is State:
        p, v, target_p, target_v = _pairs(
            data, ("p", None), ("v", SAME), ("target_p", 1), ("target_v", 1)
        )
        return State(header, p, v, target_p[0], target_v[0], _robot_set(data, "sensed", len(p)))
    if cls is Obstacles:
        return Obstacles(header, *_pairs(data, ("p", None), ("v", SAME)))
    if cls is Sensing:
        ids = data.get("ids")
        if not isinstance(ids, list) or not all(
            isinstance(i, int) and not isinstance(i, bool) and 0 <= i <= _MAX_ID for i in ids
        ):
            raise ProtocolError("ids: expected a list of non-negative integers")
        p, v = _pairs(data, ("p", len(ids)), ("v", len(ids)))
        return Sensing(header, _int(data, "robot"), np.array(ids, dtype=np.int64), p, v)
    if cls is Repulsion:
        return Repulsion(
            header,
            _int(data, "robot"),
            # Not clamped at 0: in realtime an agent pairs the latest sensing with a newer or
            # older state, so a sensed obstacle can lie just past r^beta, where eq. 12 is < 0.
            _float(data, "magnitude_sum"),
            _nonnegative(data, "count"),
            _int(data, "sensing"),
        )
    if cls is Rk:
        r_alpha = _float(data, "r_alpha")
        if not r_alpha > 0.0:  # eq. 20 never gives a non-positive range
            raise ProtocolError(f"r_alpha: {r_alpha} is not positive")
        return Rk(header, _float(data, "r_k"), r_alpha, _float(data, "k_d"))
    if cls is End:
        reason = data.get("reason")
        ok = data.get("ok")
        if not isinstance(reason, str) or len(reason) > 1000:
            raise ProtocolError("reason: expected a string of at most 1000 characters")
        if not isinstance(ok, bool):
            raise ProtocolError("ok: expected a boolean")
        return End(header, _int(data, "ticks"), reason, ok)
    if cls is Tally:
        counts = data.get("counts")
        if not isinstance(counts, dict) or not all(
            isinstance(k, str) and isinstance(n, int) and not isinstance(n, bool) and n >= 0
            for k, n in counts.items()
        ):
            raise ProtocolError("counts: expected a map of key -> non-negative integer")
        return Tally(header, dict(counts))
    if cls is Net:
        return _net(header, data)
    return Command(header, _int(data, "robot"), _vector(data, "u"))


def _net(header: Header, data: dict[str, Any]) -> Net:
    names = ("channels", "robots", "send_ticks", "lost", "injected_s", "measured_s")
    columns: list[Any] = [data.get(name) for name in names]
    if not all(isinstance(c, list) for c in columns):
        raise ProtocolError(f"{', '.join(names)}: expected lists")
    n = len(columns[0])
    if n > MAX_NET_BATCH or any(len(c) != n for c in columns):
        raise ProtocolError(f"expected lists of one length <= {MAX_NET_BATCH}")
    channel, robot, send_tick, lost, injected, measured = columns
    if not all(c in NET_CHANNELS for c in channel):
        raise ProtocolError(f"channels: expected one of {', '.join(NET_CHANNELS)}")
    for name, values in (("robots", robot), ("send_ticks", send_tick)):
        if not all(type(x) is int and 0 <= x <= _MAX_ID for x in values):
            raise ProtocolError(f"{name}: expected non-negative integers")
    if not all(type(x) is int and x in (0, 1) for x in lost):
        raise ProtocolError("lost: expected 0 or 1")
    if not all(_is_number(x) and math.isfinite(x) and x >= 0 for x in injected):
        raise ProtocolError("injected_s: expected non-negative numbers")
    if not all(_is_number(x) and math.isfinite(x) for x in measured):
        raise ProtocolError("measured_s: expected finite numbers")
    return Net(
        header, list(channel), list(robot), list(send_tick), list(lost),
        [float(x) for x in injected], [float(x) for x in measured],
    )  # fmt: skip


def decode(kind: str, payload: bytes) -> Message:
    """Decode and validate one payload; raises ProtocolError only."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not msgpack: {exc.__class__.__name__}") from None
    return from_wire(kind, data)
