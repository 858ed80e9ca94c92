"""Shared fixtures: Table I's controller, the real CLI run as a subprocess, and the reaper of
the processes a test starts (tests/processes.py)."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from swarm.config.scenario import Controller
from tests.processes import SWARM, Reaper

# Tests that share one machine-wide resource run one at a time, on one pytest-xdist worker
# (`--dist loadgroup`, pyproject.toml), while the other workers take the rest: the Docker
# engine (its image build and its Swarm), and the network namespaces of the router mesh.
SERIAL_GROUPS = ("docker", "netns")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        for group in SERIAL_GROUPS:
            if item.get_closest_marker(group) is not None:
                item.add_marker(pytest.mark.xdist_group(group))


@pytest.fixture
def ctrl() -> Controller:
    """Table I with the documented defaults for what the paper leaves open."""
    return Controller()


@pytest.fixture
def swarm_cli(tmp_path: Path) -> Callable[..., subprocess.CompletedProcess[str]]:
    """Run ``python -m swarm.cli ARGS`` in ``tmp_path``; never raises on a non-zero exit."""

    def run(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*SWARM, *args],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )

    return run


@pytest.fixture
def reaper() -> Iterator[Reaper]:
    """Starts a test's processes in their own groups; ends every group left when it ends."""
    processes = Reaper()
    try:
        yield processes
    finally:
        processes.reap()


# Hypothesis profiles for the property tests: "ci" (the default) keeps CI's time bounded;
# "thorough" is for a run outside CI (SWARM_HYPOTHESIS_PROFILE=thorough).
settings.register_profile(
    "ci", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "thorough",
    max_examples=5000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("SWARM_HYPOTHESIS_PROFILE", "ci"))
