"""The reference's ticks written as the lockstep nodes send them.

Each node's messages are built by its owner's builders (``world.messages``,
``agent.messages``, ``coordinator.messages``); the reference calls the same ones, so a
``swarm simulate`` trace and a recorded ``swarm run`` trace have one layout and one sender
naming ("world", "coordinator", "agent/<i>").
"""

from __future__ import annotations

import time

from agent.messages import command_message, repulsion_message
from coordinator.messages import rk_message
from swarm.config.scenario import Scenario
from swarm.sim.reference import TickRecord
from swarm.trace.plottable import (
    ROBOTS_TOPIC,
    SUMMARY_TOPIC,
    Constants,
    TickView,
    robot_poses,
    tick_summary,
)
from swarm.trace.scene import scene_update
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
    writer: TraceWriter, record: TickRecord, scenario: Scenario, every: int, omit_rk: bool
) -> None:
    """One reference tick into a trace: its messages as the lockstep nodes send them
    (``omit_rk`` from :func:`rk_omitted`), its summary and robot poses, and the scene every
    ``every`` ticks (``scene_every``), all stamped with one wall-clock time (``publish_time``)
    and logged at the tick's sim time (``log_time``, the sim timeline)."""
    stamp = time.time_ns()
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
        writer.write_scene(scene, stamp, log_ns)
