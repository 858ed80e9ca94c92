"""The runtime across a router's kill -9 and restart, with two real Zenoh client sessions: the
loss and the return are RouterLink events, no departure is reported in between, the sender
resends its last message, and the receiver that already holds it drops the copy as a resend
(counted, not rejected)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from swarm.transport.endpoints import Endpoints
from swarm.transport.events import Event, Inbound, Presence, RouterLink
from swarm.transport.runtime import Runtime
from swarm.wire.keys import Keys
from swarm.wire.messages import Command, Header

pytestmark = pytest.mark.timeout(120)

SWARM = [sys.executable, "-m", "swarm.cli"]


def router(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [*SWARM, "router", f"--listen={endpoint}"], stderr=subprocess.PIPE, text=True
    )
    for line in proc.stderr:  # type: ignore[union-attr]
        if line.startswith("router listening on"):
            return proc
    raise AssertionError(f"the router did not come up on {endpoint}")


def events_until(rt: Runtime, wanted: type, limit_s: float = 30.0) -> list[Event]:
    """Every event up to and including the first of type ``wanted`` (pytest-timeout guards
    a hang; ``limit_s`` only ends the loop)."""
    seen: list[Event] = []
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        event = rt.next(0.1)
        if event is not None:
            seen.append(event)
            if isinstance(event, wanted):
                return seen
    raise AssertionError(f"no {wanted.__name__} among {seen}")


def until_member(rt: Runtime, member: str) -> None:
    """Until ``rt`` sees ``member``'s token. A node declares it after its subscriptions, so
    from then on what ``rt`` publishes reaches them (before, the router may not have passed
    the subscription on yet, and under load a put was lost)."""
    while True:
        presence = events_until(rt, Presence)[-1]
        if isinstance(presence, Presence) and presence.member == member and presence.alive:
            return


def test_a_resend_after_the_routers_return_is_a_counted_copy_and_no_departure() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    keys, net = Keys("link"), Endpoints(connect=(endpoint,))
    first = router(endpoint)
    try:
        world, agent = Runtime(net, keys, "world"), Runtime(net, keys, "agent/0")
        with world, agent:
            world.subscribe(keys.command(0))
            for rt in (world, agent):
                rt.watch_members()
                rt.announce()
            until_member(agent, "world")  # the world's subscription is in place
            command = Command(Header(3, 0.03, "agent/0", time.time_ns()), 0, np.array([1.0, 2.0]))
            agent.publish(keys.command(0), command)
            assert isinstance(events_until(world, Inbound)[-1], Inbound)

            first.kill()
            first.wait()
            lost = events_until(world, RouterLink)
            assert lost[-1] == RouterLink(False)
            assert not [e for e in lost if isinstance(e, Presence) and not e.alive]
            events_until(agent, RouterLink)
            second = router(endpoint)
            try:
                # each side resumes once the other is back; the agent resends its command
                back = events_until(world, RouterLink)
                assert isinstance(back[-1], RouterLink) and back[-1].up
                agent_back = events_until(agent, RouterLink)[-1]
                assert isinstance(agent_back, RouterLink) and agent_back.up
                # the copy may come after the world's own return: wait for it
                while not world.counters.resent:
                    event = world.next(0.1)
                    assert not isinstance(event, Inbound), event  # dropped, never handled
            finally:
                second.kill()
                second.wait()
            assert world.counters.resent == {keys.command(0): 1}
            assert world.counters.received[keys.command(0)] == 1
            assert not world.counters.rejected
            assert agent.counters.sent[keys.command(0)] == 1  # the resend is not counted
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()


def test_a_member_that_dies_with_the_router_is_a_departure_once_the_router_is_back() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    keys, net = Keys("link"), Endpoints(connect=(endpoint,))
    first = router(endpoint)
    second: subprocess.Popen[str] | None = None
    try:
        with Runtime(net, keys, "world") as world:
            agent = Runtime(net, keys, "agent/0")
            for rt in (world, agent):
                rt.watch_members()
                rt.announce()
            while "agent/0" not in [e.member for e in events_until(world, Presence)]:
                pass
            first.kill()
            first.wait()
            assert events_until(world, RouterLink)[-1] == RouterLink(False)
            agent.close()  # it dies while the router is away: its token never comes back
            second = router(endpoint)
            back = events_until(world, RouterLink)  # after MEMBERS_RETURN_S without agent/0
            assert isinstance(back[-1], RouterLink) and back[-1].up
            assert not [e for e in back if isinstance(e, Presence) and not e.alive]
            left = events_until(world, Presence)[-1]
            while isinstance(left, Presence) and left.alive:  # a token back with the router
                left = events_until(world, Presence)[-1]
            assert left == Presence("agent/0", False)
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
