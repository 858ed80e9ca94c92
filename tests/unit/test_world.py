"""world/: eq. 1's integrators, target and obstacle motion, and sensing (eqs. 10/11)."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.config.scenario import Mover, validate_scenario
from swarm.equations.dynamics import integrate
from swarm.equations.motion import Movers
from swarm.equations.sensing import sense_obstacles
from swarm.equations.world_model import WorldModel, sensed_by

P0 = np.array([[1.0, 2.0]])
V0 = np.array([[3.0, -1.0]])
U = np.array([[2.0, 4.0]])  # with m = 2: a = (1, 2)


@pytest.mark.parametrize(
    ("integrator", "p", "v"),
    [
        # zoh: p0 + v0 dt + a dt^2/2 = (1 + 1.5 + 0.125, 2 - 0.5 + 0.25); v0 + a dt = (3.5, 0)
        ("zoh", [2.625, 1.75], [3.5, 0.0]),
        # semi-implicit: v' = (3.5, 0) first, then p0 + v' dt = (1 + 1.75, 2 + 0)
        ("semi_implicit_euler", [2.75, 2.0], [3.5, 0.0]),
        # explicit: p0 + v0 dt = (2.5, 1.5); v' = (3.5, 0)
        ("explicit_euler", [2.5, 1.5], [3.5, 0.0]),
    ],
)
def test_one_step_hand_values(integrator: str, p: list[float], v: list[float]) -> None:
    p1, v1 = integrate(P0, V0, U, mass=2.0, dt=0.5, integrator=integrator)
    assert np.array_equal(p1, [p])
    assert np.array_equal(v1, [v])


def test_zoh_is_exact_for_a_constant_command() -> None:
    # 100 steps of 0.01 under constant u land on the closed form at t = 1:
    # p = p0 + v0 t + u t^2 / 2m = (1 + 3 + 0.5, 2 - 1 + 1) = (4.5, 2); v = (4, 1).
    # Semi-implicit Euler overshoots the position by a t dt / 2 = (0.005, 0.01).
    p, v = P0, V0
    ps, vs = P0, V0
    for _ in range(100):
        p, v = integrate(p, v, U, 2.0, 0.01, "zoh")
        ps, vs = integrate(ps, vs, U, 2.0, 0.01, "semi_implicit_euler")
    np.testing.assert_allclose(p, [[4.5, 2.0]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, [[4.0, 1.0]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ps, [[4.505, 2.01]], rtol=0, atol=1e-12)


def test_unknown_integrator_is_refused() -> None:
    with pytest.raises(ValueError, match="rk4"):
        integrate(P0, V0, U, 1.0, 0.1, "rk4")


def test_linear_mover() -> None:
    movers = Movers.from_scenario([Mover(position=(1.0, 2.0), velocity=(0.5, -1.0))])
    # (1, 2) + 4 (0.5, -1) = (3, -2)
    p, v = movers.at(4.0)
    assert np.array_equal(p, [[3.0, -2.0]])
    assert np.array_equal(v, [[0.5, -1.0]])
    p, v = Movers.from_scenario([Mover(position=(7.0, 8.0))]).at(100.0)
    assert np.array_equal(p, [[7.0, 8.0]]) and np.array_equal(v, [[0.0, 0.0]])


@pytest.mark.parametrize(
    ("t", "p", "v"),
    [
        (0.0, [0.0, 0.0], [0.0, 0.0]),  # held at the first waypoint before its time
        (9.99, [0.0, 0.0], [0.0, 0.0]),
        (10.0, [0.0, 0.0], [1.0, 0.0]),  # segment 1: (10, 0) in 10 s
        (15.0, [5.0, 0.0], [1.0, 0.0]),
        (20.0, [10.0, 0.0], [0.0, 2.0]),  # segment 2: (0, 20) in 10 s
        (25.0, [10.0, 10.0], [0.0, 2.0]),
        (30.0, [10.0, 20.0], [0.0, 0.0]),  # stopped at the last waypoint
        (1000.0, [10.0, 20.0], [0.0, 0.0]),
    ],
)
def test_waypoint_mover(t: float, p: list[float], v: list[float]) -> None:
    mover = Mover(waypoints=[(10.0, 0.0, 0.0), (20.0, 10.0, 0.0), (30.0, 10.0, 20.0)])
    # One linear mover next to it, to check that the rows do not mix.
    movers = Movers.from_scenario([Mover(position=(1.0, 1.0), velocity=(1.0, 0.0)), mover])
    assert len(movers) == 2
    positions, velocities = movers.at(t)
    assert np.array_equal(positions[1], p)
    assert np.array_equal(velocities[1], v)
    assert np.array_equal(positions[0], [1.0 + t, 1.0])


def test_sensing_includes_exactly_r_beta() -> None:
    # Eq. 10: d <= r^beta. (18, 24) is at exactly 30 (324 + 576 = 900).
    obstacles = np.array([[30.0, 0.0], [18.0, 24.0], [30.000001, 0.0], [0.0, -29.5], [0.0, 31.0]])
    sensed = sense_obstacles(np.array([[0.0, 0.0], [0.0, 61.0]]), obstacles, 30.0)
    assert sensed.dtype == bool
    assert sensed.tolist() == [
        [True, True, False, True, False],
        [False, False, False, False, True],
    ]


def test_world_model_observe_advance_and_sensed_by() -> None:
    scenario = validate_scenario(
        {
            "sim": {"dt": 0.5, "integrator": "zoh"},
            "robots": {
                "mass": 2.0,
                "positions": [[0.0, 0.0], [100.0, 0.0]],
                "velocities": [[1.0, 0.0], [0.0, 0.0]],
            },
            # robot 0 senses obstacles 0 (d = 30) and 2 (d = 10), not 1 (d = 40)
            "obstacles": [
                {"position": [30.0, 0.0]},
                {"position": [-40.0, 0.0]},
                {"waypoints": [[0.0, 0.0, 10.0], [1.0, 0.0, 20.0]]},
            ],
            "target": {"position": [0.0, 500.0], "velocity": [0.3, -0.2]},
        }
    )
    world = WorldModel(scenario)
    obs = world.observe()
    assert (obs.tick, obs.t) == (0, 0.0)
    assert obs.sensed.tolist() == [[True, False, True], [False, False, False]]
    ids, p, v = sensed_by(obs, 0)
    assert ids.tolist() == [0, 2]
    assert np.array_equal(p, [[30.0, 0.0], [0.0, 10.0]])
    assert np.array_equal(v, [[0.0, 0.0], [0.0, 10.0]])
    assert sensed_by(obs, 1)[0].tolist() == []
    assert sensed_by(obs, 1)[1].shape == (0, 2)

    # u = (2, 4) on robot 0, m = 2 (a = (1, 2)), dt = 0.5:
    # p = (0, 0) + (0.5, 0) + (0.125, 0.25); v = (1, 0) + (0.5, 1).
    world.advance(np.array([[2.0, 4.0], [0.0, 0.0]]))
    obs = world.observe()
    assert (obs.tick, obs.t) == (1, 0.5)
    assert np.array_equal(obs.p, [[0.625, 0.25], [100.0, 0.0]])
    assert np.array_equal(obs.v, [[1.5, 1.0], [0.0, 0.0]])
    # target (0, 500) + 0.5 (0.3, -0.2); the waypoint obstacle is half way: (0, 15)
    np.testing.assert_allclose(obs.target_p, [0.15, 499.9], rtol=1e-15)
    assert np.array_equal(obs.obstacle_p[2], [0.0, 15.0])
