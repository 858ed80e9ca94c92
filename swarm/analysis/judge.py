"""The verdict on one run: did the formation hold, and can this run say so at all?

The judge looks at the *final window*: the last ``window_s`` seconds of the run, and of those
only the free-space ticks (no robot senses an obstacle and r_k^alpha = r_0^alpha), where the
theory (swarm/analysis/stability.py) applies. The verdict is the first that holds
(docs/latency.md, "Judging a run"):

- ``collides``: analyze counts a contact, anywhere in the run;
- ``unjudged``: the window holds no free-space tick (too short, or ending among obstacles);
- ``split``: the window has more alpha-graph components than the run had reached before it;
- ``unjudged``: the window is disconnected and was never less so (never one formation);
- ``oscillates`` / ``diverges`` / ``unjudged``: the linked pair distances swing by more than
  :data:`OSCILLATION_FRACTION` r_0^alpha; ``diverges`` when the swing grows over the window
  (second half > :data:`TREND` x first half), ``unjudged`` (not settled) when it decays
  (second half < first half / :data:`TREND`), ``oscillates`` when it holds. A formation the
  delay has shaken into another shape still fails: the predicted one did not hold;
- ``unjudged``: at rest, but in another shape than the one the prediction linearises
  (``expected``): a stable formation the prediction is not for;
- ``ok``.

Every verdict comes with a ``reason``, one sentence with the figures that decided it.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from swarm.analysis.metrics import Analysis, tick_series
from swarm.trace.reader import RunData

# A formation "oscillates" when its linked pair distances swing, in the final window, with a
# standard deviation above this fraction of r_0^alpha (0.5 m for Table I): a quarter of the
# +-5 % band that analyze calls "in formation". A settled formation scores ~1e-3 m; one past
# its critical delay settles into a limit cycle of metres.
OSCILLATION_FRACTION = 0.025
# A swing whose second half is this many times its first (or less than 1/this) grows
# (diverges) or decays (not settled) rather than holding as a limit cycle.
TREND = 2.0
DEFAULT_WINDOW_S = 100.0
VERDICTS = ("ok", "oscillates", "diverges", "split", "collides", "unjudged")
FAILURES = ("oscillates", "diverges", "split", "collides")
_SHAPE_SAMPLES = 11  # window ticks whose alpha-graph is compared with the expected one
_SPECTRUM_DIGITS = 6


@dataclass(frozen=True)
class Shape:
    """A formation's alpha-graph up to relabelling the robots: what the theory's K and C
    depend on besides the link directions (robots, links, degrees, Laplacian spectrum)."""

    robots: int
    links: int
    degrees: tuple[int, ...]  # descending
    spectrum: tuple[float, ...]  # the graph Laplacian's eigenvalues, ascending, rounded
    components: int

    def matches(self, other: Shape) -> bool:
        """The same graph as far as these invariants tell (for the small formations the
        theory is run on, they tell isomorphic graphs apart)."""
        return (self.robots, self.links, self.degrees, self.components) == (
            other.robots,
            other.links,
            other.degrees,
            other.components,
        ) and np.allclose(self.spectrum, other.spectrum, atol=1e-5)

    def describe(self) -> str:
        degrees = ",".join(str(d) for d in self.degrees)
        links = "link" if self.links == 1 else "links"
        return f"{self.robots} robots, {self.links} {links} (degrees {degrees})"

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "degrees": list(self.degrees), "spectrum": list(self.spectrum)}


def shape_of(positions: np.ndarray, r_alpha: float) -> Shape:
    """The alpha-graph (pairs within ``r_alpha``, eq. 20) of one configuration."""
    p = np.asarray(positions, dtype=float)
    n = p.shape[0]
    d = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    adjacency = (d <= r_alpha) & ~np.eye(n, dtype=bool)
    degrees = adjacency.sum(axis=1)
    laplacian = np.diag(degrees.astype(float)) - adjacency.astype(float)
    spectrum = np.linalg.eigvalsh(laplacian)
    components = int(np.sum(spectrum < 1e-9))
    rounded = tuple(round(float(x), _SPECTRUM_DIGITS) + 0.0 for x in spectrum)
    return Shape(
        n,
        int(adjacency.sum() // 2),
        tuple(sorted(degrees.tolist(), reverse=True)),
        rounded,
        components,
    )


def shape_from_json(data: dict[str, Any]) -> Shape:
    """The inverse of :meth:`Shape.to_json`."""
    return Shape(
        int(data["robots"]),
        int(data["links"]),
        tuple(data["degrees"]),
        tuple(data["spectrum"]),
        int(data["components"]),
    )


@dataclass(frozen=True)
class Judgement:
    """The judge's verdict on one run, its reason and the figures behind it."""

    window_s: float
    window_ticks: int
    oscillation_m: float | None
    oscillation_halves_m: tuple[float, float] | None  # the swing in the window's two halves
    oscillation_limit_m: float
    window_components: int | None
    fewest_components_before: int | None
    window_shape: Shape | None
    verdict: str
    reason: str

    def to_json(self) -> dict[str, Any]:
        """The point keys of ``swarm sweep --json`` (docs/latency.md)."""
        return {
            "window_s": self.window_s,
            "window_ticks": self.window_ticks,
            "oscillation_m": self.oscillation_m,
            "oscillation_halves_m": (
                None if self.oscillation_halves_m is None else list(self.oscillation_halves_m)
            ),
            "oscillation_limit_m": self.oscillation_limit_m,
            "window_components": self.window_components,
            "fewest_components_before": self.fewest_components_before,
            "window_shape": None if self.window_shape is None else self.window_shape.to_json(),
            "verdict": self.verdict,
            "reason": self.reason,
        }

    def line(self) -> str:
        """The summary's one line: ``judge  oscillates (...)``."""
        return f"  judge                 {self.verdict}: {self.reason}"


