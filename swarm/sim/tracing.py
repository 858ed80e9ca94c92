"""The reference's ticks written as the lockstep nodes send them.

Each node's messages are built by its owner's builders (``world.messages``,
``agent.messages``, ``coordinator.messages``); the reference calls the same ones, so a
``swarm simulate`` trace and a recorded ``swarm run`` trace have one layout and one sender
naming ("world", "coordinator", "agent/<i>").
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agent.messages import command_message, repulsion_message
from coordinator.messages import rk_message
from swarm.config.scenario import Scenario
from swarm.sim.reference import TickRecord
from swarm.trace.mcap_writer import message_records
from swarm.trace.plottable import (
    ROBOTS_TOPIC,
    SUMMARY_TOPIC,
    Constants,
    TicksView,
    TickView,
    block_poses_json,
    block_summaries,
    frame_transforms,
    robot_poses,
    tick_summary,
)
from swarm.trace.scene import scene_update
from swarm.trace.wire_batch import TickPieces, WireTemplates, f64_bytes
from swarm.trace.writer import TraceWriter, sim_ns
from swarm.wire.keys import Keys
from swarm.wire.messages import Out, State
from world.messages import world_messages


def tick_messages(keys: Keys, record: TickRecord, stamp_ns: int, omit_rk: bool) -> list[Out]:
    """(key, message) pairs in the order the lockstep protocol sends them within a tick.
    With ``omit_rk`` (:func:`~swarm.channel.model.rk_omitted`: no channel model) only the
    robots that sense something send a repulsion, and r_k is left out of a tick in which
    nothing is sensed; without it (a channel model) every robot sends a repulsion and r_k
    goes, every tick."""
    obs, tick, t = record.obs, record.obs.tick, record.obs.t
    out = world_messages(keys, obs, stamp_ns)
    state = out[0][1]
    assert isinstance(state, State)  # world_messages sends the state first
    sensed = state.sensed.tolist()
    n = obs.p.shape[0]
    senders = sensed if omit_rk else list(range(n))
    out.extend(
        repulsion_message(keys, tick, t, i, record.repulsion, i, len(senders), stamp_ns)
        for i in senders
    )
    if sensed or not omit_rk:
        out.append(rk_message(keys, tick, t, record.adaptation, stamp_ns))
    out.extend(command_message(keys, tick, t, i, record.u[i], stamp_ns) for i in range(n))
    return out


def scene_every(scenario: Scenario) -> int:
    """Ticks between foxglove scene updates (``trace.scene_period`` of sim time)."""
    return max(1, round(scenario.trace.scene_period / scenario.sim.dt))


def tick_view(record: TickRecord) -> TickView:
    """What the per-tick summary reads of a reference tick."""
    obs, adaptation = record.obs, record.adaptation
    return TickView(
        obs.tick, obs.t, obs.p, obs.v, record.u, obs.sensed.sum(axis=1), obs.obstacle_p,
        obs.target_p, adaptation.r_k, adaptation.r_alpha, adaptation.k_d,
    )  # fmt: skip


def write_reference_tick(
    writer: TraceWriter,
    record: TickRecord,
    scenario: Scenario,
    every: int,
    omit_rk: bool,
    stamp_ns: int | None = None,
) -> None:
    """One reference tick into a trace: its messages as the lockstep nodes send them
    (``omit_rk`` from :func:`rk_omitted`), its summary and robot poses, and the scene every
    ``every`` ticks (``scene_every``), all stamped with one wall-clock time (``publish_time``,
    now unless ``stamp_ns``) and logged at the tick's sim time (``log_time``, the sim
    timeline). :class:`BlockWriter` writes the same, a block of ticks at a time."""
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    obs = record.obs
    log_ns = sim_ns(obs.t)
    for key, message in tick_messages(writer.keys, record, stamp, omit_rk):
        writer.write(key, message, log_ns=log_ns)
    summary = tick_summary(tick_view(record), Constants.of(scenario))
    writer.write_json(SUMMARY_TOPIC, summary, stamp, log_ns)
    writer.write_json(ROBOTS_TOPIC, robot_poses(obs.t, obs.p, obs.v), stamp, log_ns)
    if record.obs.tick % every == 0:
        obs, ctrl = record.obs, scenario.controller
        scene = scene_update(
            obs.t, obs.p, record.adaptation.r_alpha, obs.obstacle_p, ctrl.r_beta,
            obs.target_p, ctrl.r_tau,
        )  # fmt: skip
        writer.write_scene(scene, stamp, log_ns, frame_transforms(obs.t, obs.p, obs.v))


def _stacked(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)`` of arrays of one shape, at a third of its cost on small arrays
    (it makes a view of each first): the loop pays this for every block it hands over."""
    return np.concatenate(arrays).reshape(len(arrays), *arrays[0].shape)


