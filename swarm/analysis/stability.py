"""The critical communication delay of a formation, from the linearised controller.

Linearising eqs. 14, 17 (with k_d of eqs. 18/21) and 22/23 about a formation at rest at
d = r_k^alpha gives m x'' = -K x - C x' for the 2N deviations x. Every robot learns every
position and velocity, its own included, from the world's state message, so a delay tau on
that channel delays the whole right-hand side:

    x''(t) = -K x(t - tau) - C x'(t - tau)

and a delay on the command channel (an input delay) gives the same loop, so the same
equation. The characteristic equation is det(s^2 I + e^{-s tau} (K + s C)) = 0. On the
imaginary axis s = j omega it holds iff omega^2 e^{j omega tau} is an eigenvalue of
M(omega) = K + j omega C: the magnitude condition |lambda(omega)| = omega^2 fixes omega,
the phase condition fixes tau = arg(lambda) / omega. K and C need not commute (K weights
links along their directions, C does not), so the modes are the eigen-branches of M(omega);
when they do commute the branches are the scalar modes kappa_k + j omega c_k.

The lockstep runs delay by whole ticks under a zero-order hold, so the sampled loop is
analysed the same way on the unit circle (``_sampled_margin``). The derivation, the
assumptions and the numbers are in docs/latency.md.

This module linearises swarm/equations/forces.py; like swarm/equations/controller.py it takes
k_d and r^alpha from swarm/equations/adaptation.py.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from swarm.config.scenario import Controller
from swarm.equations.adaptation import balance_gain, in_formation, interaction_range
from swarm.equations.forces import target_gain

Channel = Literal["state", "command", "rk", "neighbour"]
CHANNELS: tuple[Channel, ...] = ("state", "neighbour", "command", "rk")
TargetZone = Literal["far", "near"]
# A scalar kernel of the loop, evaluated at a frequency (rad/s, continuous) or an angle
# (rad/tick, sampled): the mean dynamics of a random age of information (swarm/analysis/age.py).
Kernel = Callable[[np.ndarray], np.ndarray]

# Frequency-sweep resolution: points on the log grid between the bounds where a crossing
# can lie, and the bisection steps that refine each bracket to double precision.
_GRID = 4000
_BISECTIONS = 60
# Eigenvalues of the undelayed loop closer than this to 0 (continuous) or 1 (sampled) are
# the neutral translation and rotation modes (no stiffness resists them), not instabilities.
_NEUTRAL = 1e-7
# Eigenvalues this close to the unit circle at a refined crossing cross there together.
_SAME_CROSSING = 1e-7


@dataclass(frozen=True)
class Linearisation:
    """m x'' = -K x - C x' about ``positions``; x stacks (x_0, y_0, x_1, y_1, ...)."""

    stiffness: np.ndarray  # K, (2N, 2N), symmetric positive semi-definite at an equilibrium
    damping: np.ndarray  # C, (2N, 2N), symmetric positive definite when k_iv^t > 0
    links: tuple[tuple[int, int], ...]  # the alpha-neighbour pairs i < j (eq. 2 with eq. 20)
    link_stiffness: float  # kappa = -dF/dd at d = r_k^alpha


@dataclass(frozen=True)
class CriticalDelay:
    """The smallest delay at which the linearised formation loses stability.

    ``delay_s`` is the continuous-time answer; ``ticks`` is the same in ticks of ``dt``.
    ``sampled_ticks`` is the answer for the lockstep loop (delay in whole ticks, zero-order
    hold), as a real number: every integer delay below it is stable and
    ``first_unstable_tick`` = floor(sampled_ticks) + 1 is the first integer that is not.
    ``inf`` means no delay destabilises the linear loop (the r_k channel in free space);
    0 means the loop is unstable already without delay.
    """

    delay_s: float
    ticks: float
    omega: float  # rad/s, the frequency of the root that crosses the imaginary axis
    sampled_ticks: float
    first_unstable_tick: int | None  # None when sampled_ticks is inf
    mode_stiffness: float  # v^H K v / m of the crossing eigen-branch (unit v), 1/s^2
    mode_damping: float  # v^H C v / m of the crossing eigen-branch, 1/s
    mode_stiffness_index: int  # the eigenvalue of K (ascending) whose eigenvector v overlaps most
    channel: Channel
    r_k: float
    dt: float
    target_zone: TargetZone
    mass: float
    n_robots: int
    n_links: int
    link_stiffness: float
    # The crossing eigen-branch's unit vector over (x_0, y_0, x_1, ...): how each robot moves
    # in the mode that goes unstable (None when no mode crosses).
    mode: np.ndarray | None = None


