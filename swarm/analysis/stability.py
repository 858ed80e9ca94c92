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

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from swarm.config.scenario import Controller
from swarm.equations.adaptation import balance_gain, in_formation, interaction_range
from swarm.equations.forces import target_gain

Channel = Literal["state", "command", "rk"]
TargetZone = Literal["far", "near"]

# Frequency-sweep resolution: points on the log grid between the bounds where a crossing
# can lie, and the bisection steps that refine each bracket to double precision.
_GRID = 4000
_BISECTIONS = 60
# Eigenvalues of the undelayed loop closer than this to 0 (continuous) or 1 (sampled) are
# the neutral translation and rotation modes (no stiffness resists them), not instabilities.
_NEUTRAL = 1e-7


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
    ctrl: Controller, positions: np.ndarray, r_k: float, target_zone: TargetZone = "far"
) -> Linearisation:
    """K and C of the formation at rest at ``positions`` (an equilibrium: links of r_k).

    Per link (i, j) of length d and direction e, eq. 17's force on i is F(d) e, whose
    Jacobian in p_i - p_j is F'(d) e e^T + (F(d)/d)(I - e e^T). At d = r_k the second term
    vanishes; it is kept so that positions a little off the equilibrium are linearised
    exactly. Eq. 14's damping is k_iv^j times the graph Laplacian, isotropic; eq. 22's is
    k_iv^t on every robot. Eq. 23 far from the target (``far``, d >= r^tau) has constant
    magnitude: no stiffness along the formation (its transverse k_t/d -> 0 as d grows is
    dropped); inside r^tau (``near``) it adds k_t/r^tau on every robot.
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
    if target_zone == "near":
        stiffness += (target_gain(r_k, ctrl) / ctrl.r_tau) * np.eye(2 * n)
    elif target_zone != "far":
        raise ValueError(f"target_zone must be 'far' or 'near', got {target_zone!r}")
    damping = ctrl.k_iv_j * np.kron(laplacian, np.eye(2)) + ctrl.k_iv_t * np.eye(2 * n)
    return Linearisation(stiffness, damping, tuple(links), kappa)


def critical_delay(
    ctrl: Controller,
    positions: np.ndarray,
    r_k: float,
    channel: Channel = "state",
    dt: float = 0.01,
    target_zone: TargetZone = "far",
    mass: float = 1.0,
) -> CriticalDelay:
    """The critical delay of ``channel`` for the formation at ``positions`` (see module doc).

    ``state`` and ``command`` close the same single loop, so they share the answer (with
    both delayed, the loop delay is their sum). ``rk`` delays only r_k^alpha, which is
    constant in free space: the linear loop has no critical delay (inf).

    ``positions`` must be an equilibrium of the forces of ``target_zone``: links of length
    r_k (``rhombus``, ``hexagon``) for ``far``; a formation settled at the target, whose links
    the target's pull compresses a little (paper-fig5 ends at 19.87 m), only for ``near``.
    Off its equilibrium a compressed link pushes sideways (the F(d)/d term) and the layout
    can read as unstable without delay (0).
    """
    if channel not in ("state", "command", "rk"):
        raise ValueError(f"channel must be 'state', 'command' or 'rk', got {channel!r}")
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
    tau, omega, vec = _continuous_margin(k, c)
    sampled = _sampled_margin(k, c, dt)
    index = int(np.argmax(np.abs(np.linalg.eigh(k)[1].conj().T @ vec)))
    return CriticalDelay(
        delay_s=tau,
        ticks=tau / dt,
        omega=omega,
        sampled_ticks=sampled,
        first_unstable_tick=None if math.isinf(sampled) else math.floor(sampled) + 1,
        mode_stiffness=float(np.real(vec.conj() @ k @ vec)),
        mode_damping=float(np.real(vec.conj() @ c @ vec)),
        mode_stiffness_index=index,
        **common,
    )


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
