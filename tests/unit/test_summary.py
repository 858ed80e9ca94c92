"""The summary's formation wording, its channel-model line and the judge's line."""

from __future__ import annotations

import json

import numpy as np

from swarm.analysis.metrics import analyze
from swarm.analysis.summary import channel_line, formation_line, summary_lines
from tests.unit.test_analysis import make_run, triangle


def test_a_swarm_linked_throughout_does_not_read_never() -> None:
    """Links of 22 m (10 % off r_k = 20) but one component at every tick."""
    a = analyze(make_run(np.stack([triangle(22.0)] * 50)))
    line = formation_line(a)
    assert "linked throughout (one alpha-component)" in line
    assert "links settled (within +-5 % of r_k) never" in line
    assert not line.split()[1].startswith("never")


def test_formation_lines_for_a_formation_and_for_a_disconnected_swarm() -> None:
    ok = formation_line(analyze(make_run(np.stack([triangle(20.0)] * 50))))
    assert ok.split()[1] == "0.00" and "every robot linked, every link within" in ok
    apart = np.array([[0.0, 0.0], [20.0, 0.0], [200.0, 0.0]])
    line = formation_line(analyze(make_run(np.stack([apart] * 50))))
    assert "never (every robot linked: 2 alpha-components at the end)" in line


def test_the_channel_model_and_the_judge_are_in_the_summary() -> None:
    run = make_run(np.stack([triangle(20.0)] * 50))
    assert channel_line(run) == "  channel model         none (every message in its own tick)"
    network = {"seed": 7, "compensate": False, "state": "25ticks", "rk": "loss=10%"}
    run.metadata["network"] = json.dumps(network)
    assert channel_line(run) == (
        "  channel model         rk=loss=10%, state=25ticks; seed 7, compensation off"
    )
    lines = summary_lines(analyze(run), run)
    assert lines[-1].startswith("  judge                 ok: one formation of 3 robots")
    assert summary_lines(analyze(run))[-1].startswith("  reached target")