@dataclass(frozen=True)
class TickBlock:
    """What the trace of B consecutive reference ticks is made of, stacked on a first axis:
    a few arrays that pickle as a handful of buffers, so a block crosses a pipe to the
    trace writer's process cheaply (``swarm.sim.trace_process``)."""

    tick: np.ndarray  # (B,) int
    t: np.ndarray  # (B,) s
    stamp_ns: np.ndarray  # (B,) int, wall-clock ns when the tick was computed
    p: np.ndarray  # (B, N, 2)
    v: np.ndarray  # (B, N, 2)
    u: np.ndarray  # (B, N, 2)
    target_p: np.ndarray  # (B, 2)
    target_v: np.ndarray  # (B, 2)
    obstacle_p: np.ndarray  # (B, M, 2)
    obstacle_v: np.ndarray  # (B, M, 2)
    sensed: np.ndarray  # (B, N, M) bool
    magnitude_sum: np.ndarray  # (B, N) eq. 19 inputs
    count: np.ndarray  # (B, N)
    r_k: np.ndarray  # (B,)
    r_alpha: np.ndarray  # (B,)
    k_d: np.ndarray  # (B,)

    @classmethod
    def of(cls, records: Sequence[TickRecord], stamps_ns: Sequence[int]) -> TickBlock:
        obs = [r.obs for r in records]
        ads = [r.adaptation for r in records]
        return cls(
            np.array([o.tick for o in obs], dtype=np.int64),
            np.array([o.t for o in obs], dtype=float),
            np.array(stamps_ns, dtype=np.int64),
            _stacked([o.p for o in obs]),
            _stacked([o.v for o in obs]),
            _stacked([r.u for r in records]),
            _stacked([o.target_p for o in obs]),
            _stacked([o.target_v for o in obs]),
            _stacked([o.obstacle_p for o in obs]),
            _stacked([o.obstacle_v for o in obs]),
            _stacked([o.sensed for o in obs]),
            _stacked([r.repulsion.magnitude_sum for r in records]),
            _stacked([r.repulsion.count for r in records]),
            np.array([a.r_k for a in ads], dtype=float),
            np.array([a.r_alpha for a in ads], dtype=float),
            np.array([a.k_d for a in ads], dtype=float),
        )

    def view(self) -> TicksView:
        return TicksView(
            self.tick, self.t, self.p, self.v, self.u, self.sensed.sum(axis=2),
            self.obstacle_p, self.target_p, self.r_k, self.r_alpha, self.k_d,
        )  # fmt: skip


