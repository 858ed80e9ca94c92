"""Eqs. 9-12, 14-17, 20-24 against values worked out by hand (Table I unless a test says).

Table I: k1 = k_ip^1j = 50, k2 = k_ip^2j = 1.2, r_1 = 10, r_0 = 20, k_iv^j = 1, r^beta = 30,
k_ip^o = 100, k_ip^delta = 1, r^tau = 50, k_ip^t = 1.6, k_iv^t = 0.9; k_iv^o = 1 (ours).

Sign convention: a robot at (d, 0) and its neighbour or obstacle at the origin, so n = (1, 0)
and a positive x component of the force is repulsion, a negative one attraction.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.config.scenario import Controller
from swarm.equations.adaptation import balance_gain, interaction_range
from swarm.equations.forces import (
    MIN_DISTANCE,
    neighbour_force,
    obstacle_force,
    target_force,
    target_gain,
)

ZERO = np.zeros(2)


def pair_force(
    d: float,
    r_k: float,
    ctrl: Controller,
    v_i: tuple[float, float] = (0.0, 0.0),
    v_j: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """f_i^j (eq. 14) on robot i at (d, 0) from robot j at the origin, with eqs. 20/21's gains."""
    all_p = np.array([[d, 0.0], [0.0, 0.0]])
    all_v = np.array([v_i, v_j])
    rows = np.array([0])
    r_alpha, k_d = interaction_range(r_k, ctrl), balance_gain(r_k, ctrl)
    return neighbour_force(all_p[rows], all_v[rows], rows, all_p, all_v, r_alpha, k_d, ctrl)[0]


# --- Eqs. 18/21 and 20: the gains -------------------------------------------------------------


# k_d = k2 (r_k - r1) r_k^2 / k1 - k1 / r_k
#   r_k = 10:   0                              - 5     = -5
#   r_k = 12.5: 1.2 * 2.5 * 156.25 / 50 = 9.375 - 4     = 5.375
#   r_k = 16:   1.2 * 6 * 256 / 50 = 36.864     - 3.125 = 33.739
#   r_k = 20:   1.2 * 10 * 400 / 50 = 96        - 2.5   = 93.5
@pytest.mark.parametrize(
    ("r_k", "k_d", "r_alpha"),
    [(10.0, -5.0, 15.0), (12.5, 5.375, 18.75), (16.0, 33.739, 24.0), (20.0, 93.5, 30.0)],
)
def test_formation_branch_gains(ctrl: Controller, r_k: float, k_d: float, r_alpha: float) -> None:
    assert balance_gain(r_k, ctrl) == pytest.approx(k_d, rel=1e-12)
    assert interaction_range(r_k, ctrl) == r_alpha  # eq. 20: 1.5 r_k


# Split branch (r_k < r_1): r^alpha = r_1 = 10 and k_d = -k1 / r1 = -5, whatever r_k is.
@pytest.mark.parametrize("r_k", [9.999, 8.0, 0.0, -3.0])
def test_split_branch_gains(ctrl: Controller, r_k: float) -> None:
    assert balance_gain(r_k, ctrl) == -5.0
    assert interaction_range(r_k, ctrl) == 10.0


# --- Eq. 17: where the neighbour force vanishes, repels and attracts ---------------------------


@pytest.mark.parametrize("r_k", [10.0, 12.5, 16.0, 20.0])
def test_neighbour_force_vanishes_at_desired_distance(ctrl: Controller, r_k: float) -> None:
    # (k1/r_k + k_d) k1/r_k^2 = k2 (r_k - r1) by eq. 18, so eq. 17's bracket is 0 at d = r_k.
    # The two terms are O(100), so rounding leaves at most a few 1e-14.
    np.testing.assert_allclose(pair_force(r_k, r_k, ctrl), ZERO, rtol=0, atol=1e-12)