def link_stiffness(r_k: float, ctrl: Controller) -> float:
    """kappa = -dF/dd of eq. 17 at d = r_k^alpha with k_d of eq. 18.

    F(d) = k1^2/d^3 + k_d k1/d^2 - k2 (d - r1), so -F'(d) = 3 k1^2/d^4 + 2 k_d k1/d^3 + k2;
    with k_d = k2 (r_k - r1) r_k^2/k1 - k1/r_k this is k1^2/r_k^4 + k2 (3 r_k - 2 r1)/r_k.
    """
    if not in_formation(r_k, ctrl):
        raise ValueError(f"r_k {r_k} is outside [r1_alpha, r0_alpha]: no formation to linearise")
    k1, k2, r1 = ctrl.k_ip_1j, ctrl.k_ip_2j, ctrl.r1_alpha
    return k1 * k1 / r_k**4 + k2 * (3.0 * r_k - 2.0 * r1) / r_k


def rhombus(r: float) -> np.ndarray:
    """Four robots, two equilateral triangles of side r sharing an edge (paper-fig5's end)."""
    h = r * math.sqrt(3.0) / 2.0
    return np.array([[0.0, 0.0], [r, 0.0], [r / 2.0, h], [r / 2.0, -h]])


def hexagon(r: float) -> np.ndarray:
    """Seven robots: a centre and a regular hexagon of radius r around it (paper Fig. 1)."""
    angles = np.arange(6) * (math.pi / 3.0)
    rim = r * np.column_stack([np.cos(angles), np.sin(angles)])
    return np.vstack([np.zeros((1, 2)), rim])


