"""The analysis JSON, to the byte, as it was before ``analyze()`` returned a dataclass.

The files in tests/golden/analysis-*.json were written on 18a71b3, when ``analyze()`` still
returned a dict: ``swarm analyze --json`` of two simulated runs (paper-fig5's first 40 s: no
obstacle sensed, nulls; all of paper-fig7: shrinks, a split, the target reached), the JSON of
a hand-built run with rejection tallies and a truncated file, and ``swarm sweep --json`` of a
pair under two state delays (the sweep spreads the analysis into each point). Key order is
part of what is compared: a reader may rely on it (the JSON is printed, not re-sorted).
One key was added since, by hand, last: ``faults`` (issue 14's node-loss events; [] here).
Issue 25 added keys and no value: ``judgement`` last in ``swarm analyze --json`` (the judge's
verdict and reason), and in ``swarm sweep --json`` each point's ``group``, ``vary``,
``jitter_channel``, ``jitter_s``, ``oscillation_halves_m``, ``window_shape`` and ``reason``, the
prediction's mode and excess age, the measurement's ``first_failure_s`` and the document's
axes, groups, series, aggregates, command and version. Every earlier key kept its value and its
place (checked when the files were rewritten).
Issue 24 added ``age_of_information`` after ``judgement`` in ``swarm analyze --json`` (null
here: no channel model).
"""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.metrics import EXTRA_KEYS, KEYS, Analysis, analyze
from swarm.cli import main
from tests.cli.test_sweep import PAIR
from tests.unit.test_analysis import make_run, triangle

GOLDEN = Path(__file__).parents[1] / "golden"


def cli_stdout(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 0
    return capsys.readouterr().out


def analyze_json_of_simulation(
    capsys: pytest.CaptureFixture[str], scenario: str, flags: list[str]
) -> str:
    """``swarm analyze --json`` of ``swarm simulate SCENARIO FLAGS`` (in the current dir)."""
    run_id = f"golden-{scenario}"
    argv = ["simulate", scenario, *flags, "--run-id", run_id, "-o", "run.mcap", "-q"]
    cli_stdout(capsys, [*argv, "--no-progress"])
    return cli_stdout(capsys, ["analyze", "run.mcap", "--json"])


def hand_built_json() -> str:
    """What analyze makes of a run read from a truncated file with rejections in its tallies."""
    tallies = {
        "world": {"future": {"state/1": 2}, "malformed": {"command/0": 1, "state/1": 3}},
        "agent/0": {"sender": {"rk": 4}},
    }
    run = replace(make_run(np.stack([triangle(20.0)] * 5)), rejected=tallies, truncated=True)
    return json.dumps(analyze(run).to_json(), indent=2) + "\n"


@pytest.mark.parametrize(
    ("golden", "scenario", "flags"),
    [
        ("analysis-paper-fig5-40s.json", "paper-fig5", ["--duration", "40"]),
        ("analysis-paper-fig7.json", "paper-fig7", []),
    ],
)
def test_swarm_analyze_json_is_unchanged(
    golden: str,
    scenario: str,
    flags: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    got = analyze_json_of_simulation(capsys, scenario, flags)
    assert got == (GOLDEN / golden).read_text()


def test_the_json_of_tallies_and_a_truncated_file_is_unchanged() -> None:
    assert hand_built_json() == (GOLDEN / "analysis-hand-built.json").read_text()


def test_swarm_sweep_json_is_unchanged(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pair.toml").write_text(PAIR)
    argv = ["sweep", "pair.toml", "--latency", "state=0,40ticks", "--duration", "5", "-o", "sw"]
    got = cli_stdout(capsys, [*argv, "--json", "--no-progress", "--jobs", "1"])
    assert got == (GOLDEN / "sweep-pair.json").read_text()


def test_the_fields_are_the_json_keys_in_their_order() -> None:
    assert tuple(f.name for f in fields(Analysis)) == KEYS + EXTRA_KEYS
