"""Eqs. 19-21 (swarm.equations.adaptation) against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.config.scenario import Controller
from swarm.equations.adaptation import Adaptation, adapt, desired_distance, in_formation


def test_no_obstacle_sensed_gives_exactly_r0(ctrl: Controller) -> None:
    # Sum c_i^o = 0: eq. 19's c_o would divide by zero; the paper says r_k = r_0 then.
    for n in (0, 1, 4, 100):
        assert desired_distance(np.zeros(n), np.zeros(n), ctrl) == 20.0
    assert desired_distance(np.zeros(3), np.zeros(3), Controller(r0_alpha=17.5)) == 17.5


@pytest.mark.parametrize(
    ("sums", "counts", "c", "r_k"),
    [
        # c_o = 1 / (1 + 1) = 1/2; r_k = 20 - (6 + 2) / 2 = 16
        ([6.0, 2.0, 0.0], [1.0, 1.0, 0.0], 1.0, 16.0),
        # c_o = 0.5 / 2 = 1/4; r_k = 20 - 8 / 4 = 18
        ([6.0, 2.0, 0.0], [1.0, 1.0, 0.0], 0.5, 18.0),
        # c_o = 1 / (2 + 1 + 1) = 1/4; r_k = 20 - 12 / 4 = 17: the mean force, not the sum
        ([9.0, 3.0, 0.0], [2.0, 1.0, 1.0], 1.0, 17.0),
        # one robot with one obstacle pushing 30 N: r_k = 20 - 30 = -10 (the split branch)
        ([30.0], [1.0], 1.0, -10.0),
        # c = 0 switches the adaptation off
        ([30.0, 5.0], [1.0, 1.0], 0.0, 20.0),
    ],
)
def test_desired_distance_is_r0_minus_c_times_mean_force(sums, counts, c, r_k) -> None:
    ctrl = Controller(c=c)
    assert desired_distance(np.array(sums), np.array(counts), ctrl) == r_k


def test_in_formation_boundaries_are_inclusive(ctrl: Controller) -> None:
    # Eqs. 20, 21, 24: the first branch is r_1 <= r_k <= r_0.
    assert in_formation(10.0, ctrl) and in_formation(20.0, ctrl) and in_formation(15.0, ctrl)
    assert not in_formation(np.nextafter(10.0, 0.0), ctrl)
    assert not in_formation(np.nextafter(20.0, 30.0), ctrl)


def test_adapt_formation_branch(ctrl: Controller) -> None:
    # r_k = 16 (first row above): r^alpha = 24, k_d = 1.2 * 6 * 256 / 50 - 50/16 = 33.739.
    got = adapt(np.array([6.0, 2.0, 0.0]), np.array([1.0, 1.0, 0.0]), ctrl)
    assert got.r_k == 16.0
    assert got.r_alpha == 24.0
    assert got.k_d == pytest.approx(33.739, rel=1e-12)


def test_adapt_split_branch(ctrl: Controller) -> None:
    # r_k = -10 < r_1: r^alpha = r_1 = 10, k_d = -k1 / r1 = -5.
    assert adapt(np.array([30.0]), np.array([1.0]), ctrl) == Adaptation(-10.0, 10.0, -5.0)


def test_adapt_free_space(ctrl: Controller) -> None:
    # r_k = r_0 = 20: r^alpha = 30, k_d = 1.2 * 10 * 400 / 50 - 50/20 = 93.5.
    got = adapt(np.zeros(4), np.zeros(4), ctrl)
    assert (got.r_k, got.r_alpha) == (20.0, 30.0)
    assert got.k_d == pytest.approx(93.5, rel=1e-12)
