"""The theory beyond the state channel: the neighbour channel's split loop, the age of
information under jitter and loss, the equilibrium polish, and the baseline of a scenario.

Each number is checked against a method that shares none of the frequency sweep's algebra:
a closed form, the companion matrix of the sampled loop, or the real channel model's
DelayLine run tick by tick.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from swarm.analysis.age import age_distribution, excess_age, mean_age, survival
from swarm.analysis.stability import (
    _continuous_margin,
    _sampled_margin,
    critical_delay,
    hexagon,
    linearise,
    neighbour_split,
    rhombus,
    split_continuous_margin,
    split_sampled_margin,
    split_spectral_radius,
)
from swarm.analysis.theory import equilibrium
from swarm.channel.model import NetworkModel
from swarm.config.channel import parse_spec
from swarm.config.scenario import Controller, load_scenario

PAIR = np.array([[0.0, 0.0], [20.0, 0.0]])
FORMATIONS = {"pair": PAIR, "rhombus": rhombus(20.0), "hexagon": hexagon(20.0)}


def test_the_split_is_the_self_and_the_neighbour_halves(ctrl: Controller) -> None:
    lin = linearise(ctrl, rhombus(20.0), 20.0)
    a, b, c, d = neighbour_split(lin.stiffness, lin.damping)
    assert np.array_equal(a + c, lin.stiffness) and np.array_equal(b + d, lin.damping)
    # robot 0's own block: its links' stiffness and its damping (3 links: 3 k_iv^j + k_iv^t)
    assert b[0, 0] == pytest.approx(3 * ctrl.k_iv_j + ctrl.k_iv_t)
    assert not c[:2, :2].any() and not d[:2, :2].any()


@pytest.mark.parametrize("name", sorted(FORMATIONS))
def test_the_split_sweep_with_nothing_undelayed_is_the_state_sweep(
    ctrl: Controller, name: str
) -> None:
    lin = linearise(ctrl, FORMATIONS[name], 20.0)
    k, c = lin.stiffness, lin.damping
    zero = np.zeros_like(k)
    assert split_continuous_margin(zero, zero, k, c)[0] == pytest.approx(
        _continuous_margin(k, c)[0], rel=1e-9
    )
    assert split_sampled_margin(zero, zero, k, c, 0.01) == pytest.approx(
        _sampled_margin(k, c, 0.01), rel=1e-9
    )


def test_the_pair_under_a_neighbour_delay_matches_its_closed_form(ctrl: Controller) -> None:
    """Along the link, x1 = +-x2 decouple: s^2 + kappa + s (c_j + c_t) = -+e^{-s tau} (kappa
    + s c_j). Both give omega^2 = 2 kappa - 2 c_j c_t - c_t^2; the anti-phase one the smaller
    tau = (pi - arg(kappa - w^2 + j w (c_j + c_t)) + arg(kappa + j w c_j)) / w."""
    kappa, cj, ct = linearise(ctrl, PAIR, 20.0).link_stiffness, ctrl.k_iv_j, ctrl.k_iv_t
    w = math.sqrt(2 * kappa - 2 * cj * ct - ct * ct)
    lhs, rhs = complex(kappa - w * w, w * (cj + ct)), complex(kappa, w * cj)
    tau = (math.pi - cmath.phase(lhs) + cmath.phase(rhs)) / w
    result = critical_delay(ctrl, PAIR, 20.0, channel="neighbour")
    assert result.omega == pytest.approx(w, rel=1e-9)
    assert result.delay_s == pytest.approx(tau, rel=1e-9)
    assert tau == pytest.approx(1.47085, abs=1e-5)


@pytest.mark.parametrize(("name", "dt"), [("pair", 0.02), ("rhombus", 0.1)])
def test_the_companion_matrix_brackets_the_neighbour_tick(
    ctrl: Controller, name: str, dt: float
) -> None:
    result = critical_delay(ctrl, FORMATIONS[name], 20.0, channel="neighbour", dt=dt)
    lin = linearise(ctrl, FORMATIONS[name], 20.0)
    parts = neighbour_split(lin.stiffness, lin.damping)
    n = result.first_unstable_tick
    assert n is not None
    assert split_spectral_radius(*parts, dt, n - 1) < 1.0 < split_spectral_radius(*parts, dt, n)


def test_sampling_converges_to_the_continuous_neighbour_margin(ctrl: Controller) -> None:
    """The hold delays the self terms too, so the lockstep margin is a few ticks short of the
    continuous one, and the gap shrinks with dt (linearly)."""
    tau = critical_delay(ctrl, PAIR, 20.0, channel="neighbour").delay_s
    gaps = [
        tau - critical_delay(ctrl, PAIR, 20.0, "neighbour", dt=dt).sampled_ticks * dt
        for dt in (0.02, 0.01, 0.005)
    ]
    assert gaps[0] > gaps[1] > gaps[2] > 0.0
    assert gaps[0] / gaps[1] == pytest.approx(2.0, rel=0.05)


def test_the_neighbour_channel_tolerates_far_more_than_the_state_channel(
    ctrl: Controller,
) -> None:
    for positions in FORMATIONS.values():
        state = critical_delay(ctrl, positions, 20.0).delay_s
        assert critical_delay(ctrl, positions, 20.0, channel="neighbour").delay_s > 4 * state


# --- the age of information ---------------------------------------------------------------------


def test_the_age_by_hand() -> None:
    """1 tick +- 1 tick uniform: D = 0, 1, 2 with 1/4, 1/2, 1/4, so P(A > 0) = 3/4,
    P(A > 1) = 3/4 * 1/4, P(A > 2) = 0; Bernoulli loss p alone: mean age p / (1 - p)."""
    assert survival(parse_spec("1ticks+-1ticks"), 0.01)[:3] == pytest.approx([0.75, 0.1875, 0])
    assert mean_age(parse_spec("loss=80%"), 0.01) == pytest.approx(4.0, rel=1e-9)
    assert mean_age(parse_spec("7ticks,loss=50%"), 0.01) == pytest.approx(8.0, rel=1e-9)
    assert age_distribution(parse_spec("5ticks"), 0.01).tolist() == [0, 0, 0, 0, 0, 1]
    kernel = excess_age(parse_spec("3ticks,loss=50%"), 0.01)
    assert kernel.mean == pytest.approx(1.0) and kernel.offsets[0] == 0
    assert excess_age(parse_spec("20ms"), 0.01).trivial


@pytest.mark.parametrize(
    "spec",
    [
        "6ticks+-4ticks,loss=20%",
        "50ms+-30ms:normal",
        "3ticks+-2ticks:exp,loss=10%",
        "2ticks,loss=ge:0.05/0.3",
        "loss=ge:0.1/0.4/5%/80%",
    ],
)
def test_the_age_distribution_is_what_the_channel_model_delivers(spec: str) -> None:
    """The real DelayLine, 400 links over 1,500 ticks (after 500 to forget the start): the
    held age's histogram within 4.5 sigma."""
    links, ticks = 400, 2000
    line = NetworkModel.build({"state": spec}, links, 0.01, seed=11).delay_line(
        "state", np.arange(links)
    )
    ages = np.concatenate([k - line.step(k) for k in range(ticks)][500:])
    probs = age_distribution(parse_spec(spec), 0.01)
    counts = np.bincount(ages, minlength=probs.size)[: probs.size] / ages.size
    # the chain correlates neighbouring ticks: a generous sigma for Gilbert-Elliott
    inflate = 6.0 if "ge:" in spec else 1.5
    sigma = inflate * np.sqrt(probs * (1 - probs) / ages.size) + 1e-4
    assert np.all(np.abs(counts - probs) <= 4.5 * sigma)
    assert ages.mean() == pytest.approx(mean_age(parse_spec(spec), 0.01), rel=0.03)


