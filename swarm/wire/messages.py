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
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any, ClassVar, cast

import msgpack
import numpy as np

from swarm.config.channel import LINK_CHANNELS

# 2: vectors as float64 bin; State.sensed, and the messages it lets the lockstep protocol omit
SCHEMA_VERSION = 2
FLOAT64 = np.dtype("<f8")
_PAIR = struct.Struct("<2d")  # one FLOAT64 [x, y]
NO_ROBOTS = np.zeros(0, dtype=np.int64)
NO_ROBOTS.flags.writeable = False


# Bounds on what a valid message carries. The paper's controller has no saturation, so these
# are sanity bounds, not physics. The built-in scenarios stay far below them (measured over
# 150 sim s of each with the reference: |u| <= 28.3 N, |p| <= 349 m, |v| <= 4.9 m/s, r_k in
# [14.3, 20] m), but a loop that a long delay makes unstable grows without limit, and the
# reference integrates whatever it computes: the differential tests found a 12-robot swarm
# under an 11-tick lossy state delay past |u| = 1e6 N within 1.3 s. So the bounds sit where
# no run that the reference still computes in finite numbers reaches them in its first
# minutes, yet far below what a forged value needs to do harm (u = 1e300 was integrated, and
# put a robot 1e302 m away). Beyond one a message is rejected as out_of_range
# (docs/reliability.md).
MAX_POSITION_M = 1e150  # |x|, |y| of a robot, an obstacle, the target; |r_k|, r^alpha
MAX_SPEED_M_S = 1e150  # |v_x|, |v_y|
MAX_COMMAND_N = 1e150  # |u_x|, |u_y| of eq. 8
MAX_REPULSION_N = 1e150  # |sum_o ||F_i^o|||, and the count sum_o c_i^o


