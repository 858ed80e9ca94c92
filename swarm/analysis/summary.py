"""The short human summary of a run's metrics (``swarm analyze``, ``simulate``, ``run``).

Its words are docs/trace-format.md's "Vocabulary", which the plots' legends use too:
*formation* is every robot linked (links settled within 5 %), *linked* is an alpha-graph of
one component, *disconnected* one of more, *split* is r_k^alpha < r_1^alpha (eq. 20 breaks
the links). The formation line says which of these was measured, so a swarm that is linked
throughout but whose links never all come within 5 % of r_k does not read as "never".
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from swarm.analysis.information import AgeOfInformation, information_line
from swarm.analysis.judge import judge
from swarm.analysis.metrics import FORMATION_TOLERANCE, Analysis, Span
from swarm.analysis.netstats import lateness_line
from swarm.trace.reader import RunData

JUDGE_WINDOW_S = 100.0  # at most half the run, as swarm sweep's default window


def _s(x: float | None, unit: str = "s") -> str:
    return "never" if x is None else f"{x:.2f} {unit}"


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f} m"


def _spans(spans: Sequence[Span]) -> str:
    return ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in spans) if spans else "none"


def judge_window(a: Analysis) -> float:
    """The window ``swarm analyze`` judges: 100 s, at most half the run (as swarm sweep)."""
    return min(JUDGE_WINDOW_S, (a.duration_s or 0.0) / 2.0)


def formation_line(a: Analysis) -> str:
    """What was measured: every robot linked with links settled, or linked only, or neither."""
    band = f"within +-{FORMATION_TOLERANCE * 100:g} % of r_k"
    sensed = f"first obstacle sensed {_s(a.first_obstacle_sensed_s)}"
    settled = f"links settled ({band}) {_s(a.formation_time_s)}"
    if a.connected_formation_time_s is not None:
        return (
            f"  formation             {_s(a.connected_formation_time_s)} (every robot linked,"
            f" every link {band}; {sensed})"
        )
    if a.final_components == 1:
        since = (
            "throughout"
            if not a.disconnected_intervals
            else (f"from {a.disconnected_intervals[-1][1]:.2f} s")
        )
        return (
            f"  formation             linked {since} (one alpha-component), but not every link"
            f" {band} before the first obstacle: {settled}; {sensed}"
        )
    return (
        f"  formation             never (every robot linked: {a.final_components}"
        f" alpha-components at the end); {settled}; {sensed}"
    )


def channel_line(run: RunData) -> str:
    """The channel model the run used (the trace's ``network`` metadata)."""
    try:
        network = json.loads(run.metadata.get("network", "null")) or {}
    except ValueError:
        network = {}
    links = {k: v for k, v in network.items() if k not in ("seed", "compensate")}
    if not links and not network.get("compensate"):
        return "  channel model         none (every message in its own tick)"
    specs = ", ".join(f"{key}={spec}" for key, spec in sorted(links.items())) or "perfect links"
    compensate = "on" if network.get("compensate") else "off"
    return (
        f"  channel model         {specs}; seed {network.get('seed', 0)}, compensation {compensate}"
    )


def summary_lines(a: Analysis, run: RunData | None = None) -> list[str]:
    """A short human summary of what :func:`swarm.analysis.metrics.analyze` found; with the
    run, also its channel model and the judge's verdict (swarm/analysis/judge.py)."""
    extra = []
    if run is not None:
        window = judge_window(a)
        extra = [channel_line(run), judge(run, a, window).line()]
    return [
        f"run {a.run_id} ({a.scenario}): {a.robots} robots, {a.obstacles} obstacles,"
        f" {a.ticks} ticks, {a.duration_s:.1f} s",
        formation_line(a),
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
        *extra,
    ]


def extra_lines(
    run: RunData, realtime: dict[str, Any] | None, information: AgeOfInformation | None
) -> list[str]:
    """The lines after the summary, each only when it has something to say: how late a
    realtime run ran, the age of information under a channel model, the unanalysed ticks.
    ``swarm analyze`` and ``swarm run`` print the same ones."""
    late = None if realtime is None else lateness_line(realtime)
    return [line for line in (late, information_line(information), gaps_line(run)) if line]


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
