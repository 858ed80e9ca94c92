"""The critical delay of any swarm: linearised at the formation its scenario settles into.

``swarm theory`` and ``swarm sweep`` ask the same question of swarm/analysis/stability.py,
for whatever robots and gains the scenario has (docs/latency.md, "Theory for any swarm"):

1. **The baseline**: the scenario without any channel model, run by the reference in memory
   (swarm/sim/rundata.py) and judged like any sweep point (swarm/analysis/judge.py). Unless
   its final window holds one formation at rest (verdict ``ok``) there is nothing to
   linearise, and the reason says why (disconnected, not settled, too short, ...).
2. **The formation**: the window's last free-space tick, polished to an exact equilibrium by
   Newton's method on the real forces (agent/forces.py: eq. 17's links, and eq. 23's pull for
   the robots inside r^tau, a far target's constant pull being the same on every robot).
3. **The prediction** per channel: the frequency sweep for a constant delay; with jitter and
   loss, the mean dynamics of the age of information (swarm/analysis/age.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm.analysis.age import AgeKernel, excess_age
from swarm.analysis.judge import DEFAULT_WINDOW_S, Judgement, Shape, judge, shape_of
from swarm.analysis.metrics import analyze
from swarm.analysis.stability import (
    CHANNELS,
    CriticalDelay,
    as_channel,
    critical_delay,
    hexagon,
    linearise,
    rhombus,
    sampled_margin,
)
from swarm.config.channel import Bernoulli, LinkSpec, parse_spec
from swarm.config.scenario import LoadedScenario, Network, Scenario
from swarm.equations.adaptation import balance_gain, interaction_range
from swarm.equations.forces import neighbour_force, target_force, target_gain
from swarm.sim.rundata import reference_run
from swarm.trace.reader import RunData

_NEWTON_STEPS = 50
_RESIDUAL = 1e-9  # N: the largest force left on a robot at the polished equilibrium
_LOSS_BISECTIONS = 20  # p to 1e-6
# The critical loss is searched below this: beyond it the age's tail is thousands of ticks long
# (the mean age is p / (1 - p) ticks), and a loop that survives 99 % loss is stable for the
# study's purposes (None: "none below 99 %").
MAX_LOSS = 0.99
LOOP_CHANNELS = ("state", "command")  # one loop: their ages add (docs/latency.md)


@dataclass(frozen=True)
class Formation:
    """The equilibrium the theory linearises: where the undelayed run came to rest."""

    positions: np.ndarray  # (N, 2) m, the polished equilibrium
    near_target: np.ndarray  # (N,) bool: inside r^tau of the target (eq. 23's linear branch)
    target_p: np.ndarray  # (2,) m
    r_k: float
    time_s: float  # the undelayed run's tick it was taken from
    shift_m: float  # the largest distance the polish moved a robot
    shape: Shape
    name: str

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "shape": self.shape.to_json(),
            "positions": np.round(self.positions, 6).tolist(),
            "near_target": self.near_target.tolist(),
            "target": np.round(self.target_p, 6).tolist(),
            "r_k": self.r_k,
            "time_s": round(self.time_s, 6),
            "shift_m": round(self.shift_m, 9),
        }


@dataclass(frozen=True)
class Baseline:
    """The undelayed run's judgement and, if it settled, its formation."""

    judgement: Judgement
    formation: Formation | None
    reason: str  # why there is no formation; "" when there is one

    def to_json(self) -> dict[str, Any]:
        return {
            "verdict": self.judgement.verdict,
            "judge_reason": self.judgement.reason,
            "formation": None if self.formation is None else self.formation.to_json(),
            "reason": self.reason,
        }


def undelayed(loaded: LoadedScenario) -> LoadedScenario:
    """The scenario with a perfect network (no delay, no loss, no compensation)."""
    scenario = loaded.scenario.model_copy(update={"network": Network()})
    return LoadedScenario(scenario, loaded.source, loaded.text)