class Reason(StrEnum):
    """Why a received message was rejected: a fixed vocabulary, so that counts per reason stay
    bounded whatever arrives (the detail text of one rejection is logged, never counted)."""

    OVERSIZE = "oversize"  # payload larger than the largest valid message of the run
    NOT_MSGPACK = "not_msgpack"
    MALFORMED = "malformed"  # wrong type, shape, field set or schema version
    NOT_FINITE = "not_finite"
    OUT_OF_RANGE = "out_of_range"  # a magnitude beyond the documented bounds
    SENDER = "sender"  # the sender (or robot field) does not own the key
    UNKNOWN_KEY = "unknown_key"  # a key of the run that carries no message kind
    STALE = "stale"  # a tick the receiver has passed
    FUTURE = "future"  # a tick further ahead than the protocol allows
    DUPLICATE = "duplicate"  # a second message of one sender for one tick
    INCONSISTENT = "inconsistent"  # contradicts the run (its size, its end, eqs. 20-21)
    UNEXPECTED = "unexpected"  # a kind this node does not take, or not now


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected kind."""

    def __init__(self, text: str, reason: Reason = Reason.MALFORMED) -> None:
        super().__init__(text)
        self.reason = reason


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
    # (L,) int64, ascending: the robots whose agent is lost this tick. The world brakes them
    # and waits for no command of theirs; nobody waits for their repulsion; they are left out
    # of ``sensed``. Empty in a run without faults, and then absent from the wire.
    lost: np.ndarray = field(default_factory=lambda: NO_ROBOTS)
    # False while the coordinator is lost: the agents use the held r_k (or its fallback)
    # instead of waiting for one (docs/reliability.md). True, the default, is not on the wire.
    coordinator: bool = True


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


COMPLETE = "complete"  # End.reason of a run that went to its last tick
INTERRUPTED = "interrupted"  # End.reason of a run stopped by a signal: asked to, not failed


@dataclass(frozen=True)
class End:
    """world -> all: the run is over; ``header.tick`` is the last tick the world published."""

    kind: ClassVar[str] = "end"
    header: Header
    ticks: int  # ticks published (0 .. ticks-1)
    reason: str  # COMPLETE, INTERRUPTED, or why the run failed
    ok: bool


@dataclass(frozen=True)
class Tally:
    """node -> recorder (and recorder -> world): messages published (or recorded) per key."""

    kind: ClassVar[str] = "tally"
    header: Header
    counts: dict[str, int]
    # reason -> key -> messages this node rejected (Reason values; at most MAX_REJECTED_KEYS
    # keys, the rest under OTHER_KEY). Absent in schema-2 traces written before it: {}.
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)


@dataclass(frozen=True)
class Net:
    """receiver -> recorder: what the channel model decided for each message it received
    (realtime only; docs/latency.md). Parallel lists, one entry per message."""

    kind: ClassVar[str] = "net"
    header: Header
    channels: list[str]  # the link's channel: one of swarm.config.channel.LINK_CHANNELS
    robots: list[int]  # the link's robot
    send_ticks: list[int]  # the message's header tick
    lost: list[int]  # 1 if the model dropped it, else 0
    injected_s: list[float]  # wall seconds the receiver held it (delay_s / speed); 0 if lost
    # wall seconds from the sender's stamp to the release to the node logic; -1 if lost or
    # not released before the end of the run (no measurement)
    measured_s: list[float]


@dataclass(frozen=True)
class Fault:
    """observer -> recorder (and the coordinator): a node was lost, came back, or a policy of
    docs/reliability.md took over. ``header.tick`` is the tick it applies from."""

    kind: ClassVar[str] = "fault"
    header: Header
    node: str  # the member it is about: agent/<i>, coordinator, router, recorder
    event: str  # one of FAULT_EVENTS
    detected_after_s: float  # wall s from the observer's last message of ``node`` to the notice
    recovered_after_s: float  # wall s from the loss to this recovery; 0 for a loss


FAULT_EVENTS = ("lost", "stalled", "restarted", "rejoined", "held", "fallback", "resumed")
MAX_NET_BATCH = 4096
MAX_REJECTED_KEYS = 256  # distinct keys a node counts rejections for; the rest share OTHER_KEY
MAX_KEY_CHARS = 200  # a rejected key is counted under its first 200 characters
OTHER_KEY = "(other keys)"


def max_payload(n_robots: int, n_obstacles: int) -> int:
    """Bytes of the largest valid message of a run of N robots and M obstacles, with slack:
    anything larger is dropped before it is decoded (docs/protocol.md, "Limits").

    A state is 16 bytes per robot per vector field plus its ``sensed`` list (<= 9 bytes per
    robot); obstacles and sensing 16 bytes per obstacle per field plus ids; a ``net`` report
    at most MAX_NET_BATCH entries of < 64 bytes; a tally one count per key (< 6N + 16 keys of
    < 128 bytes) plus its capped rejection counts. Headers and field names add < 512 bytes.
    """
    state = 41 * n_robots
    world = 41 * n_obstacles
    net = MAX_NET_BATCH * 64
    tally = (6 * n_robots + 16) * 128 + MAX_REJECTED_KEYS * (MAX_KEY_CHARS + 16 + 13 * 24)
    return max(state, world, net, tally) + 4096


Message = State | Obstacles | Sensing | Repulsion | Rk | Command | End | Tally | Net | Fault
Out = tuple[str, Message]  # a message and the key it goes on: what node logic returns
KINDS: dict[str, type[Message]] = {
    cls.kind: cls
    for cls in (State, Obstacles, Sensing, Repulsion, Rk, Command, End, Tally, Net, Fault)
}
# Fields left off the wire while they hold their default: a run without faults sends what it
# sent before they existed, byte for byte.
_OPTIONAL: dict[str, Any] = {"lost": NO_ROBOTS, "coordinator": True}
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
        if name in _OPTIONAL and type(message) is State and _is_default(name, value):
            continue
        if isinstance(value, np.ndarray):
            kind = value.dtype.kind
            value = value.astype(FLOAT64, copy=False).tobytes() if kind == "f" else value.tolist()
        out[name] = value
    return out


def _is_default(name: str, value: Any) -> bool:
    if isinstance(value, np.ndarray):
        return not value.size
    return bool(value == _OPTIONAL[name])


def encode(message: Message) -> bytes:
    return cast(bytes, msgpack.packb(to_wire(message), use_bin_type=True))


def _float(data: dict[str, Any], name: str) -> float:
    value = data.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{name}: expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise ProtocolError(f"{name}: not finite", Reason.NOT_FINITE)
    return float(value)


def _nonnegative(data: dict[str, Any], name: str) -> float:
    """Sim time and counts: a negative one can only be forged or broken."""
    value = _float(data, name)
    if value < 0.0:
        raise ProtocolError(f"{name}: {value} < 0", Reason.OUT_OF_RANGE)
    return value


def _bounded(data: dict[str, Any], name: str, bound: float, low: float | None = None) -> float:
    value = _float(data, name)
    if not (-bound if low is None else low) <= value <= bound:
        raise ProtocolError(f"{name}: {value:g} beyond its bounds", Reason.OUT_OF_RANGE)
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


# Top bytes of a little-endian float64 with |x| < 2^17 (the sign bit and the exponent's top 7
# bits <= 0x40): no NaN, no infinity, nothing near a bound.
_SMALL_TOP = bytes(b for b in range(256) if (b & 0x7F) <= 0x40)


def _maybe_not_finite(raw: bytes) -> bool:
    """False when every little-endian float64 in ``raw`` is surely finite and below 2^17.

    A NaN or an infinity has all 11 exponent bits set, so the top byte of its 8 is 0x7f or
    0xff; a value of 2^17 or more has a top byte above 0x40 (sign aside). No value of an
    honest message comes near 2^17 = 131072 (m, m/s, N), so this byte scan (C-level, no
    numpy) decides almost every message; a hit is settled by numpy (finiteness, then the
    field's bound). It replaced numpy's check on every state; with the shared empty sensed
    array it took ~15 us off a robot process's ~90 us decode (measured in place,
    docs/performance.md).
    """
    return bool(raw[7::8].translate(None, _SMALL_TOP))


def _pairs(data: dict[str, Any], *fields: tuple[str, int | None, float]) -> list[np.ndarray]:
    """The (rows, 2) float64 arrays of ``fields``, each ``(name, expected rows, bound)`` with
    None for any number and SAME for the first field's. One finiteness check covers them all:
    a numpy call costs microseconds in a node, and a state has four vector fields."""
    raw: list[bytes] = []
    rows: list[int] = []
    for name, expected, _ in fields:
        value = _float_bytes(data, name)
        n = len(value) // 16
        want = rows[0] if expected == SAME else expected
        if want is not None and n != want:
            raise ProtocolError(f"{name}: expected {want} rows, got {n}")
        raw.append(value)
        rows.append(n)
    joined = b"".join(raw)
    floats = np.frombuffer(joined, dtype=FLOAT64).reshape(-1, 2)  # read-only
    if _maybe_not_finite(joined):
        for (name, _, bound), b in zip(fields, raw, strict=True):
            values = np.frombuffer(b, dtype=FLOAT64)
            if not np.isfinite(values).all():
                raise ProtocolError(f"{name}: not finite", Reason.NOT_FINITE)
            if values.size and np.abs(values).max() > bound:
                raise ProtocolError(f"{name}: beyond {bound:g}", Reason.OUT_OF_RANGE)
    out, at = [], 0
    for n in rows:
        out.append(floats[at : at + n])
        at += n
    return out


def _vector(data: dict[str, Any], name: str, bound: float) -> np.ndarray:
    """One [x, y] float64 pair, checked in Python: the world decodes N of these per tick,
    and two math.isfinite calls cost less than numpy's finiteness check on one row."""
    value = _float_bytes(data, name)
    if len(value) != 16:
        raise ProtocolError(f"{name}: expected one [x, y] row, got {len(value) // 16}")
    x, y = _PAIR.unpack(value)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ProtocolError(f"{name}: not finite", Reason.NOT_FINITE)
    if abs(x) > bound or abs(y) > bound:
        raise ProtocolError(f"{name}: beyond {bound:g}", Reason.OUT_OF_RANGE)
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
            data,
            ("p", None, MAX_POSITION_M),
            ("v", SAME, MAX_SPEED_M_S),
            ("target_p", 1, MAX_POSITION_M),
            ("target_v", 1, MAX_SPEED_M_S),
        )
        sensed = _robot_set(data, "sensed", len(p))
        if "lost" not in data and "coordinator" not in data:
            return State(header, p, v, target_p[0], target_v[0], sensed)
        coordinator = data.get("coordinator", True)
        if not isinstance(coordinator, bool):
            raise ProtocolError("coordinator: expected a boolean")
        lost = _robot_set(data, "lost", len(p)) if "lost" in data else NO_ROBOTS
        return State(header, p, v, target_p[0], target_v[0], sensed, lost, coordinator)
    if cls is Obstacles:
        return Obstacles(
            header, *_pairs(data, ("p", None, MAX_POSITION_M), ("v", SAME, MAX_SPEED_M_S))
        )
    if cls is Sensing:
        ids = data.get("ids")
        if not isinstance(ids, list) or not all(
            isinstance(i, int) and not isinstance(i, bool) and 0 <= i <= _MAX_ID for i in ids
        ):
            raise ProtocolError("ids: expected a list of non-negative integers")
        p, v = _pairs(data, ("p", len(ids), MAX_POSITION_M), ("v", len(ids), MAX_SPEED_M_S))
        return Sensing(header, _int(data, "robot"), np.array(ids, dtype=np.int64), p, v)
    if cls is Repulsion:
        return Repulsion(
            header,
            _int(data, "robot"),
            # Not clamped at 0: in realtime an agent pairs the latest sensing with a newer or
            # older state, so a sensed obstacle can lie just past r^beta, where eq. 12 is < 0.
            _bounded(data, "magnitude_sum", MAX_REPULSION_N),
            _bounded(data, "count", MAX_REPULSION_N, 0.0),
            _int(data, "sensing"),
        )
    if cls is Rk:
        r_alpha = _bounded(data, "r_alpha", MAX_POSITION_M)
        if not r_alpha > 0.0:  # eq. 20 never gives a non-positive range
            raise ProtocolError(f"r_alpha: {r_alpha} is not positive", Reason.OUT_OF_RANGE)
        return Rk(header, _bounded(data, "r_k", MAX_POSITION_M), r_alpha, _float(data, "k_d"))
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
        rejected = data.get("rejected", {})
        if not isinstance(rejected, dict) or not all(
            isinstance(r, str) and isinstance(per, dict) and all(
                isinstance(k, str) and type(n) is int and n >= 0 for k, n in per.items()
            )
            for r, per in rejected.items()
        ):  # fmt: skip
            raise ProtocolError("rejected: expected a map of reason -> key -> count")
        return Tally(header, dict(counts), {r: dict(per) for r, per in rejected.items()})
    if cls is Net:
        return _net(header, data)
    if cls is Fault:
        node, event = data.get("node"), data.get("event")
        if not isinstance(node, str) or not node or len(node) > 64:
            raise ProtocolError("node: expected a member name of at most 64 characters")
        if event not in FAULT_EVENTS:
            raise ProtocolError(f"event: expected one of {', '.join(FAULT_EVENTS)}")
        return Fault(header, node, event, _bounded(data, "detected_after_s", 1e9, 0.0),
                     _bounded(data, "recovered_after_s", 1e9, 0.0))  # fmt: skip
    return Command(header, _int(data, "robot"), _vector(data, "u", MAX_COMMAND_N))


