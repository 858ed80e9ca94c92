"""Read a run trace (docs/trace-format.md) back into numpy arrays over ticks.

Messages are aligned by the ``tick`` in their header, never by their order in the file: a
distributed recorder receives the channels interleaved. Every payload goes through
:func:`swarm.wire.messages.decode`, the one validation layer; a payload that fails it is skipped
and counted, as a node would.

Speed: paper-fig5 is 60,000 ticks x 14 messages. The ``mcap`` package builds an object for
every record, message indexes included, at several microseconds each, so the file is walked
here with :mod:`struct` (the record framing of the MCAP spec), the indexes are skipped, and
only the channels asked for are decoded (``commands=False`` skips the N command channels).
The ``mcap`` package still parses the few structured records (chunks, channels, metadata)
and decompresses.
"""

from __future__ import annotations

import gc
import itertools
import json
import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO, cast

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Metadata
from mcap.stream_reader import get_chunk_data_stream

from swarm.config.errors import UserError
from swarm.config.scenario import Controller
from swarm.equations.adaptation import unsensed
from swarm.trace.writer import METADATA_NAME, PART_METADATA_NAME
from swarm.wire.keys import Keys, topic_kind
from swarm.wire.members import COORDINATOR
from swarm.wire.messages import (
    SCHEMA_VERSION,
    Command,
    Fault,
    Obstacles,
    ProtocolError,
    Rk,
    Sensing,
    State,
    Tally,
    decode,
)

MAGIC = b"\x89MCAP0\r\n"
# Record opcodes of the MCAP spec that this reader looks at; all others are skipped.
OP_FOOTER, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA = 0x02, 0x04, 0x05, 0x06, 0x0C
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log_time, publish_time
DECODED_KINDS = ("state", "obstacles", "sensing", "rk", "command")


@dataclass(frozen=True)
class TracePart:
    """One file of a run's trace: the whole run, or the part a recorder that joined the run
    under way wrote (its ``swarm.part`` metadata record; docs/trace-format.md)."""

    path: str
    part: int  # 1: the recorder that saw the run start; 2, 3 ...: recorders that joined later
    first_tick: int  # the first and last complete tick read from it
    last_tick: int
    ticks: int  # complete ticks read from it
    truncated: bool  # it ends before its footer (its recorder was killed)
    joined_at: int | None  # a later part: the tick of the first message it recorded

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "part": self.part, "first_tick": self.first_tick,
                "last_tick": self.last_tick, "ticks": self.ticks, "truncated": self.truncated,
                "joined_at": self.joined_at}  # fmt: skip


