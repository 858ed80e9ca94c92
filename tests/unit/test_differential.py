"""Lockstep = reference, over many random cases: the real node logic composed in one process
(swarm/sim/composition.py: world, coordinator and agents, messages through the wire codec,
routed by each node's wiring) against the single-process reference, bit for bit, at every tick.

Hypothesis draws the scenarios (2-12 robots, 0-8 obstacles stationary, moving and on
waypoints, starts that do and do not sense, targets near and far) and the channel models
(delay 0-30 ticks or ms on each channel, jitter of each distribution, Bernoulli and
Gilbert-Elliott loss, blackouts, per-robot links, compensation on and off, seeds; in half the
cases the neighbour channel: per-link and per-pair specs, comm_range, range loss, max_age).
The profile sets how many (tests/conftest.py: ``SWARM_HYPOTHESIS_PROFILE=ci|thorough``). A
failing case shrinks to a minimal one; keep it below as an ``@example``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import event, given

from swarm.channel.model import network_model
from swarm.config.scenario import LoadedScenario, validate_scenario
from swarm.equations.adaptation import unsensed
from swarm.sim.composition import Composition
from swarm.sim.reference import simulate
from tests.strategies import Case, cases


def assert_composition_equals_reference(case: Case) -> bool:
    """Every tick bit for bit; returns whether some robot sensed an obstacle."""
    scenario = case.loaded.scenario
    without_rk = unsensed(scenario.controller).r_k  # r_k of a tick nobody senses in
    reference = simulate(scenario)
    composed = Composition(case.loaded).ticks()
    count, sensed = 0, False
    for record, tick in zip(reference, composed, strict=True):
        sensed = sensed or bool(record.obs.sensed.any())
        where = f"tick {record.obs.tick} of {scenario.n_ticks}"
        assert tick.tick == record.obs.tick, where
        assert np.array_equal(tick.p, record.obs.p), f"positions differ at {where}"
        assert np.array_equal(tick.v, record.obs.v), f"velocities differ at {where}"
        assert np.array_equal(tick.u, record.u), f"commands differ at {where}"
        r_k = without_rk if tick.r_k is None else tick.r_k
        assert r_k == record.adaptation.r_k, f"r_k differs at {where}: {r_k} vs reference"
        count += 1
    assert count == scenario.n_ticks
    return sensed


def _record_coverage(case: Case, sensed: bool) -> None:
    """What the drawn cases covered, for --hypothesis-show-statistics."""
    scenario = case.loaded.scenario
    event("some robot senses an obstacle" if sensed else "nothing sensed")
    event(f"{scenario.n_robots} robots")
    model = network_model(scenario)
    event("channel model active" if model.active else "perfect channels")
    event("neighbour channel" if model.neighbours_modelled else "no neighbour channel")


# CI's profile draws 200 cases per test (a minute or two on a quiet machine): the limit leaves
# room for a machine loaded several times over, and still ends a hang.
DRAWN_CASES_TIMEOUT_S = 1800


@pytest.mark.timeout(DRAWN_CASES_TIMEOUT_S)
@given(cases(network=True))
def test_composed_nodes_equal_the_reference_under_a_channel_model(case: Case) -> None:
    _record_coverage(case, assert_composition_equals_reference(case))


@pytest.mark.timeout(DRAWN_CASES_TIMEOUT_S)
@given(cases(network=True, neighbour="always"))
def test_composed_nodes_equal_the_reference_under_the_neighbour_channel(case: Case) -> None:
    """Every agent's N - 1 neighbour links (specs per link, per receiver and per pair,
    comm_range, range loss, max_age, blackouts) against the reference's N(N - 1)."""
    _record_coverage(case, assert_composition_equals_reference(case))


@given(cases(network=False))
def test_composed_nodes_equal_the_reference_without_a_channel_model(case: Case) -> None:
    _record_coverage(case, assert_composition_equals_reference(case))


# Cases the property test found, kept as they were drawn (the shrinker ran out of time).
# 12 robots under an 11-tick, 55 %-lossy state delay with compensation: the delayed loop is
# unstable, |u| passed 1e6 N within 1.3 s, and the wire's sanity bound of that size rejected
# commands the reference integrated (the bounds are now 1e150, swarm/wire/messages.py).
UNSTABLE_DELAYED_LOOP = {
    "meta": {"name": "random"},
    "sim": {"dt": 0.01, "duration": 1.27},
    "controller": {"r_beta": 10.0},
    "robots": {
        "positions": [
            [0.0, 0.0], [12.0, 3.84], [24.0, -3.99], [36.0, 0.2], [0.2, 8.0], [12.0, 10.63],
            [22.55, 14.0], [36.7, 10.36], [-1.99, 26.3], [14.3, 24.0], [24.0, 27.71],
            [39.84, 20.13],
        ]
    },
    "obstacles": [],
    "target": {"position": [0.0, 0.0], "velocity": [0.0, 0.0]},
    "network": {
        "command": "8ticks",
        "repulsion": "none",
        "state": "11ticks,loss=55%",
        "seed": 124,
        "compensate": True,
    },
}  # fmt: skip


def test_found_case_an_unstable_delayed_loop_stays_equal_to_the_reference() -> None:
    scenario = validate_scenario(UNSTABLE_DELAYED_LOOP, "regression")
    case = Case(LoadedScenario(scenario, "regression", ""), UNSTABLE_DELAYED_LOOP)
    assert_composition_equals_reference(case)