def linearise(
    ctrl: Controller,
    positions: np.ndarray,
    r_k: float,
    target_zone: TargetZone | np.ndarray = "far",
) -> Linearisation:
    """K and C of the formation at rest at ``positions`` (an equilibrium: links of r_k).

    Per link (i, j) of length d and direction e, eq. 17's force on i is F(d) e, whose
    Jacobian in p_i - p_j is F'(d) e e^T + (F(d)/d)(I - e e^T). At d = r_k the second term
    vanishes; it is kept so that positions a little off the equilibrium are linearised
    exactly. Eq. 14's damping is k_iv^j times the graph Laplacian, isotropic; eq. 22's is
    k_iv^t on every robot. Eq. 23 far from the target (``far``, d >= r^tau) has constant
    magnitude: no stiffness along the formation (its transverse k_t/d -> 0 as d grows is
    dropped); inside r^tau (``near``) it adds k_t/r^tau on every robot. ``target_zone`` may
    also be an (N,) bool array: True for the robots inside r^tau (a formation astride it).
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
        raise ValueError(f"positions must be (N, 2) with N >= 2, got shape {p.shape}")
    kappa = link_stiffness(r_k, ctrl)
    r_alpha, k_d = interaction_range(r_k, ctrl), balance_gain(r_k, ctrl)
    k1, k2, r1 = ctrl.k_ip_1j, ctrl.k_ip_2j, ctrl.r1_alpha
    n = p.shape[0]
    stiffness = np.zeros((2 * n, 2 * n))
    laplacian = np.zeros((n, n))
    links = []
    for i in range(n):
        for j in range(i + 1, n):
            diff = p[i] - p[j]
            d = float(np.hypot(diff[0], diff[1]))
            if d > r_alpha:
                continue
            links.append((i, j))
            e = diff / d
            force = k1 * k1 / d**3 + k_d * k1 / d**2 - k2 * (d - r1)
            slope = -3.0 * k1 * k1 / d**4 - 2.0 * k_d * k1 / d**3 - k2
            block = -(slope * np.outer(e, e) + (force / d) * (np.eye(2) - np.outer(e, e)))
            for a, b, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
                stiffness[2 * a : 2 * a + 2, 2 * b : 2 * b + 2] += sign * block
            laplacian[i, i] += 1.0
            laplacian[j, j] += 1.0
            laplacian[i, j] -= 1.0
            laplacian[j, i] -= 1.0
    if not links:
        raise ValueError(f"no two robots are within r_alpha = {r_alpha} of each other")
    near = _near_rows(target_zone, n)
    stiffness += (target_gain(r_k, ctrl) / ctrl.r_tau) * np.diag(np.repeat(near, 2).astype(float))
    damping = ctrl.k_iv_j * np.kron(laplacian, np.eye(2)) + ctrl.k_iv_t * np.eye(2 * n)
    return Linearisation(stiffness, damping, tuple(links), kappa)


def _near_rows(target_zone: TargetZone | np.ndarray, n: int) -> np.ndarray:
    if isinstance(target_zone, np.ndarray):
        if target_zone.shape != (n,):
            raise ValueError(f"target_zone must have one entry per robot ({n})")
        return target_zone.astype(bool)
    if target_zone not in ("far", "near"):
        raise ValueError(f"target_zone must be 'far' or 'near', got {target_zone!r}")
    return np.full(n, target_zone == "near")


def neighbour_split(
    k: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(K_self, C_self, K_nb, C_nb): the 2x2 diagonal blocks of K and C, which act on robot
    i's own p_i, v_i, and the rest, which act on the neighbours' p_j, v_j (j != i).

    Per link, eq. 17's force on i is -kappa e e^T (x_i - x_j) and eq. 14's -k_iv^j (v_i - v_j):
    the x_i, v_i halves are self terms (as are eq. 22's k_iv^t and the target's stiffness),
    the x_j, v_j halves neighbour terms. K_self + K_nb = K, C_self + C_nb = C.
    """
    n = k.shape[0] // 2
    own = np.kron(np.eye(n), np.ones((2, 2))).astype(bool)
    return (
        np.where(own, k, 0.0),
        np.where(own, c, 0.0),
        np.where(own, 0.0, k),
        np.where(own, 0.0, c),
    )


