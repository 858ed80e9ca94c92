"""The reference's wire messages encoded from templates: the codec's bytes at a fraction of
its cost, for the trace writer of ``swarm simulate``.

A msgpack map is its header byte followed by each key and value packed in turn, so a message
of :mod:`swarm.wire.messages` is the concatenation of pieces that are either the same in
every message (the map header, the keys, the version, a robot's sender name and index), the
same for every message of a tick (the tick, ``t``, ``stamp_ns``), or the message's own
values packed one at a time (a robot's row of float64 bytes sliced out of the tick's array).
:class:`WireTemplates` packs the first kind once per run and the second once per tick, and
builds no dataclass and no dict per message: at N = 100 the builders and the codec cost
~340 us per tick, the templates a tenth of that (docs/performance.md).

What the bytes must be is the codec's: :func:`swarm.wire.messages.encode` of the message the
node's builder makes (``agent.messages``, ``coordinator.messages``, ``world.messages``);
tests/unit/test_trace_batch.py checks that over random inputs.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import msgpack
import numpy as np

from swarm.wire.members import COORDINATOR, WORLD, agent_name
from swarm.wire.messages import FLOAT64, SCHEMA_VERSION


def _pack(value: object) -> bytes:
    packed: bytes = msgpack.packb(value, use_bin_type=True)
    return packed


def _key(name: str) -> bytes:
    return _pack(name)


def _map_head(fields: int) -> bytes:
    """The fixmap header and the version, the first field of every message."""
    assert fields < 16  # a fixmap: every data message has at most 10 fields
    return bytes([0x80 | fields]) + _key("ver") + _pack(SCHEMA_VERSION)


# header fields (ver, tick, t, sender, stamp_ns) plus each kind's body fields
_STATE, _OBSTACLES, _SENSING, _REPULSION, _RK, _COMMAND = (
    _map_head(10), _map_head(7), _map_head(9), _map_head(9), _map_head(8), _map_head(7),
)  # fmt: skip
_K_TICK, _K_T, _K_SENDER, _K_STAMP = _key("tick"), _key("t"), _key("sender"), _key("stamp_ns")
_K_P, _K_V, _K_TARGET_P, _K_TARGET_V, _K_SENSED = (
    _key("p"), _key("v"), _key("target_p"), _key("target_v"), _key("sensed"),
)  # fmt: skip
_K_ROBOT, _K_IDS, _K_U = _key("robot"), _key("ids"), _key("u")
_K_MAGNITUDE, _K_COUNT, _K_SENSING = _key("magnitude_sum"), _key("count"), _key("sensing")
_K_RK, _K_R_ALPHA, _K_K_D = _key("r_k"), _key("r_alpha"), _key("k_d")
_BIN16 = b"\xc4\x10"  # msgpack bin 8 of 16 bytes: one [x, y] pair of float64
_SENDER_WORLD, _SENDER_COORDINATOR = _K_SENDER + _pack(WORLD), _K_SENDER + _pack(COORDINATOR)


_DOUBLE = struct.Struct(">Bd").pack  # a msgpack float 64: 0xcb, big-endian


def f64_bytes(values: np.ndarray) -> bytes:
    """The little-endian float64 bytes a vector field carries (``swarm.wire.messages``)."""
    return np.ascontiguousarray(values, dtype=FLOAT64).tobytes()


def _rows(pieces: list[bytes]) -> np.ndarray:
    """(R, L) uint8 of R byte strings of one length L."""
    return np.frombuffer(b"".join(pieces), np.uint8).reshape(len(pieces), -1)


def _double(x: float) -> bytes:
    return _DOUBLE(0xCB, x)


@dataclass(frozen=True)
class TickPieces:
    """What every message of one tick shares: its tick and t, and its stamp."""

    tick_t: bytes  # "tick" <tick> "t" <t>
    stamp: bytes  # "stamp_ns" <stamp>


class WireTemplates:
    """Encodes the messages of an ``n``-robot run; each method returns what
    :func:`~swarm.wire.messages.encode` returns for the message its builder makes. Vector
    fields come as their float64 bytes (:func:`f64_bytes`; a (N, 2) field's row i is bytes
    16i to 16i + 16), so that a block of ticks is converted once, not a row at a time."""

    def __init__(self, n: int) -> None:
        self.n = n
        # one Packer for the run: msgpack.packb builds a new one per call, ~1 us
        self._pack = msgpack.Packer(use_bin_type=True).pack
        senders = [_K_SENDER + _pack(agent_name(i)) for i in range(n)]
        robots = [_K_ROBOT + _pack(i) for i in range(n)]
        # per robot, what sits between the tick's pieces and the values of its own
        self._agent = senders
        self._command_tail = [robot + _K_U + _BIN16 for robot in robots]
        self._repulsion_tail = [robot + _K_MAGNITUDE for robot in robots]
        self._sensing_tail = [robot + _K_IDS for robot in robots]
        # runs of robots whose sender and command tail have one length: (robots, (R, S)
        # sender bytes, (R, T) tail bytes)
        self._runs: list[tuple[slice, np.ndarray, np.ndarray]] = []
        first = 0
        for i in range(1, n + 1):
            if i == n or (len(senders[i]), len(self._command_tail[i])) != (
                len(senders[first]), len(self._command_tail[first])):  # fmt: skip
                self._runs.append((slice(first, i), _rows(senders[first:i]),
                                   _rows(self._command_tail[first:i])))  # fmt: skip
                first = i

    def tick(self, tick: int, t: float, stamp_ns: int) -> TickPieces:
        pack = self._pack
        return TickPieces(_K_TICK + pack(tick) + _K_T + _double(t), _K_STAMP + pack(stamp_ns))

    def commands(self, pieces: TickPieces, u: bytes) -> list[bytes]:
        """Every robot's Command (``agent.messages.command_message``), robot order, from
        the (N, 2) commands' bytes."""
        head, stamp = _COMMAND + pieces.tick_t, pieces.stamp
        return [
            b"".join((head, sender, stamp, tail, u[16 * i : 16 * i + 16]))
            for i, (sender, tail) in enumerate(zip(self._agent, self._command_tail, strict=True))
        ]

    def command_block(
        self, pieces: list[TickPieces], u: np.ndarray
    ) -> list[tuple[slice, np.ndarray]]:
        """:meth:`commands` of B ticks at once, as arrays: for each run of robots whose
        messages have one length (their names and indices, ``agent/9`` and ``agent/10``
        differ), (the run's robots, (B, R, L) uint8 payloads). The B ticks' ``pieces``
        must have one length each (a tick and a stamp of as many bytes)."""
        b = len(pieces)
        heads = np.frombuffer(b"".join(_COMMAND + p.tick_t for p in pieces), np.uint8)
        stamps = np.frombuffer(b"".join(p.stamp for p in pieces), np.uint8)
        heads, stamps = heads.reshape(b, -1), stamps.reshape(b, -1)
        rows = np.ascontiguousarray(u, dtype=FLOAT64).view(np.uint8).reshape(b, self.n, 16)
        out = []
        for robots, senders, tails in self._runs:
            columns = [heads[:, None, :], senders[None], stamps[:, None, :], tails[None],
                       rows[:, robots]]  # fmt: skip
            size = sum(c.shape[2] for c in columns)
            payloads = np.empty((b, robots.stop - robots.start, size), dtype=np.uint8)
            at = 0
            for column in columns:
                payloads[..., at : at + column.shape[2]] = column
                at += column.shape[2]
            out.append((robots, payloads))
        return out

    def repulsions(
        self,
        pieces: TickPieces,
        robots: list[int],
        magnitude_sum: np.ndarray,
        count: np.ndarray,
        sensing: int,
    ) -> list[bytes]:
        """The Repulsion of each of ``robots`` (``agent.messages.repulsion_message``), from
        rows ``robots`` of the (N,) eq. 19 inputs."""
        if not robots:
            return []
        head, stamp = _REPULSION + pieces.tick_t, pieces.stamp
        tail = _K_SENSING + self._pack(sensing)
        magnitudes, counts = magnitude_sum.tolist(), count.tolist()
        return [
            b"".join((head, self._agent[i], stamp, self._repulsion_tail[i],
                      _double(magnitudes[i]), _K_COUNT, _double(counts[i]), tail))
            for i in robots
        ]  # fmt: skip

    @staticmethod
    def rk(pieces: TickPieces, r_k: float, r_alpha: float, k_d: float) -> bytes:
        """The coordinator's Rk (``coordinator.messages.rk_message``)."""
        return b"".join((_RK, pieces.tick_t, _SENDER_COORDINATOR, pieces.stamp, _K_RK,
                         _double(r_k), _K_R_ALPHA, _double(r_alpha), _K_K_D,
                         _double(k_d)))  # fmt: skip

    def state(
        self,
        pieces: TickPieces,
        p: bytes,
        v: bytes,
        target_p: bytes,
        target_v: bytes,
        sensed: list[int],
    ) -> bytes:
        """The world's State (``world.messages.world_messages``, its first message)."""
        pack = self._pack
        return b"".join((_STATE, pieces.tick_t, _SENDER_WORLD, pieces.stamp,
                         _K_P, pack(p), _K_V, pack(v), _K_TARGET_P, pack(target_p),
                         _K_TARGET_V, pack(target_v), _K_SENSED, pack(sensed)))  # fmt: skip

    def sensing(
        self, pieces: TickPieces, robot: int, ids: np.ndarray, p: np.ndarray, v: np.ndarray
    ) -> bytes:
        """Robot ``robot``'s Sensing: obstacles ``ids`` and their positions and velocities."""
        pack = self._pack
        return b"".join((_SENSING, pieces.tick_t, _SENDER_WORLD, pieces.stamp,
                         self._sensing_tail[robot], pack(ids.tolist()),
                         _K_P, pack(f64_bytes(p)), _K_V, pack(f64_bytes(v))))  # fmt: skip

    def obstacles(self, pieces: TickPieces, p: bytes, v: bytes) -> bytes:
        """The world's Obstacles, the recorder's ground truth, from the (M, 2) fields' bytes."""
        pack = self._pack
        return b"".join((_OBSTACLES, pieces.tick_t, _SENDER_WORLD, pieces.stamp,
                         _K_P, pack(p), _K_V, pack(v)))  # fmt: skip