@dataclass(frozen=True)
class _Window:
    ticks: np.ndarray
    start_s: float
    components: int | None
    fewest_before: int | None
    shape: Shape | None


def _swing(p: np.ndarray, linked: np.ndarray, i: np.ndarray, j: np.ndarray) -> float:
    d = np.hypot(*(p[:, i[linked]] - p[:, j[linked]]).transpose(2, 0, 1))
    return float(np.sqrt(np.mean(d.std(axis=0) ** 2)))


def _oscillation(run: RunData, ticks: np.ndarray) -> tuple[float, tuple[float, float]] | None:
    """The RMS over alpha-linked pairs of each pair distance's standard deviation in time,
    over the window and over each of its halves; None with no linked pair."""
    if ticks.size < 2 or run.n_robots < 2:
        return None
    i, j = np.triu_indices(run.n_robots, k=1)
    p = run.p[ticks]
    d = np.hypot(*(p[:, i] - p[:, j]).transpose(2, 0, 1))  # (W, pairs)
    linked = (d <= run.r_alpha[ticks, None]).any(axis=0)
    if not linked.any():
        return None
    half = ticks.size // 2
    whole = _swing(p, linked, i, j)
    return whole, (_swing(p[:half], linked, i, j), _swing(p[half:], linked, i, j))


def _window(run: RunData, analysis: Analysis, window_s: float) -> _Window:
    r0 = float(run.controller["r0_alpha"])
    t = run.t
    free = run.r_k >= r0 * (1.0 - 1e-12)
    if run.sensed_count is not None:
        free &= np.maximum(run.sensed_count, 0).sum(axis=1) == 0
    start = float(t[-1] - window_s) if run.n_ticks else 0.0
    ticks = np.flatnonzero(free & (t > start - 1e-9))
    series = tick_series(run, analysis.collision_radius)
    before = series.components[t <= start - 1e-9]
    shape = None
    if ticks.size:
        picks = ticks[np.linspace(0, ticks.size - 1, min(_SHAPE_SAMPLES, ticks.size)).astype(int)]
        shapes = Counter(shape_of(run.p[k], float(run.r_alpha[k])) for k in picks.tolist())
        shape = shapes.most_common(1)[0][0]
    return _Window(
        ticks,
        start,
        int(series.components[ticks].max()) if ticks.size else None,
        int(before.min()) if before.size else None,
        shape,
    )


