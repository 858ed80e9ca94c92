"""docs/scenarios.md's key reference is generated from the scenario model, and current."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

from swarm.config.scenario import Scenario, builtin_names, builtin_text
from swarm.config.scenario_doc import BEGIN, END, rewrite

Cli = Callable[..., subprocess.CompletedProcess[str]]
DOC = Path(__file__).parents[2] / "docs" / "scenarios.md"


def test_the_generated_reference_is_current() -> None:
    text = DOC.read_text()
    assert rewrite(text) == text, "run: python -m swarm.config.scenario_doc"
    assert "## paper-fig5" in text  # the hand-written sections stay


def test_every_key_of_every_table_is_documented_with_a_meaning() -> None:
    block = DOC.read_text().split(BEGIN, 1)[1].split(END, 1)[0]
    for table, field in Scenario.model_fields.items():
        model = field.annotation
        model = getattr(model, "__args__", (model,))[0]  # list[Mover] -> Mover
        assert f"`[{table}]`" in block or f"`[[{table}]]`" in block, table
        for key, info in model.model_fields.items():
            assert f"| `{key}` |" in block, (table, key)
            assert info.description, (table, key)


def test_scenarios_show_prints_a_builtin_toml(swarm_cli: Cli) -> None:
    result = swarm_cli("scenarios", "--show", "paper-fig5")
    assert result.returncode == 0 and result.stdout == builtin_text("paper-fig5")
    bad = swarm_cli("scenarios", "--show", "nope")
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1
    assert all(name in bad.stderr for name in builtin_names())