@dataclass(frozen=True)
class RunData:
    """One run over its complete ticks (those with a state and their r_k).

    A tick's r_k is its rk message, or, in a trace whose metadata says ``implied_rk``, eq. 19
    with an empty sum when the state lists no robot that senses anything (the protocol sends
    no rk then). A robot the state does not list in ``sensed`` sensed 0 obstacles.

    Arrays are indexed by position in ``tick`` (sorted, unique). A kept tick that lacks an
    obstacles, sensing or command message has NaN there (-1 in ``sensed_count``) and is
    counted in ``missing``.
    """

    tick: np.ndarray  # (T,) int64
    t: np.ndarray  # (T,) s, sim time from the state header
    p: np.ndarray  # (T, N, 2) m
    v: np.ndarray  # (T, N, 2) m/s
    target_p: np.ndarray  # (T, 2) m
    target_v: np.ndarray  # (T, 2) m/s
    obstacle_p: np.ndarray  # (T, M, 2) m
    r_k: np.ndarray  # (T,) m, r_k^alpha (eq. 19)
    r_alpha: np.ndarray  # (T,) m, interaction range r^alpha (eq. 20)
    k_d: np.ndarray  # (T,) eq. 21
    u: np.ndarray | None  # (T, N, 2) N; None if read with commands=False
    sensed_count: np.ndarray | None  # (T, N) obstacles each robot sensed; None if sensing=False
    metadata: dict[str, str]  # the swarm.run metadata record
    config: dict[str, Any]  # json.loads(metadata["config"]): the resolved scenario
    channel_counts: dict[str, int]  # messages per topic in the file, every channel
    incomplete_ticks: int = 0  # ticks seen on some decoded channel without state or rk: dropped
    missing: dict[str, int] = field(default_factory=dict)  # kept ticks lacking a kind, per kind
    invalid_messages: int = 0  # payloads swarm.wire.messages.decode refused (skipped)
    duplicate_messages: int = 0  # another message for a (channel, tick) already read: skipped
    unused: dict[str, int] = field(default_factory=dict)  # ticks dropped, by why (gaps_line)
    # member -> reason -> key -> messages that node rejected, from the tallies in the trace
    rejected: dict[str, dict[str, dict[str, int]]] = field(default_factory=dict)
    truncated: bool = False  # the file ends before its footer: read up to its last whole record
    # the fault events (docs/reliability.md), in file order: node, kind, tick, observer,
    # detected_after_s, recovered_after_s
    faults: list[dict[str, Any]] = field(default_factory=list)
    parts: tuple[TracePart, ...] = ()  # the files read, in tick order (one unless joined)
    gaps: tuple[tuple[int, int], ...] = ()  # (first, last) ticks missing between two parts

    @property
    def gap_ticks(self) -> int:
        """Ticks of the run between its parts that no file holds."""
        return sum(last - first + 1 for first, last in self.gaps)

    @property
    def n_ticks(self) -> int:
        return int(self.tick.shape[0])

    @property
    def n_robots(self) -> int:
        return int(self.p.shape[1])

    @property
    def n_obstacles(self) -> int:
        return int(self.obstacle_p.shape[1])

    @property
    def dt(self) -> float:
        return float(self.config["sim"]["dt"])

    @property
    def controller(self) -> dict[str, Any]:
        return self.config["controller"]