def default_window(scenario: Scenario) -> float:
    """The judged window: 100 s, at most half the run."""
    return min(DEFAULT_WINDOW_S, scenario.sim.duration / 2.0)


def _reference_name(shape: Shape, r_k: float) -> str:
    pair = np.array([[0.0, 0.0], [r_k, 0.0]])
    triangle = np.array([[0.0, 0.0], [r_k, 0.0], [r_k / 2.0, r_k * math.sqrt(3.0) / 2.0]])
    known = {
        "pair": pair,
        "triangle": triangle,
        "rhombus": rhombus(r_k),
        "hexagon and centre": hexagon(r_k),
    }
    r_alpha = 1.5 * r_k
    for name, positions in known.items():
        if shape_of(positions, r_alpha).matches(shape):
            return name
    return f"{shape.robots} robots, {shape.links} link{'s' if shape.links != 1 else ''}"


def equilibrium(
    scenario: Scenario, positions: np.ndarray, near: np.ndarray, target_p: np.ndarray
) -> tuple[np.ndarray, float]:
    """Newton's method on the static forces (links; the target's linear pull on ``near``)
    from ``positions``: -> (the equilibrium, the largest force left on a robot)."""
    ctrl = scenario.controller
    r_k = ctrl.r0_alpha
    r_alpha, k_d, k_t = (
        interaction_range(r_k, ctrl),
        balance_gain(r_k, ctrl),
        target_gain(r_k, ctrl),
    )
    n = positions.shape[0]
    rows = np.arange(n)

    def force(q: np.ndarray) -> np.ndarray:
        zero = np.zeros_like(q)
        f = neighbour_force(q, zero, rows, q, zero, r_alpha, k_d, ctrl)
        if near.any():
            f[near] += target_force(q[near], zero[near], target_p, np.zeros(2), k_t, ctrl)
        return f

    q = np.array(positions, dtype=float)
    for _ in range(_NEWTON_STEPS):
        f = force(q)
        if float(np.abs(f).max()) < _RESIDUAL:
            break
        # f(q + s) = f(q) - K s: the least-squares step leaves the neutral modes alone.
        step = np.linalg.lstsq(linearise(ctrl, q, r_k, near).stiffness, f.ravel(), rcond=None)
        q = q + step[0].reshape(n, 2)
    return q, float(np.abs(force(q)).max())


def _settled(run: RunData, scenario: Scenario, judgement: Judgement) -> Formation | str:
    """The formation at the window's last free-space tick, polished; or why there is none."""
    r0 = scenario.controller.r0_alpha
    free = run.r_k >= r0 * (1.0 - 1e-12)
    if run.sensed_count is not None:
        free &= run.sensed_count.sum(axis=1) == 0
    k = int(np.flatnonzero(free)[-1])
    p, target = run.p[k], run.target_p[k]
    near = np.hypot(*(p - target).T) < scenario.controller.r_tau
    try:
        q, residual = equilibrium(scenario, p, near, target)
    except ValueError as exc:  # no link left to linearise
        return f"the undelayed run's final formation has no equilibrium to linearise ({exc})"
    shape = shape_of(q, interaction_range(r0, scenario.controller))
    expected = judgement.window_shape
    if residual > 1e-6 or expected is None or not shape.matches(expected):
        return (
            "the undelayed run's final formation does not settle to an equilibrium of the"
            f" free-space forces (residual {residual:.2g} N)"
        )
    shift = float(np.hypot(*(q - p).T).max())
    return Formation(q, near, target, r0, float(run.t[k]), shift, shape, _reference_name(shape, r0))


def baseline(loaded: LoadedScenario, window_s: float | None = None) -> Baseline:
    """Run the undelayed reference, judge it, and find the formation it settles into."""
    scenario = loaded.scenario
    window = default_window(scenario) if window_s is None else window_s
    run = reference_run(undelayed(loaded), "baseline")
    judgement = judge(run, analyze(run), window)
    if judgement.verdict != "ok":
        why = f"the undelayed run is {judgement.verdict}: {judgement.reason}"
        return Baseline(judgement, None, why)
    settled = _settled(run, scenario, judgement)
    if isinstance(settled, str):
        return Baseline(judgement, None, settled)
    return Baseline(judgement, settled, "")