def critical_delay(
    ctrl: Controller,
    positions: np.ndarray,
    r_k: float,
    channel: Channel = "state",
    dt: float = 0.01,
    target_zone: TargetZone | np.ndarray = "far",
    mass: float = 1.0,
    kernel: tuple[Kernel, Kernel] | None = None,
) -> CriticalDelay:
    """The critical delay of ``channel`` for the formation at ``positions`` (see module doc).

    ``neighbour`` delays only what robot i hears of robot j != i: its own p_i, v_i, its
    damping and the target term stay undelayed (:func:`neighbour_split`), so the loop is
    det(s^2 I + K_self + s C_self + e^{-s tau} (K_nb + s C_nb)) = 0.

    ``kernel``: (continuous, sampled) evaluations of W_X, the generating function of the
    excess age X of the data beyond the constant delay (jitter and loss,
    swarm/analysis/age.py); the loop's delayed part is then multiplied by W_X and the answer
    is the critical *base* delay of the mean dynamics. None: a constant delay (W_X = 1).

    ``state`` and ``command`` close the same single loop, so they share the answer (with
    both delayed, the loop delay is their sum). ``rk`` delays only r_k^alpha, which is
    constant in free space: the linear loop has no critical delay (inf).

    ``positions`` must be an equilibrium of the forces of ``target_zone``: links of length
    r_k (``rhombus``, ``hexagon``) for ``far``; a formation settled at the target, whose links
    the target's pull compresses a little (paper-fig5 ends at 19.87 m), only for ``near``.
    Off its equilibrium a compressed link pushes sideways (the F(d)/d term) and the layout
    can read as unstable without delay (0).
    """
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {', '.join(CHANNELS)}, got {channel!r}")
    if not dt > 0.0 or not mass > 0.0:
        raise ValueError(f"dt and mass must be positive, got dt={dt}, mass={mass}")
    lin = linearise(ctrl, positions, r_k, target_zone)
    k, c = lin.stiffness / mass, lin.damping / mass
    common = dict(
        channel=channel,
        r_k=r_k,
        dt=dt,
        target_zone=target_zone,
        mass=mass,
        n_robots=k.shape[0] // 2,
        n_links=len(lin.links),
        link_stiffness=lin.link_stiffness,
    )
    if channel == "rk":
        return CriticalDelay(
            math.inf, math.inf, math.nan, math.inf, None, math.nan, math.nan, -1, **common
        )
    if not undelayed_stable(k, c):
        return CriticalDelay(0.0, 0.0, math.nan, 0.0, 0, math.nan, math.nan, -1, **common)
    if channel == "neighbour" or kernel is not None:
        if channel == "neighbour":
            now_k, now_c, old_k, old_c = neighbour_split(k, c)
        else:
            now_k, now_c, old_k, old_c = np.zeros_like(k), np.zeros_like(c), k, c
        w_cont, w_samp = kernel if kernel is not None else (_one, _one)
        tau, omega, vec = split_continuous_margin(now_k, now_c, old_k, old_c, w_cont)
        sampled = split_sampled_margin(now_k, now_c, old_k, old_c, dt, w_samp)
    else:
        tau, omega, vec = _continuous_margin(k, c)
        sampled = _sampled_margin(k, c, dt)
    index = int(np.argmax(np.abs(np.linalg.eigh(k)[1].conj().T @ vec)))
    return CriticalDelay(
        delay_s=tau,
        ticks=tau / dt,
        omega=omega,
        sampled_ticks=sampled,
        first_unstable_tick=(None if math.isinf(sampled) else max(0, math.floor(sampled) + 1)),
        mode_stiffness=float(np.real(vec.conj() @ k @ vec)),
        mode_damping=float(np.real(vec.conj() @ c @ vec)),
        mode_stiffness_index=index,
        mode=vec,
        **common,
    )


def sampled_margin(
    ctrl: Controller,
    positions: np.ndarray,
    r_k: float,
    channel: Channel,
    dt: float,
    target_zone: TargetZone | np.ndarray = "far",
    mass: float = 1.0,
    kernel: Kernel | None = None,
) -> float:
    """Only :attr:`CriticalDelay.sampled_ticks` of :func:`critical_delay` (no continuous
    sweep): what a search over loss rates needs at each step."""
    lin = linearise(ctrl, positions, r_k, target_zone)
    k, c = lin.stiffness / mass, lin.damping / mass
    if channel == "rk":
        return math.inf
    if not undelayed_stable(k, c):
        return 0.0
    if channel == "neighbour":
        now_k, now_c, old_k, old_c = neighbour_split(k, c)
    elif kernel is None:
        return _sampled_margin(k, c, dt)
    else:
        now_k, now_c, old_k, old_c = np.zeros_like(k), np.zeros_like(c), k, c
    return split_sampled_margin(now_k, now_c, old_k, old_c, dt, kernel or _one)


def undelayed_stable(k: np.ndarray, c: np.ndarray) -> bool:
    """x'' = -K x - C x' has no root with Re s > 0 (the neutral s = 0 modes aside)."""
    d = k.shape[0]
    a = np.block([[np.zeros((d, d)), np.eye(d)], [-k, -c]])
    roots = np.linalg.eigvals(a)
    return bool(np.all(roots[np.abs(roots) > _NEUTRAL].real < 0.0))


def _count_outside(values: np.ndarray, bound: np.ndarray) -> np.ndarray:
    return np.sum(np.abs(values) > bound[..., None], axis=-1)


