"""The short human summary of a run's metrics (``swarm analyze``, ``simulate``, ``run``).

Its words are docs/trace-format.md's "Vocabulary", which the plots' legends use too:
*formation* is every robot linked (links settled within 5 %), *disconnected* is an
alpha-graph of more than one component, *split* is r_k^alpha < r_1^alpha (eq. 20 breaks the
links).
"""

from __future__ import annotations

from collections.abc import Sequence

from swarm.analysis.metrics import Analysis, Span
from swarm.trace.reader import RunData


def _s(x: float | None, unit: str = "s") -> str:
    return "never" if x is None else f"{x:.2f} {unit}"


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} m"


def _spans(spans: Sequence[Span]) -> str:
    return ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in spans) if spans else "none"


def summary_lines(a: Analysis) -> list[str]:
    """A short human summary of what :func:`swarm.analysis.metrics.analyze` found."""
    return [
        f"run {a.run_id} ({a.scenario}): {a.robots} robots, {a.obstacles} obstacles,"
        f" {a.ticks} ticks, {a.duration_s:.1f} s",
        f"  formation             {_s(a.connected_formation_time_s)}"
        f" (every robot linked; links settled {_s(a.formation_time_s)},"
        f" first obstacle sensed {_s(a.first_obstacle_sensed_s)})",
        f"  formation rmse        {_m(a.formation_rmse)}",
        f"  r_k^alpha min         {_m(a.rk_min)} (final {_m(a.final_rk)})",
        f"  shrunk                {_spans(a.shrink_intervals)}",
        f"  split                 {_spans(a.split_intervals)} (r_k^alpha < r_1^alpha)",
        f"  disconnected          {_spans(a.disconnected_intervals)}"
        f" (components: max {a.max_components}, final {a.final_components})",
        f"  min robot distance    {_m(a.min_robot_distance)} at {_s(a.min_robot_distance_time_s)}",
        f"  min obstacle distance {_m(a.min_obstacle_distance)}"
        f" at {_s(a.min_obstacle_distance_time_s)}",
        f"  collisions            {a.collisions} (robot-robot {a.robot_collisions},"
        f" robot-obstacle {a.obstacle_collisions}; radius {a.collision_radius:g} m)",
        f"  reached target        {_s(a.time_to_target_s)}"
        f" (final distance {_m(a.final_target_distance)})",
    ]


def gaps_line(run: RunData) -> str | None:
    """How many of a trace's ticks could not be analysed, and why; None if all could (and
    the run was in lockstep: a realtime run always says it, and how r_k^alpha was held)."""
    realtime = run.metadata.get("mode") == "realtime"
    if not (realtime or run.incomplete_ticks or run.invalid_messages or run.missing):
        return None
    seen = run.n_ticks + run.incomplete_ticks
    why = ", ".join(f"{n} {reason}" for reason, n in run.unused.items())
    held = "; r_k^alpha held from its last message" if realtime else ""
    return (
        f"  ticks analysed        {run.n_ticks} of {seen}"
        f" ({run.incomplete_ticks} dropped{': ' + why if why else ''}{held});"
        f" {run.invalid_messages} invalid messages, missing {run.missing or 'none'}"
    )