# -- predictions ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Prediction:
    """The critical (base) delay of one channel at one formation, or why there is none."""

    channel: str
    result: CriticalDelay | None
    excess_age_ticks: float  # E[X]: the mean age jitter and loss add to the constant delay
    exact: bool  # the kernel is exact for the mean dynamics (not Gilbert-Elliott)
    note: str

    def to_json(self, formation: Formation | None) -> dict[str, Any]:
        """``predicted_critical_delay`` of ``swarm sweep --json`` and ``swarm theory --json``."""
        r = self.result
        finite = r is not None and math.isfinite(r.delay_s)
        return {
            "channel": self.channel,
            "formation": None if formation is None else formation.name,
            "r_k": None if formation is None else formation.r_k,
            "seconds": round(r.delay_s, 6) if finite and r else None,
            "ticks": round(r.ticks, 4) if finite and r else None,
            "sampled_ticks": round(r.sampled_ticks, 4) if finite and r else None,
            "first_unstable_tick": r.first_unstable_tick if finite and r else None,
            "omega": round(r.omega, 6) if finite and r else None,
            "mode_stiffness": _round_or_none(r.mode_stiffness if finite and r else None),
            "mode_damping": _round_or_none(r.mode_damping if finite and r else None),
            "excess_age_ticks": round(self.excess_age_ticks, 6),
            "note": self.note,
        }


def _round_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else round(x, 6)


def _one_spec(scenario: Scenario, channel: str) -> LinkSpec | str:
    """The channel's spec, the same on every link; or why the theory cannot take it."""
    links = scenario.network.links
    # a per-robot (or per-pair) key is CHANNEL@...; the theory models one spec for every link
    if any(key.partition("@")[0].strip() == channel and "@" in key for key in links):
        return f"per-robot specs on {channel} are not modelled (one spec for every link is)"
    text = links.get(channel)
    return parse_spec(text) if text is not None else LinkSpec()


def _convolve(a: AgeKernel, b: AgeKernel) -> AgeKernel:
    offsets = np.add.outer(a.offsets, b.offsets).ravel()
    weights = np.multiply.outer(a.weights, b.weights).ravel()
    keys, inverse = np.unique(offsets, return_inverse=True)
    return AgeKernel(keys, np.bincount(inverse, weights), a.exact and b.exact)


def loop_kernel(scenario: Scenario, channel: str, spec: LinkSpec | None) -> AgeKernel | str:
    """W_X of the swept channel's jitter and loss (``spec``, its delay aside), and the whole
    age of the loop's other channel (state with command, command with state); or why the
    loop is not one the theory models."""
    if scenario.network.compensate:
        return "compensation is not modelled (it adds the damping a K: docs/latency.md)"
    constant = AgeKernel(np.zeros(1, dtype=np.int64), np.ones(1), True)
    kernel = excess_age(spec, scenario.sim.dt) if spec is not None else constant
    others = [c for c in LOOP_CHANNELS if c != channel]
    for other in others:
        other_spec = _one_spec(scenario, other)
        if isinstance(other_spec, str):
            return other_spec
        if other_spec.perfect:
            continue
        if channel == "neighbour":
            return f"a neighbour delay together with a {other} delay is not modelled"
        whole = excess_age(other_spec, scenario.sim.dt)
        base = round(other_spec.delay.ticks(scenario.sim.dt))
        shifted = AgeKernel(whole.offsets + base, whole.weights, whole.exact)
        kernel = _convolve(kernel, shifted)
    return kernel


