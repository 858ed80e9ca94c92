"""Injected versus measured latency per channel, from a trace (``swarm analyze``'s ``latency``).

Three numbers per channel class (state, rk, repulsion, command, neighbour), in wall seconds:

- ``injected_s``: the delay the receiver's channel model held each delivered message
  (``delay_s / speed``), from the ``net`` decisions (realtime runs with a channel model);
- ``measured_s``: from the sender's stamp to the release to the receiver's logic, from the
  same decisions: the injected delay plus the real Zenoh latency and queueing;
- ``transport_s``: ``log_time - publish_time`` of the data messages in the trace, i.e. the
  sender-to-recorder latency (the recorder receives every message undelayed).

and ``loss_rate`` = lost / decided. Sensing counts with state: one decision covers the pair.
The neighbour channel's messages are the states, so its ``transport_s`` is None.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.records import Channel
from mcap.records import Message as McapMessage

from swarm.config.channel import LINK_CHANNELS
from swarm.config.errors import UserError
from swarm.wire.keys import topic_kind
from swarm.wire.messages import Net, ProtocolError, decode

CLASS_OF = {"state": "state", "sensing": "state", "rk": "rk", "repulsion": "repulsion",
            "command": "command"}  # fmt: skip


def kind_of(topic: str) -> str | None:
    """The kind of a stable topic (``/agent/3/net``) or of a format-2 one (``swarm/<run>/...``)."""
    return topic_kind(topic)[1]


def percentiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    p50, p99 = np.percentile(a, [50, 99])
    return {"n": int(a.size), "p50": round(float(p50), 9), "p99": round(float(p99), 9),
            "max": round(float(a.max()), 9)}  # fmt: skip


def messages(f: BinaryIO) -> Iterator[tuple[Any, Channel, McapMessage]]:
    try:
        yield from NonSeekingReader(f).iter_messages()
    except (McapError, EOFError, struct.error):
        return  # the cut at the end of a truncated trace


def net_decisions(path: str | Path) -> tuple[list[Net], dict[str, list[float]]]:
    """The trace's valid net messages, and the transport latency (s) per channel class."""
    nets: list[Net] = []
    transport: dict[str, list[float]] = {c: [] for c in LINK_CHANNELS}
    try:
        with Path(path).open("rb") as f:
            # streamed, not through the summary: a truncated trace (its writer killed) has
            # none, and holds its messages up to the cut
            for _, channel, message in messages(f):
                kind = kind_of(channel.topic)
                if kind == "net":
                    try:
                        net = decode("net", message.data)
                    except ProtocolError:
                        continue
                    nets.append(net)  # type: ignore[arg-type]
                elif kind in CLASS_OF:
                    latency = (message.log_time - message.publish_time) / 1e9
                    transport[CLASS_OF[kind]].append(latency)
    except OSError as exc:
        raise UserError(f"{path}: {exc.strerror or exc}") from None
    return nets, transport


def latency_stats(path: str | Path) -> dict[str, Any] | None:
    """``{channel: {decided, lost, loss_rate, injected_s, measured_s, transport_s}}``;
    None when the trace holds no net decisions (lockstep, or no channel model)."""
    nets, transport = net_decisions(path)
    if not nets:
        return None
    out: dict[str, Any] = {}
    for channel in LINK_CHANNELS:
        decided = lost = 0
        injected: list[float] = []
        measured: list[float] = []
        for net in nets:
            for c, was_lost, inj, meas in zip(
                net.channels, net.lost, net.injected_s, net.measured_s, strict=True
            ):
                if c != channel:
                    continue
                decided += 1
                if was_lost:
                    lost += 1
                    continue
                injected.append(inj)
                if meas >= 0.0:
                    measured.append(meas)
        if not decided:
            continue
        out[channel] = {
            "decided": decided,
            "lost": lost,
            "loss_rate": round(lost / decided, 9),
            "injected_s": percentiles(injected),
            "measured_s": percentiles(measured),
            "transport_s": percentiles(transport[channel]),
        }
    return out


def lateness(
    ticks: np.ndarray, stamps_ns: np.ndarray, dt: float, speed: float
) -> dict[str, Any] | None:
    """A realtime run's lateness (issue 29) from the world's state stamps: tick k is due at
    stamp_0 + k dt / speed; it is late when its state went out more than one tick period
    after that. ``achieved_speed`` is the sim time between the first and last state over the
    wall time between them. None with fewer than two states."""
    if ticks.size < 2:
        return None
    order = np.argsort(ticks, kind="stable")
    ticks, wall = ticks[order], (stamps_ns[order] - stamps_ns[order][0]) / 1e9
    period = dt / speed
    lag = wall - (ticks - ticks[0]) * period
    span = float(wall[-1])
    sim = float(ticks[-1] - ticks[0]) * dt
    return {
        "requested_speed": speed,
        "achieved_speed": round(sim / span, 6) if span > 0 else None,
        "late_ticks": int(np.count_nonzero(lag > period)),
        "ticks": int(ticks.size),
        "max_lag_s": round(max(float(lag.max()), 0.0), 6),
    }


def realtime_stats(paths: Sequence[Path], metadata: dict[str, str]) -> dict[str, Any] | None:
    """``lateness`` of a realtime trace's world states (over all its parts); None for a
    lockstep or simulated one."""
    if metadata.get("mode") != "realtime" or "speed" not in metadata:
        return None
    ticks: list[int] = []
    stamps: list[int] = []
    for path in paths:
        try:
            with Path(path).open("rb") as f:
                for _, channel, message in messages(f):
                    if kind_of(channel.topic) != "state":
                        continue
                    try:
                        tick = decode("state", message.data).header.tick
                    except ProtocolError:
                        continue
                    ticks.append(tick)
                    stamps.append(message.publish_time)
        except OSError as exc:
            raise UserError(f"{path}: {exc.strerror or exc}") from None
    dt, speed = float(metadata["dt"]), float(metadata["speed"])
    return lateness(np.asarray(ticks), np.asarray(stamps, dtype=np.int64), dt, speed)


def lateness_line(stats: dict[str, Any]) -> str:
    """The summary's line for :func:`lateness`."""
    share = 100.0 * stats["late_ticks"] / max(stats["ticks"], 1)
    reached = stats["achieved_speed"]
    return (
        f"  realtime              speed {reached if reached is None else f'{reached:.3g}'} "
        f"reached of {stats['requested_speed']:g} requested; {stats['late_ticks']} of "
        f"{stats['ticks']} ticks late ({share:.0f} %), largest lag {stats['max_lag_s']:.3g} s"
    )
