"""The age of the data a receiver holds, under delay, jitter and loss: the theory's model of
a channel that is not a constant delay (docs/latency.md, "Jitter and loss in the theory").

A receiver holds the newest message (by send tick) that has arrived (swarm/channel/model.py).
At tick k its data is A ticks old, A = k - (the newest delivered send tick). Message k - j has
not arrived by tick k when it is lost or its delay exceeds j, independently of the other
messages (Bernoulli loss, i.i.d. jitter), so

    P(A > a) = prod_{j=0..a} (L + (1 - L) P(D > j)),

with L the loss probability and D the delay in whole ticks. For Gilbert-Elliott loss the
factors depend on the link's chain state at each send tick; the product becomes a product of
2x2 matrices along the (reversible) chain, still exact.

The theory uses the **mean dynamics**: {A_k = a} depends only on the messages sent at
k - a .. k, and x_{k-a} only on what was decided before k - a, so for the linearised loop
E[x_{k - A_k}] = sum_a P(A = a) E[x_{k-a}] exactly (for Bernoulli loss and i.i.d. jitter; the
Gilbert-Elliott chain correlates the decisions, and this is then an approximation). The mean
obeys the loop with the delay replaced by the kernel W(z) = sum_a P(A = a) z^-a. Splitting
A = d + X, with d the constant delay and X the excess age that jitter and loss add, the
critical d of the mean dynamics comes from the same frequency sweep as a constant delay, the
delayed part multiplied by W_X (swarm/analysis/stability.py, ``kernel``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.config.channel import (
    ROUNDING_SLACK,
    Bernoulli,
    GilbertElliott,
    LinkSpec,
    Quantity,
)

# The age distribution is cut where P(A > a) falls below this; what is cut is < 1e-12 of it.
TAIL = 1e-12
MAX_AGE_TICKS = 1_000_000


@dataclass(frozen=True)
class AgeKernel:
    """The excess age X = A - d (ticks) of a link with a constant delay d: X = offsets[i]
    with probability weights[i]. Jitter makes X negative too (a message earlier than d)."""

    offsets: np.ndarray  # (K,) int64
    weights: np.ndarray  # (K,) float, summing to 1 (to TAIL)
    exact: bool  # False: Gilbert-Elliott (the mean dynamics are then an approximation)

    @property
    def mean(self) -> float:
        """E[X] in ticks: the mean age of information is d + this."""
        return float(np.dot(self.offsets, self.weights))

    @property
    def trivial(self) -> bool:
        return self.offsets.shape[0] == 1 and int(self.offsets[0]) == 0

    def sampled(self, theta: np.ndarray) -> np.ndarray:
        """W_X(e^{j theta}) = sum_x P(X = x) e^{-j theta x}, theta in rad per tick."""
        phases = np.exp(-1j * np.multiply.outer(np.asarray(theta, dtype=float), self.offsets))
        value: np.ndarray = phases @ self.weights
        return value

    def continuous(self, dt: float) -> _Continuous:
        """W_X(j omega) with X in seconds (X dt): the continuous-time mean dynamics."""
        return _Continuous(self, dt)


@dataclass(frozen=True)
class _Continuous:
    kernel: AgeKernel
    dt: float

    def __call__(self, omega: np.ndarray) -> np.ndarray:
        return self.kernel.sampled(np.asarray(omega, dtype=float) * self.dt)


def _late(spec: LinkSpec, dt: float, j: np.ndarray) -> np.ndarray:
    """P(D > j) for j = 0, 1, ...: the message has not arrived j ticks after it was sent.

    D = floor(max(x, 0) + 0.5 + slack) with x = delay + jitter * z ticks (swarm/channel/model.py),
    so D > j iff x >= j + 0.5 - slack (j + 0.5 - slack > 0, so the clip at 0 does not matter).
    """
    edge = j + 0.5 - ROUNDING_SLACK - spec.delay.ticks(dt)
    jitter = spec.jitter.ticks(dt)
    if jitter == 0.0:
        return np.asarray(edge <= 0.0, dtype=float)
    c = edge / jitter
    late: np.ndarray
    if spec.distribution == "uniform":
        late = np.clip((1.0 - c) / 2.0, 0.0, 1.0)
    elif spec.distribution == "exp":
        late = np.where(c <= 0.0, 1.0, np.exp(-np.maximum(c, 0.0)))
    else:
        late = np.array([0.5 * math.erfc(x / math.sqrt(2.0)) for x in c.tolist()])
    return late


def _horizon(spec: LinkSpec, dt: float) -> int:
    """Enough ages that the delay alone has certainly arrived, before the loss tail."""
    jitter = spec.jitter.ticks(dt)
    spread = {"uniform": 1.0, "normal": 9.0, "exp": 30.0}[spec.distribution] * jitter
    return math.ceil(spec.delay.ticks(dt) + spread) + 2


def survival(spec: LinkSpec, dt: float) -> np.ndarray:
    """P(A > a) for a = 0, 1, ... until it falls below TAIL (the age a receiver holds)."""
    loss = spec.loss
    if isinstance(loss, GilbertElliott):
        return _survival_chain(spec, loss, dt)
    lost = loss.p if isinstance(loss, Bernoulli) else 0.0
    if lost >= 1.0:
        raise ValueError("a link that loses every message holds its first value forever")
    out: list[np.ndarray] = []
    level, start, block = 1.0, 0, max(64, _horizon(spec, dt))
    while start < MAX_AGE_TICKS:
        j = np.arange(start, start + block, dtype=float)
        factors = lost + (1.0 - lost) * _late(spec, dt, j)
        run = level * np.cumprod(factors)
        out.append(run)
        level = float(run[-1])
        start += block
        if level < TAIL:
            break
        block *= 2
    values = np.concatenate(out)
    return values[: int(np.argmax(values < TAIL)) + 1] if level < TAIL else values


def _survival_chain(spec: LinkSpec, loss: GilbertElliott, dt: float) -> np.ndarray:
    """The Gilbert-Elliott product: walking back from the newest message, the chain state of
    each send tick, weighted by the chance that its message has not arrived by now."""
    if loss.p_gb + loss.p_bg == 0.0:
        good = LinkSpec(spec.delay, spec.jitter, spec.distribution, Bernoulli(loss.loss_good))
        return survival(good, dt)
    bad = loss.bad_fraction
    weight = np.array([1.0 - bad, bad])
    step = np.array([[1.0 - loss.p_gb, loss.p_gb], [loss.p_bg, 1.0 - loss.p_bg]])
    lost = np.array([loss.loss_good, loss.loss_bad])
    if lost.min() >= 1.0:
        raise ValueError("a link that loses every message holds its first value forever")
    out: list[float] = []
    j = 0
    while j < MAX_AGE_TICKS:
        late = float(_late(spec, dt, np.array([float(j)]))[0])
        weight = weight * (lost + (1.0 - lost) * late)
        out.append(float(weight.sum()))
        if out[-1] < TAIL:
            break
        weight = weight @ step  # a two-state chain is reversible: back in time, same steps
        j += 1
    return np.array(out)


def age_distribution(spec: LinkSpec, dt: float) -> np.ndarray:
    """P(A = a), a = 0, 1, ...: the stationary age of what the receiver holds."""
    tail = survival(spec, dt)
    probs: np.ndarray = np.concatenate([[1.0], tail[:-1]]) - tail
    return probs


def mean_age(spec: LinkSpec, dt: float) -> float:
    """E[A] in ticks, the mean age of information: sum_a P(A > a)."""
    return float(survival(spec, dt).sum())


def excess_age(spec: LinkSpec, dt: float) -> AgeKernel:
    """X = A - d for the link's jitter and loss at a constant delay d large enough that the
    jitter is never clipped at 0 (then X does not depend on d)."""
    if spec.jitter.value == 0.0 and spec.loss is None:
        return AgeKernel(np.zeros(1, dtype=np.int64), np.ones(1), True)
    base = _horizon(LinkSpec(jitter=spec.jitter, distribution=spec.distribution), dt)
    shifted = LinkSpec(Quantity(float(base), "ticks"), spec.jitter, spec.distribution, spec.loss)
    probs = age_distribution(shifted, dt)
    keep = np.flatnonzero(probs > 0.0)
    return AgeKernel(
        (keep - base).astype(np.int64),
        probs[keep] / probs[keep].sum(),
        not isinstance(spec.loss, GilbertElliott),
    )