def _crossings(
    eig: Callable[[float], np.ndarray],
    bound: Callable[[float], float],
    lo: float,
    hi: float,
) -> list[float]:
    """The x in [lo, hi] where the number of eigenvalues with |eig(x)| > bound(x) changes.

    Counting instead of tracking branches keeps degenerate (symmetric) modes, which cross
    together, and eigenvalues that swap order, from hiding a crossing.
    """
    grid = np.geomspace(lo, hi, _GRID)
    counts = np.array([_count_outside(eig(x), np.asarray(bound(x))) for x in grid])
    found = []
    for a in np.nonzero(np.diff(counts))[0]:
        left, right, n_left = grid[a], grid[a + 1], counts[a]
        for _ in range(_BISECTIONS):
            mid = 0.5 * (left + right)
            if _count_outside(eig(mid), np.asarray(bound(mid))) == n_left:
                left = mid
            else:
                right = mid
        found.append(float(0.5 * (left + right)))
    return found


def _continuous_margin(k: np.ndarray, c: np.ndarray) -> tuple[float, float, np.ndarray]:
    """min over crossings of tau = arg(lambda)/omega, with |lambda(K + j omega C)| = omega^2.

    For a unit eigenvector v of M(omega), lambda = v^H K v + j omega v^H C v with both
    quadratic forms >= 0, so arg(lambda) is in [0, pi/2]: the first phase branch is the
    smallest, and a crossing needs c_min <= omega <= omega_max (below).
    """
    k_max = float(np.linalg.eigvalsh(k)[-1])
    c_eigs = np.linalg.eigvalsh(c)
    c_min, c_max = float(c_eigs[0]), float(c_eigs[-1])
    # omega^2 = |lambda| <= k_max + omega c_max, and |lambda| >= omega c_min.
    hi = 1.01 * (c_max + math.sqrt(c_max * c_max + 4.0 * k_max)) / 2.0
    lo = 0.99 * c_min if c_min > 0.0 else 1e-6 * hi

    def eig(w: float) -> np.ndarray:
        return np.linalg.eigvals(k + 1j * w * c)

    best = (math.inf, math.nan, np.zeros(k.shape[0], dtype=complex))
    for w in _crossings(eig, lambda w: w * w, lo, hi):
        values, vectors = np.linalg.eig(k + 1j * w * c)
        i = int(np.argmin(np.abs(np.abs(values) - w * w)))
        tau = float(np.angle(values[i]) % (2.0 * math.pi)) / w
        if tau < best[0]:
            vec = vectors[:, i] / np.linalg.norm(vectors[:, i])
            best = (tau, float(w), vec)
    return best


def _sampled_margin(k: np.ndarray, c: np.ndarray, dt: float) -> float:
    """The delay in ticks, as a real number, at which the sampled loop reaches |z| = 1.

    Exact ZOH of x'' = u: X = dt^2 (z+1)/(2 (z-1)^2) U, X' = dt/(z-1) U; with
    u_k = -K x_{k-n} - C x'_{k-n} the loop is det(z^n I + A(z)) = 0 with
    A(z) = [K dt^2 (z+1)/2 + C dt (z-1)] / (z-1)^2. On z = e^{j theta}, z^n = mu, an
    eigenvalue of -A(z): |mu| = 1 fixes theta, n = (arg(mu) mod 2 pi) / theta.
    """
    c_min = float(np.linalg.eigvalsh(c)[0])
    lo = 0.25 * c_min * dt if c_min > 0.0 else 1e-9

    def eig(theta: float) -> np.ndarray:
        z = complex(math.cos(theta), math.sin(theta))
        a = (k * (dt * dt * (z + 1.0) / 2.0) + c * (dt * (z - 1.0))) / ((z - 1.0) ** 2)
        return -np.linalg.eigvals(a)

    best = math.inf
    for theta in _crossings(eig, lambda _: 1.0, lo, math.pi):
        values = eig(theta)
        mu = values[int(np.argmin(np.abs(np.abs(values) - 1.0)))]
        best = min(best, float(np.angle(mu) % (2.0 * math.pi)) / theta)
    return best