# scalar(d) = (k1/d + k_d) k1/d^2 - k2 (d - r1)
@pytest.mark.parametrize(
    ("r_k", "d", "scalar"),
    [
        # r_k = 20, k_d = 93.5: d = 10: (5 + 93.5) * 0.5 - 0 = 49.25
        (20.0, 10.0, 49.25),
        # d = 25: (2 + 93.5) * 50/625 - 1.2 * 15 = 7.64 - 18 = -10.36
        (20.0, 25.0, -10.36),
        # d = 30 = r^alpha (still linked, eq. 2 uses <=): (5/3 + 187/2) / 18 - 24 = -2021/108
        (20.0, 30.0, -2021.0 / 108.0),
        # r_k = 12.5, k_d = 43/8: d = 5: (10 + 5.375) * 2 + 6 = 36.75
        (12.5, 5.0, 36.75),
        # d = 15: (10/3 + 43/8) * 2/9 - 6 = 209/108 - 6 = -439/108
        (12.5, 15.0, -439.0 / 108.0),
        # r_k = 16, k_d = 33.739: d = 8: 39.989 * 0.78125 + 2.4 = 33.64140625
        (16.0, 8.0, 33.64140625),
        # d = 20: 36.239 * 0.125 - 12 = -7.470125
        (16.0, 20.0, -7.470125),
        # r_k = 10, k_d = -5: d = 5: (10 - 5) * 2 + 6 = 16
        (10.0, 5.0, 16.0),
        # d = 12: (25/6 - 5) * 50/144 - 2.4 = -125/432 - 12/5
        (10.0, 12.0, -125.0 / 432.0 - 2.4),
    ],
)
def test_neighbour_force_hand_values(ctrl: Controller, r_k: float, d: float, scalar: float) -> None:
    force = pair_force(d, r_k, ctrl)
    assert force[0] == pytest.approx(scalar, rel=1e-12)
    assert force[1] == 0.0


@pytest.mark.parametrize("r_k", [10.0, 12.5, 16.0, 20.0])
def test_neighbour_force_repels_inside_and_attracts_outside(ctrl: Controller, r_k: float) -> None:
    r_alpha = 1.5 * r_k
    for d in np.linspace(0.2 * r_k, 0.99 * r_k, 25):
        assert pair_force(d, r_k, ctrl)[0] > 0.0, d
    for d in np.linspace(1.01 * r_k, r_alpha, 25):
        assert pair_force(d, r_k, ctrl)[0] < 0.0, d


@pytest.mark.parametrize("r_k", [10.0, 12.5, 16.0, 20.0, 8.0])
def test_no_interaction_beyond_interaction_range(ctrl: Controller, r_k: float) -> None:
    # Eq. 2: j is a neighbour only for d <= r^alpha; beyond it nothing acts, damping included.
    r_alpha = interaction_range(r_k, ctrl)
    for d in (r_alpha * (1 + 1e-12), r_alpha + 0.5, 3 * r_alpha):
        assert np.array_equal(pair_force(d, r_k, ctrl, (1.0, -2.0), (-3.0, 0.5)), ZERO)


@pytest.mark.parametrize("r_k", [9.0, 5.0, -3.0])
def test_split_branch_only_repels_and_vanishes_at_r1(ctrl: Controller, r_k: float) -> None:
    # k_d = -5: scalar = (k1/d - k1/r1) k1/d^2 - k2 (d - r1); both terms >= 0 for d <= r1.
    # d = 5: (10 - 5) * 2 + 6 = 16; d = 7: (50/7 - 5) * 50/49 + 3.6 = 750/343 + 3.6.
    assert pair_force(5.0, r_k, ctrl)[0] == pytest.approx(16.0, rel=1e-12)
    assert pair_force(7.0, r_k, ctrl)[0] == pytest.approx(750.0 / 343.0 + 3.6, rel=1e-12)
    # d = r1: 50/10 - 5 = 0 and 10 - 10 = 0, exactly.
    assert np.array_equal(pair_force(10.0, r_k, ctrl), ZERO)
    for d in np.linspace(0.5, 9.99, 40):
        assert pair_force(d, r_k, ctrl)[0] > 0.0, d
    # r^alpha = r1: the link is broken just past r1, so there is no attraction at all.
    assert np.array_equal(pair_force(10.5, r_k, ctrl), ZERO)


def test_neighbour_damping_only_for_linked_pairs() -> None:
    ctrl = Controller(k_iv_j=2.0)
    # d = 15, r_k = 20 (linked): scalar = (10/3 + 187/2) * 2/9 - 6 = 581/27 - 6 = 419/27.
    # Damping -k_iv^j (v_i - v_j) = -2 * ((1, 0) - (0, 2)) = (-2, 4).
    force = pair_force(15.0, 20.0, ctrl, (1.0, 0.0), (0.0, 2.0))
    np.testing.assert_allclose(force, [419.0 / 27.0 - 2.0, 4.0], rtol=1e-12)
    # Same velocities, d = 31 > r^alpha = 30: no link, so no damping either.
    assert np.array_equal(pair_force(31.0, 20.0, ctrl, (1.0, 0.0), (0.0, 2.0)), ZERO)