def _reason(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{exc.__class__.__name__}: {text}"[:120] if text else exc.__class__.__name__


class _Truncated(Exception):
    pass


def _read(f: BinaryIO, n: int) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise _Truncated
    return data


def _records(f: BinaryIO) -> Iterator[tuple[int, bytes]]:
    """(opcode, content) of the top-level records this reader uses, up to the footer."""
    size = os.fstat(f.fileno()).st_size
    if f.read(len(MAGIC)) != MAGIC:
        raise McapError("no MCAP magic at the start")
    while True:
        head = f.read(_RECORD_HEAD.size)
        if len(head) != _RECORD_HEAD.size:
            raise _Truncated
        opcode, length = _RECORD_HEAD.unpack(head)
        if f.tell() + length > size:
            # Past the end: a cut file (a writer killed, a full disk), or a garbled length;
            # never try to allocate it. What came before is kept.
            raise _Truncated
        if opcode in (OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_FOOTER):
            yield opcode, _read(f, length)
            if opcode == OP_FOOTER:
                return
        else:
            f.seek(length, 1)


def _stream(content: bytes) -> ReadDataStream:
    return ReadDataStream(BytesIO(content))


class _Columns:
    """Decoded values per channel and tick; the first message per (channel, tick) wins."""

    def __init__(self, wanted: set[str]) -> None:
        self.wanted = wanted
        self.channels: dict[int, Channel] = {}
        self.kind_of: dict[int, str | None] = {}
        self.run_of: dict[int, str | None] = {}
        self.values: dict[int, dict[int, Any]] = {}
        self.counts: dict[int, int] = {}
        self.metadata: dict[str, str] | None = None
        self.part: dict[str, str] | None = None  # the swarm.part record of a later part
        self.invalid = 0
        self.duplicates = 0
        self.rejected: dict[str, dict[str, dict[str, int]]] = {}
        self.truncated = False  # the file ends before its footer
        self.faults: list[dict[str, Any]] = []

    def channel(self, channel: Channel) -> None:
        self.channels[channel.id] = channel
        # The kind is in the topic, so it is known even before the metadata record. A
        # format-2 topic (swarm/<run>/...) also names its run: foreign runs are dropped once
        # the metadata is known; a stable topic (/world/state) is the file's own run's.
        run, kind = topic_kind(channel.topic)
        self.run_of[channel.id] = run
        kept = kind in self.wanted or kind in ("tally", "fault")
        self.kind_of[channel.id] = kind if kept else None
        self.values.setdefault(channel.id, {})

    def message(self, channel_id: int, payload: bytes) -> None:
        self.counts[channel_id] = self.counts.get(channel_id, 0) + 1
        kind = self.kind_of.get(channel_id)
        if kind is None:
            return
        try:
            msg = decode(kind, payload)
        except ProtocolError:
            self.invalid += 1
            return
        if isinstance(msg, Tally):
            if msg.rejected:
                self.rejected[msg.header.sender] = msg.rejected
            return
        if isinstance(msg, Fault):
            h = msg.header
            self.faults.append({
                "node": msg.node, "kind": msg.event, "tick": h.tick, "t": h.t,
                "observer": h.sender, "detected_after_s": msg.detected_after_s,
                "recovered_after_s": msg.recovered_after_s,
            })  # fmt: skip
            return
        column = self.values[channel_id]
        tick = msg.header.tick
        if tick in column:
            self.duplicates += 1
            return
        # decode() returns the message class of its kind.
        if kind == "state":
            state = cast(State, msg)
            column[tick] = (
                state.header.t, state.p, state.v, state.target_p, state.target_v, state.sensed,
                state.coordinator, state.lost,
            )  # fmt: skip
        elif kind == "rk":
            rk = cast(Rk, msg)
            column[tick] = (rk.r_k, rk.r_alpha, rk.k_d)
        elif kind == "obstacles":
            column[tick] = cast(Obstacles, msg).p
        elif kind == "sensing":
            sensing = cast(Sensing, msg)
            column[tick] = (sensing.robot, sensing.ids.shape[0])
        else:
            command = cast(Command, msg)
            column[tick] = (command.robot, command.u)

    def chunk(self, content: bytes) -> None:
        chunk = Chunk.read(_stream(content))
        stream, size = get_chunk_data_stream(chunk)
        buf = stream.read(size)
        end, offset = len(buf), 0
        while offset < end:
            opcode, length = _RECORD_HEAD.unpack_from(buf, offset)
            start = offset + _RECORD_HEAD.size
            offset = start + length
            if offset > end:
                raise McapError("a record runs past the end of its chunk")
            if opcode == OP_MESSAGE:
                channel_id = _MESSAGE_HEAD.unpack_from(buf, start)[0]
                self.message(channel_id, buf[start + _MESSAGE_HEAD.size : offset])
            elif opcode == OP_CHANNEL:
                self.channel(Channel.read(_stream(buf[start:offset])))


def _scan(path: Path, wanted: set[str]) -> _Columns:
    """One sequential pass over the file; anything unreadable is a UserError."""
    columns = _Columns(wanted)
    try:
        f = path.open("rb")
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    with f:
        try:
            for opcode, content in _records(f):
                if opcode == OP_CHUNK:
                    columns.chunk(content)
                elif opcode == OP_MESSAGE:
                    head = _MESSAGE_HEAD.unpack_from(content, 0)
                    columns.message(head[0], content[_MESSAGE_HEAD.size :])
                elif opcode == OP_CHANNEL:
                    columns.channel(Channel.read(_stream(content)))
                elif opcode == OP_METADATA:
                    record = Metadata.read(_stream(content))
                    if record.name == METADATA_NAME:
                        columns.metadata = dict(record.metadata)
                    elif record.name == PART_METADATA_NAME:
                        columns.part = dict(record.metadata)
        except _Truncated:
            # A writer killed with -9 or stopped by a full disk: the file holds the chunks it
            # flushed (at least every second, swarm/trace/writer.py); read those.
            columns.truncated = True
        # The mcap package raises its own errors, struct and Unicode errors on a cut or
        # garbled record, and zstandard/lz4 errors on a corrupt chunk: all mean the same.
        except (McapError, struct.error, EOFError, ValueError, OSError, OverflowError) as exc:
            raise UserError(f"{path}: not a readable MCAP file ({_reason(exc)})") from None
        except Exception as exc:  # zstandard.ZstdError and lz4 errors share no base class
            if type(exc).__module__.split(".")[0] not in {"zstandard", "lz4", "_lz4"}:
                raise
            raise UserError(f"{path}: corrupt MCAP chunk ({_reason(exc)})") from None
    if columns.metadata is None:
        raise UserError(f"{path}: not a swarm trace (no {METADATA_NAME!r} metadata record)")
    if columns.metadata.get("converted"):  # swarm.trace.convert.CONVERTED_KEY
        raise UserError(
            f"{path}: a JSON copy made by swarm convert, for Foxglove; read the trace it was "
            "made from"
        )
    return columns


def read_run(
    path: str | Path, *more: str | Path, commands: bool = True, sensing: bool = True
) -> RunData:
    """Read a trace into a :class:`RunData`; unreadable input raises UserError (one line).

    ``more``: later parts of the same run (a restarted recorder's files), joined with the
    first into one run (:func:`join_parts`), or refused with a UserError saying why.
    ``commands=False`` / ``sensing=False`` skip decoding those N channels each (``u`` /
    ``sensed_count`` are then None); :func:`swarm.analysis.metrics.analyze` needs no commands.
    """
    runs = [_read_file(Path(p), commands, sensing) for p in (path, *more)]
    return runs[0] if len(runs) == 1 else join_parts(runs)


def _read_file(path: Path, commands: bool, sensing: bool) -> RunData:
    wanted = {"state", "obstacles", "rk"}
    wanted |= {"sensing"} if sensing else set()
    wanted |= {"command"} if commands else set()
    # Decoding makes ~10^6 small objects with no reference cycles; the cyclic collector's
    # passes over them cost about a third of the read, so it is paused for the scan.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        cols = _scan(path, wanted)
    finally:
        if was_enabled:
            gc.enable()
    metadata = cols.metadata or {}
    version = metadata.get("schema_version")
    if version != str(SCHEMA_VERSION):
        # Schema 1 sent vectors as lists and every message in every tick; nothing of it would
        # decode, and "no complete tick" would not say why.
        raise UserError(
            f"{path}: written with message schema {version}; this swarm reads schema "
            f"{SCHEMA_VERSION} (run the scenario again to get a trace it can read)"
        )
    try:
        config = json.loads(metadata["config"])
        keys = Keys(metadata["run_id"])
        n = int(metadata["robots"])
        config["sim"]["dt"]
        ctrl = Controller.model_validate(config["controller"])
        implied_rk = json.loads(metadata.get("implied_rk", "false")) is True
    except (KeyError, ValueError, TypeError) as exc:  # pydantic's error is a ValueError
        raise UserError(f"{path}: bad {METADATA_NAME!r} metadata ({_reason(exc)})") from None

    by_kind: dict[str, list[dict[int, Any]]] = {kind: [] for kind in DECODED_KINDS}
    for cid, kind in cols.kind_of.items():
        if kind in by_kind and cols.run_of[cid] in (None, keys.run):  # tallies: rejected
            by_kind[kind].append(cols.values[cid])
    states = _merge(by_kind["state"])
    rks = _merge(by_kind["rk"])
    if implied_rk:
        nothing = unsensed(ctrl)
        implied = (nothing.r_k, nothing.r_alpha, nothing.k_d)
        for tick, state in states.items():
            if not state[5].size:
                rks.setdefault(tick, implied)
    _without_coordinator(rks, states, cols.faults, unsensed(ctrl))
    seen = set(states) | set(rks)
    for kind in ("obstacles", "sensing", "command"):
        for column in by_kind[kind]:
            seen.update(column)
    realtime = metadata.get("mode") == "realtime"
    if realtime:
        # Each node runs on its own clock: the world's tick k is analysed with r_k^alpha held
        # from the coordinator's last message at or before k, and each robot's command as
        # the world last received it (eq. 1 integrates the held command).
        rks = _held(rks, states)
        by_kind["command"] = [_held_per_robot(c, states) for c in by_kind["command"]]
    # A state with the wrong robot count is as unusable as a missing one.
    kept = sorted(k for k in set(states) & set(rks) if states[k][1].shape[0] == n)
    unused = _unused(seen, states, rks, n, realtime)
    if not kept:
        raise UserError(f"{path}: no tick has both a world state and an rk message")
    ticks = np.array(kept, dtype=np.int64)
    index = {k: i for i, k in enumerate(kept)}
    state_rows = [states[k] for k in kept]
    rk_rows = np.array([rks[k] for k in kept], dtype=float).reshape(-1, 3)
    missing: dict[str, int] = {}
    channel_counts = {
        cols.channels[cid].topic: count
        for cid, count in sorted(cols.counts.items())
        if cid in cols.channels
    }
    return RunData(
        tick=ticks,
        t=np.array([s[0] for s in state_rows], dtype=float),
        p=np.stack([s[1] for s in state_rows]),
        v=np.stack([s[2] for s in state_rows]),
        target_p=np.stack([s[3] for s in state_rows]),
        target_v=np.stack([s[4] for s in state_rows]),
        obstacle_p=_obstacles(_merge(by_kind["obstacles"]), index, missing),
        r_k=rk_rows[:, 0].copy(),
        r_alpha=rk_rows[:, 1].copy(),
        k_d=rk_rows[:, 2].copy(),
        u=_per_robot(by_kind["command"], index, n, "command", missing) if commands else None,
        sensed_count=(
            _per_robot(by_kind["sensing"], index, n, "sensing", missing, [s[5] for s in state_rows])
            if sensing
            else None
        ),
        metadata=metadata,
        config=config,
        channel_counts=channel_counts,
        incomplete_ticks=len(seen) - len(kept),
        missing=missing,
        invalid_messages=cols.invalid,
        rejected=cols.rejected,
        truncated=cols.truncated,
        duplicate_messages=cols.duplicates,
        unused=unused,
        faults=cols.faults,
        parts=(_part(path, cols, kept),),
    )


def _part(path: Path, cols: _Columns, kept: list[int]) -> TracePart:
    part, joined_at = 1, None
    if cols.part is not None:
        try:
            part, joined_at = int(cols.part["part"]), int(cols.part["first_tick"])
        except (KeyError, ValueError) as exc:
            bad = f"bad {PART_METADATA_NAME!r} metadata ({_reason(exc)})"
            raise UserError(f"{path}: {bad}") from None
    return TracePart(str(path), part, kept[0], kept[-1], len(kept), cols.truncated, joined_at)


def join_parts(runs: list[RunData]) -> RunData:
    """The parts of one run's trace as one run, in tick order, with the ticks between them
    named in ``gaps``; a UserError (one line) if they are not parts of one run: different
    run ids or scenarios, or ticks that two of them hold."""
    first = runs[0]
    for run in runs[1:]:
        a, b = first.parts[0].path, run.parts[0].path
        if run.metadata.get("run_id") != first.metadata.get("run_id"):
            raise UserError(f"{b}: run {run.metadata.get('run_id')!r}, not {a}'s run "
                            f"{first.metadata.get('run_id')!r}: not parts of one run")  # fmt: skip
        if run.metadata.get("config") != first.metadata.get("config"):
            raise UserError(f"{b}: another scenario than {a} under the same run id: not joined")
    ordered = sorted(runs, key=lambda r: int(r.tick[0]))
    gaps: list[tuple[int, int]] = []
    for before, after in itertools.pairwise(ordered):
        (x,), (y,) = before.parts, after.parts
        if y.first_tick <= x.last_tick:
            raise UserError(
                f"{y.path} (ticks {y.first_tick}-{y.last_tick}) overlaps {x.path} "
                f"(ticks {x.first_tick}-{x.last_tick}): not parts of one run"
            )
        if y.first_tick > x.last_tick + 1:
            gaps.append((x.last_tick + 1, y.first_tick - 1))

    def stack(name: str) -> np.ndarray:
        try:
            return np.concatenate([getattr(r, name) for r in ordered])
        except ValueError:  # a part with no obstacle message at all, say
            shapes = ", ".join(str(getattr(r, name).shape[1:]) for r in ordered)
            raise UserError(f"the parts' {name} differ in shape ({shapes}): not joined") from None

    def stack_or_none(name: str) -> np.ndarray | None:
        return None if getattr(first, name) is None else stack(name)

    def total(name: str) -> dict[str, int]:
        out: dict[str, int] = {}
        for run in ordered:
            for key, n in getattr(run, name).items():
                out[key] = out.get(key, 0) + n
        return out

    rejected: dict[str, dict[str, dict[str, int]]] = {}
    for run in ordered:
        for member, reasons in run.rejected.items():
            for reason, keys in reasons.items():
                into = rejected.setdefault(member, {}).setdefault(reason, {})
                for key, n in keys.items():
                    into[key] = into.get(key, 0) + n
    return RunData(
        tick=stack("tick"),
        t=stack("t"),
        p=stack("p"),
        v=stack("v"),
        target_p=stack("target_p"),
        target_v=stack("target_v"),
        obstacle_p=stack("obstacle_p"),
        r_k=stack("r_k"),
        r_alpha=stack("r_alpha"),
        k_d=stack("k_d"),
        u=stack_or_none("u"),
        sensed_count=stack_or_none("sensed_count"),
        metadata=ordered[0].metadata,
        config=ordered[0].config,
        channel_counts=total("channel_counts"),
        incomplete_ticks=sum(r.incomplete_ticks for r in ordered),
        missing=total("missing"),
        invalid_messages=sum(r.invalid_messages for r in ordered),
        duplicate_messages=sum(r.duplicate_messages for r in ordered),
        unused=total("unused"),
        rejected=rejected,
        truncated=any(r.truncated for r in ordered),
        parts=tuple(r.parts[0] for r in ordered),
        gaps=tuple(gaps),
        faults=[f for r in ordered for f in r.faults],
    )


def _without_coordinator(
    rks: dict[int, Any], states: dict[int, Any], faults: list[dict[str, Any]], nothing: Any
) -> None:
    """The r_k the agents used in the ticks without one from the coordinator, while it was
    lost: the last one before the loss, held, and r_0^alpha from the first ``fallback`` of
    that loss on (docs/reliability.md). Lost means the state says so, or an agent's ``held``
    event has come without its ``resumed`` yet: the agents notice a killed coordinator by
    its liveliness token, and may hold a tick or two before the world's state says it."""
    fallbacks = sorted(f["tick"] for f in faults if f["kind"] == "fallback")
    holds = _hold_windows([f for f in faults if f["node"] == COORDINATOR])
    implied = (nothing.r_k, nothing.r_alpha, nothing.k_d)
    held: Any = implied
    lost_since: int | None = None
    for tick in sorted(states):
        lost = not states[tick][6] or any(start <= tick < end for start, end in holds)
        if tick in rks:
            if not lost:
                lost_since = None
            if lost_since is None:
                held = rks[tick]
            continue
        if not lost:
            lost_since = None
            continue
        if lost_since is None:
            lost_since = tick
        fell_back = any(lost_since <= f <= tick for f in fallbacks)
        rks[tick] = implied if fell_back else held


def _hold_windows(faults: list[dict[str, Any]]) -> list[tuple[int, float]]:
    """The ticks [held, resumed) of each ``held`` event of the coordinator, open-ended
    while no ``resumed`` came after it."""
    resumed = sorted(f["tick"] for f in faults if f["kind"] == "resumed")
    windows: list[tuple[int, float]] = []
    for start in sorted(f["tick"] for f in faults if f["kind"] == "held"):
        end = next((r for r in resumed if r >= start), math.inf)
        windows.append((start, end))
    return windows


def _held(values: dict[int, Any], states: dict[int, Any]) -> dict[int, Any]:
    """``values`` held forward onto every state tick: the last value at or before it."""
    if not values:
        return {}
    ticks = sorted(values)
    wanted = np.fromiter(states, dtype=np.int64, count=len(states))
    last = np.searchsorted(np.array(ticks, dtype=np.int64), wanted, side="right") - 1
    return {
        int(k): values[ticks[i]]
        for k, i in zip(wanted.tolist(), last.tolist(), strict=True)
        if i >= 0
    }


def _held_per_robot(column: dict[int, Any], states: dict[int, Any]) -> dict[int, Any]:
    """A command channel held forward per robot (a channel may carry several robots), but
    not onto a tick whose state lists the robot as lost: the world braked it then, so no
    command acted (its u is missing, as in lockstep, where no command comes)."""
    lost = {k: set(s[7].tolist()) for k, s in states.items() if s[7].size}
    by_robot: dict[int, dict[int, Any]] = {}
    for tick, value in column.items():
        by_robot.setdefault(value[0], {})[tick] = value
    out: dict[int, Any] = {}
    for robot, values in by_robot.items():
        for tick, value in _held(values, states).items():
            if robot not in lost.get(tick, ()):
                out.setdefault(tick, value)
    return out


def _unused(
    seen: set[int], states: dict[int, Any], rks: dict[int, Any], n: int, realtime: bool
) -> dict[str, int]:
    """The ticks seen in the trace that cannot be analysed, counted by why."""
    out: dict[str, int] = {}
    for k in seen:
        if k not in states:
            why = "no world state"
        elif states[k][1].shape[0] != n:
            why = "wrong robot count"
        elif k not in rks:
            why = "before the first r_k" if realtime else "no r_k message"
        else:
            continue
        out[why] = out.get(why, 0) + 1
    return dict(sorted(out.items()))


def _merge(columns: list[dict[int, Any]]) -> dict[int, Any]:
    """One kind's channels as one tick -> value map (the first channel wins a clash)."""
    if len(columns) == 1:
        return columns[0]
    out: dict[int, Any] = {}
    for column in columns:
        for tick, value in column.items():
            out.setdefault(tick, value)
    return out


def _obstacles(found: dict[int, np.ndarray], index: dict[int, int], missing: dict[str, int]):
    m = max((p.shape[0] for p in found.values()), default=0)
    out = np.full((len(index), m, 2), np.nan)
    filled = 0
    for tick, p in found.items():
        row = index.get(tick)
        if row is not None and p.shape[0] == m:
            out[row] = p
            filled += 1
    if m and filled < len(index):
        missing["obstacles"] = len(index) - filled
    return out


def _per_robot(
    columns: list[dict[int, Any]],
    index: dict[int, int],
    n: int,
    kind: str,
    missing: dict,
    sensed: list[np.ndarray] | None = None,
) -> np.ndarray:
    """sensing: (T, N) counts, -1 where missing; command: (T, N, 2) u, NaN where missing.

    ``sensed``: each kept tick's State.sensed; a robot not in it sensed 0, without a message.
    """
    sensing = kind == "sensing"
    out = (
        np.full((len(index), n), -1, dtype=np.int64)
        if sensing
        else np.full((len(index), n, 2), np.nan)
    )
    filled = np.zeros((len(index), n), dtype=bool)
    if sensed is not None:
        filled[:] = True
        for sensed_row, robots in enumerate(sensed):
            filled[sensed_row, robots[robots < n]] = False
        out[filled] = 0
    for column in columns:
        for tick, (robot, value) in column.items():
            row = index.get(tick)
            if row is None or not 0 <= robot < n or filled[row, robot]:
                continue
            filled[row, robot] = True
            out[row, robot] = value
    lacking = int(np.count_nonzero(~filled.all(axis=1)))
    if lacking:
        missing[kind] = lacking
    return out
