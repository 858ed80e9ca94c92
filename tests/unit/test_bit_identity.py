"""A robot process computes exactly the bits of its row of the single-process reference.

The per-robot path is what the distributed nodes do: each agent runs
:func:`swarm.equations.controller.repulsion_step` on its own row with only the obstacles it
senses (as :func:`swarm.equations.world_model.sensed_by` gives them to it), the coordinator
runs eq. 19-21 on the per-robot sums in robot order, and each agent runs
:func:`swarm.equations.controller.command_step` on ``np.array([i])``. The reference is
:func:`swarm.sim.reference.close_loop` on all rows at once.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm.config.scenario import Scenario, validate_scenario
from swarm.equations.adaptation import Adaptation, adapt
from swarm.equations.controller import command_step, repulsion_step
from swarm.equations.forces import ObstacleForce
from swarm.equations.sensing import sense_obstacles
from swarm.equations.world_model import Observation, sensed_by
from swarm.sim.reference import TickRecord, close_loop, simulate
from swarm.wire.messages import Command, Header, Repulsion, Rk, Sensing, State, decode, encode
from world.messages import sensing_robots

SEEDS = (0, 1, 2)


def _scenario(n: int) -> Scenario:
    """Table I; close_loop reads only the controller, the positions just have to be valid."""
    positions = [[20.0 * i, 0.0] for i in range(n)]
    return validate_scenario({"robots": {"positions": positions}, "target": {"position": [0, 0]}})


def random_observation(rng: np.random.Generator, n: int, m: int, r_beta: float) -> Observation:
    """A random world state dense enough that robots link, sense obstacles and (some) split."""
    side = 12.0 * np.sqrt(n) + 10.0
    p = rng.uniform(0.0, side, (n, 2))
    v = rng.normal(0.0, 1.0, (n, 2))
    # Obstacles spread over and around the swarm: some robots sense several, some none.
    obstacle_p = rng.uniform(-0.2 * side, 1.2 * side, (m, 2))
    obstacle_v = rng.normal(0.0, 0.5, (m, 2)) * rng.integers(0, 2, (m, 1))
    # The target sometimes within r^tau of the swarm, sometimes far away.
    target_p = rng.uniform(-3.0 * side, 4.0 * side, 2)
    target_v = rng.normal(0.0, 0.3, 2)
    sensed = sense_obstacles(p, obstacle_p, r_beta)
    return Observation(0, 0.0, p, v, target_p, target_v, obstacle_p, obstacle_v, sensed)


def _same_bits(a: np.ndarray | float, b: np.ndarray | float) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.array_equal(a, b) and a.tobytes() == b.tobytes()


def _roundtrip(message):
    return decode(message.kind, encode(message))


def per_robot_path(
    obs: Observation, scenario: Scenario, wire: bool
) -> tuple[list[ObstacleForce], Adaptation, np.ndarray]:
    """Every agent and the coordinator, one row at a time; ``wire`` passes msgpack in between."""
    ctrl = scenario.controller
    n = obs.p.shape[0]
    world = Header(obs.tick, obs.t, "world", 1)
    state = State(world, obs.p, obs.v, obs.target_p, obs.target_v, sensing_robots(obs))
    if wire:
        state = _roundtrip(state)
    repulsions: list[ObstacleForce] = []
    sums, counts = np.zeros(n), np.zeros(n)
    for i in range(n):
        sensing = Sensing(world, i, *sensed_by(obs, i))
        if wire:
            sensing = _roundtrip(sensing)
        ones = np.ones((1, sensing.ids.shape[0]))
        rep = repulsion_step(
            state.p[i : i + 1], state.v[i : i + 1], sensing.p, sensing.v, ones, ctrl
        )
        repulsions.append(rep)
        msg = Repulsion(Header(obs.tick, obs.t, f"agent/{i}", 2), i, float(rep.magnitude_sum[0]),
                        float(rep.count[0]), state.sensed.size)  # fmt: skip
        if wire:
            msg = _roundtrip(msg)
        sums[msg.robot], counts[msg.robot] = msg.magnitude_sum, msg.count
    ad = adapt(sums, counts, ctrl)
    rk = Rk(Header(obs.tick, obs.t, "coordinator", 3), ad.r_k, ad.r_alpha, ad.k_d)
    if wire:
        rk = _roundtrip(rk)
    adaptation = Adaptation(rk.r_k, rk.r_alpha, rk.k_d)
    u = np.empty((n, 2))
    for i in range(n):
        # the agent's own form: its row as a slice (the reference passes index arrays)
        row = command_step(slice(i, i + 1), state.p, state.v, state.target_p, state.target_v,
                           repulsions[i], adaptation, ctrl)  # fmt: skip
        command = Command(Header(obs.tick, obs.t, f"agent/{i}", 4), i, row[0])
        if wire:
            command = _roundtrip(command)
        u[i] = command.u
    return repulsions, adaptation, u


def assert_rows_identical(ref: TickRecord, scenario: Scenario, wire: bool) -> None:
    repulsions, adaptation, u = per_robot_path(ref.obs, scenario, wire)
    assert adaptation == ref.adaptation
    for a, b in zip(
        (adaptation.r_k, adaptation.r_alpha, adaptation.k_d),
        (ref.adaptation.r_k, ref.adaptation.r_alpha, ref.adaptation.k_d),
        strict=True,
    ):
        assert _same_bits(a, b)
    for i, rep in enumerate(repulsions):
        assert _same_bits(rep.force[0], ref.repulsion.force[i]), i
        assert _same_bits(rep.magnitude_sum[0], ref.repulsion.magnitude_sum[i]), i
        assert _same_bits(rep.count[0], ref.repulsion.count[i]), i
        assert _same_bits(u[i], ref.u[i]), i
    assert _same_bits(u, ref.u)


@pytest.mark.parametrize("wire", [False, True], ids=["direct", "msgpack"])
@pytest.mark.parametrize("m", [0, 1, 4, 12])
@pytest.mark.parametrize("n", [2, 4, 7, 16, 100])
def test_robot_row_equals_reference_row(n: int, m: int, wire: bool) -> None:
    scenario = _scenario(n)
    for seed in SEEDS:
        rng = np.random.default_rng([seed, n, m])
        obs = random_observation(rng, n, m, scenario.controller.r_beta)
        assert_rows_identical(close_loop(obs, scenario), scenario, wire)


def test_random_states_cover_every_branch() -> None:
    """Otherwise the test above could pass on free space alone."""
    seen = {"free": 0, "shrunk": 0, "split": 0, "many sensed": 0}
    for n in (2, 4, 7, 16, 100):
        scenario = _scenario(n)
        ctrl = scenario.controller
        for m in (0, 1, 4, 12):
            for seed in SEEDS:
                obs = random_observation(np.random.default_rng([seed, n, m]), n, m, ctrl.r_beta)
                r_k = close_loop(obs, scenario).adaptation.r_k
                seen["free"] += r_k == ctrl.r0_alpha
                seen["shrunk"] += ctrl.r1_alpha <= r_k < ctrl.r0_alpha
                seen["split"] += r_k < ctrl.r1_alpha
                # 8 or more sensed obstacles per robot: where numpy's pairwise sum would
                # regroup the additions if the code relied on it.
                seen["many sensed"] += int(obs.sensed.sum(axis=1).max(initial=0) >= 8)
    assert all(seen.values()), seen


def test_closed_loop_rows_stay_identical_over_ticks() -> None:
    """The reference's own trajectory, near obstacles (one moving), tick after tick."""
    scenario = validate_scenario(
        {
            "sim": {"dt": 0.05},
            "robots": {"positions": [[0, 0], [12, 3], [5, 14], [-9, 8], [20, 20], [-5, -12]]},
            "obstacles": [
                {"position": [18, 8]},
                {"position": [-14, -3]},
                {"waypoints": [[0, 30, -20], [10, -30, 20]]},
            ],
            "target": {"position": [300, 200], "velocity": [0.3, -0.2]},
        }
    )
    for record in simulate(scenario, n_ticks=60):
        assert_rows_identical(record, scenario, wire=record.obs.tick % 2 == 1)
