"""The messages of one closed-loop tick, built in one place for every producer.

The world, agent and coordinator nodes publish messages made by these builders, and the
reference run writes the same messages into its trace, so both traces have one layout and
one sender naming ("world", "coordinator", "agent/<i>").
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from agent.forces import ObstacleForce
from coordinator.adaptation import Adaptation
from swarm.config.scenario import Scenario
from swarm.sim.reference import TickRecord
from swarm.trace.scene import scene_update
from swarm.wire.keys import Keys
from swarm.wire.messages import Command, Header, Message, Obstacles, Repulsion, Rk, Sensing, State
from world.model import Observation, sensed_by

if TYPE_CHECKING:
    from swarm.trace.writer import TraceWriter

WORLD = "world"
COORDINATOR = "coordinator"
RECORDER = "recorder"

Out = tuple[str, Message]


def agent_name(robot: int) -> str:
    return f"agent/{robot}"


def sensing_robots(obs: Observation) -> np.ndarray:
    """The robots that sense at least one obstacle: ``State.sensed``, ascending."""
    return np.flatnonzero(obs.sensed.any(axis=1))


def rk_omitted(mode: str, scenario: Scenario) -> bool:
    """Whether the coordinator leaves out r_k for a tick in which no robot senses anything.

    Lockstep without a channel model: r_k is then eq. 19 with an empty sum
    (:func:`coordinator.adaptation.unsensed`), and the state message already says so. With a
    channel model the coordinator's held repulsion can be older than the tick, so r_k goes
    every tick; in realtime it goes on the coordinator's timer."""
    return mode == "lockstep" and not scenario.network_model().active


def world_messages(keys: Keys, obs: Observation, stamp_ns: int, truth: bool = True) -> list[Out]:
    """State, the sensing of each robot that senses something, and (``truth``) the
    obstacles, in send order: the robots' inputs first, the recorder's ground truth last,
    off the tick's critical path. Without a recorder nobody takes the truth."""
    header = Header(obs.tick, obs.t, WORLD, stamp_ns)
    sensed = sensing_robots(obs)
    out: list[Out] = [
        (keys.state(), State(header, obs.p, obs.v, obs.target_p, obs.target_v, sensed))
    ]
    for i in sensed.tolist():
        ids, p, v = sensed_by(obs, i)
        out.append((keys.sensing(i), Sensing(header, i, ids, p, v)))
    if truth:
        out.append((keys.obstacles(), Obstacles(header, obs.obstacle_p, obs.obstacle_v)))
    return out


def repulsion_message(
    keys: Keys,
    tick: int,
    t: float,
    robot: int,
    repulsion: ObstacleForce,
    row: int,
    sensing: int,
    stamp_ns: int,
) -> Out:
    """Robot ``robot``'s eq. 19 inputs, taken from row ``row`` of ``repulsion``; ``sensing``
    robots sense an obstacle in this tick."""
    header = Header(tick, t, agent_name(robot), stamp_ns)
    magnitude, count = float(repulsion.magnitude_sum[row]), float(repulsion.count[row])
    return keys.repulsion(robot), Repulsion(header, robot, magnitude, count, sensing)


def rk_message(keys: Keys, tick: int, t: float, adaptation: Adaptation, stamp_ns: int) -> Out:
    header = Header(tick, t, COORDINATOR, stamp_ns)
    return keys.rk(), Rk(header, adaptation.r_k, adaptation.r_alpha, adaptation.k_d)


def command_message(
    keys: Keys, tick: int, t: float, robot: int, u: np.ndarray, stamp_ns: int
) -> Out:
    """Robot ``robot``'s u_i; ``u`` is its (2,) row."""
    return keys.command(robot), Command(Header(tick, t, agent_name(robot), stamp_ns), robot, u)


def tick_messages(keys: Keys, record: TickRecord, stamp_ns: int, omit_rk: bool) -> list[Out]:
    """(key, message) pairs in the order the lockstep protocol sends them within a tick:
    repulsion only from the robots that sense something, r_k unless ``omit_rk``
    (:func:`rk_omitted`) allows leaving it out of a tick in which nothing is sensed."""
    obs, tick, t = record.obs, record.obs.tick, record.obs.t
    out = world_messages(keys, obs, stamp_ns)
    state = out[0][1]
    assert isinstance(state, State)  # world_messages sends the state first
    sensed = state.sensed.tolist()
    out.extend(
        repulsion_message(keys, tick, t, i, record.repulsion, i, len(sensed), stamp_ns)
        for i in sensed
    )
    if sensed or not omit_rk:
        out.append(rk_message(keys, tick, t, record.adaptation, stamp_ns))
    n = obs.p.shape[0]
    out.extend(command_message(keys, tick, t, i, record.u[i], stamp_ns) for i in range(n))
    return out


def scene_every(scenario: Scenario) -> int:
    """Ticks between foxglove scene updates (``trace.scene_period`` of sim time)."""
    return max(1, round(scenario.trace.scene_period / scenario.sim.dt))


def write_reference_tick(
    writer: TraceWriter, record: TickRecord, scenario: Scenario, every: int, omit_rk: bool
) -> None:
    """One reference tick into a trace: its messages as the lockstep nodes send them
    (``omit_rk`` from :func:`rk_omitted`), and the scene every ``every`` ticks
    (``scene_every``), all stamped with one wall-clock time."""
    stamp = time.time_ns()
    for key, message in tick_messages(writer.keys, record, stamp, omit_rk):
        writer.write(key, message, log_ns=stamp)
    if record.obs.tick % every == 0:
        obs, ctrl = record.obs, scenario.controller
        scene = scene_update(
            obs.t, obs.p, record.adaptation.r_alpha, obs.obstacle_p, ctrl.r_beta,
            obs.target_p, ctrl.r_tau,
        )  # fmt: skip
        writer.write_scene(scene, stamp)