def _net(header: Header, data: dict[str, Any]) -> Net:
    names = ("channels", "robots", "send_ticks", "lost", "injected_s", "measured_s")
    columns: list[Any] = [data.get(name) for name in names]
    if not all(isinstance(c, list) for c in columns):
        raise ProtocolError(f"{', '.join(names)}: expected lists")
    n = len(columns[0])
    if n > MAX_NET_BATCH or any(len(c) != n for c in columns):
        raise ProtocolError(f"expected lists of one length <= {MAX_NET_BATCH}")
    channel, robot, send_tick, lost, injected, measured = columns
    if not all(c in LINK_CHANNELS for c in channel):
        raise ProtocolError(f"channels: expected one of {', '.join(LINK_CHANNELS)}")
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


def end_problem(end: End, total: int, handled: int | None) -> str | None:
    """Why ``end`` cannot be the end of a run of ``total`` ticks in which the receiver has
    handled tick ``handled`` (None: it cannot tell, realtime), or None if it can be.

    The world's end says it published ``ticks`` ticks and was at the last (its header's
    tick); ``complete`` (ok) only after all of them; and a lockstep node is at that tick or
    one before. A forged failure end at the world's current tick cannot be told from a real
    one without authentication (docs/reliability.md).
    """
    tick, ticks = end.header.tick, end.ticks
    if ticks > total or (ticks != tick + 1 and not (ticks == 0 and tick == 0)):
        return f"an end of {ticks} ticks at tick {tick} in a run of {total}"
    if end.ok != (ticks == total and end.reason == COMPLETE):
        return f"an end {end.reason[:60]!r} (ok {end.ok}) after {ticks} of {total} ticks"
    if handled is not None and tick not in (handled, handled + 1):
        return f"an end at tick {tick}; this node is at tick {handled + 1}"
    return None


def decode(kind: str, payload: bytes) -> Message:
    """Decode and validate one payload; raises ProtocolError only."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise ProtocolError(f"not msgpack: {exc.__class__.__name__}", Reason.NOT_MSGPACK) from None
    return from_wire(kind, data)
