"""docs/protocol.md's key table agrees with what each node's wiring declares (and back)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from agent.node import WIRING as AGENT
from coordinator.node import WIRING as COORDINATOR
from swarm.trace.recorder import WIRING as RECORDER
from swarm.transport.wiring import Key, Wiring, matches, phase_keys
from swarm.wire.keys import Keys
from world.node import WIRING as WORLD

NODES = (WORLD, AGENT, COORDINATOR, RECORDER)
DOC = (Path(__file__).parents[2] / "docs/protocol.md").read_text()


def _doc_rows() -> list[tuple[re.Pattern[str], str, str]]:
    """(key pattern, publisher column, subscribers column) of the key table."""
    rows = []
    for line in DOC.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 4 or not cells[0].startswith("`swarm/<run>/"):
            continue
        for key in re.findall(r"`([^`]+)`", cells[0]):
            key = key.replace(".../", "swarm/<run>/")
            regex = re.escape(key).replace(re.escape("<member>"), ".+")
            rows.append((re.compile(f"^{regex}$"), cells[2], cells[3]))
    return rows


ROWS = _doc_rows()


def _role(wiring: Wiring) -> str:
    return "agent" if wiring.member.startswith("agent") else wiring.member


def _pattern(key: Key, wiring: Wiring) -> str:
    return key.pattern(wiring.member).replace("/*/", "/<i>/")


@pytest.mark.parametrize("wiring", NODES, ids=_role)
def test_every_key_a_node_publishes_is_in_the_doc_with_it_as_publisher(wiring: Wiring) -> None:
    for output in wiring.outputs:
        key = _pattern(output.key, wiring)
        publishers = [pub for regex, pub, _ in ROWS if regex.match(key)]
        assert publishers, f"{key} ({_role(wiring)} publishes it) is not in docs/protocol.md"
        assert any(_role(wiring) in p or p == "that node" for p in publishers), (key, publishers)


@pytest.mark.parametrize("wiring", (WORLD, AGENT, COORDINATOR), ids=_role)
def test_every_key_a_node_reads_is_in_the_doc_with_it_as_subscriber(wiring: Wiring) -> None:
    for item in wiring.inputs:
        key = _pattern(item.key, wiring)
        subscribers = [sub for regex, _, sub in ROWS if regex.match(key)]
        assert subscribers, f"{key} ({_role(wiring)} reads it) is not in docs/protocol.md"
        role = _role(wiring)
        assert any(role in s or "everyone" in s for s in subscribers), (key, subscribers)


def test_every_data_key_of_the_doc_has_a_publisher_in_some_wiring() -> None:
    published = [_pattern(o.key, w) for w in NODES for o in w.outputs]
    for regex, publisher, _ in ROWS:
        if "MCAP only" in publisher or regex.pattern.endswith(("config$", "slots$")):
            continue
        assert any(regex.match(key) for key in published), regex.pattern


def test_the_recorder_subscribes_to_everything_once() -> None:
    keys = Keys("r")
    assert phase_keys(RECORDER, keys, None) == [keys.all()]
    assert matches(keys.all(), keys.command(3)) and matches(keys.commands(), keys.command(3))
    assert not matches(keys.commands(), keys.repulsion(3))