def _m(x: float) -> str:
    return f"{x:.3f} m"


def judge(
    run: RunData, analysis: Analysis, window_s: float, expected: Shape | None = None
) -> Judgement:
    """The verdict of one run (see the module doc); ``expected``: the formation the
    prediction linearises (its shape), None to judge without one."""
    limit = OSCILLATION_FRACTION * float(run.controller["r0_alpha"])
    w = _window(run, analysis, window_s)
    swing = _oscillation(run, w.ticks)
    verdict, reason = _verdict(analysis, w, swing, limit, window_s, expected)
    return Judgement(
        window_s=window_s,
        window_ticks=int(w.ticks.size),
        oscillation_m=None if swing is None else round(swing[0], 6),
        oscillation_halves_m=(
            None if swing is None else (round(swing[1][0], 6), round(swing[1][1], 6))
        ),
        oscillation_limit_m=limit,
        window_components=w.components,
        fewest_components_before=w.fewest_before,
        window_shape=w.shape,
        verdict=verdict,
        reason=reason,
    )


def _verdict(
    analysis: Analysis,
    w: _Window,
    swing: tuple[float, tuple[float, float]] | None,
    limit: float,
    window_s: float,
    expected: Shape | None,
) -> tuple[str, str]:
    if analysis.collisions > 0:
        return "collides", (
            f"{analysis.collisions} contacts closer than {analysis.collision_radius:g} m"
            f" (robot-robot {analysis.robot_collisions},"
            f" robot-obstacle {analysis.obstacle_collisions})"
        )
    if w.components is None or w.shape is None:
        return "unjudged", (
            f"too short or among obstacles: no free-space tick in the last {window_s:g} s"
            " (every tick there has a robot sensing an obstacle or r_k below r_0)"
        )
    if w.fewest_before is not None and w.components > w.fewest_before:
        return "split", (
            f"{w.components} alpha-components in the last {window_s:g} s of free space,"
            f" after {w.fewest_before} before them"
        )
    if w.components > 1:
        return "unjudged", (
            f"disconnected: {w.components} alpha-components in the last {window_s:g} s and"
            f" never fewer before; no one formation to judge (a longer run may join them)"
        )
    shape_differs = expected is not None and not w.shape.matches(expected)
    another = (
        f"another shape: the window holds {w.shape.describe()}; the prediction linearises"
        f" {expected.describe()}"
        if expected is not None
        else ""
    )
    if swing is not None and swing[0] > limit:
        first, second = swing[1]
        trend = f"{_m(first)} then {_m(second)} over the window's halves"
        if second > TREND * first:
            return "diverges", f"the pair distances swing {_m(swing[0])} RMS and grow: {trend}"
        if second * TREND < first:
            why = f"the pair distances swing {_m(swing[0])} RMS but decay: {trend}"
            return "unjudged", f"{another or 'not settled'}: {why}; a longer run would tell"
        return "oscillates", (
            f"the pair distances swing {_m(swing[0])} RMS (limit {_m(limit)}): {trend}"
        )
    if shape_differs:
        return "unjudged", f"{another}, at rest: a formation the prediction is not for"
    steady = "no linked pair" if swing is None else f"{_m(swing[0])} RMS"
    return "ok", (
        f"one formation of {w.shape.describe()}, pair distances steady to {steady}"
        f" (limit {_m(limit)}) over {window_s:g} s of free space"
    )