def predict(
    formation: Formation | None,
    scenario: Scenario,
    channel: str,
    spec: LinkSpec | None = None,
    why_none: str = "",
) -> Prediction:
    """The critical base delay on ``channel`` with ``spec``'s jitter and loss (None: a
    constant delay) and the scenario's other loop channel as it is."""
    if channel == "repulsion":
        return Prediction(
            channel,
            None,
            0.0,
            True,
            "repulsion only matters near obstacles: no free-space prediction",
        )
    if channel not in CHANNELS:
        return Prediction(channel, None, 0.0, True, f"no theory for channel {channel!r}")
    if formation is None:
        return Prediction(channel, None, 0.0, True, why_none or "no formation to linearise")
    if channel == "rk":
        return Prediction(
            channel, None, 0.0, True, "r_k is constant in free space: no delay on rk destabilises"
        )
    kernel = loop_kernel(scenario, channel, spec)
    if isinstance(kernel, str):
        return Prediction(channel, None, 0.0, True, kernel)
    ctrl = scenario.controller
    if not kernel.trivial:
        constant = _constant_margin(formation, scenario, channel)
        if kernel.mean >= constant:
            note = (
                f"the mean age jitter and loss add ({kernel.mean:.2f} ticks) is past the"
                f" constant-delay margin ({constant:.2f} ticks): unstable at any base delay"
            )
            return Prediction(channel, None, kernel.mean, kernel.exact, note)
    pair = None if kernel.trivial else (kernel.continuous(scenario.sim.dt), kernel.sampled)
    result = critical_delay(
        ctrl,
        formation.positions,
        formation.r_k,
        as_channel(channel),
        scenario.sim.dt,
        formation.near_target,
        scenario.robots.mass,
        pair,
    )
    note = ""
    if result.delay_s == 0.0:
        note = "the formation is unstable without delay"
    elif math.isinf(result.delay_s):
        note = "no delay destabilises the linearised loop"
    elif not kernel.trivial:
        note = "the mean dynamics of the age of information (docs/latency.md)" + (
            "" if kernel.exact else "; approximate for Gilbert-Elliott loss"
        )
    return Prediction(channel, result, kernel.mean, kernel.exact, note)


def _constant_margin(formation: Formation, scenario: Scenario, channel: str) -> float:
    """The lockstep margin in ticks of a constant delay on ``channel`` (no jitter, no loss)."""
    return sampled_margin(
        scenario.controller,
        formation.positions,
        formation.r_k,
        as_channel(channel),
        scenario.sim.dt,
        formation.near_target,
        scenario.robots.mass,
    )


def critical_loss(
    formation: Formation,
    scenario: Scenario,
    channel: str,
    delay_ticks: int,
    spec: LinkSpec,
) -> float | None:
    """The Bernoulli loss at which the mean dynamics lose stability at a constant delay of
    ``delay_ticks`` with ``spec``'s jitter: the p where the critical base delay falls to it.
    0 if the delay alone is already unstable; None when there is no prediction or the loop is
    stable up to :data:`MAX_LOSS`."""
    if channel not in ("state", "command", "neighbour"):
        return None
    if isinstance(loop_kernel(scenario, channel, LinkSpec()), str):
        return None
    constant = _constant_margin(formation, scenario, channel)

    def margin(p: float) -> float:
        loss = Bernoulli(p) if p > 0.0 else None
        kernel = loop_kernel(
            scenario, channel, LinkSpec(spec.delay, spec.jitter, spec.distribution, loss)
        )
        assert not isinstance(kernel, str)  # the loop was checked above
        if kernel.trivial:
            return constant
        if kernel.mean >= constant:
            return 0.0  # as predict(): the added mean age alone is past the margin
        return sampled_margin(
            scenario.controller,
            formation.positions,
            formation.r_k,
            as_channel(channel),
            scenario.sim.dt,
            formation.near_target,
            scenario.robots.mass,
            kernel.sampled,
        )

    first = margin(0.0)
    if not math.isfinite(first):
        return None
    if delay_ticks >= first:
        return 0.0
    lo, hi = 0.0, MAX_LOSS
    if delay_ticks < margin(hi):
        return None  # stable even at the largest loss searched
    for _ in range(_LOSS_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if delay_ticks < margin(mid):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