def test_neighbour_force_sums_over_neighbours_for_any_block_of_rows(ctrl: Controller) -> None:
    # r_k = 20 (r^alpha = 30). Robot 0 at the origin; robot 1 at (10, 0): d = 10, scalar 49.25,
    # n = (-1, 0); robot 2 at (0, 25): d = 25, scalar -10.36, n = (0, -1); robot 3 far away.
    # f_0 = (-49.25, 0) + (0, 10.36). Robot 3 has no neighbour within 30 m: f_3 = 0.
    all_p = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 25.0], [100.0, 100.0]])
    all_v = np.zeros((4, 2))
    r_alpha, k_d = interaction_range(20.0, ctrl), balance_gain(20.0, ctrl)
    rows = np.array([3, 0])
    f = neighbour_force(all_p[rows], all_v[rows], rows, all_p, all_v, r_alpha, k_d, ctrl)
    assert np.array_equal(f[0], ZERO)
    np.testing.assert_allclose(f[1], [-49.25, 10.36], rtol=1e-12)


def _neighbour_sum_pair_by_pair(
    all_p: np.ndarray, all_v: np.ndarray, i: int, r_alpha: float, k_d: float, ctrl: Controller
) -> list[float]:
    """Eq. 14 for robot i as a plain loop over its linked neighbours, in j order from 0.0,
    with eq. 17's arithmetic in the same order on Python floats (IEEE doubles, as numpy's)."""
    k1, k2 = ctrl.k_ip_1j, ctrl.k_ip_2j
    total = [0.0, 0.0]
    for j in range(len(all_p)):
        ox, oy = all_p[i, 0] - all_p[j, 0], all_p[i, 1] - all_p[j, 1]
        distance = math.sqrt(ox * ox + oy * oy)
        if j == i or not distance <= r_alpha:
            continue
        d = max(distance, MIN_DISTANCE)
        a = k1 / d  # the order of operations of swarm/equations/forces.py: the sums match exactly
        scale = ((a + k_d) * a / d - k2 * (d - ctrl.r1_alpha)) / d
        for axis, offset in enumerate((ox, oy)):
            damping = ctrl.k_iv_j * (all_v[i, axis] - all_v[j, axis])
            total[axis] += scale * offset - damping
    return total


def test_neighbour_sum_is_the_linked_pairs_sum_exactly(ctrl: Controller) -> None:
    # Every pair is evaluated and the unlinked ones add 0.0 (swarm/equations/forces.py), so the sum
    # must equal the plain loop over linked neighbours exactly, for all rows at once and for
    # each row alone (as a robot process passes it): random swarms with a robot exactly at
    # r^alpha from another and two robots at one point.
    rng = np.random.default_rng(3)
    r_alpha, k_d = interaction_range(20.0, ctrl), balance_gain(20.0, ctrl)
    for n in (2, 7, 40):
        all_p = rng.uniform(0.0, 80.0, (n, 2)).round()  # whole metres: exact differences
        all_v = rng.normal(0.0, 1.0, (n, 2))
        all_p[1] = all_p[0] + (r_alpha, 0.0)  # exactly at r^alpha: linked (eq. 2 uses <=)
        if n > 2:
            all_p[2] = all_p[0]  # coincident
        rows = np.arange(n)
        block = neighbour_force(all_p, all_v, rows, all_p, all_v, r_alpha, k_d, ctrl)
        for i in range(n):
            expected = _neighbour_sum_pair_by_pair(all_p, all_v, i, r_alpha, k_d, ctrl)
            alone = neighbour_force(
                all_p[i : i + 1], all_v[i : i + 1], slice(i, i + 1), all_p, all_v, r_alpha,
                k_d, ctrl,
            )  # fmt: skip
            assert block[i].tolist() == expected, (n, i)
            assert alone[0].tolist() == expected, (n, i)