class BlockWriter:
    """Writes blocks of reference ticks into ``writer``: for each tick what
    :func:`write_reference_tick` writes, in its order, with the same bytes and times, but the
    wire messages encoded from templates (:mod:`swarm.trace.wire_batch`) and the summaries
    and poses computed a block at a time (:func:`~swarm.trace.plottable.block_summaries`)."""

    def __init__(self, writer: TraceWriter, scenario: Scenario, every: int, omit_rk: bool):
        self.writer, self.scenario, self.every, self.omit_rk = writer, scenario, every, omit_rk
        keys, n = writer.keys, scenario.n_robots
        self._templates = WireTemplates(n)
        self._constants = Constants.of(scenario)
        self._state, self._obstacles, self._rk = keys.state(), keys.obstacles(), keys.rk()
        self._commands = [keys.command(i) for i in range(n)]
        self._repulsions = [keys.repulsion(i) for i in range(n)]
        self._sensing = [keys.sensing(i) for i in range(n)]

    def write(self, block: TickBlock) -> None:
        writer, templates = self.writer, self._templates
        ctrl, n = self.scenario.controller, block.p.shape[1]
        view = block.view()
        summaries = block_summaries(view, self._constants)
        poses = block_poses_json(view)
        robot, tick_of = np.nonzero(np.asarray(block.sensed.any(axis=2)).T)
        sensing: list[list[int]] = [[] for _ in range(block.tick.shape[0])]
        for k, i in zip(tick_of.tolist(), robot.tolist(), strict=True):
            sensing[k].append(i)  # each tick's sensing robots, ascending
        everyone = list(range(n))
        # each vector field's bytes once per block; a tick's are a slice of them
        p_bytes, v_bytes = f64_bytes(block.p), f64_bytes(block.v)
        target_p, target_v = f64_bytes(block.target_p), f64_bytes(block.target_v)
        obstacle_p, obstacle_v = f64_bytes(block.obstacle_p), f64_bytes(block.obstacle_v)
        robots, obstacles = 16 * n, 16 * block.obstacle_p.shape[1]
        ticks, times, stamps = block.tick.tolist(), block.t.tolist(), block.stamp_ns.tolist()
        logs = [sim_ns(t) for t in times]
        tick_pieces = [templates.tick(*tts) for tts in zip(ticks, times, stamps, strict=True)]
        channels, commands = self._command_records(tick_pieces, block.u, logs, block.stamp_ns)
        for k, (tick, t, stamp) in enumerate(zip(ticks, times, stamps, strict=True)):
            log_ns, pieces = logs[k], tick_pieces[k]
            sensed = sensing[k]
            rows, pair = slice(robots * k, robots * (k + 1)), slice(16 * k, 16 * (k + 1))
            obs = slice(obstacles * k, obstacles * (k + 1))
            # the tick's wire messages in send order (tick_messages), written at once
            keys = [self._state]
            payloads = [templates.state(pieces, p_bytes[rows], v_bytes[rows], target_p[pair],
                                        target_v[pair], sensed)]  # fmt: skip
            for i in sensed:
                ids = np.flatnonzero(block.sensed[k, i])
                keys.append(self._sensing[i])
                payloads.append(templates.sensing(pieces, i, ids, block.obstacle_p[k, ids],
                                                  block.obstacle_v[k, ids]))  # fmt: skip
            keys.append(self._obstacles)
            payloads.append(templates.obstacles(pieces, obstacle_p[obs], obstacle_v[obs]))
            senders = sensed if self.omit_rk else everyone
            keys.extend(self._repulsions[i] for i in senders)
            payloads.extend(templates.repulsions(pieces, senders, block.magnitude_sum[k],
                                                 block.count[k], len(senders)))  # fmt: skip
            if sensed or not self.omit_rk:
                keys.append(self._rk)
                payloads.append(templates.rk(pieces, block.r_k[k], block.r_alpha[k],
                                             block.k_d[k]))  # fmt: skip
            writer.write_raws(keys, payloads, stamp, log_ns)
            writer.write_records(channels, log_ns, *commands[k])
            writer.write_json(SUMMARY_TOPIC, summaries[k], stamp, log_ns)
            writer.write_json_bytes(ROBOTS_TOPIC, poses[k], stamp, log_ns)
            if tick % self.every == 0:
                scene = scene_update(
                    t, block.p[k], float(block.r_alpha[k]), block.obstacle_p[k], ctrl.r_beta,
                    block.target_p[k], ctrl.r_tau,
                )  # fmt: skip
                frames = frame_transforms(t, block.p[k], block.v[k])
                writer.write_scene(scene, stamp, log_ns, frames)

    def _command_records(
        self, pieces: list[TickPieces], u: np.ndarray, logs: list[int], stamps: np.ndarray
    ) -> tuple[np.ndarray, list[tuple[bytes, np.ndarray]]]:
        """The command channels and, per tick, its N Command records (robot order) and
        where each starts: built as arrays a run of ticks at a time (a run: ticks whose
        tick and stamp encode to as many bytes; a block is one run but where the tick
        crosses 128, 256, 65,536...)."""
        b = len(pieces)
        channels, sequences = self.writer.reserve(self._commands, b)
        log_ns = np.array(logs, dtype=np.int64)
        out: list[tuple[bytes, np.ndarray]] = []
        first = 0
        for k in range(1, b + 1):
            if k < b and _lengths(pieces[k]) == _lengths(pieces[first]):
                continue
            run = slice(first, k)
            parts = [
                message_records(
                    channels[robots], sequences[run, robots], log_ns[run], stamps[run], payloads
                )
                for robots, payloads in self._templates.command_block(pieces[run], u[run])
            ]
            sizes = np.concatenate([np.full(part.shape[1], part.shape[2]) for part in parts])
            offsets = np.concatenate([[0], np.cumsum(sizes[:-1])])
            for j in range(k - first):
                out.append((b"".join([part[j].tobytes() for part in parts]), offsets))
            first = k
        return channels, out


def _lengths(pieces: TickPieces) -> tuple[int, int]:
    return len(pieces.tick_t), len(pieces.stamp)
