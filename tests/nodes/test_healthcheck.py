"""``swarm healthcheck MEMBER`` (the containers' health checks) against a real Zenoh router:
exit 0 when the member's liveliness token is up, 1 when it is not, within its timeout."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from swarm.transport.endpoints import Endpoints
from swarm.transport.session import open_session
from swarm.wire.keys import Keys
from swarm.wire.members import agent_name
from tests.processes import free_port

RUN = "health-test"
TIMEOUT_S = 2.0
# What a healthcheck may take beyond its --timeout: the interpreter's start, which a loaded
# machine (CI with other jobs) stretches to many seconds. It still fails one that waits on.
START_ALLOWANCE_S = 30.0


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    """A router in this process, and a client session on it holding agent 2's token."""
    where = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(Endpoints("router", (), (where,)))
    client = open_session(Endpoints("client", (where,)))
    token = client.liveliness().declare_token(Keys(RUN).alive(agent_name(2)))
    try:
        yield where
    finally:
        token.undeclare()
        client.close()
        router.close()


def healthcheck(*args: str, **env: str) -> tuple[int, str, float]:
    """The run id comes from SWARM_RUN, as in the containers."""
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "healthcheck", *args, "--timeout", str(TIMEOUT_S)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
        env={**os.environ, **env},
    )
    return proc.returncode, proc.stdout + proc.stderr, time.monotonic() - start


@pytest.mark.parametrize("member", ["agent/2", "agent/*"])
def test_a_token_up_is_healthy(endpoint: str, member: str) -> None:
    code, out, _ = healthcheck(member, "--connect", endpoint, SWARM_RUN=RUN)
    assert code == 0, out
    assert "up: agent/2" in out


@pytest.mark.parametrize("member", ["world", "agent/3"])
def test_no_token_is_unhealthy_within_the_timeout(endpoint: str, member: str) -> None:
    code, out, elapsed = healthcheck(member, "--connect", endpoint, SWARM_RUN=RUN)
    assert code == 1, out
    assert "no liveliness token" in out
    assert elapsed < TIMEOUT_S + START_ALLOWANCE_S


def test_a_token_of_another_run_does_not_count(endpoint: str) -> None:
    code, out, _ = healthcheck("agent/*", "--connect", endpoint, SWARM_RUN="other-run")
    assert code == 1, out


def test_router_accepts_a_session(endpoint: str) -> None:
    code, out, _ = healthcheck("router", "--connect", endpoint, "--quiet")
    assert (code, out) == (0, "")


def test_no_router_is_unhealthy_within_the_timeout() -> None:
    code, out, elapsed = healthcheck("router", "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert code == 1, out
    assert "cannot open a Zenoh session" in out
    assert elapsed < TIMEOUT_S + START_ALLOWANCE_S


def test_usage_errors_exit_2(endpoint: str) -> None:
    assert healthcheck("world", "--connect", endpoint, SWARM_RUN="")[0] == 2  # no run id
    assert healthcheck("robot/1", "--connect", endpoint, SWARM_RUN=RUN)[0] == 2


def test_the_check_ignores_the_routers_own_listen_endpoint(endpoint: str) -> None:
    """In the router's container SWARM_LISTEN is the router's port: the check must not bind it."""
    code, out, _ = healthcheck("router", "--connect", endpoint, SWARM_LISTEN=endpoint)
    assert code == 0, out