def test_neighbour_force_of_a_slice_equals_that_of_its_index_array(ctrl: Controller) -> None:
    # A slice's j != i mask is cached per (start, stop, step, N): a stepped slice must still
    # exclude each of its own robots, not those of the contiguous block.
    rng = np.random.default_rng(5)
    all_p, all_v = rng.uniform(0.0, 30.0, (9, 2)), rng.normal(0.0, 1.0, (9, 2))
    r_alpha, k_d = interaction_range(20.0, ctrl), balance_gain(20.0, ctrl)
    for rows in (slice(1, 8, 3), slice(None), slice(4, 5)):
        index = np.arange(9)[rows]
        by_slice = neighbour_force(all_p[rows], all_v[rows], rows, all_p, all_v, r_alpha, k_d,
                                   ctrl)  # fmt: skip
        by_index = neighbour_force(all_p[index], all_v[index], index, all_p, all_v, r_alpha,
                                   k_d, ctrl)  # fmt: skip
        assert by_slice.tolist() == by_index.tolist(), rows


# --- Eqs. 22-24: the target ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("r_k", "scaled", "literal"),
    [
        # scaled: k_ip^t r_0 / r_k = 32 / r_k; literal: k_ip^t / r_k = 1.6 / r_k
        (20.0, 1.6, 0.08),
        (16.0, 2.0, 0.1),
        (12.5, 2.56, 0.128),
        (10.0, 3.2, 0.16),
        # r_k < r_1: both readings are capped at r_1 = 10
        (8.0, 3.2, 0.16),
        (-5.0, 3.2, 0.16),
    ],
)
def test_target_gain_both_readings(r_k: float, scaled: float, literal: float) -> None:
    assert target_gain(r_k, Controller(target_gain="scaled")) == pytest.approx(scaled, rel=1e-15)
    assert target_gain(r_k, Controller(target_gain="literal")) == pytest.approx(literal, rel=1e-15)


def _target(p: list[list[float]], ctrl: Controller, k_t: float = 1.6, v=None, target_v=(0, 0)):
    p_arr = np.array(p, dtype=float)
    v_arr = np.zeros_like(p_arr) if v is None else np.array(v, dtype=float)
    return target_force(p_arr, v_arr, np.zeros(2), np.array(target_v, dtype=float), k_t, ctrl)


def test_target_attraction_inside_at_and_outside_r_tau(ctrl: Controller) -> None:
    # Target at the origin, k_t = 1.6, r^tau = 50.
    # (3, 4): d = 5 < 50: -(1.6/50) (3, 4) = (-0.096, -0.128).
    # (30, 40): d = 50 = r^tau, second branch: -1.6 (0.6, 0.8) = (-0.96, -1.28).
    # (300, 400): d = 500: the same unit pull (-0.96, -1.28).
    f = _target([[3.0, 4.0], [30.0, 40.0], [300.0, 400.0]], ctrl)
    np.testing.assert_allclose(f, [[-0.096, -0.128], [-0.96, -1.28], [-0.96, -1.28]], rtol=1e-12)


def test_target_attraction_is_continuous_at_r_tau(ctrl: Controller) -> None:
    # Just inside: -(1.6/50) * 49.99 = -1.59968; at and just outside: -1.6.
    eps = 1e-9
    f = _target([[49.99, 0.0], [50.0 - eps, 0.0], [50.0, 0.0], [50.0 + eps, 0.0]], ctrl)
    assert f[0, 0] == pytest.approx(-1.59968, rel=1e-12)
    assert f[2, 0] == -1.6
    assert f[3, 0] == pytest.approx(-1.6, rel=1e-15)
    # Across the boundary the magnitude jumps by at most k_t eps / r^tau.
    assert abs(f[1, 0] - f[2, 0]) <= 1.6 * eps / 50.0 * 1.0001


def test_target_damping(ctrl: Controller) -> None:
    # At the target the attraction is zero; damping -0.9 ((1, 1) - (0.3, -0.2)) = (-0.63, -1.08).
    f = _target([[0.0, 0.0]], ctrl, v=[[1.0, 1.0]], target_v=(0.3, -0.2))
    np.testing.assert_allclose(f[0], [-0.63, -1.08], rtol=1e-12)
    # With the attraction: (3, 4) adds (-0.096, -0.128).
    f = _target([[3.0, 4.0]], ctrl, v=[[1.0, 1.0]], target_v=(0.3, -0.2))
    np.testing.assert_allclose(f[0], [-0.726, -1.208], rtol=1e-12)


# --- Eqs. 9-12: the obstacles ----------------------------------------------------------------