def sampled_spectral_radius(k: np.ndarray, c: np.ndarray, dt: float, n: int) -> float:
    """The largest |z| of the lockstep loop with an n-tick delay, neutral z = 1 modes aside.

    A second method, independent of the frequency sweep: the companion matrix of
    x_{k+1} = x_k + dt v_k + dt^2/2 u_k, v_{k+1} = v_k + dt u_k, u_k = -K x_{k-n} - C v_{k-n},
    on the state (x_k, v_k, x_{k-1}, v_{k-1}, ..., x_{k-n}, v_{k-n}).
    """
    d = k.shape[0]
    size = 2 * d * (n + 1)
    a = np.zeros((size, size))
    eye = np.eye(d)
    a[:d, :d] = eye
    a[:d, d : 2 * d] = dt * eye
    a[d : 2 * d, d : 2 * d] = eye
    old = slice(2 * d * n, 2 * d * n + d), slice(2 * d * n + d, 2 * d * (n + 1))
    a[:d, old[0]] += -(dt * dt / 2.0) * k
    a[:d, old[1]] += -(dt * dt / 2.0) * c
    a[d : 2 * d, old[0]] += -dt * k
    a[d : 2 * d, old[1]] += -dt * c
    # The history shifts down one slot per tick.
    a[2 * d :, : 2 * d * n] = np.eye(2 * d * n)
    z = np.linalg.eigvals(a)
    return float(np.max(np.abs(z[np.abs(z - 1.0) > _NEUTRAL])))


def _one(x: np.ndarray) -> np.ndarray:
    return np.ones(np.shape(x), dtype=complex)


def as_channel(name: str) -> Channel:
    """``name`` as a channel of the theory; ValueError if it is not one."""
    for channel in CHANNELS:
        if channel == name:
            return channel
    raise ValueError(f"channel must be one of {', '.join(CHANNELS)}, got {name!r}")


def _numerical_range_bound(
    now_k: np.ndarray, now_c: np.ndarray, old_k: np.ndarray, old_c: np.ndarray
) -> float:
    """An omega above which det(-w^2 I + A + zeta B) has no root with |zeta| <= 1.

    sigma_min(A - w^2 I) >= distance of its numerical range from 0, which is at least
    sqrt(max(0, w^2 - a_max)^2 + (w c_min)^2) since v^H A v = v^H K_self v + j w v^H C_self v;
    and ||B|| <= ||K_nb|| + w ||C_nb||. Past the first w where the first exceeds the second
    (it grows as w^2, the second as w) there is no crossing.
    """
    a_max = float(np.linalg.eigvalsh(now_k)[-1]) if now_k.any() else 0.0
    c_min = float(np.linalg.eigvalsh(now_c)[0]) if now_c.any() else 0.0
    b_k, b_c = float(np.linalg.norm(old_k, 2)), float(np.linalg.norm(old_c, 2))
    w = max(1.0, math.sqrt(a_max))
    while math.hypot(max(0.0, w * w - a_max), w * c_min) <= b_k + w * b_c:
        w *= 2.0
    return w


def _unit_crossing_delay(
    eig: Callable[[float], np.ndarray], lo: float, hi: float
) -> tuple[float, float, int]:
    """The smallest (arg(nu) mod 2 pi) / x over the x in [lo, hi] where an eigenvalue nu(x)
    reaches |nu| = 1; (inf, nan, -1) if none does. Also returns that eigenvalue's index."""
    best = (math.inf, math.nan, -1)
    for x in _crossings(eig, lambda _: 1.0, lo, hi):
        values = eig(x)
        gap = np.abs(np.abs(values) - 1.0)
        # Modes that reach |nu| = 1 at the same x (a symmetric pair's in-phase and
        # anti-phase motions do) differ in phase: each gives its own delay.
        for i in np.flatnonzero(gap <= max(_SAME_CROSSING, float(gap.min()))).tolist():
            delay = float(np.angle(values[i]) % (2.0 * math.pi)) / x
            if delay < best[0]:
                best = (delay, float(x), i)
    return best


