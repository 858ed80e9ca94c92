"""The Python API's snippets (docs/python-api.md, the README's "Python API") run as written."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


def _blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def _readme_section() -> str:
    return (ROOT / "README.md").read_text().split("### Python API", 1)[1].split("\n## ", 1)[0]


@pytest.mark.parametrize(
    "source", ["docs/python-api.md", "README.md"], ids=["python-api.md", "README"]
)
def test_the_snippets_run(
    source: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (ROOT / source).read_text() if source != "README.md" else _readme_section()
    blocks = _blocks(text)
    assert blocks, source
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    for n, block in enumerate(blocks):
        exec(compile(block, f"{source}, block {n + 1}", "exec"), namespace)
    assert os.listdir(tmp_path / "runs")
    assert capsys.readouterr().out  # the snippets print what they show