def _obstacles(p, v, obstacle_p, obstacle_v, sensed, ctrl: Controller):
    return obstacle_force(
        np.array(p, dtype=float),
        np.array(v, dtype=float),
        np.array(obstacle_p, dtype=float).reshape(-1, 2),
        np.array(obstacle_v, dtype=float).reshape(-1, 2),
        np.array(sensed, dtype=float).reshape(len(p), -1),
        ctrl,
    )


@pytest.mark.parametrize("where", [(30.0, 0.0), (18.0, 24.0), (0.0, -30.0)])
def test_obstacle_force_is_exactly_zero_at_r_beta(ctrl: Controller, where) -> None:
    # d = 30 = r^beta (18^2 + 24^2 = 900): 1/d - 1/r^beta = 0 and d - r^beta = 0, exactly.
    out = _obstacles([where], [[0.0, 0.0]], [[0.0, 0.0]], [[0.0, 0.0]], [[1]], ctrl)
    assert np.array_equal(out.force, np.zeros((1, 2)))
    assert out.magnitude_sum[0] == 0.0
    assert out.count[0] == 1.0  # sensed (eq. 10 uses <=), it just pushes with zero force


def test_obstacle_force_hand_values_and_eq19_inputs(ctrl: Controller) -> None:
    # Robot at the origin. Obstacle A at (-10, 0): d = 10, n = (1, 0),
    #   |F| = (1/10 - 1/30) * 100/100 + (30 - 10) = 1/15 + 20 = 301/15.
    # Obstacle B at (0, 15): d = 15, n = (0, -1),
    #   |F| = (1/15 - 1/30) * 100/225 + 15 = 2/135 + 15 = 2027/135.
    # Obstacle C at (0, 5) is not sensed (c = 0, eq. 11): it contributes nothing at all.
    out = _obstacles(
        [[0.0, 0.0]],
        [[0.0, 0.0]],
        [[-10.0, 0.0], [0.0, 15.0], [0.0, 5.0]],
        [[0.0, 0.0], [0.0, 0.0], [7.0, -7.0]],
        [[1, 1, 0]],
        ctrl,
    )
    np.testing.assert_allclose(out.force[0], [301.0 / 15.0, -2027.0 / 135.0], rtol=1e-12)
    # sum of magnitudes: 2709/135 + 2027/135 = 4736/135
    assert out.magnitude_sum[0] == pytest.approx(4736.0 / 135.0, rel=1e-12)
    assert out.count[0] == 2.0


def test_obstacle_damping_against_obstacle_velocity() -> None:
    # At d = r^beta the repulsion is 0, so only eq. 9's damping is left:
    # -k_iv^o ((1, 0) - (0.5, 0.5)) = -k_iv^o (0.5, -0.5).
    for k_iv_o, expected in ((1.0, [-0.5, 0.5]), (2.0, [-1.0, 1.0])):
        ctrl = Controller(k_iv_o=k_iv_o)
        out = _obstacles([[30.0, 0.0]], [[1.0, 0.0]], [[0.0, 0.0]], [[0.5, 0.5]], [[1]], ctrl)
        assert np.array_equal(out.force[0], expected)
    # An obstacle moving with the robot is not damped against.
    out = _obstacles([[30.0, 0.0]], [[1.0, 2.0]], [[0.0, 0.0]], [[1.0, 2.0]], [[1]], Controller())
    assert np.array_equal(out.force[0], ZERO)


def test_unsensed_obstacles_contribute_nothing_per_row(ctrl: Controller) -> None:
    # Two robots, one obstacle at (-10, 0): robot 0 (origin) senses it, robot 1 does not
    # (the sensing row is what counts here, eq. 11, not the distance).
    out = _obstacles(
        [[0.0, 0.0], [5.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]], [[-10.0, 0.0]], [[0.0, 0.0]],
        [[1], [0]], ctrl,
    )  # fmt: skip
    np.testing.assert_allclose(out.force[0], [301.0 / 15.0 - 1.0, 0.0], rtol=1e-12)
    assert np.array_equal(out.force[1], ZERO)
    assert out.magnitude_sum[1] == 0.0
    assert list(out.count) == [1.0, 0.0]


def test_no_obstacles_at_all(ctrl: Controller) -> None:
    out = _obstacles([[0.0, 0.0], [1.0, 1.0]], [[1.0, 0.0]] * 2, [], [], [[], []], ctrl)
    assert np.array_equal(out.force, np.zeros((2, 2)))
    assert np.array_equal(out.magnitude_sum, np.zeros(2))
    assert np.array_equal(out.count, np.zeros(2))