def split_continuous_margin(
    now_k: np.ndarray,
    now_c: np.ndarray,
    old_k: np.ndarray,
    old_c: np.ndarray,
    kernel: Kernel = _one,
) -> tuple[float, float, np.ndarray]:
    """The critical tau of x'' = -(A x + A_c x')(t) - W_X * (B x + B_c x')(t - tau).

    On s = j w: (A(w) - w^2 I) v = -e^{-j w tau} W_X(w) B(w) v, so e^{j w tau} is an
    eigenvalue nu of -W_X (A(w) - w^2 I)^{-1} B(w): |nu| = 1 fixes w, tau = (arg nu mod 2 pi)/w.
    With A = 0 and W_X = 1 this is the state channel's |lambda(K + j w C)| = w^2 (tested).
    """
    d = now_k.shape[0]
    hi = 1.01 * _numerical_range_bound(now_k, now_c, old_k, old_c)
    eye = np.eye(d)

    def matrix(w: float) -> np.ndarray:
        a = now_k + 1j * w * now_c - (w * w) * eye
        return -complex(kernel(np.array([w]))[0]) * np.linalg.solve(a, old_k + 1j * w * old_c)

    def eig(w: float) -> np.ndarray:
        return np.linalg.eigvals(matrix(w))

    tau, omega, _ = _unit_crossing_delay(eig, 1e-5 * hi, hi)
    if math.isinf(tau):
        return tau, omega, np.zeros(d, dtype=complex)
    values, vectors = np.linalg.eig(matrix(omega))
    i = int(np.argmin(np.abs(values - np.exp(1j * omega * tau))))
    return tau, omega, vectors[:, i] / np.linalg.norm(vectors[:, i])


def split_sampled_margin(
    now_k: np.ndarray,
    now_c: np.ndarray,
    old_k: np.ndarray,
    old_c: np.ndarray,
    dt: float,
    kernel: Kernel = _one,
) -> float:
    """The lockstep margin in ticks of u_k = -(A x_k + A_c v_k) - W_X * (B x_{k-n} + B_c v_{k-n}).

    det((z-1)^2 I + P_A(z) + z^{-n} W_X(z) Q_B(z)) = 0 with P(z) = K dt^2 (z+1)/2 + C dt (z-1);
    on z = e^{j theta}, z^n is an eigenvalue of -W_X ((z-1)^2 I + P_A)^{-1} Q_B.
    """
    d = now_k.shape[0]
    eye = np.eye(d)

    def eig(theta: float) -> np.ndarray:
        z = complex(math.cos(theta), math.sin(theta))
        a = (z - 1.0) ** 2 * eye + now_k * (dt * dt * (z + 1.0) / 2.0) + now_c * (dt * (z - 1.0))
        b = old_k * (dt * dt * (z + 1.0) / 2.0) + old_c * (dt * (z - 1.0))
        w = complex(kernel(np.array([theta]))[0])
        return np.linalg.eigvals(-w * np.linalg.solve(a, b))

    return _unit_crossing_delay(eig, 1e-6, math.pi)[0]


def split_spectral_radius(
    now_k: np.ndarray,
    now_c: np.ndarray,
    old_k: np.ndarray,
    old_c: np.ndarray,
    dt: float,
    n: int,
) -> float:
    """:func:`sampled_spectral_radius` for a loop whose undelayed part is (A, A_c) and whose
    n-tick-delayed part is (B, B_c): the companion matrix, no frequency sweep."""
    d = now_k.shape[0]
    size = 2 * d * (n + 1)
    a = np.zeros((size, size))
    eye = np.eye(d)
    old = 2 * d * n
    for (row, scale), (col, gain) in itertools.product(
        ((0, dt * dt / 2.0), (d, dt)), ((0, now_k), (d, now_c), (old, old_k), (old + d, old_c))
    ):
        a[row : row + d, col : col + d] -= scale * gain
    a[:d, :d] += eye
    a[:d, d : 2 * d] += dt * eye
    a[d : 2 * d, d : 2 * d] += eye
    a[2 * d :, : 2 * d * n] += np.eye(2 * d * n)
    z = np.linalg.eigvals(a)
    return float(np.max(np.abs(z[np.abs(z - 1.0) > _NEUTRAL])))
