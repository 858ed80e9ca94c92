"""swarm/analysis/stability.py: the linearisation against the real forces, and the critical delay
against closed forms and against methods that share none of the frequency sweep's algebra.

Table I: k1 = 50, k2 = 1.2, r1 = 10, r_k = r0 = 20, k_iv^j = 1, k_iv^t = 0.9, k_t = 1.6.
kappa = k1^2/r_k^4 + k2 (3 r_k - 2 r1)/r_k = 2500/160000 + 1.2 * 40/20 = 2.415625.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.analysis.stability import (
    critical_delay,
    hexagon,
    linearise,
    link_stiffness,
    rhombus,
    sampled_spectral_radius,
    undelayed_stable,
)
from swarm.config.scenario import Controller
from swarm.equations.adaptation import balance_gain, interaction_range
from swarm.equations.dynamics import integrate
from swarm.equations.forces import neighbour_force, target_force, target_gain

FORMATIONS = {"rhombus": rhombus(20.0), "hexagon": hexagon(20.0)}
PAIR = np.array([[0.0, 0.0], [20.0, 0.0]])
FORMATION_CENTRE = np.zeros(2)  # both formations are centred near the origin


def forces(p: np.ndarray, v: np.ndarray, r_k: float, ctrl: Controller, zone: str) -> np.ndarray:
    """Eqs. 14/17 plus 22/23 for every robot; the target is far away or inside r^tau."""
    rows = np.arange(p.shape[0])
    r_alpha, k_d = interaction_range(r_k, ctrl), balance_gain(r_k, ctrl)
    offset = np.array([1e7, 0.0]) if zone == "far" else np.array([3.0, 4.0])
    target = FORMATION_CENTRE + offset
    f_j = neighbour_force(p, v, rows, p, v, r_alpha, k_d, ctrl)
    return f_j + target_force(p, v, target, np.zeros(2), target_gain(r_k, ctrl), ctrl)


# --- The linearisation ------------------------------------------------------------------------


def test_link_stiffness_by_hand(ctrl: Controller) -> None:
    assert link_stiffness(20.0, ctrl) == pytest.approx(2.415625, rel=1e-12)
    # r_k = 10: 2500/10000 + 1.2 * 10/10 = 1.45
    assert link_stiffness(10.0, ctrl) == pytest.approx(1.45, rel=1e-12)


@pytest.mark.parametrize("r_k", [10.0, 12.5, 16.0, 20.0])
def test_link_stiffness_is_minus_the_slope_of_the_real_force(ctrl: Controller, r_k: float) -> None:
    """Central difference of swarm.equations.forces.neighbour_force along the link, at d = r_k."""
    r_alpha, k_d = interaction_range(r_k, ctrl), balance_gain(r_k, ctrl)
    zero = np.zeros((2, 2))

    def force_on_0(d: float) -> float:
        p = np.array([[d, 0.0], [0.0, 0.0]])
        return float(
            neighbour_force(p[:1], zero[:1], np.array([0]), p, zero, r_alpha, k_d, ctrl)[0, 0]
        )

    h = 1e-5
    slope = (force_on_0(r_k + h) - force_on_0(r_k - h)) / (2 * h)
    assert force_on_0(r_k) == pytest.approx(0.0, abs=1e-12)  # it is an equilibrium
    assert -slope == pytest.approx(link_stiffness(r_k, ctrl), rel=1e-7)


@pytest.mark.parametrize("name", sorted(FORMATIONS))
@pytest.mark.parametrize("zone", ["far", "near"])
def test_matrices_are_the_jacobians_of_the_real_forces(
    ctrl: Controller, name: str, zone: str
) -> None:
    """-df/dp = K and -df/dv = C, column by column, by central differences of the forces."""
    p0 = FORMATIONS[name]
    v0 = np.zeros_like(p0)
    lin = linearise(ctrl, p0, 20.0, zone)
    n = p0.size
    jac_p, jac_v = np.zeros((n, n)), np.zeros((n, n))
    h = 1e-5
    for col in range(n):
        step = np.zeros(n)
        step[col] = h
        step = step.reshape(p0.shape)
        jac_p[:, col] = (
            forces(p0 + step, v0, 20.0, ctrl, zone) - forces(p0 - step, v0, 20.0, ctrl, zone)
        ).ravel() / (2 * h)
        jac_v[:, col] = (
            forces(p0, v0 + step, 20.0, ctrl, zone) - forces(p0, v0 - step, 20.0, ctrl, zone)
        ).ravel() / (2 * h)
    # The far target (1e7 m) keeps a transverse stiffness k_t/d = 1.6e-7, below the tolerance.
    np.testing.assert_allclose(-jac_p, lin.stiffness, atol=1e-6)
    np.testing.assert_allclose(-jac_v, lin.damping, atol=1e-6)


def test_link_sets(ctrl: Controller) -> None:
    # Rhombus: 4 sides and the short diagonal (the long one, 34.6 m, is beyond r^alpha = 30).
    assert len(linearise(ctrl, rhombus(20.0), 20.0).links) == 5
    # Hexagon: 6 spokes and 6 rim edges; rim chords of 34.6 m are beyond r^alpha.
    assert len(linearise(ctrl, hexagon(20.0), 20.0).links) == 12


# --- Closed forms -----------------------------------------------------------------------------


def scalar_mode_margin(kappa: float, c: float) -> float:
    """s^2 + (c s + kappa) e^{-s tau}: w^4 = kappa^2 + c^2 w^2, tau = atan2(c w, kappa)/w."""
    w = math.sqrt((c * c + math.sqrt(c**4 + 4 * kappa * kappa)) / 2)
    return math.atan2(c * w, kappa) / w


def rekasius_margin(kappa: float, c: float) -> float:
    """The same mode by Rekasius' substitution e^{-s tau} = (1 - T s)/(1 + T s).

    It gives T s^3 + (1 - c T) s^2 + (c - kappa T) s + kappa, which has roots +-j w iff
    a2 a1 = a3 a0, i.e. c kappa T^2 - (2 kappa + c^2) T + c = 0, with w^2 = kappa/(1 - c T);
    then tau = 2 (atan(w T) + m pi)/w.
    """
    a, b, cc = c * kappa, -(2 * kappa + c * c), c
    taus = []
    for sign in (1.0, -1.0):
        t = (-b + sign * math.sqrt(b * b - 4 * a * cc)) / (2 * a)
        if t > 0 and 1 - c * t > 0:
            w = math.sqrt(kappa / (1 - c * t))
            taus.append(2 * math.atan(w * t) / w)
    return min(taus)


def test_two_robots_match_the_closed_form(ctrl: Controller) -> None:
    """One link: the stretching mode has stiffness 2 kappa and damping 2 k_iv^j + k_iv^t.

    Its rotation (no stiffness, damping 2.9) has tau = pi/(2 * 2.9) = 0.542 s and the
    translations (damping 0.9) pi/1.8 = 1.745 s; the stretching mode's 0.337 s is smaller.
    """
    kappa, c = 2 * 2.415625, 2 * 1.0 + 0.9
    result = critical_delay(ctrl, PAIR, 20.0)
    assert result.delay_s == pytest.approx(scalar_mode_margin(kappa, c), rel=1e-9)
    assert result.delay_s == pytest.approx(rekasius_margin(kappa, c), rel=1e-9)
    assert result.delay_s == pytest.approx(0.33710, abs=1e-5)
    assert result.mode_stiffness == pytest.approx(kappa, rel=1e-9)
    assert result.mode_damping == pytest.approx(c, rel=1e-9)
    assert result.omega**2 == pytest.approx(abs(complex(kappa, c * result.omega)), rel=1e-9)


def test_a_zero_stiffness_mode_has_tau_pi_over_2c() -> None:
    """Without link stiffness terms that matter (k2 tiny, k1 tiny) and no relative damping,
    every mode is s + k_iv^t e^{-s tau} = 0: tau = pi / (2 k_iv^t)."""
    ctrl = Controller(k_ip_1j=1e-9, k_ip_2j=1e-12, k_iv_j=0.0, k_iv_t=0.9)
    result = critical_delay(ctrl, PAIR, 20.0)
    assert result.delay_s == pytest.approx(math.pi / 1.8, rel=1e-6)


# --- Against methods that do not use the frequency sweep -------------------------------------


@pytest.mark.parametrize("name", sorted(FORMATIONS))
def test_companion_matrix_brackets_the_first_unstable_tick(ctrl: Controller, name: str) -> None:
    lin = linearise(ctrl, FORMATIONS[name], 20.0)
    result = critical_delay(ctrl, FORMATIONS[name], 20.0)
    n = result.first_unstable_tick
    assert n is not None
    assert sampled_spectral_radius(lin.stiffness, lin.damping, 0.01, n - 1) < 1.0
    assert sampled_spectral_radius(lin.stiffness, lin.damping, 0.01, n) > 1.0


@pytest.mark.parametrize("name", sorted(FORMATIONS))
def test_sampling_costs_half_a_tick(ctrl: Controller, name: str) -> None:
    """The zero-order hold acts as an extra dt/2 of delay: sampled -> continuous as dt -> 0."""
    tau = critical_delay(ctrl, FORMATIONS[name], 20.0).delay_s
    for dt in (0.01, 0.005, 0.0025):
        sampled = critical_delay(ctrl, FORMATIONS[name], 20.0, dt=dt).sampled_ticks * dt
        assert tau - sampled == pytest.approx(dt / 2, rel=0.02)


def linear_response(
    k: np.ndarray, c: np.ndarray, tau: float, dt: float, t_end: float
) -> np.ndarray:
    """|x'(t)| of x'' = -K x(t - tau) - C x'(t - tau), stepped with a fine ZOH of dt."""
    n = round(tau / dt)
    rng = np.random.default_rng(3)
    x, v = rng.standard_normal(k.shape[0]), np.zeros(k.shape[0])
    history = [(x, v)] * n  # after the append, pop(0) is n ticks old
    speed = []
    for _ in range(round(t_end / dt)):
        history.append((x, v))
        old_x, old_v = history.pop(0)
        u = -k @ old_x - c @ old_v
        x, v = x + dt * v + 0.5 * dt * dt * u, v + dt * u
        speed.append(float(np.linalg.norm(v)))
    return np.array(speed)


def test_time_domain_linear_delay_system_changes_stability_at_tau(ctrl: Controller) -> None:
    """Rhombus: 10 % below the predicted delay the motion dies out, 10 % above it grows."""
    lin = linearise(ctrl, rhombus(20.0), 20.0)
    tau = critical_delay(ctrl, rhombus(20.0), 20.0).delay_s
    below = linear_response(lin.stiffness, lin.damping, 0.9 * tau, 1e-3, 40.0)
    above = linear_response(lin.stiffness, lin.damping, 1.1 * tau, 1e-3, 40.0)
    window = len(below) // 8
    assert below[-window:].max() < 1e-2 * below[window : 2 * window].max()
    assert above[-window:].max() > 1e2 * above[window : 2 * window].max()


def nonlinear_lockstep_error(ctrl: Controller, p0: np.ndarray, n: int) -> np.ndarray:
    """Max link-length error per tick of the real forces with an n-tick state delay.

    Each tick the command is computed from the state n ticks old (own state included, as a
    robot process gets it from the world) and held over the tick (zoh), as in lockstep.
    """
    rng = np.random.default_rng(1)
    p, v = p0 + 0.2 * rng.standard_normal(p0.shape), np.zeros_like(p0)
    links = linearise(ctrl, p0, 20.0).links
    history = [(p, v)] * n  # after the append, pop(0) is n ticks old
    errors = []
    for _ in range(6000):
        history.append((p, v))
        old_p, old_v = history.pop(0)
        p, v = integrate(p, v, forces(old_p, old_v, 20.0, ctrl, "far"), 1.0, 0.01, "zoh")
        errors.append(max(abs(math.dist(p[i], p[j]) - 20.0) for i, j in links))
    return np.array(errors)


@pytest.mark.parametrize("name", sorted(FORMATIONS))
def test_real_controller_in_lockstep_fails_at_the_predicted_tick(
    ctrl: Controller, name: str
) -> None:
    """The nonlinear forces, perturbed 0.2 m, settle one tick below the prediction and
    oscillate with growing amplitude at it (60 s of sim time)."""
    p0 = FORMATIONS[name]
    n = critical_delay(ctrl, p0, 20.0).first_unstable_tick
    assert n is not None
    stable, unstable = (
        nonlinear_lockstep_error(ctrl, p0, n - 1),
        nonlinear_lockstep_error(ctrl, p0, n),
    )
    window = len(stable) // 6
    assert stable[-window:].max() < 0.1 * stable[window : 2 * window].max()
    assert unstable[-window:].max() > 2.0 * unstable[window : 2 * window].max()


# --- Zero delay, channels, the numbers docs/latency.md quotes --------------------------------


@pytest.mark.parametrize("name", sorted(FORMATIONS))
@pytest.mark.parametrize("zone", ["far", "near"])
def test_table_one_is_stable_without_delay(ctrl: Controller, name: str, zone: str) -> None:
    lin = linearise(ctrl, FORMATIONS[name], 20.0, zone)
    assert undelayed_stable(lin.stiffness, lin.damping)
    assert sampled_spectral_radius(lin.stiffness, lin.damping, 0.01, 0) < 1.0
    assert critical_delay(ctrl, FORMATIONS[name], 20.0, target_zone=zone).delay_s > 0.0


def test_unstable_gains_give_zero() -> None:
    """Negative damping on the target term makes the undelayed loop unstable."""
    ctrl = Controller.model_construct(**{**Controller().model_dump(), "k_iv_t": -0.5})
    result = critical_delay(ctrl, PAIR, 20.0)
    assert result.delay_s == 0.0
    assert result.first_unstable_tick == 0


def test_channels(ctrl: Controller) -> None:
    state = critical_delay(ctrl, rhombus(20.0), 20.0, channel="state")
    command = critical_delay(ctrl, rhombus(20.0), 20.0, channel="command")
    assert (state.delay_s, state.sampled_ticks) == (command.delay_s, command.sampled_ticks)
    rk = critical_delay(ctrl, rhombus(20.0), 20.0, channel="rk")
    assert math.isinf(rk.delay_s)
    assert rk.first_unstable_tick is None


@pytest.mark.parametrize(
    ("name", "delay_s", "sampled_ticks", "first_unstable"),
    [("rhombus", 0.25259, 24.758, 25), ("hexagon", 0.18113, 17.610, 18)],
)
def test_documented_numbers(
    ctrl: Controller, name: str, delay_s: float, sampled_ticks: float, first_unstable: int
) -> None:
    result = critical_delay(ctrl, FORMATIONS[name], 20.0)
    assert result.delay_s == pytest.approx(delay_s, abs=1e-5)
    assert result.ticks == pytest.approx(delay_s / 0.01, abs=1e-3)
    assert result.sampled_ticks == pytest.approx(sampled_ticks, abs=1e-3)
    assert result.first_unstable_tick == first_unstable
    # The near-target branch (k_t/r^tau = 0.032 on every robot) moves it by < 0.2 %.
    near = critical_delay(ctrl, FORMATIONS[name], 20.0, target_zone="near")
    assert near.delay_s == pytest.approx(result.delay_s, rel=2e-3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"r_k": 9.0}, "outside"),
        ({"positions": np.array([[0.0, 0.0], [40.0, 0.0]])}, "no two robots"),
        ({"positions": np.zeros((1, 2))}, "positions"),
        ({"channel": "sensing"}, "channel"),
        ({"target_zone": "middle"}, "target_zone"),
        ({"dt": 0.0}, "dt"),
    ],
)
def test_bad_inputs(ctrl: Controller, kwargs: dict, message: str) -> None:
    args = {"positions": PAIR, "r_k": 20.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        critical_delay(ctrl, **args)


@pytest.mark.parametrize(
    ("r_k", "rhombus_s", "rhombus_tick", "hexagon_s", "hexagon_tick"),
    [
        (20.0, 0.2526, 25, 0.1811, 18),
        (16.0, 0.2604, 26, 0.1832, 18),
        (12.5, 0.2705, 27, 0.1859, 19),
        (10.0, 0.2801, 28, 0.1884, 19),
    ],
)
def test_documented_r_k_table(
    ctrl: Controller,
    r_k: float,
    rhombus_s: float,
    rhombus_tick: int,
    hexagon_s: float,
    hexagon_tick: int,
) -> None:
    for positions, delay_s, tick in (
        (rhombus(r_k), rhombus_s, rhombus_tick),
        (hexagon(r_k), hexagon_s, hexagon_tick),
    ):
        result = critical_delay(ctrl, positions, r_k)
        assert result.delay_s == pytest.approx(delay_s, abs=5e-5)
        assert result.first_unstable_tick == tick


@pytest.mark.parametrize(
    ("k_iv_j", "rhombus_s", "hexagon_s"), [(0.5, 0.270, 0.242), (2.0, 0.166, 0.103)]
)
def test_documented_damping_past_the_optimum(
    k_iv_j: float, rhombus_s: float, hexagon_s: float
) -> None:
    ctrl = Controller(k_iv_j=k_iv_j)
    assert critical_delay(ctrl, rhombus(20.0), 20.0).delay_s == pytest.approx(rhombus_s, abs=5e-4)
    assert critical_delay(ctrl, hexagon(20.0), 20.0).delay_s == pytest.approx(hexagon_s, abs=5e-4)