def _kernel_radius(k: np.ndarray, c: np.ndarray, dt: float, weights: np.ndarray) -> float:
    """The companion matrix of u_k = -sum_a w_a (K x_{k-a} + C v_{k-a}): the mean dynamics
    under a random age, built from the weights alone (no frequency sweep, no W(z))."""
    d, n = k.shape[0], weights.size - 1
    size = 2 * d * (n + 1)
    a = np.zeros((size, size))
    a[:d, :d] = a[d : 2 * d, d : 2 * d] = np.eye(d)
    a[:d, d : 2 * d] = dt * np.eye(d)
    for age, w in enumerate(weights.tolist()):
        col = 2 * d * age
        for row, scale in ((0, dt * dt / 2), (d, dt)):
            a[row : row + d, col : col + d] -= scale * w * k
            a[row : row + d, col + d : col + 2 * d] -= scale * w * c
    a[2 * d :, : 2 * d * n] = np.eye(2 * d * n)
    z = np.linalg.eigvals(a)
    return float(np.max(np.abs(z[np.abs(z - 1.0) > 1e-7])))


@pytest.mark.parametrize("spec", ["loss=50%", "4ticks+-4ticks", "2ticks+-2ticks:exp,loss=30%"])
def test_the_mean_dynamics_margin_is_the_companion_matrix_of_the_age_kernel(
    ctrl: Controller, spec: str
) -> None:
    lin = linearise(ctrl, PAIR, 20.0)
    kernel = excess_age(parse_spec(spec), 0.01)
    result = critical_delay(ctrl, PAIR, 20.0, kernel=(kernel.continuous(0.01), kernel.sampled))
    base = result.first_unstable_tick
    assert base is not None and base > -kernel.offsets.min()

    def radius(d: int) -> float:
        weights = np.zeros(d + int(kernel.offsets.max()) + 1)
        weights[kernel.offsets + d] = kernel.weights
        return _kernel_radius(lin.stiffness, lin.damping, 0.01, weights)

    assert radius(base - 1) < 1.0 < radius(base)


# --- the formation ------------------------------------------------------------------------------


def test_the_polish_finds_the_rhombus_from_a_perturbed_one() -> None:
    scenario = load_scenario("paper-fig5").scenario
    rng = np.random.default_rng(4)
    start = rhombus(20.0) + rng.normal(0.0, 0.3, (4, 2))
    q, residual = equilibrium(scenario, start, np.zeros(4, dtype=bool), np.zeros(2))
    assert residual < 1e-9
    d = np.hypot(*(q[:, None] - q[None]).transpose(2, 0, 1))
    sides = sorted(d[np.triu_indices(4, 1)])[:5]
    assert sides == pytest.approx([20.0] * 5, abs=1e-9)
