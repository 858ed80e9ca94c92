"""docs/model.md states the default dt is converged; this holds it to the stated tolerance."""

from __future__ import annotations

import numpy as np

from swarm.config.scenario import load_scenario
from swarm.sim.reference import simulate

ROBOT_TOLERANCE_M = 0.5  # docs/model.md: 2.5 % of r_0^alpha
CENTROID_TOLERANCE_M = 0.05
COMPARE_EVERY_S = 0.04


def _positions(dt: float) -> np.ndarray:
    scenario = load_scenario("paper-fig5", [f"sim.dt={dt}"]).scenario
    every = round(COMPARE_EVERY_S / dt)
    return np.array([r.obs.p.copy() for r in simulate(scenario) if r.obs.tick % every == 0])


def test_halving_dt_changes_paper_fig5_by_less_than_the_stated_tolerance() -> None:
    default, halved = _positions(0.01), _positions(0.005)
    n = min(len(default), len(halved))
    assert n >= 600 / COMPARE_EVERY_S  # the whole run was compared, not a prefix
    robot = np.linalg.norm(default[:n] - halved[:n], axis=-1).max()
    centroid = np.linalg.norm(default[:n].mean(axis=1) - halved[:n].mean(axis=1), axis=-1).max()
    assert robot < ROBOT_TOLERANCE_M
    assert centroid < CENTROID_TOLERANCE_M
    # And the comparison is not vacuous: the step does change the trajectory.
    assert robot > 0.0
